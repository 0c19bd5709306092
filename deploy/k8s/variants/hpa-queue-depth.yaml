# Custom-metric variant of base/hpa.yaml: scale on the batcher's queue depth instead of CPU.
# Needs prometheus-adapter exposing the gauge cuae_queue_depth (service/metrics.py) as a per-pod metric, e.g. rule
#   seriesQuery: 'cuae_queue_depth{namespace!="",pod!=""}'
#   resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
#   name: {as: "cuae_queue_depth"}
#   metricsQuery: 'max by (<<.GroupBy>>) (<<.Series>>)'
# Use it instead of base/hpa.yaml (same name): kubectl apply -f deploy/k8s/variants/hpa-queue-depth.yaml
# Target: on average 16 queued targets per pod (a quarter of CUAE_MAX_BATCH_SIZE): past it, requests wait more
# than one forward.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cuae-grpc
  labels:
    app.kubernetes.io/part-of: cuae-serve
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cuae-grpc
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Pods
      pods:
        metric:
          name: cuae_queue_depth
        target:
          type: AverageValue
          averageValue: "16"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
