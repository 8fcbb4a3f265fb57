# Prometheus scrape configuration for a mindbridge run (see deploy/README.md).
#
# Every mindbridge process serves Prometheus text on http://<its --metrics-addr>/metrics:
#   learner --metrics-addr 127.0.0.1:9464 ...
#   actor   --metrics-addr 127.0.0.1:9465 ...   # one address per actor process: 9465, 9466, ...
#   zenohd-metrics --metrics-addr 127.0.0.1:9463 -- zenohd -c router.json5   # a cluster's router (its refusals)
# The targets below are examples for one machine; list the host:port of each process of your run (the
# learner once, every actor), matching the --metrics-addr flags it was started with. To scrape actors on
# other machines, their --metrics-addr must listen on an address Prometheus can reach (e.g. 0.0.0.0:9465).
#
# The dashboard (grafana-dashboard.json) selects processes by these job names: keep them.

global:
  scrape_interval: 5s      # a run moves fast; 5 s resolves bursts of updates and broadcasts
  scrape_timeout: 4s       # must not exceed scrape_interval
  evaluation_interval: 5s

scrape_configs:
  # a cluster's router under zenohd-metrics: mindbridge_zenoh_refusals_total{kind} of what zenohd refused
  # (the embedded learner counts its own; drop this job for a run without a router)
  - job_name: mindbridge-router
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9463"]

  - job_name: mindbridge-learner
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9464"]

  - job_name: mindbridge-actors
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9465", "127.0.0.1:9466", "127.0.0.1:9467", "127.0.0.1:9468"]
    # For a changing fleet, replace static_configs with a target file that Prometheus re-reads on change:
    # file_sd_configs:
    #   - files: ["/etc/prometheus/mindbridge-actors.json"]   # [{"targets": ["10.0.0.5:9465", ...]}]
