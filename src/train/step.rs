//! One optimizer step: forward, the loss terms, backward, Adam. Kept apart from
//! the epoch loop so parity checks against PyTorch (`tools/train_torch.py`) and
//! `graspd bench train` run exactly the step that `graspd train` runs.

use candle_core::{DType, Device, Result as CResult, Tensor};

use super::adam::Adam;
use crate::data::GraspRect;
use crate::error::Result;
use crate::model::GraspNet;

/// A prepared batch: inputs `[n, C, S, S]` planar, the four target maps
/// `[n, S, S]` each, and each frame's ground-truth rectangles (validation).
pub struct Batch {
    pub n: usize,
    pub input: Vec<f32>,
    pub maps: [Vec<f32>; 4],
    pub rects: Vec<Vec<GraspRect>>,
    /// Whether frame `i` has labels; the ground-truth term skips those that do
    /// not (their `maps` are empty targets).
    pub labelled: Vec<bool>,
    /// Each teacher's soft targets and the frames they cover.
    pub teachers: Vec<SoftTargets>,
}

/// One teacher's part of a batch.
#[derive(Clone, Debug, Default)]
pub struct SoftTargets {
    /// The four maps (pos, cos, sin, width), `[n, S, S]` each; zeros on the
    /// frames not covered.
    pub maps: [Vec<f32>; 4],
    /// Weight of this teacher's term against the ground-truth term.
    pub weight: f32,
    /// Whether this teacher's term covers frame `i` (`--distill-on` and the
    /// teacher's own `@I,J`); empty means every frame.
    pub covers: Vec<bool>,
}

impl Batch {
    /// `n` labelled frames with no teachers, inputs and maps still to be filled
    /// in (parity batches and benchmarks: the paper's loss exactly).
    pub fn labelled(n: usize) -> Self {
        Batch {
            n,
            input: Vec::new(),
            maps: Default::default(),
            rects: vec![Vec::new(); n],
            labelled: vec![true; n],
            teachers: Vec::new(),
        }
    }
}

/// What one step's loss was made of.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepLoss {
    /// The ground-truth smooth-L1 term of each map (pos, cos, sin, width).
    pub terms: [f64; 4],
    /// The weighted teacher terms, summed.
    pub teacher: f64,
}

/// Smooth-L1 (Huber, beta 1), mean over all elements, as `F.smooth_l1_loss`.
pub fn smooth_l1(pred: &Tensor, target: &Tensor) -> CResult<Tensor> {
    let a = (pred - target)?.abs()?;
    let q = a.minimum(1f64)?;
    ((q.sqr()? * 0.5)? + (a - &q)?)?.mean_all()
}

/// Smooth-L1 per frame of `[n, 1, S, S]` maps, weighted by `w` (`[n]`) and summed.
fn smooth_l1_weighted(pred: &Tensor, target: &Tensor, w: &Tensor) -> CResult<Tensor> {
    let a = (pred - target)?.abs()?;
    let q = a.minimum(1f64)?;
    let per_frame = ((q.sqr()? * 0.5)? + (a - &q)?)?.flatten_from(1)?.mean(1)?;
    (per_frame * w)?.sum_all()
}

/// Forward, the loss, backward, Adam step; returns what the loss was made of.
///
/// The loss is the four maps' smooth-L1 against the ground truth, a mean over
/// the labelled frames, plus each teacher's weight times the four maps'
/// smooth-L1 against its soft targets, a mean over the frames it covers. When every
/// frame is labelled and there is no teacher this is exactly the paper's loss.
///
/// With `micro < b.n` the batch runs in slices of `micro` frames whose gradients
/// are summed, each weighted by its share of the batch, before the one Adam step:
/// the same mean loss with a fraction of the activation memory (BatchNorm then
/// normalises over each slice instead of the whole batch).
pub fn train_step(
    net: &dyn GraspNet,
    adam: &mut Adam,
    b: &Batch,
    spec: &crate::model::ModelSpec,
    micro: usize,
    device: &Device,
) -> Result<StepLoss> {
    let (channels, size) = (spec.in_channels(), spec.input_size);
    let plane = size * size;
    let micro = micro.clamp(1, b.n);
    let labelled_total = b.labelled.iter().filter(|&&l| l).count();
    let mut acc: Option<candle_core::backprop::GradStore> = None;
    let mut vals = StepLoss::default();
    let scalar = |t: &Tensor| -> Result<f64> { Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?) };
    for lo in (0..b.n).step_by(micro) {
        let n = micro.min(b.n - lo);
        let share = n as f64 / b.n as f64;
        let input = &b.input[lo * channels * plane..(lo + n) * channels * plane];
        let x = Tensor::from_slice(input, (n, channels, size, size), device)?;
        let out = net.forward_t(&x, true)?;
        let preds = [&out.pos, &out.cos, &out.sin, &out.width];
        let slice = |m: &Vec<f32>| {
            Tensor::from_slice(&m[lo * plane..(lo + n) * plane], (n, 1, size, size), device)
        };
        let labelled = &b.labelled[lo..lo + n];
        let k = labelled.iter().filter(|&&l| l).count();
        // This slice's ground-truth terms, already weighted by its share.
        let mut gt = Vec::with_capacity(4);
        if k == n && labelled_total == b.n {
            for (p, t) in preds.iter().zip(&b.maps) {
                let t = smooth_l1(p, &slice(t)?)?;
                gt.push(if n == b.n { t } else { (t * share)? });
            }
        } else if k > 0 {
            let w: Vec<f32> = labelled
                .iter()
                .map(|&l| if l { 1.0 / labelled_total as f32 } else { 0.0 })
                .collect();
            let w = Tensor::from_vec(w, n, device)?;
            for (p, t) in preds.iter().zip(&b.maps) {
                gt.push(smooth_l1_weighted(p, &slice(t)?, &w)?);
            }
        }
        let mut loss: Option<Tensor> = None;
        let mut add = |t: &Tensor| -> Result<()> {
            loss = Some(match loss.take() {
                None => t.clone(),
                Some(l) => (l + t)?,
            });
            Ok(())
        };
        for (v, t) in vals.terms.iter_mut().zip(&gt) {
            add(t)?;
            *v += scalar(t)?;
        }
        for t in &b.teachers {
            let covers = |i: usize| t.covers.get(i).copied().unwrap_or(true);
            let total = (0..b.n).filter(|&i| covers(i)).count();
            let k = (lo..lo + n).filter(|&i| covers(i)).count();
            if k == 0 {
                continue;
            }
            let mask = if k == n && total == b.n {
                None
            } else {
                let w: Vec<f32> = (lo..lo + n)
                    .map(|i| if covers(i) { 1.0 / total as f32 } else { 0.0 })
                    .collect();
                Some(Tensor::from_vec(w, n, device)?)
            };
            for (p, m) in preds.iter().zip(&t.maps) {
                let term = match &mask {
                    None => (smooth_l1(p, &slice(m)?)? * (t.weight as f64 * share))?,
                    Some(w) => (smooth_l1_weighted(p, &slice(m)?, w)? * t.weight as f64)?,
                };
                add(&term)?;
                vals.teacher += scalar(&term)?;
            }
        }
        let Some(loss) = loss else { continue };
        let grads = loss.backward()?;
        acc = Some(match acc {
            None => grads,
            Some(mut a) => {
                adam.accumulate(&mut a, &grads)?;
                a
            }
        });
    }
    if let Some(g) = acc {
        adam.step(&g)?;
    }
    Ok(vals)
}
