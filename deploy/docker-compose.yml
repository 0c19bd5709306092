# cuae-serve stack: gRPC server, REST demo, Prometheus, Grafana (dashboard at http://127.0.0.1:3000). Bundles come from ../bundles (built by `make demo`).
#   docker compose -f deploy/docker-compose.yml up --build
# Settings are CUAE_* variables (service/settings.py); tests/unit/deploy/test_compose.py checks that every name,
# port and healthcheck here matches the service's real settings.
name: cuae-serve

x-service: &service
  build:
    context: ..
    dockerfile: Dockerfile
  image: cuae-serve:latest
  volumes:
    - ${CUAE_BUNDLES_DIR:-../bundles}:/bundles:ro
  stop_grace_period: 20s  # above CUAE_GRACE_S: SIGTERM drains before SIGKILL
  restart: unless-stopped

services:
  grpc:
    <<: *service
    command: ["--trajectory-bundle", "/bundles/trajectory", "--image-bundle", "/bundles/image"]
    environment:
      CUAE_HOST: 0.0.0.0
      CUAE_GRPC_PORT: "50051"
      CUAE_METRICS_PORT: "9464"
      CUAE_DEVICE: ${CUAE_DEVICE:-cpu}
      CUAE_MAX_BATCH_SIZE: "64"
      CUAE_MAX_WAIT_MS: "0"
      CUAE_GRACE_S: "10"
      CUAE_MAPS: '${CUAE_MAPS:-["/bundles/sim/maps/Sim_Intersection.osm", "/bundles/sim/maps/Sim_Merge.osm", "/bundles/sim/maps/Sim_Roundabout.osm"]}'
    ports:
      - "50051:50051"
      - "9464:9464"
    healthcheck:
      # grpc.health.v1 Check over the real client (SERVING only after warm-up)
      test: ["CMD", "python", "-c", "from clients.grpc_client import CuaeClient; import sys; sys.exit(CuaeClient('127.0.0.1:50051').health(timeout_s=3) != 'SERVING')"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s

  rest:
    <<: *service
    command: ["--rest", "--no-grpc", "--trajectory-bundle", "/bundles/trajectory", "--image-bundle", "/bundles/image",
              "--demo-scenes", "/bundles/demo_scenes.json"]
    environment:
      CUAE_HOST: 0.0.0.0
      CUAE_REST_PORT: "8080"
      CUAE_MAPS: '${CUAE_MAPS:-["/bundles/sim/maps/Sim_Intersection.osm", "/bundles/sim/maps/Sim_Merge.osm", "/bundles/sim/maps/Sim_Roundabout.osm"]}'
      CUAE_DEVICE: ${CUAE_DEVICE:-cpu}
      CUAE_GRACE_S: "10"
    ports:
      - "8080:8080"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s

  prometheus:
    image: prom/prometheus:v3.5.0
    command: ["--config.file=/etc/prometheus/prometheus.yml"]
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on:
      grpc:
        condition: service_healthy
      rest:
        condition: service_healthy

  grafana:
    image: grafana/grafana:12.1.1
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/cuae-serve.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "3000:3000"
    depends_on:
      - prometheus
