# graspd: one model-owning process per pod, HTTP on 8080 and gRPC on 50051.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: graspd
  labels:
    app.kubernetes.io/name: graspd
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: graspd
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: graspd
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Longer than server.drain_timeout_ms (20 s), so SIGTERM drains cleanly.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: graspd
          image: graspd:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["serve", "--config", "/etc/graspd/graspd.toml"]
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          env:
            # Any key of graspd.toml: GRASPD_<SECTION>_<KEY>.
            - name: GRASPD_BATCHING_MAX_BATCH_SIZE
              value: "8"
            - name: GRASPD_CAMERAS_DIR
              value: /etc/graspd/cameras
          volumeMounts:
            - name: config
              mountPath: /etc/graspd/graspd.toml
              subPath: graspd.toml
              readOnly: true
            # A directory mount, not subPath: only directory mounts of a
            # ConfigMap receive its updates (the kubelet swaps ..data).
            - name: cameras
              mountPath: /etc/graspd/cameras
              readOnly: true
            - name: weights
              mountPath: /var/lib/graspd/weights
              readOnly: true
            # The root filesystem is read-only; scratch space only here.
            - name: tmp
              mountPath: /tmp
          # Weights load and warm-up of every batch size happen before /readyz
          # says yes; the startup probe keeps liveness from killing a slow start.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          resources:
            # Inference is CPU-bound (candle CPU); one pod uses a few cores well.
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "4"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: config
          configMap:
            name: graspd-config
        # Shared by every replica and watched ([cameras] watch_poll_ms); made by
        # `graspd camera configmap` (cameras-configmap.yaml).
        - name: cameras
          configMap:
            name: graspd-cameras
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        - name: weights
          persistentVolumeClaim:
            claimName: graspd-weights
            readOnly: true
