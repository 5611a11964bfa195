//! Hand-written files in each tool's documented layout, quirks included.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::*;
use crate::geometry::Gripper;

const ROS_OST: &str = "\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [615.123, 0.000000, 321.5, 0.000000, 614.75, 238.25, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.101, -0.202, 0.001, -0.002, 0.05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [615.123, 0.000000, 321.5, 0.000000, 0.000000, 614.75, 238.25, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000]
";

/// The same calibration with block-style lists and comments.
const ROS_OST_BLOCK: &str = "\
# written by hand from camera_calibration's output
image_width: 640   # pixels
image_height: 480
camera_matrix:
  rows: 3
  cols: 3
  data:
    - 615.123
    - 0
    - 321.5
    - 0
    - 614.75
    - 238.25
    - 0
    - 0
    - 1
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.101, -0.202, 0.001, -0.002, 0.05]
";

const ROS2_ECHO: &str = "\
header:
  stamp:
    sec: 1734681600
    nanosec: 33000000
  frame_id: camera_color_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
d:
- 0.101
- -0.202
- 0.001
- -0.002
- 0.05
k:
- 615.123
- 0.0
- 321.5
- 0.0
- 614.75
- 238.25
- 0.0
- 0.0
- 1.0
r:
- 1.0
- 0.0
- 0.0
- 0.0
- 1.0
- 0.0
- 0.0
- 0.0
- 1.0
p:
- 615.123
- 0.0
- 321.5
- 0.0
- 0.0
- 614.75
- 238.25
- 0.0
- 0.0
- 0.0
- 1.0
- 0.0
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: false
---
";

/// ROS 1 `rostopic echo -n 1`: capitalised K and D, flow lists.
const ROS1_ECHO: &str = "\
header:
  seq: 42
  stamp:
    secs: 1734681600
    nsecs: 33000000
  frame_id: \"camera_color_optical_frame\"
height: 480
width: 640
distortion_model: \"plumb_bob\"
D: [0.101, -0.202, 0.001, -0.002, 0.05]
K: [615.123, 0.0, 321.5, 0.0, 614.75, 238.25, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [615.123, 0.0, 321.5, 0.0, 0.0, 614.75, 238.25, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
binning_y: 0
---
";

/// As OpenCV's calibration sample writes it: `%YAML:1.0`, `!!opencv-matrix`,
/// `0.` and three-digit exponents, a list wrapped over lines, a column vector.
const OPENCV_YAML: &str = "\
%YAML:1.0
---
calibration_time: \"Sat 19 Dec 2026 10:00:00 CET\"
nr_of_frames: 25
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000000000000e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 6.15123e+002, 0., 3.215e+02, 0., 6.1475e+002,
       2.3825e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 1.01e-01, -2.02e-01, 1.0e-03, -2.0e-03, 5.0e-02 ]
avg_reprojection_error: 2.1e-01
";

const OPENCV_XML: &str = r#"<?xml version="1.0"?>
<opencv_storage>
<calibration_time>"Sat 19 Dec 2026 10:00:00 CET"</calibration_time>
<image_width>640</image_width>
<image_height>480</image_height>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    6.15123e+02 0. 3.215e+02 0. 6.1475e+02 2.3825e+02 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix">
  <rows>5</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    1.01e-01 -2.02e-01 1.0e-03 -2.0e-03 5.0e-02</data></distortion_coefficients>
</opencv_storage>
"#;

/// pyrealsense2's `rs2_intrinsics` fields, dumped with the depth scale.
const REALSENSE_JSON: &str = r#"{
  "width": 640, "height": 480,
  "ppx": 321.5, "ppy": 238.25, "fx": 615.123, "fy": 614.75,
  "model": "distortion.brown_conrady",
  "coeffs": [0.101, -0.202, 0.001, -0.002, 0.05],
  "depth_scale": 0.0010000000474974513
}"#;

fn want_intrinsics() -> (Intrinsics, Distortion) {
    (
        Intrinsics {
            fx: 615.123,
            fy: 614.75,
            cx: 321.5,
            cy: 238.25,
        },
        Distortion {
            k1: 0.101,
            k2: -0.202,
            p1: 0.001,
            p2: -0.002,
            k3: 0.05,
        },
    )
}

fn opts() -> ImportOptions {
    ImportOptions {
        depth_scale: Some(0.001),
        gripper: Some(Gripper {
            max_opening_m: 0.085,
            jaw_length_m: 0.02,
            min_opening_m: 0.0,
        }),
        ..ImportOptions::default()
    }
}

fn intr(text: &str) -> Source<'_, IntrinsicsFormat> {
    Source { text, format: None }
}

fn extr(text: &str) -> Source<'_, ExtrinsicsFormat> {
    Source { text, format: None }
}

const MATRIX: &str = "1 0 0 0.5\n0 -0.707106781187 0.707106781187 -0.848528137424\n0 -0.707106781187 -0.707106781187 0.848528137424\n0 0 0 1\n";

#[test]
fn every_intrinsics_format_is_detected_and_reads_the_same_calibration() {
    let (k, d) = want_intrinsics();
    for (text, format) in [
        (ROS_OST, IntrinsicsFormat::Ros),
        (ROS_OST_BLOCK, IntrinsicsFormat::Ros),
        (ROS2_ECHO, IntrinsicsFormat::Ros2CameraInfo),
        (ROS1_ECHO, IntrinsicsFormat::Ros2CameraInfo),
        (OPENCV_YAML, IntrinsicsFormat::OpencvYaml),
        (OPENCV_XML, IntrinsicsFormat::OpencvXml),
        (REALSENSE_JSON, IntrinsicsFormat::Realsense),
    ] {
        for named in [None, Some(format)] {
            let got = parse_intrinsics(text, named).unwrap_or_else(|e| panic!("{format}: {e}"));
            assert_eq!(got.format, format);
            assert_eq!((got.width, got.height), (640, 480), "{format}");
            assert_eq!(got.intrinsics, k, "{format}");
            let gd = got.distortion.unwrap();
            for (a, b) in gd.coefficients().iter().zip(d.coefficients()) {
                assert!((a - b).abs() < 1e-15, "{format}: {gd:?}");
            }
        }
    }
    let rs = parse_intrinsics(REALSENSE_JSON, None).unwrap();
    assert_eq!(rs.depth_scale, Some(0.0010000000474974513));
    let echo = parse_intrinsics(ROS2_ECHO, None).unwrap();
    assert_eq!(echo.frame_id.as_deref(), Some("camera_color_optical_frame"));
}

#[test]
fn bad_intrinsics_are_refused_with_what_to_do() {
    let cases: &[(&str, &str)] = &[
        (
            &ROS_OST.replace("rows: 1\n  cols: 5", "rows: 1\n  cols: 4"),
            "rows x cols is 1 x 4 = 4 but data holds 5",
        ),
        (
            &OPENCV_YAML.replace("rows: 3\n   cols: 3", "rows: 2\n   cols: 3"),
            "rows x cols is 2 x 3 = 6 but data holds 9",
        ),
        (
            &OPENCV_XML.replace("<rows>5</rows>", "<rows>6</rows>"),
            "rows x cols is 6 x 1 = 6 but data holds 5",
        ),
        (
            &ROS_OST.replace("plumb_bob", "equidistant"),
            "(fisheye) is not supported",
        ),
        (
            &ROS2_ECHO.replace("d:\n- 0.101", "d:\n- 0.3\n- 0.2\n- 0.1\n- 0.101"),
            "rational, thin-prism or tilt",
        ),
        (
            &ROS_OST.replace("615.123, 0.000000, 321.5", "615.123, 0.5, 321.5"),
            "skew 0.5",
        ),
        (
            &ROS_OST.replace("image_width: 640\n", ""),
            "add image_width and image_height",
        ),
        (
            &REALSENSE_JSON.replace(
                "distortion.brown_conrady",
                "distortion.modified_brown_conrady",
            ),
            "not OpenCV's Brown-Conrady model",
        ),
        ("just: text\n", "cannot tell the intrinsics format"),
        ("{ not json", "not valid JSON"),
    ];
    for (text, needle) in cases {
        let e = parse_intrinsics(text, None).unwrap_err().to_string();
        assert!(e.contains(needle), "wanted {needle:?}, got: {e}");
    }
    // Eight rational coefficients whose k4..k6 are zero carry no more than
    // plumb_bob, so they are read.
    let rational = ROS_OST.replace("plumb_bob", "rational_polynomial").replace(
        "cols: 5\n  data: [0.101, -0.202, 0.001, -0.002, 0.05]",
        "cols: 8\n  data: [0.101, -0.202, 0.001, -0.002, 0.05, 0, 0, 0]",
    );
    let r = parse_intrinsics(&rational, None).unwrap();
    assert_eq!(r.distortion, Some(want_intrinsics().1));
    // All-zero coefficients are no distortion at all.
    let zero = ROS_OST.replace("[0.101, -0.202, 0.001, -0.002, 0.05]", "[0, 0, 0, 0, 0]");
    assert_eq!(parse_intrinsics(&zero, None).unwrap().distortion, None);
}

fn robot_from_camera() -> Isometry3<f64> {
    // The Cornell profile's nominal mount: 45 degrees tilt, 1.2 m away.
    let r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -3.0 * std::f64::consts::FRAC_PI_4);
    Isometry3::from_parts(Translation3::new(0.5, -0.848528137424, 0.848528137424), r)
}

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() < tol
        && a.rotation.angle_to(&b.rotation) < tol
}

#[test]
fn every_extrinsics_format_gives_robot_from_camera() {
    let want = robot_from_camera();
    let q = want.rotation.coords;
    let t = want.translation.vector;
    let (yaw, pitch, roll) = {
        let (r, p, y) = want.rotation.euler_angles();
        (y, p, r)
    };
    let hand_eye = format!(
        "eye_on_hand: false\nrobot_base_frame: base_link\nrobot_effector_frame: tool0\n\
         tracking_base_frame: camera_color_optical_frame\ntracking_marker_frame: aruco_marker\n\
         transformation:\n  qw: {}\n  qx: {}\n  qy: {}\n  qz: {}\n  x: {}\n  y: {}\n  z: {}\n",
        q.w, q.x, q.y, q.z, t.x, t.y, t.z
    );
    let hand_eye2 = format!(
        "parameters:\n  calibration_type: eye_on_base\n  robot_base_frame: base_link\n  \
         tracking_base_frame: camera_color_optical_frame\ntransform:\n  translation:\n    x: {}\n    \
         y: {}\n    z: {}\n  rotation:\n    x: {}\n    y: {}\n    z: {}\n    w: {}\n",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    );
    let rosrun_rpy = format!(
        "rosrun tf static_transform_publisher {} {} {} {yaw} {pitch} {roll} base_link camera_color_optical_frame 100",
        t.x, t.y, t.z
    );
    let quat_line = format!("{} {} {} {} {} {} {}", t.x, t.y, t.z, q.x, q.y, q.z, q.w);
    let ros2_flags = format!(
        "ros2 run tf2_ros static_transform_publisher --x {} --y {} --z {} --qx {} --qy {} --qz {} --qw {} \
         --frame-id base_link --child-frame-id camera_color_optical_frame",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    );
    let launch = format!(
        "<node pkg=\"tf2_ros\" type=\"static_transform_publisher\" name=\"cam\" args=\"{quat_line} base_link camera_color_optical_frame\" />"
    );
    let commas = "[[1, 0, 0, 0.5],\n [0, -0.707106781187, 0.707106781187, -0.848528137424],\n \
                  [0, -0.707106781187, -0.707106781187, 0.848528137424],\n [0, 0, 0, 1]]  # robot <- camera\n";
    for (text, format, frames) in [
        (MATRIX.to_string(), ExtrinsicsFormat::Matrix, false),
        (commas.to_string(), ExtrinsicsFormat::Matrix, false),
        (hand_eye, ExtrinsicsFormat::HandEye, true),
        (hand_eye2, ExtrinsicsFormat::HandEye, true),
        (rosrun_rpy, ExtrinsicsFormat::StaticTransform, true),
        (quat_line.clone(), ExtrinsicsFormat::StaticTransform, false),
        (ros2_flags, ExtrinsicsFormat::StaticTransform, true),
        (launch, ExtrinsicsFormat::StaticTransform, true),
    ] {
        let got =
            parse_extrinsics(&text, None, None, None).unwrap_or_else(|e| panic!("{text}: {e}"));
        assert_eq!(got.format, format, "{text}");
        assert!(
            close(&got.robot_from_camera, &want, 1e-9),
            "{text}: {:?}",
            got.robot_from_camera
        );
        let named = got.camera_frame.as_deref() == Some("camera_color_optical_frame")
            && got.robot_frame.as_deref() == Some("base_link");
        assert_eq!(named, frames, "{text}");
    }
}

#[test]
fn extrinsics_direction_is_decided_by_frame_names_and_ambiguity_is_refused() {
    let want = robot_from_camera();
    let inv = want.inverse();
    let q = inv.rotation.coords;
    let t = inv.translation.vector;
    // camera <- robot, named so: inverted.
    let reversed = format!(
        "{} {} {} {} {} {} {} camera_color_optical_frame base_link",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    );
    let got = parse_extrinsics(
        &reversed,
        None,
        Some("base_link"),
        Some("camera_color_optical_frame"),
    )
    .unwrap();
    assert!(close(&got.robot_from_camera, &want, 1e-9));
    assert!(got.direction.contains("inverted"), "{}", got.direction);
    // A new profile takes its names from the file, but not a body frame.
    let e = parse_extrinsics("0 0 1 0 0 0 1 base_link camera_link", None, None, None).unwrap_err();
    assert!(e.to_string().contains("looks like a ROS body frame"), "{e}");
    let refusals: &[(String, &str)] = &[
        (
            "0 0 1 0 0 0 1 world cam_optical".into(),
            "the profile's frames are robot \"base_link\"",
        ),
        (
            "eye_on_hand: true\ntransformation: {x: 0, y: 0, z: 0.1, qx: 0, qy: 0, qz: 0, qw: 1}\n".into(),
            "eye-in-hand",
        ),
        ("1 0 0 0 0 1 0 0 0 0 1 0".into(), "add the last row 0 0 0 1"),
        (
            "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 2".into(),
            "last row",
        ),
        ("1 2 3 4 5".into(), "cannot tell the extrinsics format (5 numbers)"),
        (
            "static_transform_publisher 0 0 1 0 0 0 2 base_link cam_optical".into(),
            "has norm 2",
        ),
        (
            "ros2 run tf2_ros static_transform_publisher --qw 1 --yaw 0.5 --frame-id base_link --child-frame-id c_optical".into(),
            "both a quaternion",
        ),
    ];
    for (text, needle) in refusals {
        let e = parse_extrinsics(text, None, Some("base_link"), Some("cam_optical"))
            .map(|x| format!("accepted: {x:?}"))
            .unwrap_or_else(|e| e.to_string());
        assert!(e.contains(needle), "{text}: wanted {needle:?}, got: {e}");
    }
}

#[test]
fn import_export_import_is_the_identity_for_every_format() {
    for text in [
        ROS_OST,
        ROS_OST_BLOCK,
        ROS2_ECHO,
        ROS1_ECHO,
        OPENCV_YAML,
        OPENCV_XML,
        REALSENSE_JSON,
    ] {
        let (p, notes) = import_profile(
            "cell-3",
            None,
            Some(intr(text)),
            Some(extr(MATRIX)),
            &opts(),
        )
        .unwrap();
        assert!(notes[0].starts_with("intrinsics: "), "{notes:?}");
        for ef in [ExportFormat::Ros, ExportFormat::Opencv] {
            let out = export_intrinsics(&p, ef);
            for xf in [
                ExtrinsicsFormat::Matrix,
                ExtrinsicsFormat::HandEye,
                ExtrinsicsFormat::StaticTransform,
            ] {
                let ext = export_extrinsics(&p, xf).unwrap();
                let (back, _) =
                    import_profile("cell-3", None, Some(intr(&out)), Some(extr(&ext)), &opts())
                        .unwrap();
                assert_eq!(back.intrinsics, p.intrinsics, "{ef:?}\n{out}");
                assert_eq!(back.distortion, p.distortion, "{ef:?}\n{out}");
                assert_eq!((back.width, back.height), (p.width, p.height));
                let (a, b) = (
                    back.extrinsics.isometry().unwrap(),
                    p.extrinsics.isometry().unwrap(),
                );
                assert!(close(&a, &b, 1e-12), "{xf:?}\n{ext}");
            }
        }
    }
}

#[test]
fn imports_keep_the_base_profile_and_say_what_is_missing() {
    let base =
        CameraProfile::from_toml_str(include_str!("../../config/cameras/cornell.toml")).unwrap();
    // Intrinsics only: everything else is the base's.
    let (p, _) = import_profile(
        "cornell",
        Some(base.clone()),
        Some(intr(ROS_OST)),
        None,
        &ImportOptions::default(),
    )
    .unwrap();
    assert_eq!(p.intrinsics, want_intrinsics().0);
    assert_eq!(
        (p.extrinsics.clone(), p.gripper, p.workspace, p.depth_scale),
        (
            base.extrinsics.clone(),
            base.gripper,
            base.workspace,
            base.depth_scale
        )
    );
    // The base's frame names decide the direction of a named transform.
    let e = import_profile(
        "cornell",
        Some(base),
        None,
        Some(extr("0 0 1 0 0 0 1 base_link camera_color_optical_frame")),
        &ImportOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("\"kinect_rgb_optical_frame\""), "{e}");
    // A new camera without a gripper or depth scale is refused, naming it.
    let no_gripper = ImportOptions {
        gripper: None,
        ..opts()
    };
    let e = import_profile(
        "new",
        None,
        Some(intr(ROS_OST)),
        Some(extr(MATRIX)),
        &no_gripper,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("needs the gripper"), "{e}");
    let no_scale = ImportOptions {
        depth_scale: None,
        ..opts()
    };
    let e = import_profile(
        "new",
        None,
        Some(intr(ROS_OST)),
        Some(extr(MATRIX)),
        &no_scale,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("needs a depth scale"), "{e}");
    // RealSense files carry the scale themselves.
    let (p, _) = import_profile(
        "d435",
        None,
        Some(intr(REALSENSE_JSON)),
        Some(extr(MATRIX)),
        &no_scale,
    )
    .unwrap();
    assert_eq!(p.depth_scale, 0.0010000000474974513);
    // Frame names come from the files when nothing else gives them.
    let (p, _) = import_profile(
        "new",
        None,
        Some(intr(ROS2_ECHO)),
        Some(extr("0 0 1 0 0 0 1 world camera_color_optical_frame")),
        &opts(),
    )
    .unwrap();
    assert_eq!(
        (p.robot_frame_id.as_str(), p.frame_id.as_str()),
        ("world", "camera_color_optical_frame")
    );
}
