# The actors: a StatefulSet, so that every pod has a stable ordinal (mindbridge-actor-0, -1, ...), which is its
# actor id (the pod's label apps.kubernetes.io/pod-index, Kubernetes 1.28+) and so its login actor-<id>. Each
# pod keeps its sequence ledger and its outbox of unacknowledged batches on a volume of its own (the claim
# state-mindbridge-actor-<ordinal>, 1 GiB: actor.outbox_mib is 256), so what it sent and the learner has not
# acknowledged survives a restart or a move of the pod. Actors start in parallel. Scale up to the net.max_actors of the Secret's credentials,
# and keep --num-actors (the Ape-X exploration schedule) equal to replicas.
#
# One login per pod (DECISIONS 108): the Secret mindbridge-actor-logins holds one key per actor id
# (actor-0.toml, actor-1.toml, ...), and each pod mounts only the key of its own ordinal (subPathExpr), so no
# actor container holds another actor's password (the node's kubelet holds the Secret for the pod).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mindbridge-actor
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: actor
spec:
  serviceName: mindbridge-actors
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: mindbridge
      app.kubernetes.io/component: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mindbridge
        app.kubernetes.io/component: actor
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9465"
        prometheus.io/path: /metrics
    spec:
      # the pods need nothing of the API server; without a token they cannot ask it for the Secret either
      automountServiceAccountToken: false
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: actor
          image: mindbridge:local
          imagePullPolicy: IfNotPresent
          args: ["run-actor", "--config", "/etc/mindbridge/run.toml", "--num-actors", "2"]
          env:
            - {name: MB_ROUTER_HOST, value: mindbridge-router}
            - name: MB_ACTOR_ID
              valueFrom:
                fieldRef: {fieldPath: "metadata.labels['apps.kubernetes.io/pod-index']"}
            # the entrypoint copies this file, the pod's own login, as actor-<id>.toml
            - {name: MB_ACTOR_LOGIN, value: /run/login/actor.toml}
          ports:
            - name: metrics
              containerPort: 9465
          readinessProbe:
            httpGet:
              path: /healthz
              port: metrics
            periodSeconds: 10
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {memory: 2Gi}
          volumeMounts:
            - {name: secrets, mountPath: /run/secrets, readOnly: true}
            # of the logins, only the key of this pod's ordinal
            - {name: logins, mountPath: /run/login/actor.toml, subPathExpr: "actor-$(MB_ACTOR_ID).toml", readOnly: true}
            - {name: private, mountPath: /run/mindbridge}
            - {name: config, mountPath: /etc/mindbridge, readOnly: true}
            - {name: tmp, mountPath: /tmp}
            - {name: state, mountPath: /var/lib/mindbridge/actor}
      volumes:
        - name: secrets
          secret:
            secretName: mindbridge-secrets
            defaultMode: 0440
            items:
              - {key: ca.pem, path: ca.pem}
              - {key: actor.pem, path: actor.pem}
              - {key: actor-key.pem, path: actor-key.pem}
        - name: logins
          secret:
            secretName: mindbridge-actor-logins
            defaultMode: 0440
        - name: private
          emptyDir:
            medium: Memory
            sizeLimit: 1Mi
        - name: config
          configMap:
            name: mindbridge-run
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: state
        labels:
          app.kubernetes.io/name: mindbridge
          app.kubernetes.io/component: actor
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 1Gi}
---
# The actors' governing Service (headless): one DNS record per pod.
apiVersion: v1
kind: Service
metadata:
  name: mindbridge-actors
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: actor
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: actor
  ports:
    - name: metrics
      port: 9465
      targetPort: metrics
