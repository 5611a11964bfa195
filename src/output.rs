//! The JSON shape of a detection, shared by `graspd detect --format json` and
//! (later) the HTTP API, so integrators parse one schema.

use serde::Serialize;

use crate::geometry::GraspPoseResult;
use crate::model::ModelCard;
use crate::pipeline::{Detection, FrameResult, StageTimings};
use crate::preprocess::PixelTransform;

#[derive(Serialize, Debug)]
pub struct DetectOutput {
    pub model: ModelOutput,
    pub image: ImageOutput,
    /// Best first.
    pub grasps: Vec<GraspOutput>,
    pub timings_us: StageTimings,
}

#[derive(Serialize, Debug)]
pub struct ModelOutput {
    pub id: String,
    #[serde(flatten)]
    pub card: ModelCard,
}

#[derive(Serialize, Debug)]
pub struct ImageOutput {
    pub width: usize,
    pub height: usize,
    /// The region of the original image the network saw.
    pub crop: CropOutput,
    /// Pixels of the network input that were depth holes (filled before inference).
    pub depth_holes: usize,
}

#[derive(Serialize, Debug)]
pub struct CropOutput {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
    /// Original pixels per network pixel.
    pub scale_x: f64,
    pub scale_y: f64,
}

impl CropOutput {
    /// `view` is the network-pixel size of the part of the input that shows
    /// the frame, (width, height).
    pub fn new(t: &PixelTransform, (view_w, view_h): (usize, usize)) -> CropOutput {
        CropOutput {
            x: t.offset_x,
            y: t.offset_y,
            width: t.scale_x * view_w as f64,
            height: t.scale_y * view_h as f64,
            scale_x: t.scale_x,
            scale_y: t.scale_y,
        }
    }
}

#[derive(Serialize, Debug)]
pub struct GraspOutput {
    pub quality: f32,
    /// [x, y] = [column, row] in original image pixels.
    pub center_px: [f32; 2],
    pub angle_rad: f32,
    pub opening_px: f32,
    pub jaw_px: f32,
    pub corners_px: [[f32; 2]; 4],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseOutput>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filtered_reason: Option<String>,
}

#[derive(Serialize, Debug)]
pub struct PoseOutput {
    pub frame: String,
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub yaw_rad: f64,
    pub opening_m: f64,
    pub depth_m: f64,
}

impl GraspOutput {
    pub fn new(d: &Detection) -> GraspOutput {
        let g = &d.image;
        let (pose, filtered_reason) = match &d.pose {
            None => (None, None),
            Some(r) => pose_fields(r),
        };
        GraspOutput {
            quality: g.quality,
            center_px: [g.center_x, g.center_y],
            angle_rad: g.angle_rad,
            opening_px: g.opening_px,
            jaw_px: g.jaw_px,
            corners_px: g.corners(),
            pose,
            filtered_reason,
        }
    }
}

fn pose_fields(r: &GraspPoseResult) -> (Option<PoseOutput>, Option<String>) {
    let pose = r.pose.as_ref().map(|p| PoseOutput {
        frame: p.frame_id.clone(),
        position_m: p.position_m,
        orientation_xyzw: p.orientation_xyzw,
        yaw_rad: p.yaw_rad,
        opening_m: p.opening_m,
        depth_m: p.depth_m,
    });
    (pose, r.filtered_reason.as_ref().map(|f| f.to_string()))
}

impl DetectOutput {
    pub fn new(
        card: &ModelCard,
        id: String,
        width: usize,
        height: usize,
        res: &FrameResult,
    ) -> DetectOutput {
        DetectOutput {
            model: ModelOutput {
                id,
                card: card.clone(),
            },
            image: ImageOutput {
                width,
                height,
                crop: CropOutput::new(
                    &res.pre.transform,
                    (res.pre.valid_width, res.pre.valid_height),
                ),
                depth_holes: res.pre.hole_mask.iter().filter(|&&h| h).count(),
            },
            grasps: res.detections.iter().map(GraspOutput::new).collect(),
            timings_us: res.timings,
        }
    }
}
