# One learner and N actors on one Docker host (or a Swarm):
#
#   cp deploy/stride.env.example deploy/stride.env     # then put a real token in it
#   docker compose -f deploy/compose.yaml up --build --scale actor=8
#
# Paths here are relative to this file. The learner keeps its run directory (config,
# checkpoints, final bundle) on the named volume `runs` and resumes from it when restarted.
name: stride

x-stride: &stride
  image: stride:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  # STRIDE_TOKEN for the learner and the actors; copied from stride.env.example.
  env_file: stride.env
  init: true
  # SIGTERM first: the learner checkpoints, actors deregister; SIGKILL after this grace.
  stop_signal: SIGTERM
  stop_grace_period: 30s

services:
  learner:
    <<: *stride
    command: ["learner", "--listen", "0.0.0.0:50051", "--run-dir", "/runs/main"]
    volumes:
      - runs:/runs
    ports:
      # For `stride status --learner http://localhost:50051` and remote actors.
      - "50051:50051"
    restart: unless-stopped
    # PPO updates on one thread plus gRPC ingest; about 45 MiB resident with the default
    # preset, so the limit leaves room for bigger configs.
    deploy:
      resources:
        limits:
          memory: 1G
        reservations:
          memory: 512M
    # `stride status` needs only the binary and STRIDE_TOKEN (from stride.env): it fails when
    # the learner does not answer within its connect (5 s) and call (10 s) deadlines.
    healthcheck:
      test: ["CMD", "stride", "status", "--learner", "http://127.0.0.1:50051"]
      interval: 15s
      timeout: 20s
      retries: 3
      start_period: 30s

  actor:
    <<: *stride
    command: ["actor", "--learner", "http://learner:50051", "--envs", "8"]
    # Actors retry with capped backoff until the learner answers, so this only orders startup.
    depends_on:
      learner:
        condition: service_started
    # An actor exits 0 when the learner reports the run finished (no restart then) and
    # non-zero when it fails (restarted).
    restart: on-failure
    # One actor with 8 envs keeps about one core busy (~39k env steps/s per core) in tens of
    # MiB (about 35 MiB measured). No CPU cap: scale the replica count to the cores instead.
    deploy:
      resources:
        limits:
          memory: 256M
        reservations:
          memory: 128M

volumes:
  runs: {}
