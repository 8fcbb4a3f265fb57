# The Zenoh router (zenohd 1.10.2 in the mindbridge image): TLS on 7447, the run's logins and access-control
# list (router.json5 from the Secret). Learner and actors reach it as mindbridge-router:7447, the name its
# certificate must carry. zenohd runs under zenohd-metrics in the same container, which counts what it refuses
# in mindbridge_zenoh_refusals_total{kind} on :9463/metrics (DECISIONS 109).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mindbridge-router
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: router
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: mindbridge
      app.kubernetes.io/component: router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mindbridge
        app.kubernetes.io/component: router
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9463"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: router
          image: mindbridge:local
          imagePullPolicy: IfNotPresent
          args: ["run-router"]
          ports:
            - name: zenoh-tls
              containerPort: 7447
            - name: metrics
              containerPort: 9463
          readinessProbe:
            tcpSocket:
              port: zenoh-tls
            periodSeconds: 5
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          resources:
            requests: {cpu: 100m, memory: 64Mi}
            limits: {memory: 512Mi}
          volumeMounts:
            - {name: secrets, mountPath: /run/secrets, readOnly: true}
            - {name: private, mountPath: /run/mindbridge}
      volumes:
        - name: secrets
          secret:
            secretName: mindbridge-secrets
            defaultMode: 0440
            items:
              - {key: router.json5, path: router.json5}
              - {key: zenoh-users.txt, path: zenoh-users.txt}
              - {key: ca.pem, path: ca.pem}
              - {key: router.pem, path: router.pem}
              - {key: router-key.pem, path: router-key.pem}
        - name: private
          emptyDir:
            medium: Memory
            sizeLimit: 1Mi
---
apiVersion: v1
kind: Service
metadata:
  name: mindbridge-router
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: router
spec:
  selector:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: router
  ports:
    - name: zenoh-tls
      port: 7447
      targetPort: zenoh-tls
