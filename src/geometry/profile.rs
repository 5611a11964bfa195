//! Camera profiles: intrinsics, distortion, hand-eye extrinsics, gripper and
//! workspace of one camera in one cell, loaded from `config/cameras/*.toml`
//! and (later) PUT as JSON with the same field names.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::camera::{Intrinsics, PinholeCamera};
use super::distortion::Distortion;
use crate::error::{Error, Result};

/// Orthonormality / determinant / last-row tolerance for a rotation matrix.
pub const ROTATION_TOL: f64 = 1e-6;
/// Allowed deviation of a quaternion's norm from 1 before it is normalised:
/// looser than [`ROTATION_TOL`] because `tf_echo` and calibration tools print
/// quaternions with three or four decimals.
pub const QUATERNION_NORM_TOL: f64 = 1e-3;
const MAX_ID_LEN: usize = 64;
const MAX_DEPTH_WINDOW_PX: u32 = 101;

fn default_depth_window_px() -> u32 {
    5
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraProfile {
    /// Profile name, `[A-Za-z0-9_.-]`; also the file stem it is saved under.
    pub id: String,
    /// Camera optical frame (x right, y down, z forward).
    pub frame_id: String,
    /// Frame the grasp poses are expressed in, e.g. `base_link`.
    pub robot_frame_id: String,
    pub width: u32,
    pub height: u32,
    /// Metres per raw unit of 16-bit depth (0.001 for RealSense); 1.0 for depth in metres.
    pub depth_scale: f64,
    /// Side of the square window the centre depth is the median of.
    #[serde(default = "default_depth_window_px")]
    pub depth_window_px: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    pub intrinsics: Intrinsics,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
    /// T_robot_camera: maps camera-frame points into the robot frame.
    pub extrinsics: Extrinsics,
    pub gripper: Gripper,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub workspace: Option<Workspace>,
    /// Where grasps are searched for when a request names this camera and no
    /// ROI: `[x, y, width, height]`, or `"workspace"` (the workspace box
    /// projected into the image), or `"full"` (the whole frame at native
    /// scale). Absent: the server's geometry (centre crop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roi: Option<super::roi::ProfileRoi>,
}

/// Exactly one of `translation` + `rotation_xyzw`, or `matrix` (row-major 4x4,
/// the layout of the reference code's `camera_pose.txt`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrinsics {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_xyzw: Option<[f64; 4]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix: Option<[[f64; 4]; 4]>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gripper {
    pub max_opening_m: f64,
    pub jaw_length_m: f64,
    #[serde(default)]
    pub min_opening_m: f64,
}

/// Axis-aligned box in the robot frame that grasp positions must lie in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Workspace {
    pub fn contains(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

impl Extrinsics {
    /// The validated transform; quaternions are normalised.
    pub fn isometry(&self) -> Result<Isometry3<f64>> {
        let bad = |m: String| Err(Error::Config(format!("extrinsics: {m}")));
        match (self.translation, self.rotation_xyzw, self.matrix) {
            (Some(t), Some(q), None) => {
                if !t.iter().chain(q.iter()).all(|v| v.is_finite()) {
                    return bad("translation and rotation_xyzw must be finite".into());
                }
                let q = Quaternion::new(q[3], q[0], q[1], q[2]);
                let norm = q.norm();
                if (norm - 1.0).abs() > QUATERNION_NORM_TOL {
                    return bad(format!(
                        "rotation_xyzw has norm {norm}, expected 1 within {QUATERNION_NORM_TOL}"
                    ));
                }
                let t = Translation3::new(t[0], t[1], t[2]);
                Ok(Isometry3::from_parts(t, UnitQuaternion::from_quaternion(q)))
            }
            (None, None, Some(m)) => {
                if !m.iter().flatten().all(|v| v.is_finite()) {
                    return bad("matrix must be finite".into());
                }
                let last = m[3];
                let want = [0.0, 0.0, 0.0, 1.0];
                if (0..4).any(|i| (last[i] - want[i]).abs() > ROTATION_TOL) {
                    return bad(format!(
                        "matrix last row is {last:?}, expected [0, 0, 0, 1]"
                    ));
                }
                let r = Matrix3::from_fn(|i, j| m[i][j]);
                let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
                if ortho > ROTATION_TOL {
                    return bad(format!(
                        "matrix rotation is not orthonormal (max |R^T R - I| = {ortho:.3e})"
                    ));
                }
                let det = r.determinant();
                if (det - 1.0).abs() > ROTATION_TOL {
                    return bad(format!(
                        "matrix rotation has determinant {det}, expected +1"
                    ));
                }
                let q = UnitQuaternion::from_matrix(&r);
                let t = Translation3::new(m[0][3], m[1][3], m[2][3]);
                Ok(Isometry3::from_parts(t, q))
            }
            _ => bad("give either `translation` + `rotation_xyzw`, or `matrix`".into()),
        }
    }

    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let t = iso.translation.vector;
        let q = iso.rotation.coords;
        Extrinsics {
            translation: Some([t.x, t.y, t.z]),
            rotation_xyzw: Some([q.x, q.y, q.z, q.w]),
            matrix: None,
        }
    }
}

fn finite_positive(name: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "{name} must be positive and finite, got {v}"
        )))
    }
}

/// A profile id becomes a file name: a portable character set, no leading dot
/// (hidden files, `..`, and the temporary files of [`CameraProfile::save_atomic`]).
pub fn validate_id(id: &str) -> Result<()> {
    let ok_chars = id
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c));
    if id.is_empty() || id.len() > MAX_ID_LEN || !ok_chars || id.starts_with('.') {
        return Err(Error::Config(format!(
            "profile id {id:?} must be 1-{MAX_ID_LEN} characters of [A-Za-z0-9_.-], not starting with '.'"
        )));
    }
    Ok(())
}

impl CameraProfile {
    pub fn from_toml_str(s: &str) -> Result<Self> {
        let p: CameraProfile =
            toml::from_str(s).map_err(|e| Error::Config(format!("camera profile: {e}")))?;
        p.validate()?;
        Ok(p)
    }

    pub fn from_json_str(s: &str) -> Result<Self> {
        let p: CameraProfile =
            serde_json::from_str(s).map_err(|e| Error::Config(format!("camera profile: {e}")))?;
        p.validate()?;
        Ok(p)
    }

    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::Config(format!("camera profile {}: {e}", self.id)))
    }

    pub fn to_json_string(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| Error::Config(format!("camera profile {}: {e}", self.id)))
    }

    /// Reads, parses and validates one profile; errors name the file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml_str(&text)
            .map_err(|e| Error::Config(format!("{}: {}", path.display(), strip_prefix(&e))))
    }

    /// The profile files of `dir`: every `*.toml`, sorted by name. ConfigMap
    /// volumes hold symlinks into a hidden `..data` directory; `is_file`
    /// follows them, and the hidden directories have no `.toml` extension.
    pub fn files_in(dir: impl AsRef<Path>) -> Result<Vec<PathBuf>> {
        let dir = dir.as_ref();
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "toml"))
            .collect();
        paths.sort();
        Ok(paths)
    }

    /// Every `*.toml` in `dir`, sorted by file name; duplicate ids are an error.
    pub fn load_dir(dir: impl AsRef<Path>) -> Result<Vec<Self>> {
        let paths = Self::files_in(dir)?;
        let mut profiles: Vec<(PathBuf, CameraProfile)> = Vec::with_capacity(paths.len());
        for path in paths {
            let p = Self::load(&path)?;
            if let Some((other, _)) = profiles.iter().find(|(_, q)| q.id == p.id) {
                return Err(Error::Config(format!(
                    "duplicate camera profile id {:?} in {} and {}",
                    p.id,
                    other.display(),
                    path.display()
                )));
            }
            profiles.push((path, p));
        }
        Ok(profiles.into_iter().map(|(_, p)| p).collect())
    }

    /// Validates, then writes `dir/<id>.toml` so that a crash leaves either the
    /// old file or the new one: temporary file in the same directory, fsync,
    /// rename over the target, fsync the directory (so the rename itself is
    /// durable). Returns the path written.
    pub fn save_atomic(&self, dir: impl AsRef<Path>) -> Result<PathBuf> {
        use std::io::Write;
        self.validate()?;
        let dir = dir.as_ref();
        let text = self.to_toml_string()?;
        let target = dir.join(format!("{}.toml", self.id));
        // Leading dot and no `.toml` suffix: `load_dir` never picks a leftover
        // up. tempfile's random names keep concurrent saves (threads or
        // processes) apart, and an error or panic removes the file.
        let mut tmp = tempfile::Builder::new()
            .prefix(&format!(".{}.toml.tmp.", self.id))
            .tempfile_in(dir)
            .map_err(|e| Error::io(dir, e))?;
        tmp.write_all(text.as_bytes())
            .and_then(|()| tmp.as_file().sync_all())
            .map_err(|e| Error::io(tmp.path(), e))?;
        tmp.persist(&target)
            .map_err(|e| Error::io(&target, e.error))?;
        sync_dir(dir)?;
        Ok(target)
    }

    pub fn validate(&self) -> Result<()> {
        self.validate_inner().map_err(|e| {
            Error::Config(format!(
                "camera profile {:?}: {}",
                self.id,
                strip_prefix(&e)
            ))
        })
    }

    fn validate_inner(&self) -> Result<()> {
        validate_id(&self.id)?;
        for (name, v) in [
            ("frame_id", &self.frame_id),
            ("robot_frame_id", &self.robot_frame_id),
        ] {
            if v.trim().is_empty() {
                return Err(Error::Config(format!("{name} must not be empty")));
            }
        }
        if self.width == 0 || self.height == 0 {
            return Err(Error::Config(format!(
                "image size {}x{} is empty",
                self.width, self.height
            )));
        }
        let k = &self.intrinsics;
        finite_positive("intrinsics.fx", k.fx)?;
        finite_positive("intrinsics.fy", k.fy)?;
        let inside = |c: f64, n: u32| c.is_finite() && c >= 0.0 && c < f64::from(n);
        if !inside(k.cx, self.width) || !inside(k.cy, self.height) {
            return Err(Error::Config(format!(
                "principal point ({}, {}) is outside the {}x{} image",
                k.cx, k.cy, self.width, self.height
            )));
        }
        if let Some(d) = &self.distortion {
            if !d.coefficients().iter().all(|c| c.is_finite()) {
                return Err(Error::Config(
                    "distortion coefficients must be finite".into(),
                ));
            }
        }
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0 && self.depth_scale <= 1.0) {
            return Err(Error::Config(format!(
                "depth_scale must be in (0, 1] metres per unit, got {}",
                self.depth_scale
            )));
        }
        if self.depth_window_px == 0 || self.depth_window_px > MAX_DEPTH_WINDOW_PX {
            return Err(Error::Config(format!(
                "depth_window_px must be in 1..={MAX_DEPTH_WINDOW_PX}, got {}",
                self.depth_window_px
            )));
        }
        self.extrinsics.isometry()?;
        let g = &self.gripper;
        finite_positive("gripper.max_opening_m", g.max_opening_m)?;
        finite_positive("gripper.jaw_length_m", g.jaw_length_m)?;
        if !(g.min_opening_m.is_finite()
            && g.min_opening_m >= 0.0
            && g.min_opening_m < g.max_opening_m)
        {
            return Err(Error::Config(format!(
                "gripper.min_opening_m must be in [0, max_opening_m), got {}",
                g.min_opening_m
            )));
        }
        if let Some(w) = &self.workspace {
            let ok =
                (0..3).all(|i| w.min[i].is_finite() && w.max[i].is_finite() && w.min[i] < w.max[i]);
            if !ok {
                return Err(Error::Config(format!(
                    "workspace min {:?} must be below max {:?} on every axis",
                    w.min, w.max
                )));
            }
        }
        super::roi::detection_region(self)?;
        Ok(())
    }

    /// T_robot_camera, validated.
    pub fn t_robot_camera(&self) -> Result<Isometry3<f64>> {
        self.extrinsics.isometry()
    }

    pub fn camera(&self) -> PinholeCamera {
        PinholeCamera::new(self.width, self.height, self.intrinsics, self.distortion)
    }

    /// Camera optical centre in the robot frame.
    pub fn camera_position(&self) -> Result<Vector3<f64>> {
        Ok(self.t_robot_camera()?.translation.vector)
    }
}

/// Nested validation errors would otherwise read "invalid configuration: ... invalid configuration: ...".
fn strip_prefix(e: &Error) -> String {
    match e {
        Error::Config(m) => m.clone(),
        other => other.to_string(),
    }
}

#[cfg(unix)]
fn sync_dir(dir: &Path) -> Result<()> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| Error::io(dir, e))
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> Result<()> {
    // Directories cannot be opened for syncing on Windows; rename is the best available there.
    Ok(())
}
