# The governing Service of the coordinator StatefulSet (its `serviceName`): headless, it gives the pod a
# stable DNS name (mdd-coordinator-0.mdd-coordinator-pods). Clients use mdd-coordinator instead.
apiVersion: v1
kind: Service
metadata:
  name: mdd-coordinator-pods
  labels:
    app.kubernetes.io/name: mdd
    app.kubernetes.io/component: coordinator
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: mdd
    app.kubernetes.io/component: coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: http
      port: 8080
      targetPort: http
