# Grafana data source: the compose stack's Prometheus (deploy/prometheus.yml scrapes the servers).
apiVersion: 1
datasources:
  - name: Prometheus
    uid: cuae-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    jsonData:
      timeInterval: 5s  # = the scrape interval
