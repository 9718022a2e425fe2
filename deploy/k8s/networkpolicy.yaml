# Only the HTTP port is reachable, and only from pods of this cluster (planners, Prometheus).
# To narrow it further, replace the empty namespaceSelector with the planners' and the
# monitoring namespaces' labels.
#
# Egress stays open on purpose: an environment's `http` oracle is a remote sensor at a URL
# its creator chooses, and DNS is needed to reach it. Where every sensor is known, add
# `Egress` to policyTypes with rules for DNS and for those sensors only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: clearance
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: clearance
  policyTypes:
    - Ingress
  ingress:
    - from:
        - namespaceSelector: {}
      ports:
        - protocol: TCP
          port: 8080
