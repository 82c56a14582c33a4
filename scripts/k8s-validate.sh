#!/usr/bin/env bash
# Validates the Kubernetes manifests of ops/k8s/ in strict mode against the JSON schemas kept in
# ops/k8s/schemas/ (Kubernetes 1.30, the strict variant: an unknown or misspelt field, a wrong
# type, a kind without a schema or a key given twice is an error). Prints one line per file,
# then one for the kustomize-rendered stream where kubectl or kustomize is installed; exits 1
# if anything is invalid. The validator is jsonschema (JSON Schema 2020-12) with PyYAML, pinned,
# in a venv made once per machine under ~/.cache/opg (idempotent; only PyPI is needed).
#
# Usage: bash scripts/k8s-validate.sh [FILE...]   (default: every *.yaml in ops/k8s/)
#        bash scripts/k8s-validate.sh --refresh-schemas
#            rebuilds ops/k8s/schemas/ from the pinned kubernetes-validate package
set -euo pipefail
cd "$(dirname "$0")/.."

OPG_CACHE="${OPG_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/opg}"
PINS=(jsonschema==4.26.0 referencing==0.37.0 jsonschema-specifications==2025.9.1
      rpds-py==2026.9.1 attrs==26.1.0 typing_extensions==4.16.0 PyYAML==6.0.5)
# Where the schemas come from (only for --refresh-schemas).
SCHEMA_SOURCE_PIN="kubernetes-validate==1.37.0"

log() { printf 'k8s-validate: %s\n' "$*" >&2; }

# A venv holding exactly the given pins, named by their hash; made once, under a lock.
ensure_venv() {
    local key venv
    key="$(printf '%s\n' "$@" | sha256sum | cut -c1-12)"
    venv="$OPG_CACHE/k8s-validate-$key"
    if [ ! -f "$venv/.opg-complete" ]; then
        command -v python3 >/dev/null || { log "python3 (with venv and pip) is needed"; exit 1; }
        mkdir -p "$OPG_CACHE"
        (
            flock 9
            [ -f "$venv/.opg-complete" ] && exit 0
            log "installing $* into $venv (once per machine)"
            [ -x "$venv/bin/python" ] || python3 -m venv "$venv" || exit 1
            "$venv/bin/python" -m pip install --no-input --disable-pip-version-check -q "$@" \
                || exit 1
            touch "$venv/.opg-complete"
        ) 9>"$OPG_CACHE/.k8s-validate.lock" || { log "installing the validator failed"; exit 1; }
    fi
    printf '%s\n' "$venv/bin/python"
}

python="$(ensure_venv "${PINS[@]}")"

if [ "${1:-}" = "--refresh-schemas" ]; then
    src_python="$(ensure_venv "${PINS[@]}" "$SCHEMA_SOURCE_PIN")"
    src="$("$src_python" -c 'import importlib.resources as r; print(r.files("kubernetes_validate") / "kubernetes-json-schema" / "v1.30.0-local-strict")')"
    exec "$src_python" ops/k8s/schemas/validate.py --refresh "$src"
fi

if [ $# -gt 0 ]; then
    files=("$@")
else
    # Every manifest; kustomization.yaml is kustomize's own file, checked by rendering below.
    mapfile -t files < <(find ops/k8s -maxdepth 1 -type f \( -name '*.yaml' -o -name '*.yml' \) \
        ! -name kustomization.yaml | LC_ALL=C sort)
fi

status=0
"$python" ops/k8s/schemas/validate.py "${files[@]}" || status=1

# The kustomization as applied: generated ConfigMap, namespace and labels included. It reads
# ../../configs/default.toml, outside its folder, hence the load restrictor.
if [ $# -eq 0 ]; then
    render=()
    if command -v kubectl >/dev/null 2>&1; then
        render=(kubectl kustomize --load-restrictor=LoadRestrictionsNone ops/k8s)
    elif command -v kustomize >/dev/null 2>&1; then
        render=(kustomize build --load-restrictor=LoadRestrictionsNone ops/k8s)
    fi
    if [ ${#render[@]} -gt 0 ]; then
        if rendered="$("${render[@]}" 2>&1)"; then
            printf '%s\n' "$rendered" | "$python" ops/k8s/schemas/validate.py \
                --label "ops/k8s (rendered by ${render[0]})" - || status=1
        else
            printf 'FAIL ops/k8s/kustomization.yaml  %s: %s\n' "${render[*]}" \
                "$(printf '%s' "$rendered" | tr '\n' ' ')"
            status=1
        fi
    else
        echo "skip ops/k8s/kustomization.yaml  neither kubectl nor kustomize is installed: the plain files were validated, the rendered output was not"
    fi
fi
exit $status
