# Headless Service: DNS returns every ready pod, for client-side round robin
# (grpc target "dns:///cuae-grpc-headless:50051" with the round_robin load-balancing policy). Planners that keep one
# PredictStream per vehicle use this one.
apiVersion: v1
kind: Service
metadata:
  name: cuae-grpc-headless
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: cuae-serve
    app.kubernetes.io/component: grpc
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
