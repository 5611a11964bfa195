//! Depthwise conv (groups = channels = outputs, stride 1): direct loops, one
//! task per (image, channel) plane, with its backward pass. candle runs such
//! a conv as one conv per group plus a concatenation.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::conv::{conv_out, ConvParams};
use super::eltwise::contiguous_slice as slice;
use super::ops::bias_grad;

/// One plane: `out[y, x] = b + sum k[a, c] * src[y - top + a*d, x - left + c*d]`.
#[allow(clippy::too_many_arguments)]
fn plane(
    src: &[f32],
    (h, w): (usize, usize),
    k: &[f32],
    (kh, kw): (usize, usize),
    (top, left): (isize, isize),
    d: usize,
    out: &mut [f32],
    (ho, wo): (usize, usize),
    b: f32,
) {
    out.fill(b);
    for y in 0..ho {
        let orow = &mut out[y * wo..][..wo];
        for a in 0..kh {
            let iy = y as isize - top + (a * d) as isize;
            if iy < 0 || iy >= h as isize {
                continue;
            }
            let row = &src[iy as usize * w..][..w];
            for c in 0..kw {
                let kv = k[a * kw + c];
                let shift = (c * d) as isize - left;
                // Output columns x with 0 <= x + shift < w.
                let x0 = (-shift).max(0) as usize;
                let x1 = ((w as isize - shift).max(0) as usize).min(wo);
                if x0 >= x1 {
                    continue;
                }
                let s0 = (x0 as isize + shift) as usize;
                orow[x0..x1]
                    .iter_mut()
                    .zip(&row[s0..s0 + (x1 - x0)])
                    .for_each(|(o, &v)| *o += kv * v);
            }
        }
    }
}

/// `conv2d(x, w, b)` for `w` `[c, 1, kh, kw]`, or None when not depthwise-stride-1.
pub(crate) fn conv2d(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvParams,
) -> Result<Option<Tensor>> {
    let (_, c, _, _) = x.dims4()?;
    let (o, ci, _, _) = w.dims4()?;
    if p.stride != 1 || ci != 1 || o != c {
        return Ok(None);
    }
    let b = match b {
        Some(b) => b.clone(),
        None => Tensor::zeros(c, w.dtype(), w.device())?,
    };
    Ok(Some(x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        DwOp(*p),
    )?))
}

struct DwOp(ConvParams);

impl CustomOp3 for DwOp {
    fn name(&self) -> &'static str {
        "graspd-depthwise"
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
        let (x, k, b) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let (n, c, h, w) = l1.shape().dims4()?;
        let (_, _, kh, kw) = l2.shape().dims4()?;
        let d = self.0.dilation;
        let (ph, pw) = self.0.padding;
        let ho = conv_out(h, kh, 1, ph, d)
            .ok_or_else(|| candle_core::Error::Msg("depthwise: input too small".into()))?;
        let wo = conv_out(w, kw, 1, pw, d)
            .ok_or_else(|| candle_core::Error::Msg("depthwise: input too small".into()))?;
        let mut out = vec![0f32; n * c * ho * wo];
        out.par_chunks_mut(ho * wo).enumerate().for_each(|(i, o)| {
            let ch = i % c;
            plane(
                &x[i * h * w..][..h * w],
                (h, w),
                &k[ch * kh * kw..][..kh * kw],
                (kh, kw),
                (ph as isize, pw as isize),
                d,
                o,
                (ho, wo),
                b[ch],
            );
        });
        Ok((CpuStorage::F32(out), Shape::from((n, c, ho, wo))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = grad.contiguous()?;
        let (_, _, h, wd) = x.dims4()?;
        let gx = g.apply_op2_no_bwd(
            &w.contiguous()?,
            &DwInputGrad {
                p: self.0,
                hw: (h, wd),
            },
        )?;
        let gw = x.contiguous()?.apply_op2_no_bwd(
            &g,
            &DwWeightGrad {
                p: self.0,
                k: (w.dim(2)?, w.dim(3)?),
            },
        )?;
        Ok((Some(gx), Some(gw), Some(bias_grad(&g)?)))
    }
}

/// Input gradient: the depthwise conv of the gradient with the flipped kernel.
struct DwInputGrad {
    p: ConvParams,
    hw: (usize, usize),
}

impl CustomOp2 for DwInputGrad {
    fn name(&self) -> &'static str {
        "graspd-depthwise-grad-input"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (g, k) = (slice(s1, l1)?, slice(s2, l2)?);
        let (n, c, ho, wo) = l1.shape().dims4()?;
        let (_, _, kh, kw) = l2.shape().dims4()?;
        let (h, w) = self.hw;
        let d = self.p.dilation;
        let top = (d * (kh - 1)) as isize - self.p.padding.0 as isize;
        let left = (d * (kw - 1)) as isize - self.p.padding.1 as isize;
        let mut out = vec![0f32; n * c * h * w];
        out.par_chunks_mut(h * w).enumerate().for_each(|(i, o)| {
            let ch = i % c;
            let flipped: Vec<f32> = k[ch * kh * kw..][..kh * kw].iter().rev().copied().collect();
            plane(
                &g[i * ho * wo..][..ho * wo],
                (ho, wo),
                &flipped,
                (kh, kw),
                (top, left),
                d,
                o,
                (h, w),
                0.0,
            );
        });
        Ok((CpuStorage::F32(out), Shape::from((n, c, h, w))))
    }
}

/// Weight gradient `[c, 1, kh, kw]`, arguments `(x, grad)`.
struct DwWeightGrad {
    p: ConvParams,
    k: (usize, usize),
}

impl CustomOp2 for DwWeightGrad {
    fn name(&self) -> &'static str {
        "graspd-depthwise-grad-weight"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, g) = (slice(s1, l1)?, slice(s2, l2)?);
        let (n, c, h, w) = l1.shape().dims4()?;
        let (_, _, ho, wo) = l2.shape().dims4()?;
        let (kh, kw) = self.k;
        let d = self.p.dilation;
        let (ph, pw) = (self.p.padding.0 as isize, self.p.padding.1 as isize);
        let dk: Vec<f32> = (0..c * kh * kw)
            .into_par_iter()
            .map(|t| {
                let (ch, a, bb) = (t / (kh * kw), (t / kw) % kh, t % kw);
                let mut acc = 0f64;
                for ni in 0..n {
                    let xs = &x[(ni * c + ch) * h * w..][..h * w];
                    let gs = &g[(ni * c + ch) * ho * wo..][..ho * wo];
                    for y in 0..ho {
                        let iy = y as isize - ph + (a * d) as isize;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        let shift = (bb * d) as isize - pw;
                        let x0 = (-shift).max(0) as usize;
                        let x1 = ((w as isize - shift).max(0) as usize).min(wo);
                        if x0 >= x1 {
                            continue;
                        }
                        let s0 = (x0 as isize + shift) as usize;
                        let row = &xs[iy as usize * w + s0..][..x1 - x0];
                        let grow = &gs[y * wo + x0..][..x1 - x0];
                        acc += row.iter().zip(grow).map(|(&a, &b)| a * b).sum::<f32>() as f64;
                    }
                }
                acc as f32
            })
            .collect();
        Ok((CpuStorage::F32(dk), Shape::from((c, 1, kh, kw))))
    }
}
