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
}

/// Smooth-L1 (Huber, beta 1), mean over all elements, as `F.smooth_l1_loss`.
pub fn smooth_l1(pred: &Tensor, target: &Tensor) -> CResult<Tensor> {
    let a = (pred - target)?.abs()?;
    let q = a.minimum(1f64)?;
    ((q.sqr()? * 0.5)? + (a - &q)?)?.mean_all()
}

/// Forward, the four smooth-L1 terms, backward, Adam step; returns the terms.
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
) -> Result<[f64; 4]> {
    let (channels, size) = (spec.in_channels(), spec.input_size);
    let plane = size * size;
    let micro = micro.clamp(1, b.n);
    let mut acc: Option<candle_core::backprop::GradStore> = None;
    let mut vals = [0f64; 4];
    for lo in (0..b.n).step_by(micro) {
        let n = micro.min(b.n - lo);
        let share = n as f64 / b.n as f64;
        let input = &b.input[lo * channels * plane..(lo + n) * channels * plane];
        let x = Tensor::from_slice(input, (n, channels, size, size), device)?;
        let out = net.forward_t(&x, true)?;
        let preds = [&out.pos, &out.cos, &out.sin, &out.width];
        let mut terms = Vec::with_capacity(4);
        for (p, t) in preds.iter().zip(&b.maps) {
            let t =
                Tensor::from_slice(&t[lo * plane..(lo + n) * plane], (n, 1, size, size), device)?;
            terms.push(smooth_l1(p, &t)?);
        }
        let loss = (((&terms[0] + &terms[1])? + &terms[2])? + &terms[3])?;
        let grads = if n == b.n {
            loss.backward()?
        } else {
            (loss * share)?.backward()?
        };
        acc = Some(match acc {
            None => grads,
            Some(mut a) => {
                adam.accumulate(&mut a, &grads)?;
                a
            }
        });
        for (v, t) in vals.iter_mut().zip(&terms) {
            *v += share * t.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        }
    }
    if let Some(g) = acc {
        adam.step(&g)?;
    }
    Ok(vals)
}
