# Stateless query replicas sharing one PostgreSQL database (`--store-file`): every replica
# serves every environment, follows the others' writes within a second (LISTEN/NOTIFY plus a
# periodic comparison with the stored versions) and rebuilds everything from the database when
# it starts, so pods come and go freely and the HorizontalPodAutoscaler below scales them on
# CPU. Use this directory instead of the single-node StatefulSet (deploy/k8s/*.yaml without
# this directory), not beside it:
#   kubectl apply -f deploy/k8s/namespace.yaml -f deploy/k8s/replicas/
#
# Two secrets, created before applying:
#   kubectl -n clearance create secret generic clearance-api-token \
#     --from-literal=token="$(head -c 32 /dev/urandom | base64)"
#   kubectl -n clearance create secret generic clearance-store \
#     --from-literal=url='postgres://clearance:PASSWORD@clearance-db-rw:5432/clearance?sslmode=verify-full&sslrootcert=/run/secrets/clearance-db-ca/ca.crt'
#   (sslmode as libpq's: disable, prefer (the default), require, verify-ca, verify-full; a
#   managed database or CloudNativePG serves TLS; its CA certificate goes in a third secret,
#   mounted at the sslrootcert path above (CloudNativePG's `clearance-db-ca` secret holds it):
#   kubectl -n clearance create secret generic clearance-db-ca --from-file=ca.crt=CA.pem
# Both are mounted as files (not environment variables) and neither is optional.
#
# PostgreSQL itself: run it with an operator such as CloudNativePG (a `Cluster` with one
# primary and a synchronous standby; its `-rw` Service is the host above, and the operator's
# `clearance-db-app` secret holds a ready `uri` key to copy into `clearance-store`), or use a
# managed database (Cloud SQL, RDS, Azure Database for PostgreSQL). The service needs one
# database it may create tables in (it applies its migrations at start) and at most 9
# connections per replica (a pool of 8 plus the one that listens for changes). While the
# database is unreachable the replicas keep answering queries from memory, answer writes with
# 503 and Retry-After, and say `"store": "unavailable"` on /readyz (they stay ready: the
# queries they answer are what the Service is for).
#
# The image tag is the crate version (deploy/Dockerfile); pin it to its digest when you deploy.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: clearance-replicas
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance-replicas
  annotations:
    checkov.io/skip1: CKV_K8S_43=the image digest is known only after the deployer pushes the image; pin it then
spec:
  # the autoscaler owns the count; this is the count before it acts
  replicas: 2
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # a new pod rebuilds every model before it is ready; keep serving meanwhile
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: clearance-replicas
  template:
    metadata:
      labels:
        app.kubernetes.io/name: clearance-replicas
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 90
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: clearance
          image: clearance:0.1.0
          imagePullPolicy: Always
          command: ["/usr/local/bin/clearance"]
          args:
            - serve
            - --listen
            - 0.0.0.0:8080
            - --store-file
            - /run/secrets/clearance-store/url
            - --reconcile-interval-ms
            - "5000"
            - --api-token-file
            - /run/secrets/clearance/token
            - --log-format
            - json
            - --max-batch
            - "10000"
            - --body-limit
            - "16777216"
            - --request-timeout-ms
            - "60000"
            - --concurrency-limit
            - "256"
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          # held back until every stored model is rebuilt (/readyz 200); up to 5 minutes
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            failureThreshold: 6
          lifecycle:
            preStop:
              exec:
                command: ["/bin/sleep", "5"]
          resources:
            # the autoscaler's utilisation is measured against this request
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 8Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
            seccompProfile:
              type: RuntimeDefault
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: api-token
              mountPath: /run/secrets/clearance
              readOnly: true
            - name: store
              mountPath: /run/secrets/clearance-store
              readOnly: true
            - name: db-ca
              mountPath: /run/secrets/clearance-db-ca
              readOnly: true
      volumes:
        - name: tmp
          emptyDir: {}
        - name: api-token
          secret:
            secretName: clearance-api-token
            optional: false
            defaultMode: 0440
            items:
              - key: token
                path: token
        - name: store
          secret:
            secretName: clearance-store
            optional: false
            defaultMode: 0440
            items:
              - key: url
                path: url
        # the database's CA for sslmode=verify-full (optional: a URL without sslrootcert
        # needs none)
        - name: db-ca
          secret:
            secretName: clearance-db-ca
            optional: true
            defaultMode: 0440
            items:
              - key: ca.crt
                path: ca.crt
---
# Scales the replicas on CPU: queries are CPU-bound and never touch the database.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: clearance-replicas
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance-replicas
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: clearance-replicas
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      # a replica costs a rebuild of every model to come back: scale down slowly
      stabilizationWindowSeconds: 300
---
# At least one replica stays while nodes are drained.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: clearance-replicas
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance-replicas
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: clearance-replicas
