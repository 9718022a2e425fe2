# One replica: the store is an embedded SQLite database on the pod's own volume, so the
# service does not scale out by adding replicas of the same data (run one StatefulSet per
# shard of environments instead).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: clearance
  labels:
    app.kubernetes.io/name: clearance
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
      terminationGracePeriodSeconds: 90
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: clearance
          image: clearance:latest
          imagePullPolicy: IfNotPresent
          command: ["/usr/local/bin/clearance"]
          args:
            - serve
            - --listen
            - 0.0.0.0:8080
            - --data-dir
            - /var/lib/clearance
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
          env:
            - name: CLEARANCE_API_TOKEN
              valueFrom:
                secretKeyRef:
                  name: clearance-api-token
                  key: token
                  optional: true
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            failureThreshold: 6
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 8Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/clearance
            - name: tmp
              mountPath: /tmp
      volumes:
        # SQLite's temporary files; the root filesystem is read-only
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
