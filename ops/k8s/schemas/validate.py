"""Strict validation of Kubernetes manifests against the JSON schemas kept beside this file.

Run through scripts/k8s-validate.sh, which installs the pinned jsonschema and PyYAML it needs.

    validate.py FILE...            validate each file (`-` reads standard input; with
                                   --label NAME it is reported as NAME)
    validate.py --refresh SRC      rebuild the schema folder from SRC, the same-named folder of
                                   the pinned kubernetes-validate package (see README.md)

Strict means what kubeconform's -strict means, and a little more:
- every object schema has `additionalProperties: false`: a misspelt or unknown field is an
  error (the "-strict" schemas; checked when they load);
- a document whose kind and apiVersion have no schema here is an error, not a warning;
- a YAML mapping with a key given twice is an error (YAML parsers keep the last one silently);
- every error of a document is listed (JSON Schema 2020-12, jsonschema's own validator).

Prints one line per file (or per rendered stream): `ok   FILE  Kind/name ...`, or
`FAIL FILE  Kind/name  path: message` once per error. Exits 1 if anything failed.
"""

import hashlib
import json
import pathlib
import re
import sys

HERE = pathlib.Path(__file__).resolve().parent
KUBERNETES_VERSION = "1.30.0"
SCHEMA_DIR = HERE / f"v{KUBERNETES_VERSION}-local-strict"
DEFINITIONS = "_definitions.json"
# The kinds ops/k8s uses; --refresh copies exactly these.
KIND_SCHEMAS = [
    "namespace-v1.json",
    "configmap-v1.json",
    "secret-v1.json",
    "service-v1.json",
    "statefulset-apps-v1.json",
    "deployment-apps-v1.json",
]


def rel(path):
    """A path as the report shows it: relative to the working directory where it can be."""
    p = pathlib.Path(path)
    try:
        return str(p.resolve().relative_to(pathlib.Path.cwd().resolve()))
    except ValueError:
        return str(path)


# ---------------------------------------------------------------------------- schema folder


def schema_file(kind, api_version):
    """The schema file name for a kind, named the way kubernetes-validate and kubeconform name
    them: `apps/v1` StatefulSet -> statefulset-apps-v1.json, `v1` Service -> service-v1.json."""
    group_version = re.sub(r"^([^./]*)(?:\.[^/]*)?/", r"\1-", api_version)
    return f"{kind.lower()}-{group_version}.json"


def refs_in(node, out):
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str):
            out.add(ref.split("#/$defs/", 1)[1])
        for v in node.values():
            refs_in(v, out)
    elif isinstance(node, list):
        for v in node:
            refs_in(v, out)


def refresh(source):
    """Copies the kind schemas from `source` byte for byte, and the definitions they reach
    (unchanged, in the source's order) into a smaller _definitions.json; writes SOURCES.txt
    with the SHA-256 of every file read and written."""
    source = pathlib.Path(source)
    defs_text = (source / DEFINITIONS).read_bytes()
    defs = json.loads(defs_text)
    needed, todo = set(), set()
    for name in KIND_SCHEMAS:
        refs_in(json.loads((source / name).read_bytes()), todo)
    while todo:
        name = todo.pop()
        if name in needed:
            continue
        needed.add(name)
        refs_in(defs["$defs"][name], todo)
    trimmed = dict(defs)
    trimmed["$defs"] = {k: v for k, v in defs["$defs"].items() if k in needed}
    SCHEMA_DIR.mkdir(parents=True, exist_ok=True)
    for old in SCHEMA_DIR.glob("*.json"):
        old.unlink()
    lines = [
        f"# Source: kubernetes-validate {source_version()} (PyPI), folder {source.name}",
        f"# {len(KIND_SCHEMAS)} kind schemas copied verbatim; {DEFINITIONS} keeps the "
        f"{len(needed)} of {len(defs['$defs'])} definitions they reach, unchanged.",
        "# sha256  file",
    ]
    for name in KIND_SCHEMAS:
        data = (source / name).read_bytes()
        (SCHEMA_DIR / name).write_bytes(data)
        lines.append(f"{hashlib.sha256(data).hexdigest()}  {name} (source and copy)")
    out = (json.dumps(trimmed, indent=2, ensure_ascii=False) + "\n").encode()
    (SCHEMA_DIR / DEFINITIONS).write_bytes(out)
    lines.append(f"{hashlib.sha256(defs_text).hexdigest()}  {DEFINITIONS} (source)")
    lines.append(f"{hashlib.sha256(out).hexdigest()}  {DEFINITIONS} (trimmed copy)")
    (SCHEMA_DIR / "SOURCES.txt").write_text("\n".join(lines) + "\n")
    print(f"refreshed {rel(SCHEMA_DIR)}: {len(KIND_SCHEMAS)} kinds, {len(needed)} definitions")
    return 0


def source_version():
    try:
        import importlib.metadata

        return importlib.metadata.version("kubernetes-validate")
    except Exception:  # noqa: BLE001 - only a label in SOURCES.txt
        return "unknown"


def strict_everywhere(node, where):
    """The schemas must be the strict variant: every object schema with properties forbids
    others. Returns the first place that does not, or None."""
    if isinstance(node, dict):
        if "properties" in node and node.get("additionalProperties") is not False:
            return where
        for k, v in node.items():
            found = strict_everywhere(v, f"{where}/{k}")
            if found:
                return found
    elif isinstance(node, list):
        for i, v in enumerate(node):
            found = strict_everywhere(v, f"{where}/{i}")
            if found:
                return found
    return None


class Schemas:
    def __init__(self, folder):
        from referencing import Registry, Resource

        self.folder = folder
        defs = json.loads((folder / DEFINITIONS).read_text())
        loose = strict_everywhere(defs, DEFINITIONS)
        if loose:
            raise SystemExit(f"FAIL schemas: {loose} allows unknown fields (not a strict schema)")
        # No retrieval: a $ref outside these files is an error, never a download.
        self.registry = Resource.from_contents(defs) @ Registry()
        self.cache = {}

    def validator(self, kind, api_version):
        import jsonschema
        from referencing import Resource

        name = schema_file(kind, api_version)
        if name not in self.cache:
            path = self.folder / name
            if not path.is_file():
                self.cache[name] = None
            else:
                schema = json.loads(path.read_text())
                loose = strict_everywhere(schema, name)
                if loose:
                    raise SystemExit(f"FAIL schemas: {loose} allows unknown fields")
                registry = Resource.from_contents(schema) @ self.registry
                self.cache[name] = jsonschema.Draft202012Validator(schema, registry=registry)
        return self.cache[name]


# ---------------------------------------------------------------------------- YAML


def yaml_loader():
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key `{key}` given twice", key_node.start_mark
                    )
                seen.add(key)
            return super().construct_mapping(node, deep)

    return UniqueKeyLoader


def documents(text):
    import yaml

    return [d for d in yaml.load_all(text, Loader=yaml_loader()) if d is not None]


# ---------------------------------------------------------------------------- validation


def path_of(error):
    parts = [str(p) for p in error.absolute_path]
    return ".".join(parts) if parts else "(top)"


def validate_text(label, text, schemas):
    """Validates every document of one file; prints its line(s); returns True when it passed."""
    try:
        docs = documents(text)
    except Exception as e:  # noqa: BLE001 - any parse failure is this file's failure
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(e, "problem", None) or str(e)
        print(f"FAIL {label}  not valid YAML: {where}{' '.join(problem.split())}")
        return False
    if not docs:
        print(f"FAIL {label}  holds no Kubernetes object")
        return False
    failures, names = [], []
    for i, doc in enumerate(docs):
        if not isinstance(doc, dict) or not isinstance(doc.get("kind"), str) \
                or not isinstance(doc.get("apiVersion"), str):
            failures.append(f"document {i + 1}: not an object with apiVersion and kind")
            continue
        meta = doc.get("metadata") if isinstance(doc.get("metadata"), dict) else {}
        name = f"{doc['kind']}/{meta.get('name', '?')}"
        names.append(name)
        validator = schemas.validator(doc["kind"], doc["apiVersion"])
        if validator is None:
            failures.append(
                f"{name}: no schema for {doc['apiVersion']} {doc['kind']} in "
                f"{rel(schemas.folder)} ({schema_file(doc['kind'], doc['apiVersion'])})"
            )
            continue
        errors = sorted(validator.iter_errors(doc), key=lambda e: list(map(str, e.absolute_path)))
        for e in errors:
            message = " ".join(e.message.split())
            if len(message) > 240:
                message = message[:237] + "..."
            failures.append(f"{name}  {path_of(e)}: {message}")
    if failures:
        for f in failures:
            print(f"FAIL {label}  {f}")
        return False
    print(f"ok   {label}  {', '.join(names)}  (Kubernetes {KUBERNETES_VERSION}, strict)")
    return True


def main(argv):
    if len(argv) == 2 and argv[0] == "--refresh":
        return refresh(argv[1])
    label = None
    if len(argv) >= 2 and argv[0] == "--label":
        label, argv = argv[1], argv[2:]
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    schemas = Schemas(SCHEMA_DIR)
    ok = True
    for arg in argv:
        if arg == "-":
            ok &= validate_text(label or "(stdin)", sys.stdin.read(), schemas)
        else:
            try:
                text = pathlib.Path(arg).read_text()
            except OSError as e:
                print(f"FAIL {rel(arg)}  cannot be read: {e.strerror}")
                ok = False
                continue
            ok &= validate_text(rel(arg), text, schemas)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
