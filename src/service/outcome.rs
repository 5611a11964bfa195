//! What a detect request produces, and its `graspd detect --format json` form.

use std::sync::Arc;

use crate::image_io::Frame;
use crate::model::ModelCard;
use crate::output::{CropOutput, DetectOutput, GraspOutput, ImageOutput, ModelOutput};
use crate::pipeline::{Detection, StageTimings};
use crate::postprocess::PostMaps;
use crate::preprocess::PixelTransform;

/// Microseconds per stage of one request.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Timings {
    pub decode_us: u64,
    pub queue_us: u64,
    pub inference_us: u64,
    pub postprocess_us: u64,
    pub total_us: u64,
}

#[derive(Clone, Debug)]
pub struct DetectOutcome {
    /// Best first.
    pub detections: Vec<Detection>,
    pub camera_id: Option<String>,
    pub request_id: Option<String>,
    pub model_id: String,
    pub image_width: usize,
    pub image_height: usize,
    /// Network pixel -> original pixel.
    pub transform: PixelTransform,
    /// Network-pixel (width, height) of the input's frame part.
    pub network_view: (usize, usize),
    pub depth_holes: usize,
    pub timings: Timings,
    /// Frames in the forward pass this one shared.
    pub batch_size: usize,
    /// The decoded frame, for drawing the grasps on it.
    pub frame: Arc<Frame>,
    /// The network-resolution maps grasps were read from, when the request
    /// asked for them ([`super::DetectInput::want_maps`]).
    pub maps: Option<Arc<PostMaps>>,
}

impl DetectOutcome {
    pub fn grasps(&self) -> Vec<GraspOutput> {
        self.detections.iter().map(GraspOutput::new).collect()
    }

    /// The `graspd detect --format json` document.
    pub fn to_output(&self, card: &ModelCard) -> DetectOutput {
        DetectOutput {
            model: ModelOutput {
                id: self.model_id.clone(),
                card: card.clone(),
            },
            image: ImageOutput {
                width: self.image_width,
                height: self.image_height,
                crop: CropOutput::new(&self.transform, self.network_view),
                depth_holes: self.depth_holes,
            },
            grasps: self.grasps(),
            timings_us: StageTimings {
                preprocess_us: self.timings.decode_us,
                inference_us: self.timings.inference_us,
                postprocess_us: self.timings.postprocess_us,
            },
        }
    }
}
