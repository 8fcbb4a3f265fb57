# The run's secrets: an EXAMPLE with placeholders, never apply it as it is. Make the real one from the folder
# deploy/make-stack writes (its router names must include the Service's: --router-host mindbridge-router):
#
#   deploy/make-stack "$STACK" --actors 8 --router-host mindbridge-router
#   rm "$STACK/credentials.toml"
#   kubectl create secret generic mindbridge-secrets --from-file="$STACK" --dry-run=client -o yaml | kubectl apply -f -
#   kubectl create secret generic mindbridge-actor-logins --from-file="$STACK/actors" --dry-run=client -o yaml | kubectl apply -f -
#
# (run.toml in that folder is not secret: it belongs in configmap.yaml; nor does credentials.toml, which holds
# every login, belong in the cluster. --from-file of a folder takes its files, not its subfolders: the actors'
# logins go into their own Secret.) Each pod mounts only the keys it needs: the learner learner.toml, each actor
# pod the one key actor-<ordinal>.toml of mindbridge-actor-logins (deploy/k8s/actors.yaml), so no actor pod holds
# the learner's password or another actor's (DECISIONS 108). The image's entrypoint copies them into a private
# in-memory volume with mode 0600.
apiVersion: v1
kind: Secret
metadata:
  name: mindbridge-secrets
  labels:
    app.kubernetes.io/name: mindbridge
type: Opaque
stringData:
  learner.toml: "PLACEHOLDER: the learner's login, learner.toml from learner --make-credentials"
  zenoh-users.txt: "PLACEHOLDER: the router's dictionary from learner --make-credentials"
  router.json5: "PLACEHOLDER: router.json5 from learner --make-credentials /run/mindbridge"
  ca.pem: "PLACEHOLDER: the CA certificate"
  router.pem: "PLACEHOLDER: the router's certificate (subjectAltName mindbridge-router)"
  router-key.pem: "PLACEHOLDER: the router's private key"
  learner.pem: "PLACEHOLDER: the learner's client certificate"
  learner-key.pem: "PLACEHOLDER: the learner's private key"
  actor.pem: "PLACEHOLDER: the actors' client certificate"
  actor-key.pem: "PLACEHOLDER: the actors' private key"
---
# The actors' logins: one key per actor id, the files of actors/ from learner --make-credentials (EXAMPLE: two).
apiVersion: v1
kind: Secret
metadata:
  name: mindbridge-actor-logins
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: actor
type: Opaque
stringData:
  actor-0.toml: "PLACEHOLDER: actor 0's login only, actors/actor-0.toml from learner --make-credentials"
  actor-1.toml: "PLACEHOLDER: actor 1's login only, actors/actor-1.toml from learner --make-credentials"
