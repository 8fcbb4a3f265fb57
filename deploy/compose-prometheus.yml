# Prometheus's scrape configuration inside the compose stack (deploy/compose.yaml). The same two jobs as
# deploy/prometheus.yml, which the dashboard selects processes by; the targets are the stack's service names:
# the learner by name, the actors through Docker's DNS, which answers `actor` with every replica's address,
# so `docker-compose up --scale actor=N` needs no change here.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: mindbridge-learner
    static_configs:
      - targets: ["learner:9464"]
  - job_name: mindbridge-actors
    dns_sd_configs:
      - names: ["actor"]
        type: A
        port: 9465
        refresh_interval: 5s
