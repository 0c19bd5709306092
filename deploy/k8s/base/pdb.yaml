apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: cuae-grpc
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: cuae-serve
      app.kubernetes.io/component: grpc
