//! Writers for what the importers read: ROS `camera_calibration` YAML and
//! OpenCV `FileStorage` YAML for the intrinsics; hand-eye YAML, a 4x4 matrix
//! or a `static_transform_publisher` line for the extrinsics. Numbers are
//! written with Rust's shortest round-trip formatting, so import -> export ->
//! import gives back the same numbers.

use std::fmt::Write as _;

use super::extrinsics::rotation_rows;
use super::{ExportFormat, ExtrinsicsFormat};
use crate::error::Result;
use crate::geometry::CameraProfile;

/// A float as YAML and OpenCV read it back exactly (always with a point or
/// an exponent, so that no reader takes it for an integer).
fn num(v: f64) -> String {
    let s = format!("{v}");
    if s.contains(['.', 'e', 'E', 'n', 'N', 'i']) {
        s
    } else {
        format!("{s}.0")
    }
}

fn list(v: &[f64]) -> String {
    v.iter().map(|&x| num(x)).collect::<Vec<_>>().join(", ")
}

/// The profile's intrinsics (camera matrix, plumb_bob distortion, size).
pub fn export_intrinsics(p: &CameraProfile, format: ExportFormat) -> String {
    let k = &p.intrinsics;
    let camera = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
    let d = p.distortion.unwrap_or_default().coefficients();
    let mut s = String::new();
    match format {
        ExportFormat::Ros => {
            let projection = [
                k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ];
            let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
            let _ = write!(
                s,
                "# graspd camera profile {id:?}, as ROS camera_calibration writes it\n\
                 image_width: {w}\nimage_height: {h}\ncamera_name: {id}\n\
                 camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{camera}]\n\
                 distortion_model: plumb_bob\n\
                 distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{d}]\n\
                 rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [{identity}]\n\
                 projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{projection}]\n",
                id = p.id,
                w = p.width,
                h = p.height,
                camera = list(&camera),
                d = list(&d),
                identity = list(&identity),
                projection = list(&projection),
            );
        }
        ExportFormat::Opencv => {
            let _ = write!(
                s,
                "%YAML:1.0\n---\nimage_width: {w}\nimage_height: {h}\n\
                 camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {camera} ]\n\
                 distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ {d} ]\n",
                w = p.width,
                h = p.height,
                camera = list(&camera),
                d = list(&d),
            );
        }
    }
    s
}

/// The profile's extrinsics (robot <- camera) in one of the importable forms.
pub fn export_extrinsics(p: &CameraProfile, format: ExtrinsicsFormat) -> Result<String> {
    let iso = p.extrinsics.isometry()?;
    let t = iso.translation.vector;
    let q = iso.rotation.coords; // x, y, z, w
    let (robot, camera) = (&p.robot_frame_id, &p.frame_id);
    let mut s = String::new();
    match format {
        ExtrinsicsFormat::HandEye => {
            let _ = write!(
                s,
                "# graspd camera profile {id:?}: {robot} <- {camera} (eye-to-hand), as easy_handeye saves it\n\
                 eye_on_hand: false\nrobot_base_frame: {robot}\ntracking_base_frame: {camera}\n\
                 transformation:\n  x: {x}\n  y: {y}\n  z: {z}\n  qx: {qx}\n  qy: {qy}\n  qz: {qz}\n  qw: {qw}\n",
                id = p.id,
                x = num(t.x),
                y = num(t.y),
                z = num(t.z),
                qx = num(q.x),
                qy = num(q.y),
                qz = num(q.z),
                qw = num(q.w),
            );
        }
        ExtrinsicsFormat::Matrix => {
            let r = rotation_rows(&iso);
            let _ = writeln!(
                s,
                "# graspd camera profile {:?}: {robot} <- {camera}, row-major 4x4 (camera pose in the robot frame)",
                p.id
            );
            for i in 0..3 {
                let row = [r[(i, 0)], r[(i, 1)], r[(i, 2)], t[i]];
                let _ = writeln!(s, "{}", row.map(num).join(" "));
            }
            let _ = writeln!(s, "0.0 0.0 0.0 1.0");
        }
        ExtrinsicsFormat::StaticTransform => {
            let _ = writeln!(
                s,
                "ros2 run tf2_ros static_transform_publisher --x {} --y {} --z {} --qx {} --qy {} --qz {} --qw {} --frame-id {robot} --child-frame-id {camera}",
                num(t.x),
                num(t.y),
                num(t.z),
                num(q.x),
                num(q.y),
                num(q.z),
                num(q.w),
            );
        }
    }
    Ok(s)
}
