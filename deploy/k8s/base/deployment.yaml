# The gRPC server (`python -m cuae_cli serve`, the image's ENTRYPOINT). Settings are CUAE_* variables (service/settings.py).
# Shutdown: the pod leaves the Service endpoints, the preStop sleep lets balancers and clients notice, then SIGTERM
# sets NOT_SERVING and drains in-flight work for up to CUAE_GRACE_S; terminationGracePeriodSeconds covers both.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cuae-grpc
  labels:
    app.kubernetes.io/name: cuae-serve
    app.kubernetes.io/component: grpc
spec:
  replicas: 2
  revisionHistoryLimit: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: cuae-serve
      app.kubernetes.io/component: grpc
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0  # a new replica is SERVING (readiness) before an old one drains
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: cuae-serve
        app.kubernetes.io/component: grpc
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30  # > preStop 5 s + CUAE_GRACE_S 10 s
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: cuae-serve
          image: cuae-serve:latest
          imagePullPolicy: IfNotPresent
          args: ["--trajectory-bundle", "/bundles/trajectory", "--image-bundle", "/bundles/image"]
          env:
            - name: CUAE_HOST
              value: 0.0.0.0
            - name: CUAE_GRPC_PORT
              value: "50051"
            - name: CUAE_METRICS_PORT
              value: "9464"
            - name: CUAE_DEVICE
              value: cpu
            - name: CUAE_TORCH_THREADS
              value: "1"
            - name: CUAE_MAX_BATCH_SIZE
              value: "64"
            - name: CUAE_MAX_WAIT_MS
              value: "0"
            - name: CUAE_GRACE_S
              value: "10"
            - name: CUAE_MAPS
              value: '["/bundles/sim/maps/Sim_Intersection.osm", "/bundles/sim/maps/Sim_Merge.osm", "/bundles/sim/maps/Sim_Roundabout.osm"]'
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9464
              protocol: TCP
          # native gRPC probes (grpc.health.v1 Check on the server's own health service): NOT_SERVING until the
          # buckets are warmed up and again from SIGTERM on
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 36  # up to 3 min to load and warm up
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 1
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          lifecycle:
            preStop:
              sleep:
                seconds: 5
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 4Gi
          volumeMounts:
            - name: bundles
              mountPath: /bundles
              readOnly: true
            - name: tmp  # the root filesystem is read-only
              mountPath: /tmp
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: bundles
          persistentVolumeClaim:
            claimName: cuae-bundles
            readOnly: true
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
