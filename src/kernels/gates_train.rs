//! CFAM's gates for training: the channel pooling under the spatial gate and
//! the gated sum, as ops with backward passes.
//!
//! Composed from candle ops these are about ten nodes over `[n, 48, 224,
//! 224]` tensors (a mean, `amax`'s tie bookkeeping, a concatenation, two
//! broadcast products, a sum), each with an adjoint pass and a gradient
//! accumulation. Here each is one pass forward and two back. The gradients
//! are those of the composed ops: the channel maximum splits its gradient
//! evenly among tied channels, as `amax` (see `model::layers::amax_keepdim`).

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::eltwise::contiguous_slice;
use super::gates::ApplyGates;
use super::reduce;

/// `[mean_c(s), amax_c(s)]` of `s` `[n, c, h, w]`: `[n, 2, h, w]`, with a
/// backward pass.
pub fn channel_mean_max(s: &Tensor) -> Result<Tensor> {
    s.contiguous()?.apply_op1(ChannelMeanMax)
}

struct ChannelMeanMax;

impl CustomOp1 for ChannelMeanMax {
    fn name(&self) -> &'static str {
        "graspd-channel-mean-max"
    }
    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l.shape().dims4()?;
        let x = contiguous_slice(st, l)?;
        let plane = h * w;
        let mut out = vec![0f32; n * 2 * plane];
        // One task per image and output plane half: the mean (first) or the max.
        out.par_chunks_mut(plane.max(1))
            .enumerate()
            .for_each(|(t, dst)| {
                let (img, max) = (t / 2, t % 2 == 1);
                let src = |ci: usize| &x[(img * c + ci) * plane..][..plane];
                if max {
                    dst.copy_from_slice(src(0));
                    for ci in 1..c {
                        for (d, &v) in dst.iter_mut().zip(src(ci)) {
                            *d = d.max(v);
                        }
                    }
                } else {
                    dst.fill(0.0);
                    for ci in 0..c {
                        for (d, &v) in dst.iter_mut().zip(src(ci)) {
                            *d += v;
                        }
                    }
                    let inv = 1.0 / c as f32;
                    dst.iter_mut().for_each(|d| *d *= inv);
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((n, 2, h, w))))
    }
    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let ds = arg.contiguous()?.apply_op3_no_bwd(
            &res.contiguous()?,
            &grad.contiguous()?,
            &ChannelMeanMaxGrad,
        )?;
        Ok(Some(ds))
    }
}

/// `ds = dmean / c + dmax * [s = max] / ties`; arguments `(s, [mean, max], d[mean, max])`.
struct ChannelMeanMaxGrad;

impl CustomOp3 for ChannelMeanMaxGrad {
    fn name(&self) -> &'static str {
        "graspd-channel-mean-max-grad"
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
        let (n, c, h, w) = l1.shape().dims4()?;
        let plane = h * w;
        if l2.shape().dims() != [n, 2, h, w] || l3.shape().dims() != [n, 2, h, w] {
            candle_core::bail!(
                "channel mean/max backward: shapes do not fit {:?}",
                l1.shape()
            )
        }
        let (s, pooled, d) = (
            contiguous_slice(s1, l1)?,
            contiguous_slice(s2, l2)?,
            contiguous_slice(s3, l3)?,
        );
        let max = |img: usize| &pooled[(img * 2 + 1) * plane..][..plane];
        // Tied channels per pixel, then each plane's gradient.
        let mut ties = vec![0f32; n * plane];
        ties.par_chunks_mut(plane.max(1))
            .enumerate()
            .for_each(|(img, dst)| {
                for ci in 0..c {
                    let src = &s[(img * c + ci) * plane..][..plane];
                    for ((t, &v), &m) in dst.iter_mut().zip(src).zip(max(img)) {
                        *t += if v == m { 1.0 } else { 0.0 };
                    }
                }
            });
        let mut ds = vec![0f32; s.len()];
        let inv_c = 1.0 / c as f32;
        ds.par_chunks_mut(plane.max(1))
            .enumerate()
            .for_each(|(p, dst)| {
                let img = p / c;
                let (dmean, dmax) = (
                    &d[img * 2 * plane..][..plane],
                    &d[(img * 2 + 1) * plane..][..plane],
                );
                let (src, m, t) = (
                    &s[p * plane..][..plane],
                    max(img),
                    &ties[img * plane..][..plane],
                );
                for i in 0..plane {
                    let share = if src[i] == m[i] { dmax[i] / t[i] } else { 0.0 };
                    dst[i] = dmean[i] * inv_c + share;
                }
            });
        Ok((CpuStorage::F32(ds), l1.shape().clone()))
    }
}

/// [`super::gates::apply_gates`] with a backward pass: `s * spatial + f *
/// channel`, `spatial` `[n, 1, h, w]`, `channel` `[n, c]`; gradients reach
/// all four (the two gates through the concatenation that packs them).
pub fn apply_gates_train(
    s: &Tensor,
    f: &Tensor,
    spatial: &Tensor,
    channel: &Tensor,
) -> Result<Tensor> {
    let n = spatial.dim(0)?;
    let gates = Tensor::cat(&[&spatial.reshape((n, ()))?, &channel.contiguous()?], 1)?;
    s.contiguous()?
        .apply_op3(&f.contiguous()?, &gates.contiguous()?, ApplyGatesTrain)
}

struct ApplyGatesTrain;

impl CustomOp3 for ApplyGatesTrain {
    fn name(&self) -> &'static str {
        "graspd-apply-gates-train"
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
        ApplyGates.cpu_fwd(s1, l1, s2, l2, s3, l3)
    }
    fn bwd(
        &self,
        s: &Tensor,
        f: &Tensor,
        gates: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dg = grad.contiguous()?;
        // [ds; df] stacked on a new leading axis, then the gates' gradients.
        let both = dg.apply_op2_no_bwd(&gates.contiguous()?, &GatedFeatureGrads)?;
        let (ds, df) = (both.get(0)?, both.get(1)?);
        let dgates = dg.apply_op3_no_bwd(&s.contiguous()?, &f.contiguous()?, &GateGrads)?;
        Ok((Some(ds), Some(df), Some(dgates)))
    }
}

/// `[dg * spatial, dg * channel]`: `[2, n, c, h, w]`; arguments `(dg, gates)`.
struct GatedFeatureGrads;

impl CustomOp2 for GatedFeatureGrads {
    fn name(&self) -> &'static str {
        "graspd-gated-feature-grads"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l1.shape().dims4()?;
        let plane = h * w;
        let (dg, gates) = (contiguous_slice(s1, l1)?, contiguous_slice(s2, l2)?);
        if gates.len() != n * (plane + c) {
            candle_core::bail!(
                "gate backward: gates {:?} do not fit {:?}",
                l2.shape(),
                l1.shape()
            )
        }
        let mut out = vec![0f32; 2 * dg.len()];
        let (ds, df) = out.split_at_mut(dg.len());
        ds.par_chunks_mut(plane.max(1))
            .zip(df.par_chunks_mut(plane.max(1)))
            .enumerate()
            .for_each(|(p, (ds, df))| {
                let row = &gates[(p / c) * (plane + c)..][..plane + c];
                let (sp, ch) = (&row[..plane], row[plane + p % c]);
                let src = &dg[p * plane..][..plane];
                for (((a, b), &g), &v) in ds.iter_mut().zip(df.iter_mut()).zip(src).zip(sp) {
                    *a = g * v;
                    *b = g * ch;
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((2, n, c, h, w))))
    }
}

/// The gates' gradients `[Σ_c dg s | Σ_hw dg f]`: `[n, h*w + c]`; arguments `(dg, s, f)`.
struct GateGrads;

impl CustomOp3 for GateGrads {
    fn name(&self) -> &'static str {
        "graspd-gate-grads"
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
        let (n, c, h, w) = l1.shape().dims4()?;
        let plane = h * w;
        let (dg, s, f) = (
            contiguous_slice(s1, l1)?,
            contiguous_slice(s2, l2)?,
            contiguous_slice(s3, l3)?,
        );
        if s.len() != dg.len() || f.len() != dg.len() {
            candle_core::bail!("gate backward: shapes do not fit {:?}", l1.shape())
        }
        // The channel gate: one dot product per plane.
        let dch: Vec<f32> = (0..n * c)
            .into_par_iter()
            .map(|p| {
                let (g, v) = (&dg[p * plane..][..plane], &f[p * plane..][..plane]);
                reduce::dot(g, v) as f32
            })
            .collect();
        // The spatial gate: a sum over channels at every pixel.
        let mut out = vec![0f32; n * (plane + c)];
        out.par_chunks_mut(plane + c)
            .enumerate()
            .for_each(|(img, row)| {
                let (dsp, dc) = row.split_at_mut(plane);
                for ci in 0..c {
                    let off = (img * c + ci) * plane;
                    let (g, v) = (&dg[off..][..plane], &s[off..][..plane]);
                    for ((d, &gv), &sv) in dsp.iter_mut().zip(g).zip(v) {
                        *d += gv * sv;
                    }
                }
                dc.copy_from_slice(&dch[img * c..][..c]);
            });
        Ok((CpuStorage::F32(out), Shape::from((n, plane + c))))
    }
}
