//! The one-way pipeline: decoded frame -> preprocessed tensor -> batched
//! forward -> raw maps -> pixel grasps (original image) -> robot-frame poses.
//!
//! Each stage is a separate method so the service can run decode and
//! pre-processing on a blocking pool, batch `forward` on the model thread, and
//! post-process per frame; `detect` chains them for the CLI.

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};

use crate::error::{Error, Result};
use crate::geometry::{CameraProfile, CameraRig, GraspPoseResult};
use crate::image_io::Frame;
use crate::map::Map2;
use crate::model::{weights, GraspNet, ModelCard, ModelSpec};
use crate::postprocess::{detect_grasps, post_process_maps, PixelGrasp, PostConfig, PostMaps};
use crate::preprocess::{preprocess, to_batch_tensor, InputGeometry, Preprocessed};

/// The raw maps of one frame, out of the tensor world.
#[derive(Clone, Debug)]
pub struct RawMaps {
    pub pos: Map2,
    pub cos: Map2,
    pub sin: Map2,
    pub width: Map2,
}

/// One detected grasp: in the network frame, in the original image, and (with
/// a camera profile) in the robot frame.
#[derive(Clone, Debug)]
pub struct Detection {
    pub network: PixelGrasp,
    pub image: PixelGrasp,
    pub pose: Option<GraspPoseResult>,
}

/// Wall time per stage, microseconds.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTimings {
    pub preprocess_us: u64,
    pub inference_us: u64,
    pub postprocess_us: u64,
}

/// Everything one frame produced.
#[derive(Clone, Debug)]
pub struct FrameResult {
    pub detections: Vec<Detection>,
    pub pre: Preprocessed,
    pub maps: PostMaps,
    pub timings: StageTimings,
}

/// A loaded network plus what is needed to feed and read it.
pub struct Detector {
    spec: ModelSpec,
    card: ModelCard,
    net: Box<dyn GraspNet>,
    device: Device,
}

impl Detector {
    /// Load `weights` as the architecture of `spec` (the file is checked
    /// tensor by tensor against the architecture first).
    pub fn load(
        spec: ModelSpec,
        card: ModelCard,
        weights_path: &Path,
        device: Device,
    ) -> Result<Detector> {
        let source = weights::WeightsSource::File(weights_path.to_path_buf());
        Detector::load_source(spec, card, &source, device)
    }

    /// [`Detector::load`] from a file or the embedded default model.
    pub fn load_source(
        spec: ModelSpec,
        card: ModelCard,
        source: &weights::WeightsSource,
        device: Device,
    ) -> Result<Detector> {
        let net = weights::load_source(&spec, source, &device)?;
        Ok(Detector {
            spec,
            card,
            net,
            device,
        })
    }

    /// Wrap an already built network (tests, training).
    pub fn from_parts(
        spec: ModelSpec,
        card: ModelCard,
        net: Box<dyn GraspNet>,
        device: Device,
    ) -> Detector {
        Detector {
            spec,
            card,
            net,
            device,
        }
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }
    pub fn card(&self) -> &ModelCard {
        &self.card
    }
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Post-processing defaults for this model (its width scale).
    pub fn default_post_config(&self) -> PostConfig {
        PostConfig {
            width_scale: self.spec.width_scale,
            ..PostConfig::default()
        }
    }

    pub fn preprocess(&self, frame: &Frame, geometry: &InputGeometry) -> Result<Preprocessed> {
        preprocess(frame, self.spec.modality, self.spec.input_size, geometry)
    }

    /// Run the network on a batch of preprocessed frames of one tensor shape
    /// (the batcher groups by shape); each frame's maps are cut back to the
    /// part that shows the frame (the full frame's padding goes).
    pub fn forward_batch(&self, items: &[&Preprocessed]) -> Result<Vec<RawMaps>> {
        if items.is_empty() {
            return Ok(Vec::new());
        }
        let x = to_batch_tensor(items, &self.device)?;
        let maps = self.forward_tensor(&x)?;
        Ok(maps
            .into_iter()
            .zip(items)
            .map(|(m, p)| {
                let cut = |m: Map2| m.top_left(p.valid_height, p.valid_width);
                RawMaps {
                    pos: cut(m.pos),
                    cos: cut(m.cos),
                    sin: cut(m.sin),
                    width: cut(m.width),
                }
            })
            .collect())
    }

    /// Run the network on an `[N, C, H, W]` tensor.
    pub fn forward_tensor(&self, x: &Tensor) -> Result<Vec<RawMaps>> {
        let (_, c, _, _) = x.dims4()?;
        if c != self.spec.in_channels() {
            return Err(Error::invalid(format!(
                "input has {c} channels, {} expects {}",
                self.spec.id(),
                self.spec.in_channels()
            )));
        }
        let maps = self.net.forward_t(x, false)?;
        (0..maps.batch_size())
            .map(|i| {
                let f = maps.frame(i)?;
                Ok(RawMaps {
                    pos: Map2::from_tensor(&f.pos)?,
                    cos: Map2::from_tensor(&f.cos)?,
                    sin: Map2::from_tensor(&f.sin)?,
                    width: Map2::from_tensor(&f.width)?,
                })
            })
            .collect()
    }

    /// Raw maps -> grasps in network and original pixels, best first.
    pub fn postprocess(
        &self,
        raw: &RawMaps,
        pre: &Preprocessed,
        cfg: &PostConfig,
    ) -> Result<(PostMaps, Vec<(PixelGrasp, PixelGrasp)>)> {
        let maps = post_process_maps(&raw.pos, &raw.cos, &raw.sin, &raw.width, cfg)?;
        let grasps = detect_grasps(&maps, cfg)?
            .into_iter()
            .map(|g| (g, g.to_original(&pre.transform)))
            .collect();
        Ok((maps, grasps))
    }

    /// The whole chain for one frame.
    pub fn detect(
        &self,
        frame: &Frame,
        geometry: &InputGeometry,
        cfg: &PostConfig,
        camera: Option<&CameraProfile>,
    ) -> Result<FrameResult> {
        let t0 = Instant::now();
        let pre = self.preprocess(frame, geometry)?;
        let t1 = Instant::now();
        let raw = self
            .forward_batch(&[&pre])?
            .pop()
            .expect("one frame in, one out");
        let t2 = Instant::now();
        let (maps, grasps) = self.postprocess(&raw, &pre, cfg)?;
        let detections = attach_poses(grasps, frame, camera)?;
        let t3 = Instant::now();
        let us = |a: Instant, b: Instant| (b - a).as_micros() as u64;
        Ok(FrameResult {
            detections,
            pre,
            maps,
            timings: StageTimings {
                preprocess_us: us(t0, t1),
                inference_us: us(t1, t2),
                postprocess_us: us(t2, t3),
            },
        })
    }
}

/// Robot-frame poses for grasps in original pixels, when a camera is named.
pub fn attach_poses(
    grasps: Vec<(PixelGrasp, PixelGrasp)>,
    frame: &Frame,
    camera: Option<&CameraProfile>,
) -> Result<Vec<Detection>> {
    let Some(cam) = camera else {
        return Ok(grasps
            .into_iter()
            .map(|(network, image)| Detection {
                network,
                image,
                pose: None,
            })
            .collect());
    };
    let depth = frame
        .depth
        .as_ref()
        .ok_or_else(|| Error::invalid("robot-frame poses need a depth image"))?;
    let rig = CameraRig::new(cam)?;
    grasps
        .into_iter()
        .map(|(network, image)| {
            Ok(Detection {
                network,
                image,
                pose: Some(rig.grasp_pose(&image, depth)?),
            })
        })
        .collect()
}
