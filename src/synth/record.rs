//! The files of one scene: Cornell-format colour PNG, float32 depth TIFF and
//! `cpos.txt` rectangles, plus a JSON record of everything the scene was made of.

use std::io::Cursor;

use serde::{Deserialize, Serialize};

use super::grasps::{Dropped, Labelled};
use super::scene::{ObjectKind, Shape};
use super::SynthScene;
use crate::error::{Error, Result};
use crate::geometry::{
    canonical_xyzw, normalize_yaw, top_down_orientation, CameraRig, Distortion, Gripper, Intrinsics,
};

/// Format tag of the JSON record; bump when a field changes meaning.
pub const RECORD_FORMAT: &str = "graspd-synth/1";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    pub format: String,
    pub seed: u64,
    pub index: u64,
    pub stem: String,
    /// Scale of the depth-noise model (0: exact depth).
    pub noise: f64,
    pub camera: CameraRecord,
    pub gripper: Gripper,
    /// Unit vector towards the directional light, robot frame.
    pub light_direction: [f64; 3],
    pub ambient: f64,
    /// The table is the plane z = 0 of the robot frame.
    pub table_rgb: [u8; 3],
    pub objects: Vec<ObjectRecord>,
    pub grasps: Vec<GraspRecord>,
    pub dropped: Dropped,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraRecord {
    pub id: String,
    pub robot_frame_id: String,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
    /// T_robot_camera, row-major 4x4.
    pub t_robot_camera: [[f64; 4]; 4],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectRecord {
    pub id: usize,
    pub kind: ObjectKind,
    /// Cylinders only: axis vertical (else lying on its side, axis along local x).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standing: Option<bool>,
    /// Box: index of the sampled dimension that ended up vertical.
    pub face: u8,
    /// Footprint centre on the table, robot frame.
    pub position_m: [f64; 3],
    pub yaw_rad: f64,
    pub size_m: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_width_m: Option<f64>,
    pub top_m: f64,
    pub colour_rgb: [u8; 3],
    pub parts: Vec<PartRecord>,
}

/// A primitive: `box` (half extents, centred) or `cylinder` (along its local z).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartRecord {
    pub shape: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub half_extents_m: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub half_length_m: Option<f64>,
    pub position_m: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspRecord {
    pub object: usize,
    /// Centre at the object's top surface, robot frame.
    pub center_m: [f64; 3],
    /// Unit closing direction (horizontal).
    pub direction: [f64; 3],
    /// Closing direction about robot Z, in [-pi/2, pi/2).
    pub yaw_rad: f64,
    /// Gripper orientation as `geometry::top_down_orientation(yaw_rad)` gives it.
    pub orientation_xyzw: [f64; 4],
    pub opening_m: f64,
    pub jaw_m: f64,
    pub camera_depth_m: f64,
    /// The `cpos.txt` corners, `[x, y]` = `[column, row]`.
    pub rect_px: [[f64; 2]; 4],
    pub center_px: [f64; 2],
    /// Counter-clockwise in the image, from corner 0 to corner 1.
    pub angle_rad: f64,
    pub length_px: f64,
    pub width_px: f64,
}

fn srgb8(c: [f64; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8)
}

impl GraspRecord {
    fn new(l: &Labelled) -> GraspRecord {
        let g = &l.grasp;
        let yaw = normalize_yaw(g.direction.y.atan2(g.direction.x));
        let c = &l.corners;
        let (dx, dy) = (c[1][0] - c[0][0], c[1][1] - c[0][1]);
        GraspRecord {
            object: g.object,
            center_m: g.center.coords.into(),
            direction: g.direction.into(),
            yaw_rad: yaw,
            orientation_xyzw: canonical_xyzw(&top_down_orientation(yaw)),
            opening_m: g.opening_m,
            jaw_m: g.jaw_m,
            camera_depth_m: l.camera_depth_m,
            rect_px: l.corners,
            center_px: [
                c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            ],
            angle_rad: (-dy).atan2(dx),
            length_px: dx.hypot(dy),
            width_px: (c[2][0] - c[1][0]).hypot(c[2][1] - c[1][1]),
        }
    }
}

impl SceneRecord {
    pub fn new(s: &SynthScene, rig: &CameraRig, noise: f64) -> SceneRecord {
        let m = rig.t_robot_camera.to_homogeneous();
        let t_robot_camera = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
        let objects = s
            .scene
            .objects
            .iter()
            .enumerate()
            .map(|(id, o)| ObjectRecord {
                id,
                kind: o.kind,
                standing: (o.kind == ObjectKind::Cylinder).then_some(o.standing),
                face: o.face,
                position_m: [o.position[0], o.position[1], 0.0],
                yaw_rad: o.yaw,
                size_m: o.size,
                arm_width_m: (o.kind == ObjectKind::LShape).then_some(o.arm_width),
                top_m: o.top(),
                colour_rgb: srgb8(o.albedo),
                parts: o
                    .parts
                    .iter()
                    .map(|p| {
                        let (shape, half, radius, hl) = match p.shape {
                            Shape::Box { half } => ("box", Some(half.into()), None, None),
                            Shape::Cylinder {
                                radius,
                                half_length,
                            } => ("cylinder", None, Some(radius), Some(half_length)),
                        };
                        PartRecord {
                            shape: shape.into(),
                            half_extents_m: half,
                            radius_m: radius,
                            half_length_m: hl,
                            position_m: p.pose.translation.vector.into(),
                            rotation_xyzw: canonical_xyzw(&p.pose.rotation),
                        }
                    })
                    .collect(),
            });
        SceneRecord {
            format: RECORD_FORMAT.into(),
            seed: s.seed,
            index: s.index,
            stem: s.stem.clone(),
            noise,
            camera: CameraRecord {
                id: s.camera_id.clone(),
                robot_frame_id: rig.robot_frame_id.clone(),
                width: rig.camera.width,
                height: rig.camera.height,
                intrinsics: rig.camera.intrinsics,
                distortion: rig.camera.distortion,
                t_robot_camera,
            },
            gripper: rig.gripper,
            light_direction: s.scene.light_dir.into(),
            ambient: s.scene.ambient,
            table_rgb: srgb8(s.scene.table_albedo),
            objects: objects.collect(),
            grasps: s.grasps.iter().map(GraspRecord::new).collect(),
            dropped: s.dropped,
        }
    }
}

/// The encoded files of one scene.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneFiles {
    pub rgb_png: Vec<u8>,
    pub depth_tiff: Vec<u8>,
    pub cpos: String,
    pub json: String,
}

/// Cornell `cpos.txt`: four `x y` lines per rectangle.
pub fn cpos_text(grasps: &[Labelled]) -> String {
    let mut s = String::with_capacity(grasps.len() * 64);
    for g in grasps {
        for p in &g.corners {
            s.push_str(&format!("{:.3} {:.3}\n", p[0], p[1]));
        }
    }
    s
}

pub fn encode_png(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .ok_or_else(|| Error::invalid("RGB buffer does not match the image size"))?;
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| Error::invalid(format!("PNG encoding failed: {e}")))?;
    Ok(out.into_inner())
}

/// Uncompressed single-channel float32 TIFF in metres, as Cornell's depth images.
pub fn encode_depth_tiff(width: usize, height: usize, depth: &[f32]) -> Result<Vec<u8>> {
    use tiff::encoder::{colortype::Gray32Float, TiffEncoder};
    let err = |e: tiff::TiffError| Error::invalid(format!("TIFF encoding failed: {e}"));
    let mut out = Cursor::new(Vec::new());
    TiffEncoder::new(&mut out)
        .map_err(err)?
        .write_image::<Gray32Float>(width as u32, height as u32, depth)
        .map_err(err)?;
    Ok(out.into_inner())
}

pub fn encode(s: &SynthScene, rig: &CameraRig, noise: f64) -> Result<SceneFiles> {
    let r = &s.rendered;
    let record = SceneRecord::new(s, rig, noise);
    let mut json = serde_json::to_string_pretty(&record)
        .map_err(|e| Error::invalid(format!("scene record: {e}")))?;
    json.push('\n');
    Ok(SceneFiles {
        rgb_png: encode_png(r.width, r.height, &r.rgb)?,
        depth_tiff: encode_depth_tiff(r.width, r.height, &r.depth)?,
        cpos: cpos_text(&s.grasps),
        json,
    })
}
