# Prometheus's scrape configuration inside the compose stack (deploy/compose.yaml). The same jobs as
# deploy/prometheus.yml, which the dashboard selects processes by; the targets are the stack's service names:
# the router and the learner by name, the actors through Docker's DNS, which answers `actor` (the network
# alias every service of compose.actors.yaml carries) with every actor's address, so adding actor services
# needs no change here.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  # zenohd-metrics beside zenohd: what the router refused (mindbridge_zenoh_refusals_total{kind})
  - job_name: mindbridge-router
    static_configs:
      - targets: ["router:9463"]
  - job_name: mindbridge-learner
    static_configs:
      - targets: ["learner:9464"]
  - job_name: mindbridge-actors
    dns_sd_configs:
      - names: ["actor"]
        type: A
        port: 9465
        refresh_interval: 5s
