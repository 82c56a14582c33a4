#!/usr/bin/env bash
# Stages what OPG's runtime image holds (ops/k8s/Dockerfile), from a release build: the binaries
# opg-launch starts (opg-bridge, opg-actor, opg-replay, opg-learner) with opg-launch itself and
# opg-eval, the learner pod's entry wrapper, configs/, and the shared libraries of the torch
# wheel that these binaries load (found with ldd: libtorch_cpu, libc10, the wheel's libgomp and
# the CUDA runtime pieces libtorch_cpu names), all in one folder for LD_LIBRARY_PATH.
#
# Usage: ops/k8s/stage-runtime.sh RELEASE_DIR LIBTORCH_DIR OUT_DIR   (from the repository root)
#   RELEASE_DIR   cargo's target/release;  LIBTORCH_DIR   the wheel's torch/ (scripts/env.sh's
#   LIBTORCH);  OUT_DIR  becomes /opt/opg: bin/, lib/, configs/.
# OPG_STRIP_DEBUG=0 keeps the binaries' line tables (file:line in backtraces; ~1 GB more).
set -euo pipefail
if [ $# -ne 3 ]; then
    sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
release="$1"
libtorch="$2"
out="$3"
# The wheel's libraries live under site-packages (torch/lib, nvidia/*/lib): only those are
# copied; the rest (glibc, libstdc++, libgcc) comes from the runtime image's Debian 12.
site="$(cd "$libtorch/.." && pwd -P)"
bins=(opg-launch opg-bridge opg-actor opg-replay opg-learner opg-eval)

mkdir -p "$out/bin" "$out/lib"
for b in "${bins[@]}"; do
    [ -x "$release/$b" ] || { echo "stage-runtime: $release/$b is missing (build with --bins)" >&2; exit 1; }
    install -m 755 "$release/$b" "$out/bin/$b"
done
if [ "${OPG_STRIP_DEBUG:-1}" = 1 ]; then
    for b in "${bins[@]}"; do objcopy --strip-debug "$out/bin/$b"; done
fi
install -m 755 ops/k8s/opg-launch-resumable.sh "$out/bin/opg-launch-resumable"
rm -rf "$out/configs"
cp -r configs "$out/configs"
chmod -R a+rX,go-w "$out/configs"

declare -A seen=()
while read -r path; do
    real="$(readlink -f "$path")"
    case "$real" in
        "$site"/*) ;;
        *) continue ;;
    esac
    name="$(basename "$path")"   # the name the loader asks for (the soname)
    if [ -n "${seen[$name]:-}" ] && [ "${seen[$name]}" != "$real" ]; then
        echo "stage-runtime: two libraries named $name: ${seen[$name]} and $real" >&2
        exit 1
    fi
    seen[$name]="$real"
    install -m 755 "$real" "$out/lib/$name"
done < <(for b in "${bins[@]}"; do ldd "$release/$b"; done \
    | awk '$2 == "=>" && $3 ~ /^\// { print $3 }' | sort -u)
missing="$(for b in "${bins[@]}"; do ldd "$release/$b"; done | grep 'not found' || true)"
if [ -n "$missing" ]; then
    echo "stage-runtime: unresolved libraries:" >&2
    echo "$missing" >&2
    exit 1
fi
echo "stage-runtime: ${#bins[@]} binaries, ${#seen[@]} wheel libraries ($(du -sh "$out/lib" | cut -f1)) in $out"
