//! candle custom ops over the engine: conv2d and conv_transpose2d with
//! gradients for input, weight and bias, and the weight-gradient op itself.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::buffers::Unfilled;
use super::conv::{
    conv_forward, conv_geom, conv_grad_weight, conv_pack, convt_forward, convt_geom, convt_pack,
    ConvParams, ConvTParams,
};
use super::eltwise::{contiguous_slice as slice, Act};
use super::engine::Packed;
use super::reduce;

fn dims4(l: &Layout) -> Result<(usize, usize, usize, usize)> {
    l.shape().dims4()
}

/// Transposed-conv weights `[cin, cout, kh, kw]` packed for the engine.
pub(crate) fn convt_packed(
    w: &[f32],
    dims: (usize, usize, usize, usize),
    p: &ConvTParams,
) -> Packed {
    let (ci, co, kh, kw) = dims;
    if p.stride == 1 {
        // Stride 1: the conv with the flipped kernel, in/out swapped.
        Packed::new(co, ci, kh, kw, |o, c, a, b| {
            w[((c * co + o) * kh + (kh - 1 - a)) * kw + (kw - 1 - b)]
        })
    } else {
        convt_pack(w, dims, p.stride, p.padding)
    }
}

/// `conv2d(x, w) + b`; arguments `(x [n,c,h,w], w [o,c,kh,kw], b [o])`.
pub(crate) struct ConvOp(pub ConvParams);

impl CustomOp3 for ConvOp {
    fn name(&self) -> &'static str {
        "graspd-conv2d"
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
        let (x, w, b) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let xd = dims4(l1)?;
        let wd = dims4(l2)?;
        if wd.1 != xd.1 || b.len() != wd.0 {
            candle_core::bail!("conv2d: input {xd:?}, weight {wd:?}, bias {}", b.len())
        }
        let g = conv_geom(xd, (wd.2, wd.3), &self.0).ok_or_else(|| {
            candle_core::Error::Msg(format!("conv2d: unsupported {xd:?} {:?}", self.0))
        })?;
        let packed = conv_pack(w, wd, self.0.stride);
        let mut out = Unfilled::new(xd.0 * wd.0 * g.gh * g.gw);
        conv_forward(x, &g, &packed, out.slots(), Some(b), Act::None, None);
        // SAFETY: the conv writes every output element.
        let out = unsafe { out.assume_init() };
        Ok((CpuStorage::F32(out), Shape::from((xd.0, wd.0, g.gh, g.gw))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let p = self.0;
        let g = grad.contiguous()?;
        let (_, _, h, wd) = x.dims4()?;
        let (_, _, kh, kw) = w.dims4()?;
        let (_, _, ho, wo) = g.dims4()?;
        let natural = |o: usize, k: usize, pad: usize| {
            (o - 1) * p.stride + p.dilation * (k - 1) + 1 - 2 * pad
        };
        let tp = ConvTParams {
            stride: p.stride,
            padding: p.padding,
            output_padding: (
                h - natural(ho, kh, p.padding.0),
                wd - natural(wo, kw, p.padding.1),
            ),
            dilation: p.dilation,
        };
        // A network's input (the frame) has no gradient to receive: its
        // adjoint conv would be one of the larger convs of a step.
        let gx = needed(x, || convt_raw(&g, &w.contiguous()?, None, &tp))?;
        let gw = needed(w, || grad_weight_raw(&x.contiguous()?, &g, (kh, kw), &p))?;
        Ok((gx, gw, Some(bias_grad(&g)?)))
    }
}

/// `conv_transpose2d(x, w) + b`; arguments `(x [n,cin,h,w], w [cin,cout,kh,kw], b [cout])`.
pub(crate) struct ConvTOp(pub ConvTParams);

impl CustomOp3 for ConvTOp {
    fn name(&self) -> &'static str {
        "graspd-conv-transpose2d"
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
        let (x, w, b) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let xd = dims4(l1)?;
        let wd = dims4(l2)?;
        if wd.0 != xd.1 || b.len() != wd.1 {
            candle_core::bail!(
                "conv_transpose2d: input {xd:?}, weight {wd:?}, bias {}",
                b.len()
            )
        }
        let plan = convt_geom(xd, (wd.2, wd.3), &self.0).ok_or_else(|| {
            candle_core::Error::Msg(format!("conv_transpose2d: unsupported {xd:?} {:?}", self.0))
        })?;
        let packed = convt_packed(w, wd, &self.0);
        let (ho, wo) = (plan.1.out, plan.2.out);
        let mut out = Unfilled::new(xd.0 * wd.1 * ho * wo);
        convt_forward(
            x,
            plan,
            self.0.stride,
            &packed,
            out.slots(),
            Some(b),
            Act::None,
            None,
        );
        // SAFETY: every output element has exactly one (phase, grid) source.
        let out = unsafe { out.assume_init() };
        Ok((CpuStorage::F32(out), Shape::from((xd.0, wd.1, ho, wo))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let p = self.0;
        let g = grad.contiguous()?;
        let (_, _, h, wd) = x.dims4()?;
        let (_, _, kh, kw) = w.dims4()?;
        let cp = ConvParams {
            stride: p.stride,
            padding: p.padding,
            dilation: p.dilation,
        };
        // The adjoint of a transposed conv is the conv with the same weights;
        // output padding only adds rows that no input pixel reaches.
        let gx = needed(x, || {
            let gx = conv_raw(&g, &w.contiguous()?, None, &cp)?;
            let (_, _, gh, gw) = gx.dims4()?;
            if (gh, gw) == (h, wd) {
                Ok(gx)
            } else {
                gx.narrow(2, 0, h)?.narrow(3, 0, wd)?.contiguous()
            }
        })?;
        // dW[ci, co] pairs input channel ci with gradient channel co: the conv
        // weight gradient with the roles of input and output swapped.
        let gw = needed(w, || grad_weight_raw(&g, &x.contiguous()?, (kh, kw), &cp))?;
        Ok((gx, gw, Some(bias_grad(&g)?)))
    }
}

/// The gradient `grad()` computes for `arg`, unless no gradient flows to
/// `arg` (neither a variable nor computed from one), as for a network's input.
fn needed(arg: &Tensor, grad: impl FnOnce() -> Result<Tensor>) -> Result<Option<Tensor>> {
    if arg.track_op() {
        grad().map(Some)
    } else {
        Ok(None)
    }
}

/// conv2d without autograd (backward passes use it).
pub(crate) fn conv_raw(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvParams,
) -> Result<Tensor> {
    let b = match b {
        Some(b) => b.clone(),
        None => Tensor::zeros(w.dim(0)?, w.dtype(), w.device())?,
    };
    x.apply_op3_no_bwd(w, &b, &ConvOp(*p))
}

/// conv_transpose2d without autograd.
pub(crate) fn convt_raw(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvTParams,
) -> Result<Tensor> {
    let b = match b {
        Some(b) => b.clone(),
        None => Tensor::zeros(w.dim(1)?, w.dtype(), w.device())?,
    };
    x.apply_op3_no_bwd(w, &b, &ConvTOp(*p))
}

/// Weight gradient of conv2d with params `p` and kernel `k`, given its input
/// `x` `[n,c,h,w]` and output gradient `g` `[n,o,ho,wo]`: `[o, c, kh, kw]`.
pub(crate) fn grad_weight_raw(
    x: &Tensor,
    g: &Tensor,
    k: (usize, usize),
    p: &ConvParams,
) -> Result<Tensor> {
    x.apply_op2_no_bwd(g, &GradWeightOp { p: *p, k })
}

struct GradWeightOp {
    p: ConvParams,
    k: (usize, usize),
}

impl CustomOp2 for GradWeightOp {
    fn name(&self) -> &'static str {
        "graspd-conv2d-grad-weight"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, g) = (slice(s1, l1)?, slice(s2, l2)?);
        let xd = dims4(l1)?;
        let gd = dims4(l2)?;
        let mut geom = conv_geom(xd, self.k, &self.p).ok_or_else(|| {
            candle_core::Error::Msg(format!("conv2d grad: unsupported {:?}", self.p))
        })?;
        if gd.0 != xd.0 || gd.2 > geom.gh || gd.3 > geom.gw {
            candle_core::bail!("conv2d grad: input {xd:?}, gradient {gd:?}")
        }
        // A smaller gradient grid (a transposed conv's input) just ignores
        // the input's last rows and columns.
        geom.gh = gd.2;
        geom.gw = gd.3;
        let dims = (gd.1, xd.1, self.k.0, self.k.1);
        let dw = conv_grad_weight(x, &geom, g, dims);
        Ok((CpuStorage::F32(dw), Shape::from(dims)))
    }
}

/// Sum of `g` `[n, c, h, w]` over everything but channels.
pub(crate) fn bias_grad(g: &Tensor) -> Result<Tensor> {
    g.apply_op1_no_bwd(&BiasGrad)
}

struct BiasGrad;

impl CustomOp1 for BiasGrad {
    fn name(&self) -> &'static str {
        "graspd-bias-grad"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = slice(s, l)?;
        let (n, c, h, w) = dims4(l)?;
        let plane = h * w;
        let sums: Vec<f32> = (0..c)
            .into_par_iter()
            .map(|ci| {
                (0..n)
                    .map(|ni| reduce::sum(&g[(ni * c + ci) * plane..][..plane]))
                    .sum::<f64>() as f32
            })
            .collect();
        Ok((CpuStorage::F32(sums), Shape::from(c)))
    }
}
