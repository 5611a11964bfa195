//! 2-D transposed convolution (PyTorch weight layout `[in, out, kh, kw]`).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::conv::{fused_forward, FusedKernel};
use super::BatchNorm2d;
use crate::kernels::{self, Act, Affine, ConvTParams, PrepCache, Prepared};
use crate::model::summary::{self, LayerRecord};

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
        let record = |x: &Tensor, y: &Tensor| self.record(x, y);
        let kernel = FusedKernel {
            pack,
            unfused,
            record,
        };
        fused_forward(&self.fused, true, w, b, bn, kernel, x, act, residual)
    }

    /// Report one call to the layer table (see [`summary`]).
    fn record(&self, x: &Tensor, y: &Tensor) -> Result<()> {
        if summary::recording() {
            let params =
                self.weight.elem_count() + self.bias.as_ref().map_or(0, |b| b.elem_count());
            let (n, _, ih, iw) = x.dims4()?;
            // Every input pixel scatters a k x k x out patch (of every frame:
            // a record counts the whole call, as the other layers' do).
            let macs =
                n * ih * iw * self.in_channels * self.out_channels * self.kernel * self.kernel;
            summary::record(LayerRecord::new(
                &self.name,
                "ConvTranspose2d",
                x,
                y,
                params,
                2 * macs as u64,
            ));
        }
        Ok(())
    }
}

impl Module for ConvTranspose2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = kernels::conv_transpose2d(x, &self.weight, self.bias.as_ref(), &self.params())?;
        self.record(x, &y)?;
        Ok(y)
    }
}
