# ClusterIP Service in front of the StatefulSet, plus the headless Service the StatefulSet
# names as its serviceName.
apiVersion: v1
kind: Service
metadata:
  name: clearance-http
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: clearance
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
---
apiVersion: v1
kind: Service
metadata:
  name: clearance
  namespace: clearance
  labels:
    app.kubernetes.io/name: clearance
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: clearance
  ports:
    - name: http
      port: 8080
      targetPort: http
