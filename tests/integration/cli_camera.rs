//! `graspd camera import` / `export` as a cell integrator runs them: real
//! files in a temporary profile directory, and the profiles they write loaded
//! back the way the server loads them. Also: commands end quietly on a
//! closed pipe.

use std::path::Path;
use std::process::{Command, Output, Stdio};

use graspd::geometry::CameraProfile;

use crate::common;
use common::temp_dir;

fn graspd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(args)
        .output()
        .expect("run graspd")
}

fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "graspd failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn cameras_dir() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/config/cameras").to_string()
}

fn same_pose(a: &CameraProfile, b: &CameraProfile) {
    let (x, y) = (
        a.extrinsics.isometry().unwrap(),
        b.extrinsics.isometry().unwrap(),
    );
    assert!((x.translation.vector - y.translation.vector).norm() < 1e-12);
    assert!(x.rotation.angle_to(&y.rotation) < 1e-12);
}

#[test]
fn export_then_import_gives_back_the_shipped_profiles() {
    let tmp = temp_dir("cli-camera", "export_import");
    for id in ["cornell", "realsense-d435"] {
        let shipped = CameraProfile::load(format!("{}/{id}.toml", cameras_dir())).unwrap();
        for (format, xformat) in [
            ("ros", "handeye"),
            ("opencv", "matrix"),
            ("ros", "static-transform"),
        ] {
            let intr = tmp.join(format!("{id}-{format}.yaml"));
            let extr = tmp.join(format!("{id}-{xformat}.txt"));
            ok(graspd(&[
                "camera",
                "export",
                "--id",
                id,
                "--dir",
                &cameras_dir(),
                "--format",
                format,
                "--out",
                s(&intr),
                "--extrinsics-out",
                s(&extr),
                "--extrinsics-format",
                xformat,
            ]));
            let out_dir = tmp.join(format!("profiles-{id}-{format}-{xformat}"));
            std::fs::create_dir_all(&out_dir).unwrap();
            let depth_scale = shipped.depth_scale.to_string();
            let (max_opening, jaw) = (
                shipped.gripper.max_opening_m.to_string(),
                shipped.gripper.jaw_length_m.to_string(),
            );
            let out = ok(graspd(&[
                "camera",
                "import",
                "--id",
                id,
                "--intrinsics",
                s(&intr),
                "--extrinsics",
                s(&extr),
                "--depth-scale",
                &depth_scale,
                "--max-opening-m",
                &max_opening,
                "--jaw-length-m",
                &jaw,
                "--robot-frame",
                &shipped.robot_frame_id,
                "--camera-frame",
                &shipped.frame_id,
                "--out",
                s(&out_dir),
            ]));
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains(&format!("intrinsics: {format}")), "{err}");
            // The directory loads as the server's camera registry loads it.
            let back = CameraProfile::load_dir(&out_dir).unwrap();
            assert_eq!(back.len(), 1);
            let b = &back[0];
            assert_eq!(
                (b.width, b.height, b.intrinsics),
                (shipped.width, shipped.height, shipped.intrinsics)
            );
            assert_eq!(
                b.distortion.filter(|d| !d.is_zero()),
                shipped.distortion.filter(|d| !d.is_zero())
            );
            assert_eq!(
                (b.depth_scale, b.gripper),
                (shipped.depth_scale, shipped.gripper)
            );
            same_pose(b, &shipped);
        }
    }
}

const ROS2_ECHO: &str = "\
header:
  stamp:
    sec: 1734681600
    nanosec: 0
  frame_id: camera_color_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
d: [0.12, -0.25, 0.0005, -0.0007, 0.1]
k: [610.5, 0.0, 318.25, 0.0, 609.75, 241.5, 0.0, 0.0, 1.0]
r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
p: [610.5, 0.0, 318.25, 0.0, 0.0, 609.75, 241.5, 0.0, 0.0, 0.0, 1.0, 0.0]
---
";

#[test]
fn a_ros_cell_is_imported_then_recalibrated_in_place() {
    let tmp = temp_dir("cli-camera", "ros_cell");
    let info = tmp.join("camera_info.yaml");
    std::fs::write(&info, ROS2_ECHO).unwrap();
    let tf = tmp.join("tf.txt");
    std::fs::write(
        &tf,
        "ros2 run tf2_ros static_transform_publisher --x 0.6 --y 0.0 --z 0.9 --roll 3.14159 \
         --pitch 0 --yaw 1.5708 --frame-id base_link --child-frame-id camera_color_optical_frame\n",
    )
    .unwrap();
    let dir = tmp.join("cameras");
    std::fs::create_dir_all(&dir).unwrap();
    ok(graspd(&[
        "camera",
        "import",
        "--id",
        "cell-1",
        "--intrinsics",
        s(&info),
        "--extrinsics",
        s(&tf),
        "--depth-scale",
        "0.001",
        "--max-opening-m",
        "0.085",
        "--jaw-length-m",
        "0.02",
        "--out",
        s(&dir),
    ]));
    let p = CameraProfile::load(dir.join("cell-1.toml")).unwrap();
    assert_eq!(
        (p.frame_id.as_str(), p.robot_frame_id.as_str()),
        ("camera_color_optical_frame", "base_link")
    );
    assert_eq!(p.intrinsics.fx, 610.5);
    assert_eq!(p.distortion.unwrap().k3, 0.1);
    let t = p.extrinsics.isometry().unwrap().translation.vector;
    assert_eq!((t.x, t.y, t.z), (0.6, 0.0, 0.9));

    // A new intrinsics calibration only: the file in --out is the base, so the
    // extrinsics, gripper and depth scale stay.
    let ost = tmp.join("ost.yaml");
    std::fs::write(
        &ost,
        "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  \
         data: [612, 0, 320, 0, 611, 240, 0, 0, 1]\ndistortion_model: plumb_bob\n\
         distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n",
    )
    .unwrap();
    let out = ok(graspd(&[
        "camera",
        "import",
        "--id",
        "cell-1",
        "--intrinsics",
        s(&ost),
        "--out",
        s(&dir),
    ]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("kept the other fields"));
    let q = CameraProfile::load(dir.join("cell-1.toml")).unwrap();
    assert_eq!((q.intrinsics.fx, q.distortion), (612.0, None));
    assert_eq!((q.depth_scale, q.gripper), (p.depth_scale, p.gripper));
    same_pose(&q, &p);
    // No temporary file is left beside the profile.
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["cell-1.toml"]);
}

#[test]
fn bad_calibration_files_fail_with_one_line_that_says_what_to_do() {
    let tmp = temp_dir("cli-camera", "bad_files");
    let fisheye = tmp.join("fisheye.yaml");
    std::fs::write(&fisheye, ROS2_ECHO.replace("plumb_bob", "equidistant")).unwrap();
    let hand = tmp.join("hand.yaml");
    std::fs::write(
        &hand,
        "eye_on_hand: true\ntransformation: {x: 0, y: 0, z: 0.1, qx: 0, qy: 0, qz: 0, qw: 1}\n",
    )
    .unwrap();
    for (args, needle) in [
        (
            vec!["--intrinsics", s(&fisheye), "--depth-scale", "0.001"],
            "fisheye",
        ),
        (vec!["--extrinsics", s(&hand)], "eye-in-hand"),
        (
            vec!["--intrinsics", s(&fisheye), "--intrinsics-format", "kalibr"],
            "unknown intrinsics format",
        ),
        (vec![], "give --intrinsics, --extrinsics or both"),
    ] {
        let mut a = vec!["camera", "import", "--id", "x"];
        a.extend(args);
        let out = graspd(&a);
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.starts_with("error: ") && err.contains(needle) && !err.contains("panicked"),
            "{err}"
        );
    }
}

#[test]
fn a_closed_stdout_ends_commands_quietly() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(["model-info", "--model", "ggcnn", "--format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before graspd writes, as `| head -1` does to a
    // longer output.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.is_empty(), "{err}");
    use std::os::unix::process::ExitStatusExt;
    assert!(
        out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
        "{:?}",
        out.status
    );
}

#[test]
fn the_shipped_camera_configmap_is_what_the_command_makes() {
    let out = ok(graspd(&["camera", "configmap", "--dir", &cameras_dir()]));
    let made = String::from_utf8(out.stdout).unwrap();
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/k8s/cameras-configmap.yaml"
    ))
    .unwrap();
    // The header names the directory it was made from; the rest must match.
    let body = |s: &str| s.lines().skip(3).collect::<Vec<_>>().join("\n");
    assert_eq!(
        body(&made),
        body(&shipped),
        "regenerate deploy/k8s/cameras-configmap.yaml"
    );
}
