# The learner: one replica, its run directory (config.toml, checkpoints/, logs, returns.csv) on a persistent
# volume, so a restarted pod resumes from its last checkpoint. A StatefulSet, because the volume belongs to the
# run and must follow the pod; SIGTERM stops it gracefully with a last checkpoint.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mindbridge-learner
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: learner
spec:
  serviceName: mindbridge-learner
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: mindbridge
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mindbridge
        app.kubernetes.io/component: learner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: learner
          image: mindbridge:local
          imagePullPolicy: IfNotPresent
          args: ["run-learner", "--config", "/etc/mindbridge/run.toml"]
          env:
            - {name: MB_ROUTER_HOST, value: mindbridge-router}
          ports:
            - name: metrics
              containerPort: 9464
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
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - {name: secrets, mountPath: /run/secrets, readOnly: true}
            - {name: private, mountPath: /run/mindbridge}
            - {name: config, mountPath: /etc/mindbridge, readOnly: true}
            - {name: run, mountPath: /var/lib/mindbridge/run}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: secrets
          secret:
            secretName: mindbridge-secrets
            defaultMode: 0440
            items:
              - {key: learner.toml, path: learner.toml}
              - {key: ca.pem, path: ca.pem}
              - {key: learner.pem, path: learner.pem}
              - {key: learner-key.pem, path: learner-key.pem}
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
        name: run
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 5Gi
---
# The StatefulSet's governing Service (headless); also where a Prometheus outside the annotations finds it.
apiVersion: v1
kind: Service
metadata:
  name: mindbridge-learner
  labels:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: learner
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: mindbridge
    app.kubernetes.io/component: learner
  ports:
    - name: metrics
      port: 9464
      targetPort: metrics
