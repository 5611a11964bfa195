//! Extrinsics files, all turned to robot <- camera (the camera's pose in the
//! robot frame): a 4x4 matrix as text, hand-eye YAML, and
//! `static_transform_publisher` arguments.

use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion};

use super::yaml::{self as y, get};
use super::{finite, CameraExtrinsics, ExtrinsicsFormat};
use crate::error::{Error, Result};
use crate::geometry::profile::QUATERNION_NORM_TOL;
use crate::geometry::Extrinsics;

/// Reads an extrinsics file. `robot_frame` and `camera_frame` are the
/// profile's frame names when known: a file that names its frames the other
/// way round is inverted, one that names other frames is refused.
pub fn parse_extrinsics(
    text: &str,
    format: Option<ExtrinsicsFormat>,
    robot_frame: Option<&str>,
    camera_frame: Option<&str>,
) -> Result<CameraExtrinsics> {
    let format = match format {
        Some(f) => f,
        None => detect(text)?,
    };
    let (iso, parent, child) = match format {
        ExtrinsicsFormat::Matrix => (matrix_text(text)?, None, None),
        ExtrinsicsFormat::HandEye => hand_eye(text)?,
        ExtrinsicsFormat::StaticTransform => static_transform(text)?,
    };
    orient(format, iso, parent, child, robot_frame, camera_frame)
}

fn detect(text: &str) -> Result<ExtrinsicsFormat> {
    if text.contains("transformation")
        || (text.contains("transform") && text.contains("translation"))
    {
        return Ok(ExtrinsicsFormat::HandEye);
    }
    if text.contains("static_transform_publisher")
        || text.contains("--frame-id")
        || text.contains("--child-frame-id")
    {
        return Ok(ExtrinsicsFormat::StaticTransform);
    }
    let n = numeric_tokens(text).count();
    // 12: a 3x4 [R|t], which the matrix reader refuses with the fix.
    if n == 16 || n == 12 {
        return Ok(ExtrinsicsFormat::Matrix);
    }
    let words = tokens(text).count();
    if (n == 6 || n == 7) && words <= n + 3 {
        return Ok(ExtrinsicsFormat::StaticTransform);
    }
    Err(Error::invalid(format!(
        "cannot tell the extrinsics format ({n} numbers): expected a 4x4 matrix (16 numbers), \
         hand-eye YAML (transformation: {{x, y, z, qx, qy, qz, qw}}) or static_transform_publisher \
         arguments (x y z yaw pitch roll, or x y z qx qy qz qw); name it with the format option"
    )))
}

fn tokens(text: &str) -> impl Iterator<Item = &str> {
    text.lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .flat_map(|l| l.split(|c: char| c.is_whitespace() || ",;[]()".contains(c)))
        .filter(|t| !t.is_empty())
}

fn numeric_tokens(text: &str) -> impl Iterator<Item = f64> + '_ {
    tokens(text).filter_map(|t| t.parse::<f64>().ok())
}

/// 16 numbers, row-major, separated by whitespace or commas (brackets and `#`
/// comments allowed).
fn matrix_text(text: &str) -> Result<Isometry3<f64>> {
    let mut v = Vec::with_capacity(16);
    for t in tokens(text) {
        let x = t.parse::<f64>().map_err(|_| {
            Error::invalid(format!(
                "4x4 matrix extrinsics: {t:?} is not a number (the file must hold 16 numbers, \
                 row-major)"
            ))
        })?;
        v.push(finite("4x4 matrix extrinsics", x)?);
    }
    if v.len() != 16 {
        let hint = if v.len() == 12 {
            " (a 3x4 [R|t]? add the last row 0 0 0 1)"
        } else {
            ""
        };
        return Err(Error::invalid(format!(
            "4x4 matrix extrinsics: {} numbers, expected 16 (row-major){hint}",
            v.len()
        )));
    }
    let mut m = [[0.0; 4]; 4];
    for (i, x) in v.into_iter().enumerate() {
        m[i / 4][i % 4] = x;
    }
    Extrinsics {
        matrix: Some(m),
        ..Extrinsics::default()
    }
    .isometry()
    .map_err(|e| Error::invalid(format!("4x4 matrix {e}")))
}

/// easy_handeye's saved calibration (`transformation: {x, y, z, qx, qy, qz,
/// qw}` beside `eye_on_hand`, `robot_base_frame`, `tracking_base_frame`) and
/// easy_handeye2's (`parameters: {calibration_type, robot_base_frame,
/// tracking_base_frame}`, `transform: {translation: {x, y, z}, rotation: {x,
/// y, z, w}}`). Eye-to-hand only: the transform is `robot_base_frame` <-
/// `tracking_base_frame`.
fn hand_eye(text: &str) -> Result<(Isometry3<f64>, Option<String>, Option<String>)> {
    const WHAT: &str = "hand-eye extrinsics";
    let doc = y::load(text, WHAT)?;
    let params = get(&doc, "parameters").unwrap_or(&doc);
    let on_hand = get(params, "eye_on_hand").and_then(|v| v.as_bool()) == Some(true)
        || get(params, "calibration_type")
            .and_then(y::string)
            .is_some_and(|t| t == "eye_in_hand");
    if on_hand {
        return Err(Error::invalid(format!(
            "{WHAT}: an eye-in-hand calibration: that camera rides on the robot's hand, so its \
             pose in the robot frame changes with every move; graspd's extrinsics are one fixed \
             robot <- camera transform. Compose the hand-eye result with the hand's pose at \
             capture time and import that (or use an eye-to-hand calibration)"
        )));
    }
    let num = |node: &yaml_rust2::Yaml, k: &str, path: &str| {
        y::number(y::need(node, k, WHAT)?, &format!("{WHAT}: {path}.{k}"))
    };
    let iso = if let Some(t) = get(&doc, "transformation") {
        let n = |k| num(t, k, "transformation");
        from_xyz_quat(
            [n("x")?, n("y")?, n("z")?],
            [n("qx")?, n("qy")?, n("qz")?, n("qw")?],
            WHAT,
        )?
    } else {
        let t = y::need(&doc, "transform", WHAT)?;
        let tr = y::need(t, "translation", WHAT)?;
        let ro = y::need(t, "rotation", WHAT)?;
        let n = |node, k| num(node, k, "transform");
        from_xyz_quat(
            [n(tr, "x")?, n(tr, "y")?, n(tr, "z")?],
            [n(ro, "x")?, n(ro, "y")?, n(ro, "z")?, n(ro, "w")?],
            WHAT,
        )?
    };
    let frame = |k| get(params, k).and_then(y::string);
    Ok((iso, frame("robot_base_frame"), frame("tracking_base_frame")))
}

/// `static_transform_publisher` arguments, with or without the command in
/// front: ROS 1 / old ROS 2 positional `x y z yaw pitch roll frame child
/// [period_ms]` or `x y z qx qy qz qw frame child [period_ms]`, or ROS 2's
/// flags (`--x --y --z --qx --qy --qz --qw --roll --pitch --yaw --frame-id
/// --child-frame-id`). It publishes `frame` <- `child`.
fn static_transform(text: &str) -> Result<(Isometry3<f64>, Option<String>, Option<String>)> {
    const WHAT: &str = "static_transform_publisher extrinsics";
    // A launch file's `args="..."` attribute: its value is the argument line.
    let line = match text.find("args=\"") {
        Some(i) => text[i + 6..].split('"').next().unwrap_or(""),
        None => text,
    };
    let words: Vec<&str> = line
        .split_whitespace()
        .skip_while(|w| !(w.parse::<f64>().is_ok() || w.starts_with("--")))
        .collect();
    if words.iter().any(|w| w.starts_with("--")) {
        return static_flags(&words, WHAT);
    }
    let nums: Vec<f64> = words.iter().map_while(|w| w.parse::<f64>().ok()).collect();
    let names: Vec<String> = words[nums.len()..]
        .iter()
        .take_while(|w| w.parse::<f64>().is_err())
        .map(|w| w.to_string())
        .collect();
    let rest = words.len() - nums.len() - names.len();
    if !(names.is_empty() || names.len() == 2) || rest > 1 {
        return Err(Error::invalid(format!(
            "{WHAT}: expected the numbers, then the parent and child frame names, then at most \
             a period; got {words:?}"
        )));
    }
    for (i, &v) in nums.iter().enumerate() {
        finite(&format!("{WHAT}: argument {i}"), v)?;
    }
    let iso = match nums.len() {
        6 => {
            let (yaw, pitch, roll) = (nums[3], nums[4], nums[5]);
            Isometry3::from_parts(
                Translation3::new(nums[0], nums[1], nums[2]),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            )
        }
        7 => from_xyz_quat(
            [nums[0], nums[1], nums[2]],
            [nums[3], nums[4], nums[5], nums[6]],
            WHAT,
        )?,
        n => {
            return Err(Error::invalid(format!(
                "{WHAT}: {n} numbers; it takes 6 (x y z yaw pitch roll, radians) or 7 (x y z qx \
                 qy qz qw)"
            )))
        }
    };
    let mut names = names.into_iter();
    Ok((iso, names.next(), names.next()))
}

fn static_flags(
    words: &[&str],
    what: &str,
) -> Result<(Isometry3<f64>, Option<String>, Option<String>)> {
    let mut nums = std::collections::BTreeMap::new();
    let (mut parent, mut child) = (None, None);
    let mut it = words.iter();
    while let Some(&flag) = it.next() {
        let value = it
            .next()
            .ok_or_else(|| Error::invalid(format!("{what}: {flag} has no value")))?;
        match flag {
            "--frame-id" => parent = Some(value.to_string()),
            "--child-frame-id" => child = Some(value.to_string()),
            "--x" | "--y" | "--z" | "--qx" | "--qy" | "--qz" | "--qw" | "--roll" | "--pitch"
            | "--yaw" => {
                let v = value.parse::<f64>().map_err(|_| {
                    Error::invalid(format!("{what}: {flag} {value:?} is not a number"))
                })?;
                nums.insert(&flag[2..], finite(&format!("{what}: {flag}"), v)?);
            }
            _ => return Err(Error::invalid(format!("{what}: unknown flag {flag}"))),
        }
    }
    let g = |k: &str, default: f64| nums.get(k).copied().unwrap_or(default);
    let quat = ["qx", "qy", "qz", "qw"]
        .iter()
        .any(|k| nums.contains_key(k));
    let rpy = ["roll", "pitch", "yaw"]
        .iter()
        .any(|k| nums.contains_key(k));
    if quat && rpy {
        return Err(Error::invalid(format!(
            "{what}: both a quaternion (--qx..--qw) and roll/pitch/yaw are given; give one"
        )));
    }
    let t = [g("x", 0.0), g("y", 0.0), g("z", 0.0)];
    let iso = if quat {
        from_xyz_quat(
            t,
            [g("qx", 0.0), g("qy", 0.0), g("qz", 0.0), g("qw", 1.0)],
            what,
        )?
    } else {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(g("roll", 0.0), g("pitch", 0.0), g("yaw", 0.0)),
        )
    };
    Ok((iso, parent, child))
}

fn from_xyz_quat(t: [f64; 3], q: [f64; 4], what: &str) -> Result<Isometry3<f64>> {
    let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
    let norm = quat.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_NORM_TOL {
        return Err(Error::invalid(format!(
            "{what}: the quaternion (qx qy qz qw) {q:?} has norm {norm}, expected 1 within \
             {QUATERNION_NORM_TOL} (is the order qw qx qy qz? graspd reads x y z w)"
        )));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(quat),
    ))
}

/// Decides the direction. Files that name their frames say it; files that
/// do not are read as robot <- camera, as graspd's profile defines.
fn orient(
    format: ExtrinsicsFormat,
    iso: Isometry3<f64>,
    parent: Option<String>,
    child: Option<String>,
    robot_frame: Option<&str>,
    camera_frame: Option<&str>,
) -> Result<CameraExtrinsics> {
    let done = |iso, robot: Option<String>, camera: Option<String>, direction: String| {
        if let Some(c) = &camera {
            check_optical(c)?;
        }
        Ok(CameraExtrinsics {
            format,
            robot_from_camera: iso,
            robot_frame: robot,
            camera_frame: camera,
            direction,
        })
    };
    let (Some(p), Some(c)) = (parent, child) else {
        return done(
            iso,
            None,
            None,
            "no frame names in the file: read as robot <- camera (the camera's pose in the \
             robot frame)"
                .into(),
        );
    };
    let is = |name: &str, want: Option<&str>| want.is_none_or(|w| w == name);
    if is(&p, robot_frame) && is(&c, camera_frame) {
        let d = format!("{p} <- {c}, as given (robot <- camera)");
        return done(iso, Some(p), Some(c), d);
    }
    if (robot_frame.is_some() || camera_frame.is_some())
        && is(&c, robot_frame)
        && is(&p, camera_frame)
    {
        let d = format!("the file gives {p} <- {c} (camera <- robot): inverted to {c} <- {p}");
        return done(iso.inverse(), Some(c), Some(p), d);
    }
    Err(Error::invalid(format!(
        "the extrinsics transform {p} <- {c}, but the profile's frames are robot {:?} and \
         camera {:?}: export the transform between those frames, or set the profile's frame \
         names to match the file",
        robot_frame.unwrap_or("(any)"),
        camera_frame.unwrap_or("(any)")
    )))
}

/// graspd's camera frame is the optical one (x right, y down, z forward);
/// ROS's `*_link` frames are x forward, and a pose from one would be off by
/// a 90-degree rotation.
fn check_optical(camera: &str) -> Result<()> {
    if camera.ends_with("_link") && !camera.contains("optical") {
        return Err(Error::invalid(format!(
            "the extrinsics' camera frame {camera:?} looks like a ROS body frame (x forward), not \
             the optical frame (x right, y down, z forward) that image pixels are in; give the \
             transform to the optical frame (e.g. camera_color_optical_frame: `ros2 run tf2_ros \
             tf2_echo base_link camera_color_optical_frame`)"
        )));
    }
    Ok(())
}

/// Rotation matrix of an isometry, row-major, for the writers.
pub(crate) fn rotation_rows(iso: &Isometry3<f64>) -> Matrix3<f64> {
    *iso.rotation.to_rotation_matrix().matrix()
}
