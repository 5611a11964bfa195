//! Building blocks shared by every network: thin wrappers over candle's ops that
//! (a) keep the PyTorch state_dict key layout (`vb.pp(name)` + `weight`/`bias`),
//! (b) handle what candle's ops do not (per-axis padding, bilinear resize with a
//! backward pass), and (c) report themselves to the layer recorder in
//! [`super::summary`] so `model-info` needs no per-network bookkeeping.

use candle_core::{DType, Module, ModuleT, Result, Tensor, D};
use candle_nn::{BatchNormConfig, VarBuilder};

use super::summary::{self, LayerRecord};
use crate::kernels::{self, Act, Affine, ConvParams, ConvTParams, PrepCache, Prepared};

/// Hyper-parameters of a 2-D convolution, PyTorch semantics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    pub in_channels: usize,
    pub out_channels: usize,
    /// (kernel height, kernel width)
    pub kernel: (usize, usize),
    pub stride: usize,
    /// Zero padding (rows, cols); may differ per axis (1x5 / 5x1 "same" convs).
    pub padding: (usize, usize),
    pub dilation: usize,
    pub groups: usize,
    pub bias: bool,
}

impl ConvSpec {
    /// Square kernel, stride 1, no padding, dilation 1, groups 1, with bias.
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize) -> Self {
        ConvSpec {
            in_channels,
            out_channels,
            kernel: (kernel, kernel),
            stride: 1,
            padding: (0, 0),
            dilation: 1,
            groups: 1,
            bias: true,
        }
    }
    pub fn kernel_hw(mut self, kh: usize, kw: usize) -> Self {
        self.kernel = (kh, kw);
        self
    }
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = s;
        self
    }
    pub fn padding(mut self, p: usize) -> Self {
        self.padding = (p, p);
        self
    }
    pub fn padding_hw(mut self, ph: usize, pw: usize) -> Self {
        self.padding = (ph, pw);
        self
    }
    pub fn dilation(mut self, d: usize) -> Self {
        self.dilation = d;
        self
    }
    pub fn groups(mut self, g: usize) -> Self {
        self.groups = g;
        self
    }
    pub fn no_bias(mut self) -> Self {
        self.bias = false;
        self
    }
    /// "Same" padding for an odd kernel at stride 1: `dilation * (k - 1) / 2` per axis.
    pub fn same(mut self) -> Self {
        self.padding = (
            self.dilation * (self.kernel.0 - 1) / 2,
            self.dilation * (self.kernel.1 - 1) / 2,
        );
        self
    }
}

/// `nn.Conv2d`: weight `[out, in/groups, kh, kw]`, bias `[out]`.
#[derive(Clone, Debug)]
pub struct Conv2d {
    name: String,
    spec: ConvSpec,
    weight: Tensor,
    bias: Option<Tensor>,
    /// Eval-mode form with the following BatchNorm (if any) folded in.
    fused: PrepCache,
}

impl Conv2d {
    pub fn new(vb: VarBuilder, spec: ConvSpec) -> Result<Self> {
        let (kh, kw) = spec.kernel;
        if !spec.in_channels.is_multiple_of(spec.groups)
            || !spec.out_channels.is_multiple_of(spec.groups)
        {
            candle_core::bail!(
                "conv {}: channels not divisible by groups {}",
                vb.prefix(),
                spec.groups
            )
        }
        let fan_in = (spec.in_channels / spec.groups) * kh * kw;
        // PyTorch's default init (kaiming_uniform with a = sqrt(5)) is U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
        let bound = 1.0 / (fan_in as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = vb.get_with_hints(
            (spec.out_channels, spec.in_channels / spec.groups, kh, kw),
            "weight",
            init,
        )?;
        let bias = if spec.bias {
            Some(vb.get_with_hints(spec.out_channels, "bias", init)?)
        } else {
            None
        };
        Ok(Conv2d {
            name: vb.prefix(),
            spec,
            weight,
            bias,
            fused: PrepCache::default(),
        })
    }

    pub fn spec(&self) -> &ConvSpec {
        &self.spec
    }
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
}

impl Conv2d {
    fn params(&self) -> ConvParams {
        ConvParams {
            stride: self.spec.stride,
            padding: self.spec.padding,
            dilation: self.spec.dilation,
        }
    }

    /// Report one call to the layer table (see [`summary`]), for callers that
    /// compute this layer inside a fused kernel.
    pub(crate) fn record(&self, x: &Tensor, y: &Tensor) -> Result<()> {
        if !summary::recording() {
            return Ok(());
        }
        let s = &self.spec;
        let params = self.weight.elem_count() + self.bias.as_ref().map_or(0, |b| b.elem_count());
        let (_, _, oh, ow) = y.dims4()?;
        let macs = s.out_channels * oh * ow * (s.in_channels / s.groups) * s.kernel.0 * s.kernel.1;
        summary::record(LayerRecord::new(
            &self.name,
            "Conv2d",
            x,
            y,
            params,
            2 * macs as u64,
        ));
        Ok(())
    }

    /// Inference: `act(bn(conv(x))) + residual` in one pass, BatchNorm folded
    /// into the weights (eval statistics). Takes the unfused layers where the
    /// kernels do not apply or a layer table is being recorded.
    pub fn forward_fused(
        &self,
        x: &Tensor,
        bn: Option<&BatchNorm2d>,
        act: Act,
        residual: Option<&Tensor>,
    ) -> Result<Tensor> {
        let eligible = self.spec.groups == 1;
        let (w, b, p) = (&self.weight, self.bias.as_ref(), self.params());
        let pack = |aff: Option<&Affine>| Prepared::conv(w, b, p, aff);
        let unfused = |x: &Tensor| self.forward(x);
        fused_forward(
            &self.fused,
            eligible,
            w,
            b,
            bn,
            pack,
            unfused,
            x,
            act,
            residual,
        )
    }
}

/// The fused inference path both conv kinds share: fold BN into the packed
/// weights once (cached while the weights are plain tensors) and run
/// `act(bn(op(x))) + residual` in one pass; fall back to the unfused layers
/// where the kernels do not apply or a layer table is being recorded.
#[allow(clippy::too_many_arguments)]
fn fused_forward(
    cache: &PrepCache,
    eligible: bool,
    weight: &Tensor,
    bias: Option<&Tensor>,
    bn: Option<&BatchNorm2d>,
    pack: impl FnOnce(Option<&Affine>) -> Result<Option<Prepared>>,
    unfused: impl FnOnce(&Tensor) -> Result<Tensor>,
    x: &Tensor,
    act: Act,
    residual: Option<&Tensor>,
) -> Result<Tensor> {
    let prep = if summary::recording() || !eligible || !kernels::serves(&[x]) {
        None
    } else {
        let mut src = vec![weight];
        src.extend(bias);
        src.extend(bn.map(|b| b.inner().running_mean()));
        cache.get(&src, || {
            let aff = bn.map(|b| Affine::from_bn(b.inner())).transpose()?;
            pack(aff.as_ref())
        })?
    };
    match prep {
        Some(p) => p.forward(x, act, residual),
        None => {
            let mut y = unfused(x)?;
            if let Some(bn) = bn {
                y = bn.forward_t(&y, false)?;
            }
            finish_unfused(y, act, residual)
        }
    }
}

/// The unfused tail of a fused layer: activation, then the residual.
fn finish_unfused(y: Tensor, act: Act, residual: Option<&Tensor>) -> Result<Tensor> {
    let y = match act {
        Act::None => y,
        Act::Relu => y.relu()?,
        Act::Gelu => gelu_tanh(&y)?,
    };
    match residual {
        Some(r) => y + r,
        None => Ok(y),
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = kernels::conv2d(
            x,
            &self.weight,
            self.bias.as_ref(),
            &self.params(),
            self.spec.groups,
        )?;
        if summary::recording() {
            self.record(x, &y)?;
        }
        Ok(y)
    }
}

/// Several convs over the same input (the four output heads) as one conv with
/// their outputs stacked, one tensor per conv. Eval only (no autograd).
pub fn forward_stacked(convs: &[&Conv2d], cache: &PrepCache, x: &Tensor) -> Result<Vec<Tensor>> {
    let same = convs
        .windows(2)
        .all(|w| w[0].spec == w[1].spec && w[0].bias.is_some() == w[1].bias.is_some());
    if summary::recording()
        || !same
        || convs.is_empty()
        || convs[0].spec.groups != 1
        || !kernels::serves(&[x])
    {
        return convs.iter().map(|c| c.forward(x)).collect();
    }
    let mut src: Vec<&Tensor> = convs.iter().map(|c| &c.weight).collect();
    src.extend(convs.iter().filter_map(|c| c.bias.as_ref()));
    let prep = cache.get(&src, || {
        let w = Tensor::cat(&convs.iter().map(|c| &c.weight).collect::<Vec<_>>(), 0)?;
        let b = match convs[0].bias {
            Some(_) => Some(Tensor::cat(
                &convs
                    .iter()
                    .filter_map(|c| c.bias.as_ref())
                    .collect::<Vec<_>>(),
                0,
            )?),
            None => None,
        };
        Prepared::conv(&w, b.as_ref(), convs[0].params(), None)
    })?;
    let Some(prep) = prep else {
        return convs.iter().map(|c| c.forward(x)).collect();
    };
    let y = prep.forward(x, Act::None, None)?;
    let mut outs = Vec::with_capacity(convs.len());
    let mut at = 0;
    for c in convs {
        let n = c.spec.out_channels;
        outs.push(y.narrow(1, at, n)?.contiguous()?);
        at += n;
    }
    Ok(outs)
}

/// `nn.ConvTranspose2d`: weight `[in, out, k, k]` (PyTorch layout), bias `[out]`.
#[derive(Clone, Debug)]
pub struct ConvTranspose2d {
    name: String,
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    output_padding: usize,
    dilation: usize,
    weight: Tensor,
    bias: Option<Tensor>,
    fused: PrepCache,
}

/// Hyper-parameters of a transposed convolution, PyTorch semantics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTransposeSpec {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    pub output_padding: usize,
    pub dilation: usize,
    pub bias: bool,
}

impl ConvTransposeSpec {
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize) -> Self {
        ConvTransposeSpec {
            in_channels,
            out_channels,
            kernel,
            stride: 1,
            padding: 0,
            output_padding: 0,
            dilation: 1,
            bias: true,
        }
    }
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = s;
        self
    }
    pub fn padding(mut self, p: usize) -> Self {
        self.padding = p;
        self
    }
    pub fn output_padding(mut self, p: usize) -> Self {
        self.output_padding = p;
        self
    }
    pub fn no_bias(mut self) -> Self {
        self.bias = false;
        self
    }
}

impl ConvTranspose2d {
    pub fn new(vb: VarBuilder, spec: ConvTransposeSpec) -> Result<Self> {
        let k = spec.kernel;
        // PyTorch computes fan_in of a transposed conv from weight.size(1) * k * k.
        let bound = 1.0 / ((spec.out_channels * k * k) as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight =
            vb.get_with_hints((spec.in_channels, spec.out_channels, k, k), "weight", init)?;
        let bias = if spec.bias {
            Some(vb.get_with_hints(spec.out_channels, "bias", init)?)
        } else {
            None
        };
        Ok(ConvTranspose2d {
            name: vb.prefix(),
            in_channels: spec.in_channels,
            out_channels: spec.out_channels,
            kernel: k,
            stride: spec.stride,
            padding: spec.padding,
            output_padding: spec.output_padding,
            dilation: spec.dilation,
            weight,
            bias,
            fused: PrepCache::default(),
        })
    }
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    fn params(&self) -> ConvTParams {
        ConvTParams {
            stride: self.stride,
            padding: (self.padding, self.padding),
            output_padding: (self.output_padding, self.output_padding),
            dilation: self.dilation,
        }
    }

    /// Inference: `act(bn(conv_t(x))) + residual` in one pass (see [`Conv2d::forward_fused`]).
    pub fn forward_fused(
        &self,
        x: &Tensor,
        bn: Option<&BatchNorm2d>,
        act: Act,
        residual: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (w, b, p) = (&self.weight, self.bias.as_ref(), self.params());
        let pack = |aff: Option<&Affine>| Prepared::conv_t(w, b, p, aff);
        let unfused = |x: &Tensor| self.forward(x);
        fused_forward(&self.fused, true, w, b, bn, pack, unfused, x, act, residual)
    }
}

impl Module for ConvTranspose2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = kernels::conv_transpose2d(x, &self.weight, self.bias.as_ref(), &self.params())?;
        if summary::recording() {
            let params =
                self.weight.elem_count() + self.bias.as_ref().map_or(0, |b| b.elem_count());
            let (_, _, ih, iw) = x.dims4()?;
            // Every input pixel scatters a k x k x out patch.
            let macs = ih * iw * self.in_channels * self.out_channels * self.kernel * self.kernel;
            summary::record(LayerRecord::new(
                &self.name,
                "ConvTranspose2d",
                x,
                &y,
                params,
                2 * macs as u64,
            ));
        }
        Ok(y)
    }
}

/// `nn.BatchNorm2d` (eps 1e-5, momentum 0.1): keys weight, bias, running_mean, running_var.
#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    name: String,
    inner: candle_nn::BatchNorm,
    channels: usize,
}

impl BatchNorm2d {
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        let cfg = BatchNormConfig {
            eps: 1e-5,
            remove_mean: true,
            affine: true,
            momentum: 0.1,
        };
        let name = vb.prefix();
        let inner = candle_nn::batch_norm(channels, cfg, vb)?;
        Ok(BatchNorm2d {
            name,
            inner,
            channels,
        })
    }
    pub fn inner(&self) -> &candle_nn::BatchNorm {
        &self.inner
    }
}

impl ModuleT for BatchNorm2d {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let y = self.inner.forward_t(x, train)?;
        if summary::recording() {
            let flops = 2 * x.elem_count() as u64;
            summary::record(LayerRecord::new(
                &self.name,
                "BatchNorm2d",
                x,
                &y,
                2 * self.channels,
                flops,
            ));
        }
        Ok(y)
    }
}

/// `nn.Linear`: weight `[out, in]`, bias `[out]`.
#[derive(Clone, Debug)]
pub struct Linear {
    name: String,
    inner: candle_nn::Linear,
    params: usize,
}

impl Linear {
    pub fn new(
        vb: VarBuilder,
        in_features: usize,
        out_features: usize,
        bias: bool,
    ) -> Result<Self> {
        let bound = 1.0 / (in_features as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let name = vb.prefix();
        let w = vb.get_with_hints((out_features, in_features), "weight", init)?;
        let b = if bias {
            Some(vb.get_with_hints(out_features, "bias", init)?)
        } else {
            None
        };
        let params = w.elem_count() + b.as_ref().map_or(0, |b| b.elem_count());
        Ok(Linear {
            name,
            inner: candle_nn::Linear::new(w, b),
            params,
        })
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.inner.forward(x)?;
        if summary::recording() {
            let flops = 2 * (self.params as u64) * (x.elem_count() / x.dim(D::Minus1)?) as u64;
            summary::record(LayerRecord::new(
                &self.name,
                "Linear",
                x,
                &y,
                self.params,
                flops,
            ));
        }
        Ok(y)
    }
}

/// Dropout that is the identity outside training (PyTorch `nn.Dropout`).
///
/// Masks come from a per-thread seeded source once [`set_dropout_seed`] has been
/// called on the thread (training does, so a run is reproducible from its seed and
/// a checkpoint can store [`dropout_state`]); otherwise from candle's unseeded RNG.
#[derive(Clone, Copy, Debug)]
pub struct Dropout {
    pub p: f32,
}

thread_local! {
    static DROPOUT_STATE: std::cell::Cell<Option<u64>> = const { std::cell::Cell::new(None) };
}

/// Seed (or, with `None`, unseed) this thread's dropout masks.
pub fn set_dropout_seed(state: Option<u64>) {
    DROPOUT_STATE.with(|s| s.set(state));
}

/// The state of this thread's seeded dropout source, to save in a checkpoint.
pub fn dropout_state() -> Option<u64> {
    DROPOUT_STATE.with(|s| s.get())
}

impl ModuleT for Dropout {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !(train && self.p > 0.0) {
            return Ok(x.clone());
        }
        let Some(state) = dropout_state() else {
            return candle_nn::ops::dropout(x, self.p);
        };
        let mut rng = crate::rng::Rng::from_state(state);
        let scale = 1.0 / (1.0 - self.p);
        // Keep an element when its 24-bit uniform draw is >= p (probability 1 - p).
        let threshold = (self.p as f64 * (1u64 << 24) as f64) as u64;
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| {
                if rng.next_u64() >> 40 >= threshold {
                    scale
                } else {
                    0.0
                }
            })
            .collect();
        set_dropout_seed(Some(rng.state()));
        let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
        x * mask
    }
}

/// GELU with the tanh approximation (`nn.GELU(approximate="tanh")`).
pub fn gelu_tanh(x: &Tensor) -> Result<Tensor> {
    // candle's `gelu` (the tanh form too) runs single-threaded with a scalar tanh.
    kernels::gelu(x)
}

/// Bilinear resize of `[N, C, H, W]` to `(out_h, out_w)`, PyTorch
/// `F.interpolate(mode="bilinear")` semantics for either `align_corners`.
///
/// Written as two matrix products with interpolation matrices so that it has a
/// backward pass (candle's `upsample_bilinear2d` has none) and batches cleanly.
pub fn resize_bilinear(
    x: &Tensor,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    if (h, w) == (out_h, out_w) {
        return Ok(x.clone());
    }
    let dev = x.device();
    let ah = Tensor::from_vec(interp_matrix(h, out_h, align_corners), (out_h, h), dev)?
        .to_dtype(x.dtype())?;
    let awt = Tensor::from_vec(interp_matrix(w, out_w, align_corners), (out_w, w), dev)?
        .to_dtype(x.dtype())?
        .t()?;
    let flat = x.reshape((n * c, h, w))?;
    // [out_h, h] x [nc, h, w] -> [nc, out_h, w]; then x [w, out_w] -> [nc, out_h, out_w]
    let rows = ah.broadcast_left(n * c)?.matmul(&flat.contiguous()?)?;
    let out = rows.broadcast_matmul(&awt.contiguous()?)?;
    out.reshape((n, c, out_h, out_w))
}

/// Row-stochastic `[out, inp]` matrix of 1-D linear interpolation weights.
fn interp_matrix(inp: usize, out: usize, align_corners: bool) -> Vec<f32> {
    let mut m = vec![0f32; out * inp];
    for o in 0..out {
        let src = if align_corners {
            if out > 1 {
                o as f64 * (inp as f64 - 1.0) / (out as f64 - 1.0)
            } else {
                0.0
            }
        } else {
            // Half-pixel centres, clamped at 0 as PyTorch does.
            ((o as f64 + 0.5) * inp as f64 / out as f64 - 0.5).max(0.0)
        };
        let i0 = (src.floor() as usize).min(inp - 1);
        let i1 = (i0 + 1).min(inp - 1);
        let frac = (src - i0 as f64) as f32;
        m[o * inp + i0] += 1.0 - frac;
        m[o * inp + i1] += frac;
    }
    m
}

/// Concatenate along channels, checking spatial sizes agree (a silent broadcast
/// here would be an architecture bug).
pub fn cat_channels(xs: &[&Tensor]) -> Result<Tensor> {
    Tensor::cat(xs, 1)
}

/// Convert any float dtype to f32 (weights are stored f32; this is a guard for
/// callers that hand us f16/bf16 tensors).
pub fn to_f32(x: &Tensor) -> Result<Tensor> {
    if x.dtype() == DType::F32 {
        Ok(x.clone())
    } else {
        x.to_dtype(DType::F32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn bilinear_align_corners_matches_pytorch_doc_example() {
        // nn.UpsamplingBilinear2d(scale_factor=2)(arange(1,5).view(1,1,2,2)) from the PyTorch docs.
        let x = Tensor::new(&[[[[1f32, 2.], [3., 4.]]]], &Device::Cpu).unwrap();
        let y = resize_bilinear(&x, 4, 4, true).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        let want = [
            1.0, 1.3333, 1.6667, 2.0, 1.6667, 2.0, 2.3333, 2.6667, 2.3333, 2.6667, 3.0, 3.3333,
            3.0, 3.3333, 3.6667, 4.0,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-4, "{got:?}");
        }
    }

    #[test]
    fn bilinear_half_pixel_matches_candle_forward() {
        let x = Tensor::arange(0f32, 2.0 * 5.0 * 7.0, &Device::Cpu)
            .unwrap()
            .reshape((1, 2, 5, 7))
            .unwrap();
        let ours = resize_bilinear(&x, 10, 14, false).unwrap();
        let theirs = x.upsample_bilinear2d(10, 14, false).unwrap();
        let d = crate::model::max_abs_diff(&ours, &theirs).unwrap();
        assert!(d < 1e-4, "max diff {d}");
    }

    #[test]
    fn seeded_dropout_is_reproducible_and_scaled() {
        let x = Tensor::ones((4, 1000), DType::F32, &Device::Cpu).unwrap();
        let d = Dropout { p: 0.25 };
        set_dropout_seed(Some(9));
        let a: Vec<f32> = d
            .forward_t(&x, true)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let after = dropout_state();
        set_dropout_seed(Some(9));
        let b: Vec<f32> = d
            .forward_t(&x, true)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b);
        assert_eq!(dropout_state(), after);
        let dropped = a.iter().filter(|&&v| v == 0.0).count() as f32 / a.len() as f32;
        assert!((dropped - 0.25).abs() < 0.03, "dropped fraction {dropped}");
        assert!(a.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.75).abs() < 1e-6));
        let eval: Vec<f32> = d
            .forward_t(&x, false)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(eval.iter().all(|&v| v == 1.0));
        set_dropout_seed(None);
    }

    #[test]
    fn asymmetric_padding_keeps_size() {
        let dev = Device::Cpu;
        let vb = VarBuilder::zeros(DType::F32, &dev);
        let conv = Conv2d::new(vb, ConvSpec::new(3, 4, 1).kernel_hw(1, 5).same()).unwrap();
        let x = Tensor::zeros((2, 3, 9, 11), DType::F32, &dev).unwrap();
        assert_eq!(conv.forward(&x).unwrap().dims(), &[2, 4, 9, 11]);
    }
}
