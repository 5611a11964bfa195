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

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::eltwise::contiguous_slice as slice;

/// Per-channel statistics of one batch: mean and biased variance.
#[derive(Clone, Debug)]
pub struct BatchStats {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    /// Elements per channel (`N H W`), for the unbiased running variance.
    pub count: usize,
}

/// `(y, stats)` of train-mode BatchNorm2d on a CPU f32 `x` `[n, c, h, w]`
/// with `gamma` and `beta` `[c]`; autograd reaches all three.
pub fn batch_norm_train(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
) -> Result<(Tensor, BatchStats)> {
    let stats = Arc::new(Mutex::new(None));
    let op = BatchNormTrain {
        eps,
        stats: stats.clone(),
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

struct BatchNormTrain {
    eps: f64,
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
            let sum: f64 = rows()
                .map(|r| r.iter().map(|&v| v as f64).sum::<f64>())
                .sum();
            let mean = sum / count as f64;
            let sq: f64 = rows()
                .map(|r| r.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>())
                .sum();
            (mean as f32, (sq / count as f64) as f32)
        })
        .unzip();
    BatchStats { mean, var, count }
}

/// `out[plane of channel ci] = a[ci] * p + b[ci] * q + k[ci]` over every plane, in parallel.
fn per_plane_affine(
    out: &mut [f32],
    p: &[f32],
    q: Option<&[f32]>,
    c: usize,
    plane: usize,
    coef: &[(f32, f32, f32)],
) {
    out.par_chunks_mut(plane).enumerate().for_each(|(i, dst)| {
        let (a, b, k) = coef[i % c];
        let src = &p[i * plane..][..plane];
        match q {
            Some(q) => {
                let q = &q[i * plane..][..plane];
                for ((d, &pv), &qv) in dst.iter_mut().zip(src).zip(q) {
                    *d = a * pv + b * qv + k;
                }
            }
            None => {
                for (d, &pv) in dst.iter_mut().zip(src) {
                    *d = a * pv + k;
                }
            }
        }
    });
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
        if n * plane < 2 {
            candle_core::bail!("batch norm: training needs more than one value per channel")
        }
        let stats = channel_stats(x, n, c, plane);
        let coef: Vec<(f32, f32, f32)> = (0..c)
            .map(|ci| {
                let scale = gamma[ci] * inv_std(stats.var[ci], self.eps);
                (scale, 0.0, beta[ci] - stats.mean[ci] * scale)
            })
            .collect();
        let mut y = vec![0f32; x.len()];
        per_plane_affine(&mut y, x, None, c, plane, &coef);
        *self.stats.lock().expect("batch-norm statistics lock") = Some(stats);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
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
        let inv: Vec<f32> = stats.var.iter().map(|&v| inv_std(v, self.eps)).collect();
        // [2, c]: row 0 = Σ dy (dβ), row 1 = Σ dy x̂ (dγ).
        let sums = x.apply_op2_no_bwd(
            &g,
            &GradSums {
                mean: stats.mean.clone(),
                inv_std: inv.clone(),
            },
        )?;
        let s: Vec<Vec<f32>> = sums.to_vec2()?;
        let gamma: Vec<f32> = gamma.to_vec1()?;
        let m = stats.count as f32;
        // dx = a dy + b x + k per channel (the closed form above, expanded).
        let coef: Vec<(f32, f32, f32)> = (0..gamma.len())
            .map(|ci| {
                let a = gamma[ci] * inv[ci];
                let b = -a * inv[ci] * s[1][ci] / m;
                (a, b, -b * stats.mean[ci] - a * s[0][ci] / m)
            })
            .collect();
        let dx = g.apply_op2_no_bwd(&x, &GradInput { coef })?;
        Ok((Some(dx), Some(sums.get(1)?), Some(sums.get(0)?)))
    }
}

/// `[Σ dy, Σ dy (x - μ) / σ]` per channel; arguments `(x, dy)`.
struct GradSums {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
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
                let (mut a, mut b) = (0f64, 0f64);
                for ni in 0..n {
                    let off = (ni * c + ci) * plane;
                    let (xr, gr) = (&x[off..][..plane], &g[off..][..plane]);
                    let (mut ra, mut rb) = (0f64, 0f64);
                    for (&xv, &gv) in xr.iter().zip(gr) {
                        ra += gv as f64;
                        rb += gv as f64 * (xv as f64 - mu);
                    }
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

/// `dx = a dy + b x + k` with per-channel `(a, b, k)`; arguments `(dy, x)`.
struct GradInput {
    coef: Vec<(f32, f32, f32)>,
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
        per_plane_affine(&mut dx, g, Some(x), c, plane, &self.coef);
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}
