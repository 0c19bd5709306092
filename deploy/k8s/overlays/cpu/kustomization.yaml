# CPU nodes: one torch thread per replica, one core requested; scale out with replicas (HPA on CPU).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - path: deployment-patch.yaml
    target:
      kind: Deployment
      name: cuae-grpc
