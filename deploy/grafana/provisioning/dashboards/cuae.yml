# Grafana dashboard provider: loads deploy/grafana/dashboards/*.json (mounted at /var/lib/grafana/dashboards).
apiVersion: 1
providers:
  - name: cuae-serve
    folder: cuae-serve
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
