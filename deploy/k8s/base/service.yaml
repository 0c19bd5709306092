# ClusterIP Service for an L7 gRPC load balancer (nginx as in deploy/nginx, Envoy, an Ingress/Gateway with h2c)
# and the Prometheus scrape of the metrics port.
apiVersion: v1
kind: Service
metadata:
  name: cuae-grpc
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: cuae-serve
    app.kubernetes.io/component: grpc
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9464
      targetPort: metrics
