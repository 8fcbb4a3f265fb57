# The run's secrets: an EXAMPLE with placeholders, never apply it as it is. Make the real one from the folder
# deploy/make-stack writes (its router names must include the Service's: --router-host mindbridge-router):
#
#   deploy/make-stack "$STACK" --actors 8 --router-host mindbridge-router
#   kubectl create secret generic mindbridge-secrets --from-file="$STACK" --dry-run=client -o yaml | kubectl apply -f -
#
# (run.toml in that folder is not secret: it belongs in configmap.yaml.) Each pod mounts only the keys it
# needs; the image's entrypoint copies them into a private in-memory volume with mode 0600.
apiVersion: v1
kind: Secret
metadata:
  name: mindbridge-secrets
  labels:
    app.kubernetes.io/name: mindbridge
type: Opaque
stringData:
  credentials.toml: "PLACEHOLDER: the run's credentials.toml from learner --make-credentials"
  zenoh-users.txt: "PLACEHOLDER: the router's dictionary from learner --make-credentials"
  router.json5: "PLACEHOLDER: router.json5 from learner --make-credentials /run/mindbridge"
  ca.pem: "PLACEHOLDER: the CA certificate"
  router.pem: "PLACEHOLDER: the router's certificate (subjectAltName mindbridge-router)"
  router-key.pem: "PLACEHOLDER: the router's private key"
  learner.pem: "PLACEHOLDER: the learner's client certificate"
  learner-key.pem: "PLACEHOLDER: the learner's private key"
  actor.pem: "PLACEHOLDER: the actors' client certificate"
  actor-key.pem: "PLACEHOLDER: the actors' private key"
