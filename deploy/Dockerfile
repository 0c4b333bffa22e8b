# syntax=docker/dockerfile:1.7
#
# Container image of the mutual-distillation depth training service: both binaries, `coordinator` and
# `worker`, built in release mode for the CPU, on a slim Debian base, running as an unprivileged user.
#
#   docker build -f deploy/Dockerfile -t mdd-depth:0.1.0 .        # from the repository root
#
# The same image runs every role; the command picks it (see deploy/compose.yaml and deploy/k8s/):
#   coordinator serve --grpc-addr 0.0.0.0:50051 --http-addr 0.0.0.0:8080 --data-dir /var/lib/mdd
#   worker --branch sup|unsup --coordinator http://HOST:50051 --threads N --health-addr 0.0.0.0:8081
# A worker image built for NVIDIA GPUs is deploy/Dockerfile.cuda.

ARG RUST_VERSION=1.95
ARG DEBIAN_SUITE=trixie

FROM rust:${RUST_VERSION}-slim-${DEBIAN_SUITE} AS builder
WORKDIR /src
# What is sent is filtered by deploy/Dockerfile.dockerignore (no target/, no .git/).
COPY . .
# The registry and target caches persist between builds (BuildKit cache mounts), so the binaries are
# copied out of the cached target directory into /out within the same step.
RUN --mount=type=cache,id=mdd-cargo-registry,target=/usr/local/cargo/registry \
    --mount=type=cache,id=mdd-cargo-target,target=/src/target \
    cargo build --release --locked -p mdd-coordinator -p mdd-worker \
    && install -D -m 0755 -t /out target/release/coordinator target/release/worker

FROM debian:${DEBIAN_SUITE}-slim AS runtime
LABEL org.opencontainers.image.title="mdd-depth" \
      org.opencontainers.image.description="Mutual-distillation monocular depth training: coordinator and CPU worker" \
      org.opencontainers.image.licenses="Apache-2.0"
# tini: a PID 1 that forwards SIGTERM to the service and reaps children.
# curl: the HTTP client of the HEALTHCHECK below and of compose's healthchecks.
RUN apt-get update \
    && apt-get install -y --no-install-recommends tini curl \
    && rm -rf /var/lib/apt/lists/*
# Fixed ids (10001) so that Kubernetes' runAsUser/fsGroup and volume ownership can name them.
RUN groupadd --system --gid 10001 mdd \
    && useradd --system --uid 10001 --gid mdd --no-create-home --home-dir /var/lib/mdd --shell /usr/sbin/nologin mdd \
    && install -d -o mdd -g mdd -m 0750 /var/lib/mdd \
    && install -d -o mdd -g mdd -m 0755 /data
COPY --from=builder /out/coordinator /out/worker /usr/local/bin/
USER 10001:10001
WORKDIR /var/lib/mdd
# The coordinator's store (sled) and checkpoint blobs; datasets (KITTI) are mounted read-only at /data.
VOLUME ["/var/lib/mdd"]
# 50051: coordinator gRPC; 8080: coordinator HTTP (dashboard, /healthz, /readyz, /metrics); 8081: worker health.
EXPOSE 50051 8080 8081
# The HTTP port the HEALTHCHECK probes: 8080 for the coordinator (the default command), 8081 for a worker.
ENV MDD_HEALTH_PORT=8080
HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
    CMD ["/bin/sh", "-c", "curl -fsS -o /dev/null http://127.0.0.1:${MDD_HEALTH_PORT}/healthz || exit 1"]
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["coordinator", "serve", "--grpc-addr", "0.0.0.0:50051", "--http-addr", "0.0.0.0:8080", "--data-dir", "/var/lib/mdd"]
