# One machine, the whole service: the coordinator (store on a named volume, dashboard published) and one
# worker per branch, enough for one mutual job at a time. From the repository root:
#
#   mkdir -p deploy/secrets && openssl rand -hex 32 > deploy/secrets/mdd_token
#   chmod 0644 deploy/secrets/mdd_token     # compose bind-mounts the file as is; the containers run as uid 10001
#   docker compose -f deploy/compose.yaml up -d --build
#   open http://127.0.0.1:8080/             # the dashboard: log in with the token of deploy/secrets/mdd_token
#
# Datasets (a KITTI raw tree) go in deploy/data/, mounted read-only at /data in every container.
# deploy/README.md has the rest (submitting a job, more workers, the CUDA worker).
name: mdd

services:
  coordinator:
    image: mdd-depth:0.1.0
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    command:
      - coordinator
      - serve
      - --grpc-addr
      - 0.0.0.0:50051
      - --http-addr
      - 0.0.0.0:8080
      - --data-dir
      - /var/lib/mdd
      - --data-root
      - /data
    environment:
      MDD_TOKEN_FILE: /run/secrets/mdd_token
      RUST_LOG: info
    secrets:
      - mdd_token
    volumes:
      - coordinator-data:/var/lib/mdd
      - ./data:/data:ro
    ports:
      # Dashboard, /metrics and the health endpoints; on the loopback interface only.
      - 127.0.0.1:8080:8080
      # gRPC, for `coordinator submit ... --coordinator http://127.0.0.1:50051` from this machine.
      - 127.0.0.1:50051:50051
    healthcheck:
      test: [CMD, curl, -fsS, -o, /dev/null, "http://127.0.0.1:8080/readyz"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 20s
    restart: unless-stopped

  # The two workers differ only in --branch; the blocks they share are YAML anchors (&) and aliases (*).
  worker-sup:
    image: mdd-depth:0.1.0
    command:
      - worker
      - --branch
      - sup
      - --coordinator
      - http://coordinator:50051
      - --threads
      - "2"
      - --health-addr
      - 0.0.0.0:8081
      - --data-root
      - /data
    environment: &worker-environment
      MDD_TOKEN_FILE: /run/secrets/mdd_token
      MDD_HEALTH_PORT: "8081"
      RUST_LOG: info
    secrets: &worker-secrets
      - mdd_token
    volumes: &worker-volumes
      - ./data:/data:ro
    depends_on: &worker-depends-on
      coordinator:
        condition: service_healthy
    healthcheck: &worker-healthcheck
      test: [CMD, curl, -fsS, -o, /dev/null, "http://127.0.0.1:8081/healthz"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 20s
    restart: unless-stopped

  worker-unsup:
    image: mdd-depth:0.1.0
    command:
      - worker
      - --branch
      - unsup
      - --coordinator
      - http://coordinator:50051
      - --threads
      - "2"
      - --health-addr
      - 0.0.0.0:8081
      - --data-root
      - /data
    environment: *worker-environment
    secrets: *worker-secrets
    volumes: *worker-volumes
    depends_on: *worker-depends-on
    healthcheck: *worker-healthcheck
    restart: unless-stopped

volumes:
  coordinator-data:

secrets:
  mdd_token:
    file: ./secrets/mdd_token
