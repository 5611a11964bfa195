# graspd.toml and the camera profiles. Config keys can also be overridden per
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
    dir = "/var/lib/graspd/cameras"

    [security]
    # Binding 0.0.0.0 needs TLS, tokens or this: inside the cluster the Service
    # is reached only through the mesh / NetworkPolicy. For a cell network, mount
    # a Secret and set tls_cert, tls_key (client_ca) and tokens_file instead
    # (docs/security.md).
    insecure = true

    [logging]
    level = "info"
    format = "json"
  realsense-d435.toml: |
    # Intel RealSense D435 colour stream (depth aligned to colour) at 640x480,
    # mounted 0.6 m above the table looking down, a few degrees off vertical.
    # base_link: origin on the table surface, X away from the robot, Z up.
    id = "realsense-d435"
    frame_id = "camera_color_optical_frame"
    robot_frame_id = "base_link"
    width = 640
    height = 480
    # z16 depth: 1 raw unit = 1 mm.
    depth_scale = 0.001
    depth_window_px = 5
    description = "RealSense D435 over the table, eye-to-hand, parallel gripper 85 mm"

    [intrinsics]
    fx = 615.4
    fy = 615.6
    cx = 319.8
    cy = 240.3

    # The D435 colour stream reports all-zero Brown-Conrady coefficients; a
    # calibrated camera would put its own here:
    # [distortion]
    # k1 = 0.0
    # k2 = 0.0
    # p1 = 0.0
    # p2 = 0.0
    # k3 = 0.0

    # T_base_link_camera (hand-eye calibration result): optical axis 3.0 deg about
    # camera x and -1.5 deg about camera y off straight down, optical x along -Y.
    [extrinsics]
    translation = [0.5, 0.0, 0.6]
    rotation_xyzw = [-0.70656163, 0.7070462, -0.00925574, 0.02776088]

    [gripper]
    max_opening_m = 0.085
    jaw_length_m = 0.02
    min_opening_m = 0.0

    # Reachable, collision-free box above the table (base_link).
    [workspace]
    min = [0.2, -0.35, -0.02]
    max = [0.8, 0.35, 0.4]
