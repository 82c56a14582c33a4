# OPG's container image for Kubernetes (ops/k8s/README.md). Build from the repository root,
# with BuildKit (the default builder since Docker 23; DOCKER_BUILDKIT=1 before that):
#   docker build -f ops/k8s/Dockerfile -t opg:dev .
# ops/k8s/Dockerfile.dockerignore keeps target/, runs/ and .git out of the build context.
#
# builder: Rust 1.95.0 on Debian 12 with the PyPI torch==2.11.0 wheel (libtorch 2.11.0, what
#   tch 0.24 links), installed by scripts/env.sh exactly as on a developer's machine and in CI,
#   then `cargo build --release --locked --workspace --bins`.
# runtime: Debian 12 slim, the same Debian as the builder (glibc, libstdc++), with the binaries,
#   configs/ and the wheel's shared libraries the binaries load, a non-root user, tini as PID 1.

ARG RUST_IMAGE=rust:1.95.0-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS builder
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        python3 python3-venv binutils \
    && rm -rf /var/lib/apt/lists/*
# scripts/env.sh installs the wheel into $OPG_CACHE/torch-2.11.0 (about 5 GB with its CUDA
# dependencies); pip's own cache would be a second copy in the layer.
ENV OPG_CACHE=/opt/opg-cache \
    PIP_NO_CACHE_DIR=1
WORKDIR /src
# The wheel first and alone: this layer stays cached while the sources change.
COPY scripts/env.sh scripts/env.sh
RUN bash -c 'source scripts/env.sh && opg_ensure_torch'
COPY . .
# The cargo registry and target/ are cache mounts: a rebuild after a source change compiles
# only what changed. The binaries leave the cache through ops/k8s/stage-runtime.sh (/stage).
RUN --mount=type=cache,id=opg-cargo-registry,target=/usr/local/cargo/registry \
    --mount=type=cache,id=opg-target,target=/src/target \
    bash -c 'source scripts/env.sh && opg_env \
        && cargo build --release --locked --workspace --bins \
        && bash ops/k8s/stage-runtime.sh "$CARGO_TARGET_DIR/release" "$LIBTORCH" /stage'

FROM ${RUNTIME_IMAGE} AS runtime
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends tini \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --gid 10001 opg \
    && useradd --uid 10001 --gid 10001 --no-create-home --home-dir /tmp \
        --shell /usr/sbin/nologin opg
# /opt/opg: bin/ (opg-launch, opg-bridge, opg-actor, opg-replay, opg-learner, opg-eval,
# opg-launch-resumable), lib/ (libtorch_cpu, libc10, libgomp and the CUDA runtime libraries
# libtorch_cpu names, from the same wheel), configs/.
COPY --from=builder /stage /opt/opg
# The binaries' run path names the builder's wheel folder; here the libraries are in lib/.
ENV LD_LIBRARY_PATH=/opt/opg/lib \
    PATH=/opt/opg/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    HOME=/tmp
# Fail the build, not the pod, if a library is missing or libtorch does not load.
RUN set -e; \
    for b in /opt/opg/bin/opg-launch /opt/opg/bin/opg-bridge /opt/opg/bin/opg-actor \
             /opt/opg/bin/opg-replay /opt/opg/bin/opg-learner /opt/opg/bin/opg-eval; do \
        if ldd "$b" | grep 'not found'; then echo "$b: missing libraries" >&2; exit 1; fi; \
    done; \
    opg-learner info >/dev/null; \
    opg-launch --config /opt/opg/configs/default.toml --print-config >/dev/null
WORKDIR /opt/opg
USER 10001:10001
EXPOSE 7447
# tini forwards SIGTERM to opg-launch, which stops its processes in order.
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["opg-launch", "--help"]
