# One replica: the store is an embedded SQLite database on the pod's own volume, so the
# service does not scale out by adding replicas of the same data (run one StatefulSet per
# shard of environments instead).
#
# The API token is required: create the secret before applying this file, e.g.
#   kubectl -n clearance create secret generic clearance-api-token \
#     --from-literal=token="$(head -c 32 /dev/urandom | base64)"
# Without it the pod does not start (the secret volume is not optional), and the server
# itself refuses to listen on 0.0.0.0 without a token.
#
# The image tag is the crate version (deploy/Dockerfile, `docker build -t clearance:0.1.0`);
# push it to your registry and replace `clearance:0.1.0` with its digest-pinned name
# (REGISTRY/clearance@sha256:...) when you deploy.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: clearance
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance
  annotations:
    # a digest exists only once the image is pushed to the deployer's registry (see above)
    checkov.io/skip1: CKV_K8S_43=the image digest is known only after the deployer pushes the image; pin it then
spec:
  serviceName: clearance
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: clearance
  template:
    metadata:
      labels:
        app.kubernetes.io/name: clearance
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # in-flight fits may take a minute; the preStop sleep comes out of this budget
      terminationGracePeriodSeconds: 90
      # the service talks to no Kubernetes API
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
            - --data-dir
            - /var/lib/clearance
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
            # the concurrency limit defaults to eight per core of the CPU limit: deeper only
            # queues CPU-bound work and collapses goodput under overload
            # in-flight requests get 75 s after SIGTERM (within the grace period, after preStop)
            - --drain-timeout-ms
            - "75000"
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          # held back until every stored model is loaded (/readyz 200); up to 5 minutes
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
            # the pod leaves the Service's endpoints while it sleeps; SIGTERM comes after, and
            # the server then answers /readyz 503 and finishes what is in flight
            preStop:
              exec:
                command: ["/bin/sleep", "5"]
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              # rayon sizes its pool from this quota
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
            - name: data
              mountPath: /var/lib/clearance
            - name: tmp
              mountPath: /tmp
            - name: api-token
              mountPath: /run/secrets/clearance
              readOnly: true
      volumes:
        # SQLite's temporary files; the root filesystem is read-only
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
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
