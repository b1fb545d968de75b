# syntax=docker/dockerfile:1
# The image every pod of deploy/k8s runs: replay, learner, actor and eval, built in release.
#   docker build -f deploy/k8s/Dockerfile -t REGISTRY/explore:TAG .     (from the repository root)
# Needs BuildKit (the default builder since Docker 23): the cargo registry and the target folder
# are cache mounts, so a rebuild after a source change recompiles only the workspace's crates.

FROM rust:1.95-bookworm AS build
# bindgen (iceoryx2's POSIX layer) needs libclang; cmake and clang cover C dependencies such as
# a TLS backend's.
RUN apt-get update \
    && apt-get install -y --no-install-recommends clang libclang-dev cmake pkg-config \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN --mount=type=cache,id=explore-cargo-registry,target=/usr/local/cargo/registry \
    --mount=type=cache,id=explore-cargo-git,target=/usr/local/cargo/git \
    --mount=type=cache,id=explore-target,target=/src/target \
    cargo build --release --locked -p replay -p learner -p actor -p eval \
    && mkdir -p /out \
    && cp target/release/replay target/release/learner target/release/actor target/release/eval /out/

FROM debian:bookworm-slim
# A fixed non-root uid/gid: the manifests run as 10001 (runAsNonRoot needs a numeric USER).
RUN groupadd --system --gid 10001 explore \
    && useradd --system --uid 10001 --gid 10001 --home-dir /data --no-create-home \
        --shell /usr/sbin/nologin explore
COPY --from=build /out/ /usr/local/bin/
COPY configs/ /opt/explore/configs/
WORKDIR /opt/explore
USER 10001:10001
# The manifests give each container its command; this default prints the learner's flags.
CMD ["learner", "--help"]
