apiVersion: apps/v1
kind: Deployment
metadata:
  name: cuae-grpc
spec:
  template:
    spec:
      containers:
        - name: cuae-serve
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              cpu: "1"
              memory: 4Gi
