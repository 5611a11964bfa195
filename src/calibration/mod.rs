//! Calibration import and export: the files that ROS, OpenCV, the RealSense SDK
//! and hand-eye tools write, read into (and written from) graspd's camera
//! profile. Pure functions of text; the CLI (`graspd camera`) and the API
//! (`PUT /v1/cameras/{id}` with an `import` body, gRPC `ImportCamera`) both go
//! through [`import_profile`], and the result is validated like any profile.
//!
//! Intrinsics: ROS `camera_calibration` YAML, a ROS 2 `CameraInfo` as
//! `ros2 topic echo --once` prints it, OpenCV `FileStorage` YAML and XML, and
//! RealSense intrinsics JSON. Extrinsics (always robot <- camera: the camera's
//! pose in the robot frame, which maps camera-frame points into the robot
//! frame): a 4x4 row-major matrix as text, easy_handeye / MoveIt hand-eye YAML,
//! and a `static_transform_publisher` argument line.

mod export;
mod extrinsics;
mod intrinsics;
mod yaml;

#[cfg(test)]
mod tests;

use std::fmt;
use std::str::FromStr;

use nalgebra::Isometry3;

use crate::error::{Error, Result};
use crate::geometry::{CameraProfile, Distortion, Extrinsics, Gripper, Intrinsics};

pub use export::{export_extrinsics, export_intrinsics};
pub use extrinsics::parse_extrinsics;
pub use intrinsics::parse_intrinsics;

/// The intrinsics files graspd reads (`--intrinsics-format`; detected from the
/// content when not given).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IntrinsicsFormat {
    /// ROS `camera_calibration` / `camera_info_manager` YAML (`ost.yaml`).
    Ros,
    /// `sensor_msgs/CameraInfo` as `ros2 topic echo --once` (or ROS 1's
    /// `rostopic echo -n 1`) prints it.
    Ros2CameraInfo,
    /// OpenCV `FileStorage` YAML (`%YAML:1.0`, `!!opencv-matrix`).
    OpencvYaml,
    /// OpenCV `FileStorage` XML (`<opencv_storage>`).
    OpencvXml,
    /// RealSense `rs2_intrinsics` as JSON, with the depth scale.
    Realsense,
}

/// The extrinsics files graspd reads (`--extrinsics-format`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExtrinsicsFormat {
    /// 16 numbers, a row-major 4x4 (GR-ConvNet's `camera_pose.txt`).
    Matrix,
    /// easy_handeye / MoveIt hand-eye YAML (`transformation: {x, y, z, qx, qy, qz, qw}`).
    HandEye,
    /// `static_transform_publisher` arguments (ROS 1 or ROS 2, positional or flags).
    StaticTransform,
}

const INTRINSICS_NAMES: &str = "ros, ros2, opencv-yaml, opencv-xml, realsense";
const EXTRINSICS_NAMES: &str = "matrix, handeye, static-transform";

impl FromStr for IntrinsicsFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "ros" | "ros-yaml" | "ost" => Self::Ros,
            "ros2" | "camera-info" | "camerainfo" => Self::Ros2CameraInfo,
            "opencv" | "opencv-yaml" => Self::OpencvYaml,
            "opencv-xml" => Self::OpencvXml,
            "realsense" | "rs2" => Self::Realsense,
            _ => {
                return Err(Error::invalid(format!(
                    "unknown intrinsics format {s:?}; known: {INTRINSICS_NAMES}"
                )))
            }
        })
    }
}

impl FromStr for ExtrinsicsFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "matrix" | "4x4" | "camera-pose" => Self::Matrix,
            "handeye" | "hand-eye" | "easy-handeye" | "moveit" => Self::HandEye,
            "static-transform" | "static-transform-publisher" | "tf" => Self::StaticTransform,
            _ => {
                return Err(Error::invalid(format!(
                    "unknown extrinsics format {s:?}; known: {EXTRINSICS_NAMES}"
                )))
            }
        })
    }
}

impl fmt::Display for IntrinsicsFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Ros => "ros",
            Self::Ros2CameraInfo => "ros2",
            Self::OpencvYaml => "opencv-yaml",
            Self::OpencvXml => "opencv-xml",
            Self::Realsense => "realsense",
        })
    }
}

impl fmt::Display for ExtrinsicsFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Matrix => "matrix",
            Self::HandEye => "handeye",
            Self::StaticTransform => "static-transform",
        })
    }
}

/// What an intrinsics file says.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraIntrinsics {
    pub format: IntrinsicsFormat,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// `None` when the file has no distortion or only zero coefficients.
    pub distortion: Option<Distortion>,
    /// RealSense files carry it; the others do not.
    pub depth_scale: Option<f64>,
    /// The optical frame the file names (a `CameraInfo` header), if any.
    pub frame_id: Option<String>,
}

/// What an extrinsics file says, turned to robot <- camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraExtrinsics {
    pub format: ExtrinsicsFormat,
    /// Maps camera-frame points into the robot frame.
    pub robot_from_camera: Isometry3<f64>,
    /// The frames the file names, robot side and camera side (after any
    /// inversion), when it names them.
    pub robot_frame: Option<String>,
    pub camera_frame: Option<String>,
    /// How the direction was decided, for the import summary.
    pub direction: String,
}

/// Everything an import may set besides the two files: the fields a profile
/// needs that no calibration file holds (gripper, depth scale when the file
/// has none) and frame names.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    pub depth_scale: Option<f64>,
    pub robot_frame_id: Option<String>,
    pub frame_id: Option<String>,
    pub gripper: Option<Gripper>,
    pub description: Option<String>,
}

/// One calibration file and, optionally, its format (detected when `None`).
#[derive(Clone, Copy, Debug)]
pub struct Source<'a, F> {
    pub text: &'a str,
    pub format: Option<F>,
}

/// The profile `id` after importing the given files into `base` (an existing
/// profile, whose other fields are kept) or, without a base, from the files
/// and `opts` alone. Returns the validated profile and one line per decision
/// worth telling the user (formats detected, direction assumed, inversions).
pub fn import_profile(
    id: &str,
    base: Option<CameraProfile>,
    intrinsics: Option<Source<'_, IntrinsicsFormat>>,
    extrinsics: Option<Source<'_, ExtrinsicsFormat>>,
    opts: &ImportOptions,
) -> Result<(CameraProfile, Vec<String>)> {
    let mut notes = Vec::new();
    let intr = intrinsics
        .map(|s| parse_intrinsics(s.text, s.format))
        .transpose()?;
    if let Some(i) = &intr {
        notes.push(format!(
            "intrinsics: {} ({}x{}, fx {} fy {} cx {} cy {}, {})",
            i.format,
            i.width,
            i.height,
            i.intrinsics.fx,
            i.intrinsics.fy,
            i.intrinsics.cx,
            i.intrinsics.cy,
            if i.distortion.is_some() {
                "plumb_bob distortion"
            } else {
                "no distortion"
            }
        ));
    }
    // Frame names: explicit options first, then the base, then the files.
    let robot_frame_id = opts
        .robot_frame_id
        .clone()
        .or_else(|| base.as_ref().map(|b| b.robot_frame_id.clone()));
    let frame_id = opts
        .frame_id
        .clone()
        .or_else(|| base.as_ref().map(|b| b.frame_id.clone()))
        .or_else(|| intr.as_ref().and_then(|i| i.frame_id.clone()));
    let extr = extrinsics
        .map(|s| {
            parse_extrinsics(
                s.text,
                s.format,
                robot_frame_id.as_deref(),
                frame_id.as_deref(),
            )
        })
        .transpose()?;
    if let Some(e) = &extr {
        notes.push(format!("extrinsics: {}; {}", e.format, e.direction));
    }

    let missing = |what: &str, how: &str| {
        Error::invalid(format!(
            "camera {id:?} is new, so the import needs {what}: {how}"
        ))
    };
    let (width, height, intrinsics_v, distortion) = match (&intr, &base) {
        (Some(i), _) => (i.width, i.height, i.intrinsics, i.distortion),
        (None, Some(b)) => (b.width, b.height, b.intrinsics, b.distortion),
        (None, None) => return Err(missing("intrinsics", "give an intrinsics file")),
    };
    let extrinsics_v = match (&extr, &base) {
        (Some(e), _) => Extrinsics::from_isometry(&e.robot_from_camera),
        (None, Some(b)) => b.extrinsics.clone(),
        (None, None) => {
            return Err(missing(
                "extrinsics (robot <- camera)",
                "give an extrinsics file",
            ))
        }
    };
    let depth_scale = opts
        .depth_scale
        .or_else(|| intr.as_ref().and_then(|i| i.depth_scale))
        .or_else(|| base.as_ref().map(|b| b.depth_scale))
        .ok_or_else(|| {
            missing(
                "a depth scale",
                "pass the depth scale (metres per depth unit: 0.001 for millimetre 16-bit PNGs, 1 for float metres)",
            )
        })?;
    let gripper = opts
        .gripper
        .or_else(|| base.as_ref().map(|b| b.gripper))
        .ok_or_else(|| {
            missing(
                "the gripper",
                "give its maximum opening and jaw length in metres, or a base profile",
            )
        })?;
    let robot_frame_id = robot_frame_id
        .or_else(|| extr.as_ref().and_then(|e| e.robot_frame.clone()))
        .unwrap_or_else(|| "base_link".into());
    let frame_id = frame_id
        .or_else(|| extr.as_ref().and_then(|e| e.camera_frame.clone()))
        .unwrap_or_else(|| format!("{id}_optical_frame"));
    let p = CameraProfile {
        id: id.to_string(),
        frame_id,
        robot_frame_id,
        width,
        height,
        depth_scale,
        depth_window_px: base.as_ref().map_or(5, |b| b.depth_window_px),
        description: opts
            .description
            .clone()
            .or_else(|| base.as_ref().and_then(|b| b.description.clone())),
        intrinsics: intrinsics_v,
        distortion,
        extrinsics: extrinsics_v,
        gripper,
        workspace: base.as_ref().and_then(|b| b.workspace),
        roi: base.as_ref().and_then(|b| b.roi),
    };
    p.validate()?;
    Ok((p, notes))
}

/// An intrinsics format to export to (`graspd camera export --format`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    Ros,
    Opencv,
}

impl FromStr for ExportFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "ros" => Ok(Self::Ros),
            "opencv" | "opencv-yaml" => Ok(Self::Opencv),
            _ => Err(Error::invalid(format!(
                "unknown export format {s:?}; known: ros, opencv"
            ))),
        }
    }
}

/// A number that a calibration file holds, refused when not finite.
pub(crate) fn finite(what: &str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Error::invalid(format!(
            "{what} is {v}, not a finite number"
        )))
    }
}
