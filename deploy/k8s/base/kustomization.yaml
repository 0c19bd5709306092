# cuae-serve on Kubernetes: `kubectl apply -k deploy/k8s/overlays/cpu` (or overlays/gpu).
# tests/unit/deploy/test_k8s.py renders this kustomization, validates every resource against the Kubernetes schemas
# (kubernetes-validate) and checks names, ports and grace periods against service/settings.py.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: cuae-serve
    includeSelectors: false
resources:
  - bundles-pvc.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - pdb.yaml
  - hpa.yaml
