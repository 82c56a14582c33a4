# Sourced by the project's commands (scripts/launch.sh, scripts/test.sh): makes sure the
# toolchain pieces OPG needs are present and exports what cargo needs to find them.
# Idempotent: a second run only checks.
#
# libtorch comes from the PyPI `torch` wheel that matches tch 0.24 (libtorch 2.11.0). It is
# about 5 GB, so it lives once per machine in a cache folder outside the clone, keyed by
# version, and every clone and CI run reuses it.

OPG_TORCH_VERSION="2.11.0"
OPG_CACHE="${OPG_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/opg}"
OPG_TORCH_ENV="$OPG_CACHE/torch-$OPG_TORCH_VERSION"

opg_log() { printf 'opg-setup: %s\n' "$*" >&2; }

opg_python() {
    for candidate in python3.11 python3 python; do
        if command -v "$candidate" >/dev/null 2>&1; then
            command -v "$candidate"
            return 0
        fi
    done
    return 1
}

opg_ensure_torch() {
    local marker="$OPG_TORCH_ENV/.opg-complete"
    if [ -f "$marker" ]; then
        return 0
    fi
    local python
    python="$(opg_python)" || { opg_log "no python3 found; install python3 (with venv and pip)"; return 1; }
    mkdir -p "$OPG_CACHE"
    # One installer at a time: a CI run and a clone set up at once must not share a half-made venv.
    (
        flock 9
        if [ -f "$marker" ]; then exit 0; fi
        opg_log "installing torch==$OPG_TORCH_VERSION into $OPG_TORCH_ENV (about 5 GB, once per machine)"
        if [ ! -x "$OPG_TORCH_ENV/bin/python" ]; then
            "$python" -m venv "$OPG_TORCH_ENV" || exit 1
        fi
        "$OPG_TORCH_ENV/bin/python" -m pip install --no-input --disable-pip-version-check -q \
            "torch==$OPG_TORCH_VERSION" || exit 1
        # Read the version without importing torch (that would pull in numpy warnings and CUDA).
        "$OPG_TORCH_ENV/bin/python" - <<PY || exit 1
import importlib.metadata, sys
got = importlib.metadata.version("torch")
if got.split("+")[0] != "$OPG_TORCH_VERSION":
    sys.exit(f"torch {got} installed, expected $OPG_TORCH_VERSION")
PY
        touch "$marker"
    ) 9>"$OPG_CACHE/.torch-install.lock" || { opg_log "torch install failed"; return 1; }
}

# Debian's Prometheus, for the monitoring test (a real server scraping a smoke run).
opg_ensure_prometheus() {
    if command -v prometheus >/dev/null 2>&1; then
        return 0
    fi
    local sudo=""
    if [ "$(id -u)" != "0" ]; then sudo="sudo"; fi
    opg_log "installing Debian's prometheus package (once per machine)"
    (
        flock 9
        command -v prometheus >/dev/null 2>&1 && exit 0
        $sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq \
            --no-install-recommends prometheus >/dev/null
    ) 9>"$OPG_CACHE/.prometheus-install.lock" || { opg_log "prometheus install failed"; return 1; }
}

opg_env() {
    opg_ensure_torch || return 1
    local torch_dir
    torch_dir="$(find "$OPG_TORCH_ENV/lib" -maxdepth 3 -type d -path '*site-packages/torch' | head -n 1)"
    if [ -z "$torch_dir" ] || [ ! -d "$torch_dir/lib" ]; then
        opg_log "torch package not found under $OPG_TORCH_ENV; delete that folder and rerun"
        return 1
    fi
    # torch-sys links against this libtorch; our build scripts bake its lib folder into the
    # binaries' run path, so no LD_LIBRARY_PATH is needed to run them.
    export LIBTORCH="$torch_dir"
    unset LIBTORCH_USE_PYTORCH
    # The build stays in the clone's own target/ (override with CARGO_TARGET_DIR). A target
    # folder shared by clones was tried and dropped: cargo fingerprints workspace crates by
    # relative path, so one clone would reuse artifacts that carry another clone's paths.
    export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
}
