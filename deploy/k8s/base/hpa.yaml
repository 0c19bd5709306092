# Scale on CPU (each replica runs torch on its own cores). A variant on queue depth from the Prometheus metrics
# (cuae_queue_depth, via prometheus-adapter) is deploy/k8s/variants/hpa-queue-depth.yaml.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cuae-grpc
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cuae-grpc
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
