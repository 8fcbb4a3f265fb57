# The run's secrets: an EXAMPLE with placeholders, never apply it as it is. Make the real one from the folder
# deploy/make-stack writes (its router names must include the Service's: --router-host mindbridge-router):
#
#   deploy/make-stack "$STACK" --actors 8 --router-host mindbridge-router
#   kubectl create secret generic mindbridge-secrets --from-file="$STACK" --dry-run=client -o yaml | kubectl apply -f -
#
# (run.toml in that folder is not secret: it belongs in configmap.yaml; nor does credentials.toml, which holds
# every login, belong in the cluster: delete it from the Secret.) Each pod mounts only the keys it needs (the
# learner learner.toml, the actors actors.toml: no actor pod ever holds the learner's password); the image's entrypoint copies them into a private in-memory volume with mode 0600.
apiVersion: v1
kind: Secret
metadata:
  name: mindbridge-secrets
  labels:
    app.kubernetes.io/name: mindbridge
type: Opaque
stringData:
  learner.toml: "PLACEHOLDER: the learner's login, learner.toml from learner --make-credentials"
  actors.toml: "PLACEHOLDER: every actor's login (not the learner's), actors.toml from learner --make-credentials"
  zenoh-users.txt: "PLACEHOLDER: the router's dictionary from learner --make-credentials"
  router.json5: "PLACEHOLDER: router.json5 from learner --make-credentials /run/mindbridge"
  ca.pem: "PLACEHOLDER: the CA certificate"
  router.pem: "PLACEHOLDER: the router's certificate (subjectAltName mindbridge-router)"
  router-key.pem: "PLACEHOLDER: the router's private key"
  learner.pem: "PLACEHOLDER: the learner's client certificate"
  learner-key.pem: "PLACEHOLDER: the learner's private key"
  actor.pem: "PLACEHOLDER: the actors' client certificate"
  actor-key.pem: "PLACEHOLDER: the actors' private key"
