//! Train-mode BatchNorm2d as one candle op with a closed-form backward pass.
//!
//! candle-nn's train-mode BatchNorm is a chain of about ten tensor ops (a
//! transposed copy, two means, broadcast sub/div/mul/add, the copy back), and
//! autograd runs the adjoint of each: in a training step of MCFG-Net those
//! single-purpose passes cost about a fifth of the time. Here the forward pass is
//! two passes over `x` (statistics, then the affine output) and the backward
//! pass two passes over `x` and `dy` (the two channel sums, then `dx`):
//!
//! `x̂ = (x - μ) / σ`, `y = γ x̂ + β`;
//! `dβ = Σ dy`, `dγ = Σ dy x̂`, `dx = γ/σ (dy - dβ/M - x̂ dγ/M)` with `M = N H W`,
//! `σ = sqrt(var + eps)` and `var` the biased batch variance (as PyTorch).
//!
//! Frozen ([`batch_norm_frozen`], `graspd train --freeze-batchnorm`): μ and σ
//! are the running statistics, constants, so `dx = γ/σ dy` and the two sums
//! give dβ and dγ as before; no statistics pass.
//!
//! The activation that follows (ReLU, GELU) can run inside the same op: the
//! forward writes `act(y)` and the backward takes `dy = d(act(y)) act'(y)`,
//! recomputing `y` from `x` in the passes it makes anyway. Unfused, the
//! activation is one more autograd node: a pass forward, a pass back, and
//! candle's gradient bookkeeping (a zeroed tensor and an add per node).

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::eltwise::{contiguous_slice as slice, gelu1, Act};
use super::reduce::{self, act_grad};

/// Per-channel statistics of one batch: mean and biased variance.
#[derive(Clone, Debug)]
pub struct BatchStats {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    /// Elements per channel (`N H W`), for the unbiased running variance.
    pub count: usize,
}

/// `(act(y), stats)` of train-mode BatchNorm2d `y` on a CPU f32 `x`
/// `[n, c, h, w]` with `gamma` and `beta` `[c]`; autograd reaches all three.
pub fn batch_norm_train(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
    act: Act,
) -> Result<(Tensor, BatchStats)> {
    let stats = Arc::new(Mutex::new(None));
    let op = BatchNormTrain {
        eps,
        act,
        stats: stats.clone(),
        frozen: false,
    };
    let y = x
        .contiguous()?
        .apply_op3(&gamma.contiguous()?, &beta.contiguous()?, op)?;
    let saved = stats
        .lock()
        .expect("batch-norm statistics lock")
        .clone()
        .ok_or_else(|| candle_core::Error::Msg("batch norm: no statistics".into()))?;
    Ok((y, saved))
}

/// `act(γ (x - mean) / sqrt(var + eps) + β)` on a CPU f32 `x` `[n, c, h,
/// w]` with constant statistics `mean` and `var` `[c]` (eval mode's map, or
/// train mode with frozen statistics); autograd reaches `x`, `gamma`, `beta`.
pub fn batch_norm_frozen(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    mean: Vec<f32>,
    var: Vec<f32>,
    eps: f64,
    act: Act,
) -> Result<Tensor> {
    let stats = BatchStats {
        mean,
        var,
        count: 0,
    };
    let op = BatchNormTrain {
        eps,
        act,
        stats: Arc::new(Mutex::new(Some(stats))),
        frozen: true,
    };
    x.contiguous()?
        .apply_op3(&gamma.contiguous()?, &beta.contiguous()?, op)
}

struct BatchNormTrain {
    eps: f64,
    /// The statistics are given (in `stats`) and constant: no statistics
    /// pass, and the backward has no terms through μ and σ.
    frozen: bool,
    /// Applied to the normalised output (see the module text).
    act: Act,
    /// Written by the forward pass, read by the backward pass and the caller.
    stats: Arc<Mutex<Option<BatchStats>>>,
}

/// `(n, c, plane)` of a contiguous `[n, c, h, w]` layout.
fn planes(l: &Layout) -> Result<(usize, usize, usize)> {
    let (n, c, h, w) = l.shape().dims4()?;
    Ok((n, c, h * w))
}

/// Mean and biased variance of every channel, in f64 (two passes, so no
/// cancellation from a sum of squares).
fn channel_stats(x: &[f32], n: usize, c: usize, plane: usize) -> BatchStats {
    let count = n * plane;
    let (mean, var): (Vec<f32>, Vec<f32>) = (0..c)
        .into_par_iter()
        .map(|ci| {
            let rows = || (0..n).map(move |ni| &x[(ni * c + ci) * plane..][..plane]);
            let sum: f64 = rows().map(reduce::sum).sum();
            let mean = sum / count as f64;
            let sq: f64 = rows().map(|r| reduce::sum_sq_dev(r, mean)).sum();
            (mean as f32, (sq / count as f64) as f32)
        })
        .unzip();
    BatchStats { mean, var, count }
}

multiversion! {
    /// `dst = act(a x + k)`: the forward's output pass over one plane.
    fn affine_act(dst: &mut [f32], x: &[f32], a: f32, k: f32, act: Act) {
        let it = dst.iter_mut().zip(x);
        match act {
            Act::None => it.for_each(|(d, &v)| *d = a * v + k),
            Act::Relu => it.for_each(|(d, &v)| *d = (a * v + k).max(0.0)),
            Act::Gelu => it.for_each(|(d, &v)| *d = gelu1(a * v + k)),
        }
    }
}

/// `dx = a dy act'(scale x + shift) + b x + k` over one plane, one activation.
#[inline(always)]
fn grad_input_with(dst: &mut [f32], g: &[f32], x: &[f32], coef: &Coef, act: Act) {
    let Coef {
        a,
        b,
        k,
        scale,
        shift,
    } = *coef;
    for ((d, &gv), &xv) in dst.iter_mut().zip(g).zip(x) {
        *d = a * (gv * act_grad(act, scale * xv + shift)) + b * xv + k;
    }
}

multiversion! {
    /// [`grad_input_with`], the activation matched once per plane.
    fn grad_input_plane(dst: &mut [f32], g: &[f32], x: &[f32], coef: &Coef, act: Act) {
        match act {
            Act::None => grad_input_with(dst, g, x, coef, Act::None),
            Act::Relu => grad_input_with(dst, g, x, coef, Act::Relu),
            Act::Gelu => grad_input_with(dst, g, x, coef, Act::Gelu),
        }
    }
}

/// Per-channel terms of the backward pass: `dx = a d + b x + k` with
/// `d = dy act'(scale x + shift)`.
#[derive(Clone, Copy, Debug)]
struct Coef {
    a: f32,
    b: f32,
    k: f32,
    /// The forward's affine (`y = scale x + shift`), to recompute `act'(y)`.
    scale: f32,
    shift: f32,
}

/// The forward's affine `y = scale x + shift` per channel.
fn forward_affine(gamma: &[f32], beta: &[f32], stats: &BatchStats, eps: f64) -> Vec<(f32, f32)> {
    (0..gamma.len())
        .map(|ci| {
            let scale = gamma[ci] * inv_std(stats.var[ci], eps);
            (scale, beta[ci] - stats.mean[ci] * scale)
        })
        .collect()
}

fn inv_std(var: f32, eps: f64) -> f32 {
    (1.0 / (var as f64 + eps).sqrt()) as f32
}

impl CustomOp3 for BatchNormTrain {
    fn name(&self) -> &'static str {
        "graspd-batch-norm-train"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, gamma, beta) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let (n, c, plane) = planes(l1)?;
        if gamma.len() != c || beta.len() != c {
            candle_core::bail!(
                "batch norm: {c} channels, gamma {}, beta {}",
                gamma.len(),
                beta.len()
            )
        }
        let stats = if self.frozen {
            let given = self.stats.lock().expect("batch-norm statistics lock");
            let given = given
                .clone()
                .ok_or_else(|| candle_core::Error::Msg("batch norm: no statistics".into()))?;
            if given.mean.len() != c || given.var.len() != c {
                candle_core::bail!(
                    "batch norm: {c} channels, statistics of {}",
                    given.mean.len()
                )
            }
            given
        } else {
            if n * plane < 2 {
                candle_core::bail!("batch norm: training needs more than one value per channel")
            }
            channel_stats(x, n, c, plane)
        };
        let affine = forward_affine(gamma, beta, &stats, self.eps);
        let mut y = vec![0f32; x.len()];
        let act = self.act;
        y.par_chunks_mut(plane).enumerate().for_each(|(i, dst)| {
            let (a, k) = affine[i % c];
            affine_act(dst, &x[i * plane..][..plane], a, k, act);
        });
        *self.stats.lock().expect("batch-norm statistics lock") = Some(stats);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let stats = self
            .stats
            .lock()
            .expect("batch-norm statistics lock")
            .clone()
            .ok_or_else(|| candle_core::Error::Msg("batch norm: backward before forward".into()))?;
        let g = grad.contiguous()?;
        let x = x.contiguous()?;
        let gamma: Vec<f32> = gamma.to_vec1()?;
        let affine = forward_affine(&gamma, &beta.to_vec1()?, &stats, self.eps);
        let inv: Vec<f32> = stats.var.iter().map(|&v| inv_std(v, self.eps)).collect();
        // [2, c]: row 0 = Σ d (dβ), row 1 = Σ d x̂ (dγ), d = dy act'(y).
        let sums = x.apply_op2_no_bwd(
            &g,
            &GradSums {
                mean: stats.mean.clone(),
                inv_std: inv.clone(),
                affine: affine.clone(),
                act: self.act,
            },
        )?;
        let s: Vec<Vec<f32>> = sums.to_vec2()?;
        let m = stats.count as f32;
        // dx = a d + b x + k per channel (the closed form above, expanded).
        let coef: Vec<Coef> = (0..gamma.len())
            .map(|ci| {
                let a = gamma[ci] * inv[ci];
                let (scale, shift) = affine[ci];
                if self.frozen {
                    return Coef {
                        a,
                        b: 0.0,
                        k: 0.0,
                        scale,
                        shift,
                    };
                }
                let b = -a * inv[ci] * s[1][ci] / m;
                Coef {
                    a,
                    b,
                    k: -b * stats.mean[ci] - a * s[0][ci] / m,
                    scale,
                    shift,
                }
            })
            .collect();
        let dx = g.apply_op2_no_bwd(
            &x,
            &GradInput {
                coef,
                act: self.act,
            },
        )?;
        Ok((Some(dx), Some(sums.get(1)?), Some(sums.get(0)?)))
    }
}

/// `[Σ d, Σ d (x - μ) / σ]` per channel with `d = dy act'(y)`; arguments `(x, dy)`.
struct GradSums {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    /// The forward's `(scale, shift)`, to recompute `y`.
    affine: Vec<(f32, f32)>,
    act: Act,
}

impl CustomOp2 for GradSums {
    fn name(&self) -> &'static str {
        "graspd-batch-norm-grad-sums"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, g) = (slice(s1, l1)?, slice(s2, l2)?);
        let (n, c, plane) = planes(l1)?;
        if g.len() != x.len() {
            candle_core::bail!("batch norm backward: shape mismatch")
        }
        let (sum_g, sum_gx): (Vec<f32>, Vec<f32>) = (0..c)
            .into_par_iter()
            .map(|ci| {
                let (mu, is) = (self.mean[ci] as f64, self.inv_std[ci] as f64);
                let (scale, shift) = self.affine[ci];
                let (mut a, mut b) = (0f64, 0f64);
                for ni in 0..n {
                    let off = (ni * c + ci) * plane;
                    let (xr, gr) = (&x[off..][..plane], &g[off..][..plane]);
                    let (ra, rb) = reduce::grad_sums(gr, xr, mu, self.act, scale, shift);
                    a += ra;
                    b += rb;
                }
                (a as f32, (b * is) as f32)
            })
            .unzip();
        let mut out = sum_g;
        out.extend(sum_gx);
        Ok((CpuStorage::F32(out), Shape::from((2, c))))
    }
}

/// `dx = a dy act'(y) + b x + k` per channel; arguments `(dy, x)`.
struct GradInput {
    coef: Vec<Coef>,
    act: Act,
}

impl CustomOp2 for GradInput {
    fn name(&self) -> &'static str {
        "graspd-batch-norm-grad-input"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (g, x) = (slice(s1, l1)?, slice(s2, l2)?);
        let (_, c, plane) = planes(l1)?;
        if g.len() != x.len() || self.coef.len() != c {
            candle_core::bail!("batch norm backward: shape mismatch")
        }
        let mut dx = vec![0f32; g.len()];
        dx.par_chunks_mut(plane).enumerate().for_each(|(i, dst)| {
            let (g, x) = (&g[i * plane..][..plane], &x[i * plane..][..plane]);
            grad_input_plane(dst, g, x, &self.coef[i % c], self.act);
        });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}
