# Grafana provisioning (deploy/compose.yaml, service grafana): every dashboard JSON mounted at
# /var/lib/grafana/dashboards (deploy/grafana-dashboard.json).
apiVersion: 1
providers:
  - name: mindbridge
    type: file
    options:
      path: /var/lib/grafana/dashboards
