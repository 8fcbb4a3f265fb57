# Grafana provisioning (deploy/compose.yaml, service grafana): the stack's Prometheus as the default source.
apiVersion: 1
datasources:
  - name: Prometheus
    type: prometheus
    url: http://prometheus:9090
    isDefault: true
