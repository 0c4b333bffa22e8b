# The coordinator's stable address inside the cluster: workers dial grpc (50051); the dashboard, /metrics and
# the health endpoints are on http (8080). Reach them from outside with `kubectl port-forward`.
apiVersion: v1
kind: Service
metadata:
  name: mdd-coordinator
  labels:
    app.kubernetes.io/name: mdd
    app.kubernetes.io/component: coordinator
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: mdd
    app.kubernetes.io/component: coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
    - name: http
      port: 8080
      targetPort: http
      appProtocol: http
