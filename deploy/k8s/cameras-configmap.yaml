# Camera profiles for replicas that watch them read-only ([cameras] read_only,
# watch_poll_ms). Made by `graspd camera configmap --dir config/cameras --name graspd-cameras`;
# regenerate it after `graspd camera import --out config/cameras`.
apiVersion: v1
kind: ConfigMap
metadata:
  name: graspd-cameras
  labels:
    app.kubernetes.io/name: graspd
data:
  cornell.toml: |
    # A Cornell-Grasping-like Kinect (v1): 640x480, fx = fy = 585, depth already
    # converted to float metres. The dataset has no robot calibration: Cornell
    # frames look at the table obliquely (plane fits on folder 01 give 45-50 deg
    # tilt), so the extrinsics below are nominal, 45 deg tilt, the optical axis
    # meeting the table 1.2 m away at (0.5, 0, 0) (1.2 m is the median depth of
    # the folder-01 frames, so table points land near z = 0). Given as the row-major 4x4
    # matrix of a reference-code `camera_pose.txt`.
    id = "cornell"
    frame_id = "kinect_rgb_optical_frame"
    robot_frame_id = "base_link"
    width = 640
    height = 480
    # Depth images are float metres already.
    depth_scale = 1.0
    depth_window_px = 5
    description = "Cornell-like Kinect, nominal oblique mount"

    [intrinsics]
    fx = 585.0
    fy = 585.0
    cx = 320.0
    cy = 240.0

    [extrinsics]
    matrix = [
        [1.000000000000, 0.000000000000, 0.000000000000, 0.500000000000],
        [0.000000000000, -0.707106781187, 0.707106781187, -0.848528137424],
        [0.000000000000, -0.707106781187, -0.707106781187, 0.848528137424],
        [0.000000000000, 0.000000000000, 0.000000000000, 1.000000000000],
    ]

    [gripper]
    max_opening_m = 0.085
    jaw_length_m = 0.02

    [workspace]
    min = [0.1, -0.4, -0.02]
    max = [0.9, 0.6, 0.5]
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
