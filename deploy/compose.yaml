# Two replicas of the server image behind nginx (balancer/nginx.conf): episode affinity by the
# `slotvla-episode` key every slotvla_client call of an episode carries. The image first:
#   KEEP_IMAGE=1 IMAGE=slotvla-serve deploy/container/smoke.sh     (or: docker build -t slotvla-serve .)
#   docker compose -f deploy/compose.yaml up -d                    (podman-compose reads it too)
# Clients call localhost:50051 (the balancer); each replica's metrics are on 9090 and 9091.
name: slotvla

x-replica: &replica
  image: slotvla-serve:latest  # podman finds it as localhost/slotvla-serve
  volumes:
    - ../checkpoints/slotvla-orc-tiny:/models/checkpoint:ro
  environment:
    SLOTVLA_PORT: "50051"
    SLOTVLA_METRICS_PORT: "9090"
  expose: ["50051", "9090"]
  # SIGTERM drains: in-flight calls finish within SLOTVLA_GRACE_S (30 s), new ones get UNAVAILABLE
  stop_signal: SIGTERM
  stop_grace_period: 40s
  restart: unless-stopped
  # the image's HEALTHCHECK (gRPC health service, on the port the server wrote to its ready file)

services:
  slotvla-0:
    <<: *replica
    ports: ["9090:9090"]
  slotvla-1:
    <<: *replica
    ports: ["9091:9090"]
  balancer:
    image: nginx:1.28
    volumes:
      - ./balancer/nginx.conf:/etc/nginx/nginx.conf:ro
    ports: ["50051:50051"]
    depends_on:
      slotvla-0: {condition: service_healthy}
      slotvla-1: {condition: service_healthy}
    restart: unless-stopped
