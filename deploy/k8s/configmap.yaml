# graspd.toml (the camera profiles are in cameras-configmap.yaml). Config keys can also be overridden per
# Deployment with env GRASPD_<SECTION>_<KEY> (see deployment.yaml).
apiVersion: v1
kind: ConfigMap
metadata:
  name: graspd-config
  labels:
    app.kubernetes.io/name: graspd
data:
  graspd.toml: |
    [server]
    http_addr = "0.0.0.0:8080"
    grpc_addr = "0.0.0.0:50051"
    # Below the pod's terminationGracePeriodSeconds (30), so draining finishes.
    drain_timeout_ms = 20000
    max_body_bytes = 33554432

    [model]
    arch = "mcfg-net"
    # Unset: the embedded weights. To serve another network, put its file on the
    # weights volume and set e.g.:
    # arch = "grconvnet3"
    # weights = "/var/lib/graspd/weights/grconvnet3.safetensors"

    [batching]
    max_batch_size = 8
    max_wait_ms = 2.0
    queue_capacity = 64
    max_in_flight = 128

    [limits]
    max_image_pixels = 16777216
    default_top_k = 5
    max_top_k = 100
    default_deadline_ms = 5000
    max_deadline_ms = 30000

    [cameras]
    # The graspd-cameras ConfigMap (cameras-configmap.yaml), mounted as a
    # directory: every replica re-reads it, so an update reaches all pods
    # without a restart. Writes through the API are refused (409 /
    # FAILED_PRECONDITION): one pod's edit would not reach the others.
    dir = "/etc/graspd/cameras"
    read_only = true
    watch_poll_ms = 2000

    [security]
    # Binding 0.0.0.0 needs TLS, tokens or this: inside the cluster the Service
    # is reached only through the mesh / NetworkPolicy. For a cell network, mount
    # a Secret and set tls_cert, tls_key (client_ca) and tokens_file instead
    # (docs/security.md).
    insecure = true

    [logging]
    level = "info"
    format = "json"
