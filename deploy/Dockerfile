# syntax=docker/dockerfile:1
# The `stride` image: one binary for the learner and the actors (`stride learner ...`,
# `stride actor ...`). Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t stride .
#
# Needs BuildKit (the default builder of current Docker) for the target-folder cache mount.
# .ci/validate-deploy runs the same `cargo build` line, so CI builds the binary this image
# contains.

# The builder's Debian release must match the runtime image's (glibc).
ARG RUST_IMAGE=rust:1-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS build
WORKDIR /src
# Dependencies first: the manifests (every workspace member's; .ci/validate-deploy checks the
# list against Cargo.toml) with empty placeholder sources are enough for `cargo fetch`, so the
# crates.io downloads stay in this layer while the manifests and Cargo.lock are unchanged.
COPY Cargo.toml Cargo.lock ./
COPY common/Cargo.toml common/
COPY proto/Cargo.toml proto/
COPY actor/Cargo.toml actor/
COPY learner/Cargo.toml learner/
COPY tools/Cargo.toml tools/
COPY tests/Cargo.toml tests/
RUN for member in common proto actor learner tools tests; do \
        mkdir -p "$member/src" && touch "$member/src/lib.rs"; \
    done \
    && cargo fetch --locked
# The whole tree: every member's sources, the .proto contract and the preset the binary embeds
# (deploy/configs/bipedal-walker.toml). .dockerignore keeps target/, runs/, .git and the token
# file out of the context. The target folder is a BuildKit cache mount, so a source change
# recompiles only the workspace crates; the binary is copied out of it in the same step,
# without the release profile's line tables (88 MB -> 15 MB; symbols stay, so a backtrace
# still names functions).
COPY . .
RUN --mount=type=cache,target=/src/target,sharing=locked \
    cargo build --release --locked --bin stride \
    && mkdir -p /out \
    && strip --strip-debug -o /out/stride target/release/stride \
    && /out/stride --version

FROM ${RUNTIME_IMAGE} AS runtime
# A fixed non-root uid/gid, so Kubernetes' runAsUser/fsGroup and volume ownership can name it.
ARG STRIDE_UID=10001
RUN groupadd --system --gid ${STRIDE_UID} stride \
    && useradd --system --uid ${STRIDE_UID} --gid stride --home-dir /runs --no-create-home \
        --shell /usr/sbin/nologin stride \
    && install -d -o stride -g stride -m 0750 /runs
COPY --from=build /out/stride /usr/local/bin/stride
USER ${STRIDE_UID}:${STRIDE_UID}
# Docker copies this folder's ownership into an empty named volume mounted here, so the
# non-root learner can write its run directory. (No VOLUME line: actors need no volume.)
WORKDIR /runs
EXPOSE 50051
# The learner checkpoints and actors deregister on SIGTERM (what `docker stop` and Kubernetes
# send first).
STOPSIGNAL SIGTERM
ENTRYPOINT ["stride"]
CMD ["--help"]
