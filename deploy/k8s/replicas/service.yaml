# ClusterIP Service in front of the replicas: any replica answers any request.
apiVersion: v1
kind: Service
metadata:
  name: clearance-replicas
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance-replicas
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: clearance-replicas
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
---
# Only the HTTP port is reachable, from pods of this cluster. Egress stays open: the replicas
# reach the database and, for `http` oracles, the sensors their environments name.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: clearance-replicas
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance-replicas
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: clearance-replicas
  policyTypes:
    - Ingress
  ingress:
    - from:
        - namespaceSelector: {}
      ports:
        - protocol: TCP
          port: 8080
