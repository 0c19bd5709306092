# Prometheus scraping the gRPC server's metrics port and the REST demo's /metrics.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: cuae-grpc
    static_configs:
      - targets: ["grpc:9464"]
  - job_name: cuae-rest
    metrics_path: /metrics
    static_configs:
      - targets: ["rest:8080"]
