# GPU nodes: one replica per GPU, --device cuda (fails at start without a GPU: no silent CPU fallback), a larger batch.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - path: deployment-patch.yaml
    target:
      kind: Deployment
      name: cuae-grpc
