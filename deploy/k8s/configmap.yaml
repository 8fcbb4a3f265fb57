# The run config, read by the learner and every actor (--config /etc/mindbridge/run.toml). Keys left out keep
# their defaults; `learner --print-config` prints every key with its meaning. run_id and net.max_actors must
# be those the Secret's credentials were made for (deploy/make-stack --run-id, --actors).
apiVersion: v1
kind: ConfigMap
metadata:
  name: mindbridge-run
  labels:
    app.kubernetes.io/name: mindbridge
data:
  run.toml: |
    run_id = "stack"

    [net]
    # actor ids 0..max_actors-1 have a login: the actors StatefulSet may scale up to this
    max_actors = 8
