//! Fast CPU convolutions as candle custom ops.
//!
//! Everything runs on one stride-1 engine ([`engine`]): one GEMM per kernel
//! tap over a zero-padded input, band by band, with the output pass (bias,
//! activation, residual) fused. Strided convs go through space-to-depth and
//! strided transposed convs through the sub-pixel decomposition ([`conv`]).
//! Backward passes reuse the same engine (grad input = the adjoint conv,
//! grad weight = per-tap GEMMs of the gradient against the shifted input).
//! Training also gets train-mode BatchNorm, with the activation after it, as
//! one op ([`batch_norm_train`]; with frozen statistics [`batch_norm_frozen`])
//! instead of candle-nn's chain of broadcast ops and their adjoints, and max
//! pooling with a backward pass ([`max_pool_train`]).
//!
//! The kernels serve only CPU f32 tensors; anything else (a CUDA device,
//! other dtypes, shapes the engine does not plan) takes candle's stock ops.
//! All parallel work runs on the rayon global pool.

#[macro_use]
mod multiversion;

mod batch_norm;
mod buffers;
mod cat;
pub mod conv;
mod depthwise;
pub mod eltwise;
mod engine;
pub mod gates;
mod gates_train;
mod grad_weight_rows;
mod micro;
mod ops;
mod pool;
mod reduce;
pub mod resize;
mod strided;
mod winograd;

use std::sync::{Arc, OnceLock};

use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor, D};

pub use batch_norm::{batch_norm_frozen, batch_norm_train, BatchStats};
use buffers::Unfilled;
pub use cat::cat_channels;
pub use conv::{ConvParams, ConvTParams};
pub use eltwise::Act;
use engine::Packed;
pub use gates_train::{apply_gates_train, channel_mean_max};
pub use pool::max_pool_train;
pub(crate) use resize::resize_bilinear;

/// Threads the kernels use: the rayon global pool's size.
pub fn num_threads() -> usize {
    rayon::current_num_threads()
}

/// Whether the fast kernels serve these tensors (CPU, f32). `GRASPD_KERNELS=stock`
/// in the environment turns them off (candle's own ops everywhere), for comparisons.
pub fn serves(ts: &[&Tensor]) -> bool {
    static STOCK: OnceLock<bool> = OnceLock::new();
    let stock = *STOCK.get_or_init(|| std::env::var("GRASPD_KERNELS").is_ok_and(|v| v == "stock"));
    !stock
        && ts
            .iter()
            .all(|t| t.device().is_cpu() && t.dtype() == DType::F32)
}

fn contiguous(t: &Tensor) -> Result<Tensor> {
    t.contiguous()
}

/// `conv2d(x, w) + b` with PyTorch semantics and per-axis padding; autograd
/// reaches `x`, `w` and `b`. `w` is `[o, c / groups, kh, kw]`.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvParams,
    groups: usize,
) -> Result<Tensor> {
    let (_, c, _, _) = x.dims4()?;
    let (o, _, kh, kw) = w.dims4()?;
    let fast = serves(&[x, w]) && b.is_none_or(|b| serves(&[b]));
    if fast && groups == 1 && conv::conv_geom(x.dims4()?, (kh, kw), p).is_some() {
        let b = match b {
            Some(b) => b.clone(),
            None => Tensor::zeros(o, DType::F32, x.device())?,
        };
        return contiguous(x)?.apply_op3(&contiguous(w)?, &contiguous(&b)?, ops::ConvOp(*p));
    }
    if fast && groups == c && o == c && p.stride == 1 {
        if let Some(y) = depthwise::conv2d(x, w, b, p)? {
            return Ok(y);
        }
    }
    stock_conv2d(x, w, b, p, groups)
}

/// candle's own conv2d (explicit padding where the axes differ).
pub fn stock_conv2d(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvParams,
    groups: usize,
) -> Result<Tensor> {
    let (ph, pw) = p.padding;
    let (x_in, pad) = if ph == pw {
        (x.clone(), ph)
    } else {
        (
            x.pad_with_zeros(D::Minus2, ph, ph)?
                .pad_with_zeros(D::Minus1, pw, pw)?,
            0,
        )
    };
    let y = x_in.conv2d(w, pad, p.stride, p.dilation, groups)?;
    match b {
        Some(b) => y.broadcast_add(&b.reshape((1, b.elem_count(), 1, 1))?),
        None => Ok(y),
    }
}

/// `conv_transpose2d(x, w) + b`, PyTorch semantics; `w` is `[cin, cout, kh, kw]`.
pub fn conv_transpose2d(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvTParams,
) -> Result<Tensor> {
    let (_, _, kh, kw) = w.dims4()?;
    let fast = serves(&[x, w]) && b.is_none_or(|b| serves(&[b]));
    if fast && conv::convt_geom(x.dims4()?, (kh, kw), p).is_some() {
        let b = match b {
            Some(b) => b.clone(),
            None => Tensor::zeros(w.dim(1)?, DType::F32, x.device())?,
        };
        return contiguous(x)?.apply_op3(&contiguous(w)?, &contiguous(&b)?, ops::ConvTOp(*p));
    }
    stock_conv_transpose2d(x, w, b, p)
}

/// candle's own conv_transpose2d (one padding value for both axes).
pub fn stock_conv_transpose2d(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    p: &ConvTParams,
) -> Result<Tensor> {
    if p.padding.0 != p.padding.1 || p.output_padding.0 != p.output_padding.1 {
        candle_core::bail!("conv_transpose2d: per-axis padding needs the CPU f32 kernels")
    }
    let y = x.conv_transpose2d(w, p.padding.0, p.output_padding.0, p.stride, p.dilation)?;
    match b {
        Some(b) => y.broadcast_add(&b.reshape((1, b.elem_count(), 1, 1))?),
        None => Ok(y),
    }
}

/// GELU (tanh approximation), multithreaded on CPU f32, with a backward pass.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if serves(&[x]) {
        contiguous(x)?.apply_op1(eltwise::GeluOp)
    } else {
        x.gelu()
    }
}

/// Inference form of a conv or transposed conv with BatchNorm folded in:
/// weights packed once for the engine.
pub struct Prepared {
    kind: Kind,
    cout: usize,
    k: (usize, usize),
    packed: Packed,
    bias: Vec<f32>,
    /// The Winograd form, for the stride-1 3x3 and 9x9 layers it pays on.
    wino: Option<winograd::Winograd>,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Conv(ConvParams),
    ConvT(ConvTParams),
}

impl std::fmt::Debug for Prepared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let wino = if self.wino.is_some() {
            ", winograd"
        } else {
            ""
        };
        write!(
            f,
            "Prepared({:?}, cout {}, k {:?}{wino})",
            self.kind, self.cout, self.k
        )
    }
}

/// Per-output-channel affine `y * scale + shift` (a folded BatchNorm).
pub struct Affine {
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
}

impl Affine {
    /// Eval-mode BatchNorm: `scale = gamma / sqrt(var + eps)`, `shift = beta - mean * scale`.
    pub fn from_bn(bn: &candle_nn::BatchNorm) -> Result<Affine> {
        let mean: Vec<f32> = bn.running_mean().to_dtype(DType::F32)?.to_vec1()?;
        let var: Vec<f32> = bn.running_var().to_dtype(DType::F32)?.to_vec1()?;
        let (gamma, beta) = match bn.weight_and_bias() {
            Some((g, b)) => (
                g.to_dtype(DType::F32)?.to_vec1()?,
                b.to_dtype(DType::F32)?.to_vec1()?,
            ),
            None => (vec![1f32; mean.len()], vec![0f32; mean.len()]),
        };
        let eps = bn.eps();
        let scale: Vec<f32> = gamma
            .iter()
            .zip(&var)
            .map(|(&g, &v)| (g as f64 / (v as f64 + eps).sqrt()) as f32)
            .collect();
        let shift = beta
            .iter()
            .zip(&mean)
            .zip(&scale)
            .map(|((&b, &m), &s)| b - m * s)
            .collect();
        Ok(Affine { scale, shift })
    }
}

/// Weights, their `[a, b, kh, kw]` shape and the bias, with a BatchNorm folded in.
type Folded = (Vec<f32>, (usize, usize, usize, usize), Vec<f32>);

/// Fold `bn` into weights whose output channels lie on axis `out_axis` (0 conv, 1 transposed).
fn fold(w: &Tensor, b: Option<&Tensor>, out_axis: usize, bn: Option<&Affine>) -> Result<Folded> {
    let dims = w.dims4()?;
    let mut wv: Vec<f32> = w.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
    let cout = if out_axis == 0 { dims.0 } else { dims.1 };
    let mut bias = match b {
        Some(b) => b.to_dtype(DType::F32)?.to_vec1()?,
        None => vec![0f32; cout],
    };
    if let Some(a) = bn {
        let inner = dims.2 * dims.3;
        for (i, chunk) in wv.chunks_mut(inner).enumerate() {
            let o = if out_axis == 0 {
                i / dims.1
            } else {
                i % dims.1
            };
            chunk.iter_mut().for_each(|v| *v *= a.scale[o]);
        }
        for (o, bv) in bias.iter_mut().enumerate() {
            *bv = *bv * a.scale[o] + a.shift[o];
        }
    }
    Ok((wv, dims, bias))
}

impl Prepared {
    /// A conv (groups 1) for the engine, or None where it does not apply.
    pub fn conv(
        w: &Tensor,
        b: Option<&Tensor>,
        p: ConvParams,
        bn: Option<&Affine>,
    ) -> Result<Option<Prepared>> {
        if !serves(&[w]) || (p.stride > 1 && p.dilation > 1) {
            return Ok(None);
        }
        let (wv, dims, bias) = fold(w, b, 0, bn)?;
        let (o, c, kh, kw) = dims;
        let wino =
            winograd::Winograd::for_layer((kh, kw), p.stride, p.dilation, (c, o), |m, ci, a, b| {
                wv[((m * c + ci) * kh + a) * kw + b]
            });
        Ok(Some(Prepared {
            kind: Kind::Conv(p),
            cout: dims.0,
            k: (dims.2, dims.3),
            packed: conv::conv_pack(&wv, dims, p.stride),
            bias,
            wino,
        }))
    }

    /// A transposed conv for the engine, or None where it does not apply.
    pub fn conv_t(
        w: &Tensor,
        b: Option<&Tensor>,
        p: ConvTParams,
        bn: Option<&Affine>,
    ) -> Result<Option<Prepared>> {
        if !serves(&[w]) || (p.stride > 1 && p.dilation > 1) {
            return Ok(None);
        }
        let (wv, dims, bias) = fold(w, b, 1, bn)?;
        let (ci, co, kh, kw) = dims;
        // A stride-1 transposed conv is the conv with the flipped, transposed kernel.
        let wino = winograd::Winograd::for_layer(
            (kh, kw),
            p.stride,
            p.dilation,
            (ci, co),
            |m, c, a, b| wv[((c * co + m) * kh + (kh - 1 - a)) * kw + (kw - 1 - b)],
        );
        Ok(Some(Prepared {
            kind: Kind::ConvT(p),
            cout: dims.1,
            k: (dims.2, dims.3),
            packed: ops::convt_packed(&wv, dims, &p),
            bias,
            wino,
        }))
    }

    /// `act(layer(x)) + residual` (no autograd). Falls back to an error for
    /// inputs the kernels do not serve: callers check [`serves`] first.
    pub fn forward(&self, x: &Tensor, act: Act, residual: Option<&Tensor>) -> Result<Tensor> {
        let op = FusedOp { prep: self, act };
        let x = contiguous(x)?;
        match residual {
            None => x.apply_op1_no_bwd(&op),
            Some(r) => x.apply_op2_no_bwd(&contiguous(r)?, &op),
        }
    }

    fn run(
        &self,
        x: &[f32],
        xd: (usize, usize, usize, usize),
        act: Act,
        res: Option<&[f32]>,
    ) -> Result<(CpuStorage, Shape)> {
        let cin = self.packed.kc
            / match self.kind {
                Kind::Conv(p) => p.stride * p.stride,
                Kind::ConvT(_) => 1,
            };
        if xd.1 != cin {
            candle_core::bail!(
                "fused conv: input has {} channels, layer expects {cin}",
                xd.1
            )
        }
        let unsupported = || {
            candle_core::Error::Msg(format!(
                "fused conv: unsupported input {xd:?} for {:?}",
                self.kind
            ))
        };
        let (out, shape) = match self.kind {
            Kind::Conv(p) => {
                let g = conv::conv_geom(xd, self.k, &p).ok_or_else(unsupported)?;
                let shape = (xd.0, self.cout, g.gh, g.gw);
                check_res(res, shape)?;
                let mut out = Unfilled::new(xd.0 * self.cout * g.gh * g.gw);
                match &self.wino {
                    Some(wg) if wg.fits(&g) => wg.forward(x, &g, out.slots(), &self.bias, act, res),
                    _ => conv::conv_forward(
                        x,
                        &g,
                        &self.packed,
                        out.slots(),
                        Some(&self.bias),
                        act,
                        res,
                    ),
                }
                // SAFETY: both paths write every output element.
                (unsafe { out.assume_init() }, shape)
            }
            Kind::ConvT(p) => {
                let plan = conv::convt_geom(xd, self.k, &p).ok_or_else(unsupported)?;
                let shape = (xd.0, self.cout, plan.1.out, plan.2.out);
                check_res(res, shape)?;
                let mut out = Unfilled::new(shape.0 * shape.1 * shape.2 * shape.3);
                match self.wino.as_ref() {
                    // Stride 1: a conv over the whole output grid.
                    Some(wg) if p.stride == 1 && wg.fits(&plan.0) => {
                        wg.forward(x, &plan.0, out.slots(), &self.bias, act, res)
                    }
                    _ => conv::convt_forward(
                        x,
                        plan,
                        p.stride,
                        &self.packed,
                        out.slots(),
                        Some(&self.bias),
                        act,
                        res,
                    ),
                }
                // SAFETY: both paths write every output element.
                (unsafe { out.assume_init() }, shape)
            }
        };
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }
}

fn check_res(res: Option<&[f32]>, (n, c, h, w): (usize, usize, usize, usize)) -> Result<()> {
    match res {
        Some(r) if r.len() != n * c * h * w => {
            candle_core::bail!("fused conv: residual does not match output [{n}, {c}, {h}, {w}]")
        }
        _ => Ok(()),
    }
}

struct FusedOp<'a> {
    prep: &'a Prepared,
    act: Act,
}

impl CustomOp1 for FusedOp<'_> {
    fn name(&self) -> &'static str {
        "graspd-fused-conv"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        self.prep.run(
            eltwise::contiguous_slice(s, l)?,
            l.shape().dims4()?,
            self.act,
            None,
        )
    }
}

impl CustomOp2 for FusedOp<'_> {
    fn name(&self) -> &'static str {
        "graspd-fused-conv-res"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let r = eltwise::contiguous_slice(s2, l2)?;
        self.prep.run(
            eltwise::contiguous_slice(s1, l1)?,
            l1.shape().dims4()?,
            self.act,
            Some(r),
        )
    }
}

/// A lazily built [`Prepared`], cached when its source tensors are constants
/// (loaded weights); variables (training) are refolded on every call, since
/// an optimizer step changes them in place.
#[derive(Clone, Default)]
pub struct PrepCache(OnceLock<Option<Arc<Prepared>>>);

impl std::fmt::Debug for PrepCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "PrepCache({})",
            if self.0.get().is_some() {
                "ready"
            } else {
                "empty"
            }
        )
    }
}

impl PrepCache {
    pub fn get(
        &self,
        sources: &[&Tensor],
        build: impl FnOnce() -> Result<Option<Prepared>>,
    ) -> Result<Option<Arc<Prepared>>> {
        if sources.iter().any(|t| t.is_variable()) {
            return Ok(build()?.map(Arc::new));
        }
        if let Some(p) = self.0.get() {
            return Ok(p.clone());
        }
        let p = build()?.map(Arc::new);
        Ok(self.0.get_or_init(|| p).clone())
    }
}
