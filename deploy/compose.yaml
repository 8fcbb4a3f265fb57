# A secured mindbridge cluster on one Docker host (SPEC §6): the Zenoh router (TLS, logins, the run's
# access-control list), the learner, N actors, Prometheus and (optionally) Grafana.
#
#   deploy/make-image                                   # mindbridge:local and mindbridge-prometheus:bookworm
#   deploy/make-stack "$MB_STACK" --actors 8 --replicas 2   # certificates, logins, router.json5, run.toml,
#                                                           # compose.actors.yaml (services actor-0, actor-1)
#   MB_STACK=... docker-compose -f deploy/compose.yaml -f "$MB_STACK/compose.actors.yaml" up -d
#   MB_STACK=... docker-compose -f deploy/compose.yaml -f "$MB_STACK/compose.actors.yaml" down -v
#
# For Debian 12's docker-compose 1.29 (this file has no `version:` key: the Compose Specification, which 1.27+
# reads) and for `docker compose` v2. MB_STACK is the folder deploy/make-stack wrote; nothing secret is in git.
# The actors are not here: every actor logs in as actor-<id> and may hold no other actor's login, and compose
# cannot give the replicas of one `--scale`d service different secrets; so deploy/make-stack writes one
# service per actor id, each with only its own login (actor-<id>.toml), into MB_STACK/compose.actors.yaml
# (DECISIONS 108). Run it again with more --replicas, up to --actors, to add actors.

x-image: &image ${MB_IMAGE:-mindbridge:local}

services:
  router:
    image: *image
    # zenohd under zenohd-metrics: the router's refusals on :9463/metrics (DECISIONS 109)
    command: ["run-router"]
    secrets: [router.json5, zenoh-users.txt, ca.pem, router.pem, router-key.pem]
    tmpfs: ["/run/mindbridge"]
    ports: ["127.0.0.1:${MB_ROUTER_METRICS_PORT-9463}:9463"]
    networks: [mindbridge]
    restart: unless-stopped

  learner:
    image: *image
    command: ["run-learner", "--config", "/etc/mindbridge/run.toml"]
    depends_on: [router]
    secrets: [learner.toml, ca.pem, learner.pem, learner-key.pem]
    tmpfs: ["/run/mindbridge"]
    volumes:
      - ${MB_STACK:?set MB_STACK to the folder deploy/make-stack wrote}/run.toml:/etc/mindbridge/run.toml:ro
      - learner-run:/var/lib/mindbridge/run       # config.toml, checkpoints/, logs, returns.csv: resumes
    ports: ["127.0.0.1:${MB_LEARNER_PORT-9464}:9464"]
    networks: [mindbridge]
    # SIGTERM stops the learner gracefully with a last checkpoint
    stop_grace_period: 30s
    restart: unless-stopped

  prometheus:
    image: ${MB_PROMETHEUS_IMAGE:-mindbridge-prometheus:bookworm}
    user: prometheus
    command:
      - /usr/bin/prometheus
      - --config.file=/etc/mindbridge/prometheus.yml
      - --storage.tsdb.path=/var/lib/prometheus/metrics2
      - --web.listen-address=0.0.0.0:9090
    volumes:
      - ./compose-prometheus.yml:/etc/mindbridge/prometheus.yml:ro
      - prometheus-data:/var/lib/prometheus
    ports: ["127.0.0.1:${MB_PROMETHEUS_PORT-9090}:9090"]
    networks: [mindbridge]
    restart: unless-stopped

  # Grafana has no Debian 12 package and no image can be pulled here: this service needs an image from
  # elsewhere (MB_GRAFANA_IMAGE, default grafana/grafana-oss) and starts only with `--profile grafana`.
  grafana:
    profiles: [grafana]
    image: ${MB_GRAFANA_IMAGE:-grafana/grafana-oss}
    depends_on: [prometheus]
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana-dashboard.json:/var/lib/grafana/dashboards/mindbridge.json:ro
    ports: ["127.0.0.1:${MB_GRAFANA_PORT-3000}:3000"]
    networks: [mindbridge]

secrets:
  learner.toml: {file: "${MB_STACK}/learner.toml"}
  zenoh-users.txt: {file: "${MB_STACK}/zenoh-users.txt"}
  router.json5: {file: "${MB_STACK}/router.json5"}
  ca.pem: {file: "${MB_STACK}/ca.pem"}
  router.pem: {file: "${MB_STACK}/router.pem"}
  router-key.pem: {file: "${MB_STACK}/router-key.pem"}
  learner.pem: {file: "${MB_STACK}/learner.pem"}
  # the actors' certificate and key, shared by the actor services of compose.actors.yaml; each of them has
  # its own login there (actor-<id>.toml)
  learner-key.pem: {file: "${MB_STACK}/learner-key.pem"}
  actor.pem: {file: "${MB_STACK}/actor.pem"}
  actor-key.pem: {file: "${MB_STACK}/actor-key.pem"}

volumes:
  learner-run: {}
  prometheus-data: {}

networks:
  mindbridge: {}
