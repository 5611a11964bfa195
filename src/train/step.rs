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
    /// What the loss is made of beyond the paper's terms: the run's, the
    /// same for every batch.
    pub loss: LossSettings,
}

/// A run's loss settings (`graspd train` flags); the default is the paper's
/// loss: four smooth-L1 map terms of equal weight, every pixel alike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossSettings {
    /// The top-1 term (`--peak-loss`), when the run has one.
    pub peak: Option<PeakLoss>,
    /// How the angle and width terms weigh each pixel.
    pub grasp_terms: GraspTerms,
    /// The factor on the ground-truth width term (`--width-weight`).
    ///
    /// Why: the width target is the opening over the width scale (150 px),
    /// so its errors are small and sit in smooth-L1's quadratic part (the
    /// term was about 1/25 of each angle term in run 44); the Jacquard
    /// failures of run 43 are openings 2-8x too wide on thin objects
    /// (`models/checkpoints/runs-44-46.md`).
    pub width_weight: f32,
}

impl Default for LossSettings {
    fn default() -> Self {
        LossSettings {
            peak: None,
            grasp_terms: GraspTerms::AllPixels,
            width_weight: 1.0,
        }
    }
}

/// How the angle (cos, sin) and width terms of the ground-truth loss weigh
/// each pixel. The pos term always weighs every pixel alike.
///
/// Why: serving reads angle and width only at the pos map's peak, yet the
/// paper's loss is a mean over every pixel, ~97 % of them background whose
/// targets are 0. Runs 28-34 found the default's sin 2θ head pulled to 0
/// (weight norm 0.10 against cos 2θ's 0.67), so it answers 0° or 90°.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum GraspTerms {
    /// Every pixel alike: the paper's loss.
    #[default]
    AllPixels,
    /// Each pixel weighs `1 + W x` its pos target (`--grasp-pixel-weight W`).
    Weighted(f32),
    /// A mean over each labelled frame's grasp pixels (pos target > 0) only;
    /// the background's angle and width are left free
    /// (`--grasp-pixels-only`).
    GraspPixelsOnly,
}

impl std::fmt::Display for GraspTerms {
    /// As run fingerprints have named it (empty for the paper's loss, so
    /// earlier runs still resume).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GraspTerms::AllPixels => Ok(()),
            GraspTerms::Weighted(w) => write!(f, "grasp pixel weight {w}"),
            GraspTerms::GraspPixelsOnly => write!(f, "angle and width on grasp pixels only"),
        }
    }
}

/// The top-1 term: a cross-entropy between the softmax of the predicted pos
/// map over all pixels (at `temperature`) and the ground-truth pos map
/// normalised to sum 1, on the labelled frames that have a grasp.
///
/// Why: the smooth-L1 map loss is a mean over ~50 k pixels, and runs 20-23
/// showed it falling while top-1 success fell; serving takes the arg-max of
/// the pos map, which this term ranks directly (it raises the pos map on the
/// labelled grasps and lowers it wherever the current peak lies elsewhere).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakLoss {
    pub weight: f32,
    pub temperature: f32,
}

impl std::str::FromStr for PeakLoss {
    type Err = String;
    /// `WEIGHT` or `WEIGHT:TEMPERATURE` (default temperature 0.1).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (w, t) = s.split_once(':').unwrap_or((s, "0.1"));
        let num = |v: &str, what: &str| -> std::result::Result<f32, String> {
            match v.trim().parse::<f32>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
                _ => Err(format!(
                    "--peak-loss {s}: the {what} must be a positive number"
                )),
            }
        };
        Ok(PeakLoss {
            weight: num(w, "weight")?,
            temperature: num(t, "temperature")?,
        })
    }
}

impl std::fmt::Display for PeakLoss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "pos-map softmax cross-entropy, weight {}, temperature {}",
            self.weight, self.temperature
        )
    }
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
            loss: LossSettings::default(),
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
    /// The weighted top-1 term, as a KL divergence (the cross-entropy less
    /// the target's entropy, which has no gradient), so 0 is a perfect fit.
    pub peak: f64,
}

/// Element-wise smooth-L1 (Huber, beta 1) of `pred` against `target`.
fn smooth_l1_elements(pred: &Tensor, target: &Tensor) -> CResult<Tensor> {
    let a = (pred - target)?.abs()?;
    let q = a.minimum(1f64)?;
    (q.sqr()? * 0.5)? + (a - &q)?
}

/// Smooth-L1 (Huber, beta 1), mean over all elements, as `F.smooth_l1_loss`.
pub fn smooth_l1(pred: &Tensor, target: &Tensor) -> CResult<Tensor> {
    smooth_l1_elements(pred, target)?.mean_all()
}

/// Smooth-L1 per frame of `[n, 1, S, S]` maps, weighted by `w` (`[n]`) and summed.
fn smooth_l1_weighted(pred: &Tensor, target: &Tensor, w: &Tensor) -> CResult<Tensor> {
    let per_frame = smooth_l1_elements(pred, target)?.flatten_from(1)?.mean(1)?;
    (per_frame * w)?.sum_all()
}

/// [`smooth_l1`] (`w` None) or [`smooth_l1_weighted`] (frame weights `w`)
/// with each pixel's error weighted by `pixels` (`[n, 1, S, S]`), when given.
fn smooth_l1_pixels(
    pred: &Tensor,
    target: &Tensor,
    w: Option<&Tensor>,
    pixels: Option<&Tensor>,
) -> CResult<Tensor> {
    let Some(px) = pixels else {
        return match w {
            None => smooth_l1(pred, target),
            Some(w) => smooth_l1_weighted(pred, target, w),
        };
    };
    let e = (smooth_l1_elements(pred, target)? * px)?;
    match w {
        None => e.mean_all(),
        Some(w) => (e.flatten_from(1)?.mean(1)? * w)?.sum_all(),
    }
}

/// Smooth-L1 of `[n, 1, S, S]` maps over each frame's pixels where `mask`
/// (0 or 1, same shape) is 1: a mean per frame (0 for a frame with none),
/// weighted by `w` (`[n]`) and summed.
fn smooth_l1_masked(pred: &Tensor, target: &Tensor, mask: &Tensor, w: &Tensor) -> CResult<Tensor> {
    let sum = (smooth_l1_elements(pred, target)? * mask)?
        .flatten_from(1)?
        .sum(1)?;
    let count = mask.flatten_from(1)?.sum(1)?.maximum(1f64)?;
    ((sum / count)? * w)?.sum_all()
}

/// The top-1 term of `[n, 1, S, S]` pos maps against the ground-truth pos
/// targets (host planes, `[n, S, S]`), weighted per frame by `w`; frames of
/// weight 0 or with no grasp pixel are left out. Returns the term to add to
/// the loss and the targets' weighted entropy (to report it as a KL).
fn peak_term(
    pred_pos: &Tensor,
    target: &[f32],
    w: &[f32],
    temperature: f32,
    device: &Device,
) -> CResult<Option<(Tensor, f64)>> {
    let n = w.len();
    let plane = target.len() / n.max(1);
    let mut q = vec![0f32; target.len()];
    let mut fw = vec![0f32; n];
    let mut entropy = 0f64;
    for i in 0..n {
        let t = &target[i * plane..(i + 1) * plane];
        let sum: f64 = t.iter().map(|&v| v.max(0.0) as f64).sum();
        if w[i] <= 0.0 || sum <= 0.0 {
            continue;
        }
        fw[i] = w[i];
        let mut h = 0f64;
        for (d, &v) in q[i * plane..(i + 1) * plane].iter_mut().zip(t) {
            let p = v.max(0.0) as f64 / sum;
            *d = p as f32;
            if p > 0.0 {
                h -= p * p.ln();
            }
        }
        entropy += w[i] as f64 * h;
    }
    if fw.iter().all(|&v| v == 0.0) {
        return Ok(None);
    }
    let logits = (pred_pos.flatten_from(1)? / temperature as f64)?;
    let log_p = candle_nn::ops::log_softmax(&logits, 1)?;
    let q = Tensor::from_vec(q, (n, plane), device)?;
    let ce = (q * log_p)?.sum(1)?.neg()?;
    let fw = Tensor::from_vec(fw, n, device)?;
    Ok(Some(((ce * fw)?.sum_all()?, entropy)))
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
        // Each labelled frame's share of the ground-truth mean (the batch's
        // labelled frames, not this slice's): the weighted terms use it.
        let labelled_weights: Vec<f32> = labelled
            .iter()
            .map(|&l| if l { 1.0 / labelled_total as f32 } else { 0.0 })
            .collect();
        // This slice's ground-truth terms, already weighted by its share.
        // The angle and width maps (1..4) may weigh the grasp pixels more.
        let pixels = match b.loss.grasp_terms {
            GraspTerms::Weighted(gw) if gw > 0.0 && k > 0 => {
                Some(((slice(&b.maps[0])? * gw as f64)? + 1.0)?)
            }
            _ => None,
        };
        let px = |m: usize| if m == 0 { None } else { pixels.as_ref() };
        let mut gt = Vec::with_capacity(4);
        if b.loss.grasp_terms == GraspTerms::GraspPixelsOnly && k > 0 {
            let w = Tensor::from_slice(&labelled_weights, n, device)?;
            let mask = slice(&b.maps[0])?.gt(0f64)?.to_dtype(DType::F32)?;
            for (m, (p, t)) in preds.iter().zip(&b.maps).enumerate() {
                gt.push(if m == 0 {
                    smooth_l1_pixels(p, &slice(t)?, Some(&w), None)?
                } else {
                    smooth_l1_masked(p, &slice(t)?, &mask, &w)?
                });
            }
        } else if k == n && labelled_total == b.n {
            for (m, (p, t)) in preds.iter().zip(&b.maps).enumerate() {
                let t = smooth_l1_pixels(p, &slice(t)?, None, px(m))?;
                gt.push(if n == b.n { t } else { (t * share)? });
            }
        } else if k > 0 {
            let w = Tensor::from_slice(&labelled_weights, n, device)?;
            for (m, (p, t)) in preds.iter().zip(&b.maps).enumerate() {
                gt.push(smooth_l1_pixels(p, &slice(t)?, Some(&w), px(m))?);
            }
        }
        if b.loss.width_weight != 1.0 {
            if let Some(w) = gt.get_mut(3) {
                *w = (&*w * b.loss.width_weight as f64)?;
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
        if let (Some(peak), true) = (b.loss.peak, labelled_total > 0) {
            let target = &b.maps[0][lo * plane..(lo + n) * plane];
            let w = &labelled_weights;
            if let Some((ce, entropy)) = peak_term(&out.pos, target, w, peak.temperature, device)? {
                let term = (ce * peak.weight as f64)?;
                vals.peak += scalar(&term)? - peak.weight as f64 * entropy;
                add(&term)?;
            }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn pos(values: &[f32], n: usize, s: usize) -> Tensor {
        Tensor::from_slice(values, (n, 1, s, s), &Device::Cpu).unwrap()
    }

    #[test]
    fn peak_term_is_the_softmax_cross_entropy_against_the_normalised_pos_map() {
        // logits 2, 5, 1, 0 at temperature 0.1; the target splits its mass
        // over pixels 1 and 2, so CE = logsumexp - (5 + 1) / 2, entropy ln 2.
        let p = pos(&[0.2, 0.5, 0.1, 0.0], 1, 2);
        let (ce, h) = peak_term(&p, &[0.0, 1.0, 1.0, 0.0], &[1.0], 0.1, &Device::Cpu)
            .unwrap()
            .unwrap();
        let lse = [2f64, 5.0, 1.0, 0.0]
            .iter()
            .map(|v| v.exp())
            .sum::<f64>()
            .ln();
        let ce = ce.to_scalar::<f32>().unwrap() as f64;
        assert!((ce - (lse - 3.0)).abs() < 1e-5, "{ce} vs {}", lse - 3.0);
        assert!((h - 2f64.ln()).abs() < 1e-9, "{h}");
        assert!(ce - h > 0.0);
    }

    #[test]
    fn peak_term_leaves_out_frames_without_weight_or_grasp_pixels() {
        let one = [0.2, 0.5, 0.1, 0.0];
        let target = [0.0, 1.0, 1.0, 0.0];
        let alone = peak_term(&pos(&one, 1, 2), &target, &[1.0], 0.1, &Device::Cpu)
            .unwrap()
            .unwrap();
        let alone = alone.0.to_scalar::<f32>().unwrap();
        let two: Vec<f32> = one.iter().chain(&[0.9, 0.0, 0.0, 0.0]).copied().collect();
        // Frame 1: weight 0; then weighted but with an empty target.
        for (t1, w1) in [([0.0, 0.0, 0.0, 1.0], 0.0), ([0.0; 4], 1.0)] {
            let t: Vec<f32> = target.iter().chain(&t1).copied().collect();
            let (ce, _) = peak_term(&pos(&two, 2, 2), &t, &[1.0, w1], 0.1, &Device::Cpu)
                .unwrap()
                .unwrap();
            assert!((ce.to_scalar::<f32>().unwrap() - alone).abs() < 1e-6);
        }
        let none = peak_term(&pos(&one, 1, 2), &[0.0; 4], &[1.0], 0.1, &Device::Cpu).unwrap();
        assert!(none.is_none());
    }

    #[test]
    fn peak_term_gradient_raises_the_labelled_pixels_and_lowers_the_wrong_peak() {
        let v = candle_core::Var::from_tensor(&pos(&[0.2, 0.5, 0.1, 0.0], 1, 2)).unwrap();
        let (ce, _) = peak_term(
            v.as_tensor(),
            &[0.0, 1.0, 1.0, 0.0],
            &[1.0],
            0.1,
            &Device::Cpu,
        )
        .unwrap()
        .unwrap();
        let g = ce.backward().unwrap();
        let g: Vec<f32> = g.get(&v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        // Descent goes against the gradient: pixel 2 (labelled, low) up,
        // pixel 0 (unlabelled, above pixel 2) down; the gradient sums to 0.
        assert!(g[2] < 0.0 && g[0] > 0.0, "{g:?}");
        assert!(g.iter().sum::<f32>().abs() < 1e-5, "{g:?}");
    }

    #[test]
    fn peak_loss_parses_weight_and_optional_temperature() {
        let p: PeakLoss = "0.01".parse().unwrap();
        assert_eq!((p.weight, p.temperature), (0.01, 0.1));
        let p: PeakLoss = "0.5:0.05".parse().unwrap();
        assert_eq!((p.weight, p.temperature), (0.5, 0.05));
        for bad in ["", "0", "-1", "x", "1:0", "1:nan"] {
            assert!(bad.parse::<PeakLoss>().is_err(), "{bad}");
        }
    }

    #[test]
    fn grasp_pixels_weigh_one_plus_w_times_the_pos_target() {
        // Errors 0.5, 2, 0.1, 0 on a 2x2 map; grasp pixels 1 and 2.
        let p = pos(&[0.5, 2.0, 0.1, 0.0], 1, 2);
        let t = pos(&[0.0; 4], 1, 2);
        let g = pos(&[0.0, 1.0, 1.0, 0.0], 1, 2);
        let sl1 = [0.125f64, 1.5, 0.005, 0.0];
        let scalar = |x: Tensor| x.to_scalar::<f32>().unwrap() as f64;
        // No pixel weights: the plain mean, with or without frame weights.
        let plain = scalar(smooth_l1_pixels(&p, &t, None, None).unwrap());
        assert!((plain - sl1.iter().sum::<f64>() / 4.0).abs() < 1e-6);
        let w = Tensor::new(&[0.5f32], &Device::Cpu).unwrap();
        let half = scalar(smooth_l1_pixels(&p, &t, Some(&w), None).unwrap());
        assert!((half - plain / 2.0).abs() < 1e-6);
        // Weight 3: pixels 1 and 2 count four times.
        let px = ((g * 3.0).unwrap() + 1.0).unwrap();
        let want = (sl1[0] + 4.0 * sl1[1] + 4.0 * sl1[2] + sl1[3]) / 4.0;
        let got = scalar(smooth_l1_pixels(&p, &t, None, Some(&px)).unwrap());
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        let got = scalar(smooth_l1_pixels(&p, &t, Some(&w), Some(&px)).unwrap());
        assert!((got - want / 2.0).abs() < 1e-6, "{got} vs {}", want / 2.0);
    }

    #[test]
    fn the_grasp_pixel_weight_reweighs_only_the_angle_and_width_terms() {
        use crate::model::{build, Arch, ModelSpec};
        use candle_nn::{VarBuilder, VarMap};
        let mut spec = ModelSpec::preset(Arch::GrConvNet3);
        spec.input_size = 16;
        spec.dropout = 0.0;
        let s = 16usize;
        // The same seeded network and batch, with the weight 0 and 10.
        let step_with = |terms: GraspTerms, width_weight: f32| -> StepLoss {
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
            let net = build(&spec, vb).unwrap();
            crate::train::init::init_varmap(&varmap, &mut crate::rng::Rng::new(5)).unwrap();
            let mut adam = Adam::new(&varmap, Default::default()).unwrap();
            let mut b = Batch::labelled(2);
            b.input = (0..2 * spec.in_channels() * s * s)
                .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
                .collect();
            let grasp: Vec<f32> = (0..2 * s * s).map(|i| (i % 7 == 0) as u8 as f32).collect();
            // Targets far from a fresh network's outputs on the grasp pixels.
            let far: Vec<f32> = grasp.iter().map(|g| 1.0 - 3.0 * g).collect();
            b.maps = [grasp.clone(), far.clone(), far, grasp];
            b.loss.grasp_terms = terms;
            b.loss.width_weight = width_weight;
            train_step(&*net, &mut adam, &b, &spec, 2, &Device::Cpu).unwrap()
        };
        let step = |terms: GraspTerms| step_with(terms, 1.0);
        let (zero, again, ten) = (
            step(GraspTerms::AllPixels),
            step(GraspTerms::Weighted(0.0)),
            step(GraspTerms::Weighted(10.0)),
        );
        assert_eq!(zero, again, "the check needs a deterministic step");
        assert_eq!(ten.terms[0], zero.terms[0], "the pos term is not reweighed");
        for m in 1..4 {
            // One pixel in seven weighs 11: the mean grows, by less than 11x.
            assert!(
                ten.terms[m] > zero.terms[m] && ten.terms[m] < 11.0 * zero.terms[m],
                "map {m}: {} vs {}",
                ten.terms[m],
                zero.terms[m]
            );
        }
        // Grasp pixels only: the same pos term; each other term is the mean
        // over the grasp pixels (37 of 256 in each frame), which the two
        // weighted runs give too: (T(10) - T(0)) / 10 is their error summed
        // over the grasp pixels, divided by all 512.
        // The width weight scales the width term alone (one step: the
        // same network, so every term before the update is the same).
        let wide = step_with(GraspTerms::AllPixels, 10.0);
        assert_eq!(wide.terms[..3], zero.terms[..3]);
        assert!((wide.terms[3] - 10.0 * zero.terms[3]).abs() < 1e-6 * wide.terms[3]);
        let only = step(GraspTerms::GraspPixelsOnly);
        assert_eq!(only.terms[0], zero.terms[0], "the pos term is not masked");
        for m in 1..4 {
            let want = (ten.terms[m] - zero.terms[m]) / 10.0 * 512.0 / 74.0;
            assert!(
                (only.terms[m] - want).abs() < 1e-4 * want,
                "map {m}: {} vs {want}",
                only.terms[m]
            );
        }
    }

    #[test]
    fn the_masked_term_is_a_mean_over_each_frames_grasp_pixels() {
        // Frame 0: errors 0.5, 2, 0.1, 0 with grasp pixels 1 and 2; frame 1:
        // error 3 everywhere and no grasp pixel, so it adds nothing.
        let p = pos(&[0.5, 2.0, 0.1, 0.0, 3.0, 3.0, 3.0, 3.0], 2, 2);
        let t = pos(&[0.0; 8], 2, 2);
        let mask = pos(&[0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 2, 2);
        let w = Tensor::new(&[0.5f32, 0.5], &Device::Cpu).unwrap();
        let got = smooth_l1_masked(&p, &t, &mask, &w)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64;
        let want = 0.5 * (1.5 + 0.005) / 2.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }
}
