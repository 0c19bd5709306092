apiVersion: apps/v1
kind: Deployment
metadata:
  name: cuae-grpc
spec:
  template:
    spec:
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: cuae-serve
          args: ["--trajectory-bundle", "/bundles/trajectory", "--image-bundle", "/bundles/image", "--device", "cuda"]
          env:
            - name: CUAE_DEVICE
              value: cuda
            - name: CUAE_TORCH_THREADS
              value: "2"
            - name: CUAE_MAX_BATCH_SIZE
              value: "256"
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
              nvidia.com/gpu: 1
            limits:
              memory: 8Gi
              nvidia.com/gpu: 1
