//! Dataset evaluation with the reference rectangle metric: detect on every frame
//! of a split, compare the top-k grasps with the ground truth, count successes.
//!
//! The comparison happens in network pixels, as in the reference evaluation
//! (predictions straight from the network maps, GT moved into the network view);
//! see [`protocol`] for where the view is placed and [`metric`] for the match rule.

pub mod agreement;
pub mod metric;
pub mod overlay;
pub mod protocol;

use serde::{Deserialize, Serialize};

pub use metric::{match_grasps, MatchResult};
pub use protocol::{Corners64, Protocol};

use crate::data::{jacquard, Dataset, DatasetFormat, GraspRect, Sample};
use crate::error::Result;
use crate::model::ModelSpec;
use crate::pipeline::Detector;
use crate::postprocess::PixelGrasp;
use crate::preprocess::{preprocess, InputGeometry, Preprocessed};

#[derive(Clone, Debug)]
pub struct EvalConfig {
    pub protocol: Protocol,
    /// Success if any of the first `top_k` grasps matches (the reference: 1).
    pub top_k: usize,
    /// Frames per network forward.
    pub batch: usize,
    /// A camera's view in place of the protocol's (`--camera`: its `roi`, as
    /// `graspd serve` would place it); deploy and full only.
    pub view: Option<InputGeometry>,
    /// The angle smoothing in place of the model's default (`--angle-smoothing`).
    pub angle_smoothing: Option<crate::postprocess::AngleSmoothing>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            protocol: Protocol::Reference,
            top_k: 1,
            batch: 4,
            view: None,
            angle_smoothing: None,
        }
    }
}

/// One image's outcome.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ImageResult {
    pub id: String,
    /// The best grasp in original-image pixels (None: no peak above the threshold).
    pub top_grasp: Option<PixelGrasp>,
    /// The same grasp in network pixels, where it was compared.
    pub top_grasp_network: Option<PixelGrasp>,
    pub best_iou: f64,
    pub angle_error_deg: Option<f64>,
    pub success: bool,
    /// How many GT rectangles the image has.
    pub gt_count: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    pub success: usize,
    pub total: usize,
    pub accuracy: f64,
    /// Samples left out because they have no usable GT rectangle.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    pub model: String,
    pub dataset: String,
    pub protocol: String,
    pub split: String,
    pub top_k: usize,
    pub summary: Summary,
    pub images: Vec<ImageResult>,
}

/// What the per-image callback sees besides the result (for overlays, progress).
pub struct ImageDetail<'a> {
    pub pre: &'a Preprocessed,
    /// GT and predictions in network pixels.
    pub gt: &'a [GraspRect],
    pub preds: &'a [GraspRect],
}

/// The GT corners of sample `i` in original pixels, at the precision the reference
/// keeps them (Cornell: integers; Jacquard: f64 from the grasp lines).
pub fn ground_truth(ds: &Dataset, i: usize, sample: &Sample) -> Result<Vec<Corners64>> {
    let to64 = |r: &GraspRect| r.corners.map(|[x, y]| [x as f64, y as f64]);
    match ds.format {
        DatasetFormat::Cornell => Ok(sample.rects.iter().map(to64).collect()),
        DatasetFormat::Jacquard => Ok(jacquard::read_grasps(&ds.samples[i].grasps)?
            .iter()
            .map(|g| g.corners_f64(1.0))
            .collect()),
    }
}

/// The reference Jacquard depth is `clip(d - mean(d))` on the whole frame, then
/// resized; the preprocessing normalises after the resize. The resize is linear and
/// keeps constants, so shifting by the difference of the two means gives the
/// reference's input (up to float rounding; neither clip bites on real depth).
fn renormalise_full_frame(pre: &mut Preprocessed, sample: &Sample) {
    let (Some(depth), Some(m_net)) = (&sample.frame.depth, pre.depth_mean) else {
        return;
    };
    let valid = depth.data.iter().filter(|v| v.is_finite());
    let (sum, n) = valid.fold((0.0f64, 0usize), |(s, n), &v| (s + v as f64, n + 1));
    if n == 0 {
        return;
    }
    let shift = m_net - (sum / n as f64) as f32;
    let plane = pre.height * pre.width;
    for v in &mut pre.data[..plane] {
        *v += shift;
    }
    pre.depth_mean = Some(m_net - shift);
}

struct Prepared {
    index: usize,
    sample: Sample,
    pre: Preprocessed,
    gt: Vec<GraspRect>,
}

/// The network input of sample `i` as `cfg`'s protocol (or view) places it;
/// `None` for a frame without a usable ground-truth rectangle. Also what
/// `graspd bn-stats` feeds the network, so its statistics are of the views
/// that evaluation and the service make.
pub fn network_input(
    spec: &ModelSpec,
    ds: &Dataset,
    i: usize,
    cfg: &EvalConfig,
) -> Result<Option<Preprocessed>> {
    Ok(prepare(spec, ds, i, cfg)?.map(|p| p.pre))
}

fn prepare(spec: &ModelSpec, ds: &Dataset, i: usize, cfg: &EvalConfig) -> Result<Option<Prepared>> {
    let sample = ds.load(i)?;
    let gt64 = ground_truth(ds, i, &sample)?;
    if gt64.is_empty() {
        return Ok(None);
    }
    let size = spec.input_size;
    let wh = sample.frame.size();
    let geometry = match &cfg.view {
        Some(g) => *g,
        None => cfg
            .protocol
            .geometry(ds.format, &gt64, wh, (size, spec.input_multiple()))?,
    };
    let mut pre = preprocess(&sample.frame, spec.modality, size, &geometry)?;
    if cfg.protocol.normalises_full_frame(ds.format) && spec.modality.uses_depth() {
        renormalise_full_frame(&mut pre, &sample);
    }
    let gt = cfg
        .protocol
        .network_gt(ds.format, &gt64, &pre.transform, wh, size);
    Ok(Some(Prepared {
        index: i,
        sample,
        pre,
        gt,
    }))
}

/// Evaluates `detector` on the samples `indices` of `ds`. `on_image` is called after
/// each image (in order) with its position, result and details.
pub fn evaluate(
    det: &Detector,
    ds: &Dataset,
    indices: &[usize],
    cfg: &EvalConfig,
    mut on_image: impl FnMut(usize, &ImageResult, &ImageDetail<'_>) -> Result<()>,
) -> Result<(Summary, Vec<ImageResult>)> {
    let mut post = det.default_post_config();
    post.top_k = cfg.top_k.max(1);
    post.nms_iou = None;
    post.min_quality = None;
    if let Some(s) = cfg.angle_smoothing {
        post.angle_smoothing = s;
    }
    let mut images = Vec::with_capacity(indices.len());
    let mut skipped = Vec::new();
    for chunk in indices.chunks(cfg.batch.max(1)) {
        let mut batch = Vec::with_capacity(chunk.len());
        for &i in chunk {
            match prepare(det.spec(), ds, i, cfg)? {
                Some(p) => batch.push(p),
                None => skipped.push(ds.samples[i].id.clone()),
            }
        }
        if batch.is_empty() {
            continue;
        }
        let pres: Vec<&Preprocessed> = batch.iter().map(|p| &p.pre).collect();
        let raws = det.forward_batch(&pres)?;
        for (p, raw) in batch.iter().zip(&raws) {
            let (_, grasps) = det.postprocess(raw, &p.pre, &post)?;
            let preds: Vec<GraspRect> = grasps
                .iter()
                .map(|(n, _)| {
                    GraspRect::from_center(
                        n.center_x,
                        n.center_y,
                        n.angle_rad,
                        n.opening_px,
                        n.jaw_px,
                    )
                })
                .collect();
            let m = match_grasps(&preds, &p.gt, cfg.top_k.max(1));
            let result = ImageResult {
                id: ds.samples[p.index].id.clone(),
                top_grasp: grasps.first().map(|g| g.1),
                top_grasp_network: grasps.first().map(|g| g.0),
                best_iou: m.best_iou,
                angle_error_deg: m.angle_error_deg,
                success: m.success,
                gt_count: p.gt.len(),
            };
            let detail = ImageDetail {
                pre: &p.pre,
                gt: &p.gt,
                preds: &preds,
            };
            debug_assert_eq!(p.sample.id, result.id);
            on_image(images.len(), &result, &detail)?;
            images.push(result);
        }
    }
    let success = images.iter().filter(|r| r.success).count();
    let total = images.len();
    let summary = Summary {
        success,
        total,
        accuracy: if total > 0 {
            success as f64 / total as f64
        } else {
            0.0
        },
        skipped,
    };
    Ok((summary, images))
}
