# The namespace of the service, enforcing the Pod Security "restricted" profile: a pod of the
# StatefulSet that loses its seccomp profile, runs as root or keeps a capability is refused.
apiVersion: v1
kind: Namespace
metadata:
  name: clearance
  labels:
    app.kubernetes.io/name: clearance
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/enforce-version: latest
    pod-security.kubernetes.io/warn: restricted
    pod-security.kubernetes.io/audit: restricted
