# The bundle directory (weights, config, mixture, manifest with its hash) and the maps, written once (e.g. by
# `cuae demo` or a training job) and mounted read-only by every replica.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: cuae-bundles
spec:
  accessModes: ["ReadOnlyMany"]
  resources:
    requests:
      storage: 2Gi
