//! 2-D convolution (PyTorch semantics, per-axis padding) on the fast kernels,
//! with BatchNorm folding and fused epilogues at inference.

use candle_core::{DType, Module, ModuleT, Result, Tensor};
use candle_nn::VarBuilder;

use super::{gelu_tanh, BatchNorm2d};
use crate::kernels::{self, Act, Affine, ConvParams, PrepCache, Prepared};
use crate::model::summary::{self, LayerRecord};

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
        self.record_share(x, y, 1)
    }

    /// [`Conv2d::record`] with the FLOPs of `share` such layers: a kernel that
    /// computes several same-shaped convs at once reports their work on the
    /// first and none on the others.
    fn record_share(&self, x: &Tensor, y: &Tensor, share: usize) -> Result<()> {
        if !summary::recording() {
            return Ok(());
        }
        let s = &self.spec;
        let params = self.weight.elem_count() + self.bias.as_ref().map_or(0, |b| b.elem_count());
        // The whole call, every frame (as the other layers' records).
        let (n, _, oh, ow) = y.dims4()?;
        let macs = n
            * share
            * s.out_channels
            * oh
            * ow
            * (s.in_channels / s.groups)
            * s.kernel.0
            * s.kernel.1;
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
        let record = |x: &Tensor, y: &Tensor| self.record(x, y);
        let kernel = FusedKernel {
            pack,
            unfused,
            record,
        };
        fused_forward(&self.fused, eligible, w, b, bn, kernel, x, act, residual)
    }
}

/// What a fused layer hands [`fused_forward`]: how to pack its weights (with
/// a folded BatchNorm), its unfused forward, and how it reports itself to a
/// layer table when the fused kernel computed it.
pub(super) struct FusedKernel<P, U, R> {
    pub pack: P,
    pub unfused: U,
    pub record: R,
}

/// The fused inference path both conv kinds share: fold BN into the packed
/// weights once (cached while the weights are plain tensors) and run
/// `act(bn(op(x))) + residual` in one pass; fall back to the unfused layers
/// where the kernels do not apply or a layer table of separate layers is
/// being recorded.
#[allow(clippy::too_many_arguments)]
pub(super) fn fused_forward(
    cache: &PrepCache,
    eligible: bool,
    weight: &Tensor,
    bias: Option<&Tensor>,
    bn: Option<&BatchNorm2d>,
    kernel: FusedKernel<
        impl FnOnce(Option<&Affine>) -> Result<Option<Prepared>>,
        impl FnOnce(&Tensor) -> Result<Tensor>,
        impl FnOnce(&Tensor, &Tensor) -> Result<()>,
    >,
    x: &Tensor,
    act: Act,
    residual: Option<&Tensor>,
) -> Result<Tensor> {
    let FusedKernel {
        pack,
        unfused,
        record,
    } = kernel;
    let prep = if summary::unfused_for_table() || !eligible || !kernels::serves(&[x]) {
        None
    } else {
        // What decides whether the packed form may be kept: the conv's weights
        // and BatchNorm's affine parameters, which are `Var`s exactly when the
        // network is being trained. BatchNorm's running statistics are no
        // signal: candle-nn always wraps them in `Var`s (so train mode can
        // update them), loaded or not, and counting them made every BN layer
        // refold and repack its weights on every inference forward.
        let mut src = vec![weight];
        src.extend(bias);
        if let Some((gamma, beta)) = bn.and_then(|b| b.inner().weight_and_bias()) {
            src.extend([gamma, beta]);
        }
        cache.get(&src, || {
            let aff = bn.map(|b| Affine::from_bn(b.inner())).transpose()?;
            pack(aff.as_ref())
        })?
    };
    match prep {
        Some(p) => {
            let y = p.forward(x, act, residual)?;
            if summary::recording() {
                record(x, &y)?;
                if let Some(bn) = bn {
                    bn.record(&y, &y, true);
                }
            }
            Ok(y)
        }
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
pub(super) fn finish_unfused(y: Tensor, act: Act, residual: Option<&Tensor>) -> Result<Tensor> {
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
    if summary::unfused_for_table()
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
    for (i, c) in convs.iter().enumerate() {
        let n = c.spec.out_channels;
        outs.push(y.narrow(1, at, n)?.contiguous()?);
        let share = if i == 0 { convs.len() } else { 0 };
        c.record_share(x, &outs[i], share)?;
        at += n;
    }
    Ok(outs)
}

/// The sum of stride-1 "same" convs over one input (CFAM's three dilated 3x3
/// convs), as one conv: each kernel, dilated, sits centred in a kernel of the
/// widest span (7x7 for dilations 1-3), biases add up, and the engine skips
/// the taps that stay all-zero. One pass over the input and the output
/// instead of one per conv. Eval only (no autograd).
pub fn forward_summed(convs: &[&Conv2d], cache: &PrepCache, x: &Tensor) -> Result<Tensor> {
    let same_padding = |c: &Conv2d| {
        let s = &c.spec;
        s.stride == 1
            && s.groups == 1
            && s.kernel.0 % 2 == 1
            && s.kernel.1 % 2 == 1
            && s.padding == (*s).same().padding
    };
    let fits = !convs.is_empty()
        && convs.iter().all(|c| {
            same_padding(c)
                && c.spec.in_channels == convs[0].spec.in_channels
                && c.spec.out_channels == convs[0].spec.out_channels
        });
    let summed = |x: &Tensor| -> Result<Tensor> {
        let mut y = convs[0].forward(x)?;
        for c in &convs[1..] {
            y = (y + c.forward(x)?)?;
        }
        Ok(y)
    };
    if summary::unfused_for_table() || !fits || !kernels::serves(&[x]) {
        return summed(x);
    }
    let mut src: Vec<&Tensor> = convs.iter().map(|c| &c.weight).collect();
    src.extend(convs.iter().filter_map(|c| c.bias.as_ref()));
    let prep = cache.get(&src, || {
        let (o, ci) = (convs[0].spec.out_channels, convs[0].spec.in_channels);
        let span = |c: &Conv2d, axis: usize| {
            let k = if axis == 0 {
                c.spec.kernel.0
            } else {
                c.spec.kernel.1
            };
            c.spec.dilation * (k - 1) + 1
        };
        let kh = convs.iter().map(|c| span(c, 0)).max().unwrap_or(1);
        let kw = convs.iter().map(|c| span(c, 1)).max().unwrap_or(1);
        let mut w = vec![0f32; o * ci * kh * kw];
        let mut bias = vec![0f32; o];
        for c in convs {
            let (ckh, ckw) = c.spec.kernel;
            let d = c.spec.dilation;
            // Offsets that centre this conv's dilated kernel in the big one.
            let (oy, ox) = ((kh - span(c, 0)) / 2, (kw - span(c, 1)) / 2);
            let cw: Vec<f32> = c.weight.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
            for (i, v) in cw.iter().enumerate() {
                let (oc, a, b) = (i / (ckh * ckw), (i / ckw) % ckh, i % ckw);
                w[(oc * kh + oy + d * a) * kw + ox + d * b] += v;
            }
            if let Some(b) = &c.bias {
                let bv: Vec<f32> = b.to_dtype(DType::F32)?.to_vec1()?;
                bias.iter_mut().zip(&bv).for_each(|(s, v)| *s += v);
            }
        }
        let dev = convs[0].weight.device();
        let w = Tensor::from_vec(w, (o, ci, kh, kw), dev)?;
        let b = Tensor::from_vec(bias, o, dev)?;
        let p = ConvParams {
            stride: 1,
            padding: ((kh - 1) / 2, (kw - 1) / 2),
            dilation: 1,
        };
        Prepared::conv(&w, Some(&b), p, None)
    })?;
    let Some(prep) = prep else {
        return summed(x);
    };
    let y = prep.forward(x, Act::None, None)?;
    for (i, c) in convs.iter().enumerate() {
        let share = if i == 0 { convs.len() } else { 0 };
        c.record_share(x, &y, share)?;
    }
    Ok(y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn asymmetric_padding_keeps_size() {
        let dev = Device::Cpu;
        let vb = VarBuilder::zeros(DType::F32, &dev);
        let conv = Conv2d::new(vb, ConvSpec::new(3, 4, 1).kernel_hw(1, 5).same()).unwrap();
        let x = Tensor::zeros((2, 3, 9, 11), DType::F32, &dev).unwrap();
        assert_eq!(conv.forward(&x).unwrap().dims(), &[2, 4, 9, 11]);
    }

    /// Loaded weights are folded and packed once; trainable ones on every call
    /// (an optimizer step changes them). BatchNorm's running statistics are
    /// `Var`s either way, so they must not decide it.
    #[test]
    fn fused_conv_bn_keeps_its_packed_weights_only_when_they_are_constants() {
        let dev = Device::Cpu;
        let x = Tensor::rand(-1f32, 1f32, (1, 3, 8, 8), &dev).unwrap();
        let layers = |vb: VarBuilder| {
            let conv = Conv2d::new(vb.pp("conv"), ConvSpec::new(3, 4, 3).same()).unwrap();
            let bn = BatchNorm2d::new(vb.pp("bn"), 4).unwrap();
            (conv, bn)
        };
        let varmap = candle_nn::VarMap::new();
        let (conv, bn) = layers(VarBuilder::from_varmap(&varmap, DType::F32, &dev));
        conv.forward_fused(&x, Some(&bn), Act::Gelu, None).unwrap();
        assert_eq!(format!("{:?}", conv.fused), "PrepCache(empty)");

        let tensors = crate::model::weights::constants_of(&varmap).unwrap();
        let (conv, bn) = layers(VarBuilder::from_tensors(tensors, DType::F32, &dev));
        assert!(bn.inner().running_mean().is_variable());
        let y1 = conv.forward_fused(&x, Some(&bn), Act::Gelu, None).unwrap();
        assert_eq!(format!("{:?}", conv.fused), "PrepCache(ready)");
        let y2 = conv.forward_fused(&x, Some(&bn), Act::Gelu, None).unwrap();
        let d = (y1 - y2).unwrap().abs().unwrap().max_all().unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
    }

    #[test]
    fn summed_convs_equal_the_sum_of_the_convs() {
        // CFAM's three dilated 3x3 convs, and a mix of kernel shapes whose
        // spans differ per axis, against the sum of the separate convs.
        let dev = Device::Cpu;
        let x = Tensor::rand(-1f32, 1f32, (2, 5, 13, 11), &dev).unwrap();
        let sets: [&[(usize, usize, usize)]; 2] = [
            &[(3, 3, 1), (3, 3, 2), (3, 3, 3)],
            &[(1, 5, 1), (5, 1, 1), (1, 1, 1), (3, 3, 2)],
        ];
        for set in sets {
            let varmap = candle_nn::VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
            for (i, &(kh, kw, d)) in set.iter().enumerate() {
                let spec = ConvSpec::new(5, 6, 1).kernel_hw(kh, kw).dilation(d).same();
                Conv2d::new(vb.pp(i.to_string()), spec).unwrap();
            }
            let tensors = crate::model::weights::constants_of(&varmap).unwrap();
            let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
            let convs: Vec<Conv2d> = set
                .iter()
                .enumerate()
                .map(|(i, &(kh, kw, d))| {
                    let spec = ConvSpec::new(5, 6, 1).kernel_hw(kh, kw).dilation(d).same();
                    Conv2d::new(vb.pp(i.to_string()), spec).unwrap()
                })
                .collect();
            let refs: Vec<&Conv2d> = convs.iter().collect();
            let cache = PrepCache::default();
            let ours = forward_summed(&refs, &cache, &x).unwrap();
            assert_eq!(format!("{cache:?}"), "PrepCache(ready)");
            let mut want = convs[0].forward(&x).unwrap();
            for c in &convs[1..] {
                want = (want + c.forward(&x).unwrap()).unwrap();
            }
            let d = (ours - want).unwrap().abs().unwrap().max_all().unwrap();
            assert!(d.to_scalar::<f32>().unwrap() < 1e-5, "{set:?}: {d}");
        }
    }
}
