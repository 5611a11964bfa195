//! GG-CNN2: class `GGCNN2` of dougsm/ggcnn (`models/ggcnn2.py`, the version the
//! published weights were trained with), written from its model card.
//!
//! `features` is one `nn.Sequential`, so the state_dict names are
//! `features.<index>`; ReLU, MaxPool and Upsampling occupy indices too and
//! are skipped here. Two conv pairs each end in a 2x2 max pool, two dilated
//! convs widen the receptive field at 1/4 resolution, and two x2 bilinear
//! upsamplings (`UpsamplingBilinear2d`, i.e. `align_corners=True`), each
//! followed by a 3x3 conv, restore `H x W` for the 1x1 heads.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::grconvnet::GraspHeads;
use super::layers::{max_pool2d, resize_bilinear, Conv2d, ConvSpec};
use super::summary::{self, LayerRecord};
use super::{GraspMaps, GraspNet, ModelSpec};
use crate::kernels::Act;

/// Constructor arguments of `GGCNN2` (the published weights use the defaults).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ggcnn2Config {
    pub input_channels: usize,
    /// Channels of: first conv pair, second conv pair, dilated convs, upsampling convs.
    pub filter_sizes: [usize; 4],
    /// Kernel side of the dilated convs (odd, for "same" padding).
    pub l3_k_size: usize,
    pub dilations: [usize; 2],
}

impl Ggcnn2Config {
    pub fn from_spec(spec: &ModelSpec) -> Self {
        Ggcnn2Config {
            input_channels: spec.in_channels(),
            ..Ggcnn2Config::default()
        }
    }
}

impl Default for Ggcnn2Config {
    fn default() -> Self {
        Ggcnn2Config {
            input_channels: 1,
            filter_sizes: [16, 16, 32, 16],
            l3_k_size: 5,
            dilations: [2, 4],
        }
    }
}

/// One step of the `features` sequence that carries weights or changes the size.
#[derive(Clone, Debug)]
enum Stage {
    /// Conv2d followed by ReLU.
    ConvRelu(Conv2d),
    /// `MaxPool2d(2, 2)`, named by its `features` index for the layer table.
    MaxPool2(String),
    /// `UpsamplingBilinear2d(scale_factor=2)`.
    Upsample2(String),
}

#[derive(Clone, Debug)]
pub struct Ggcnn2 {
    cfg: Ggcnn2Config,
    features: Vec<Stage>,
    heads: GraspHeads,
}

impl Ggcnn2 {
    pub fn new(vb: VarBuilder, cfg: &Ggcnn2Config) -> Result<Self> {
        let [f0, f1, f2, f3] = cfg.filter_sizes;
        let k3 = cfg.l3_k_size;
        if cfg.input_channels == 0 || cfg.filter_sizes.contains(&0) || k3.is_multiple_of(2) {
            candle_core::bail!("GG-CNN2: bad configuration {cfg:?} (channels > 0, odd l3_k_size)")
        }
        let fv = vb.pp("features");
        let conv = |idx: usize, spec: ConvSpec| -> Result<Stage> {
            Ok(Stage::ConvRelu(Conv2d::new(fv.pp(idx.to_string()), spec)?))
        };
        let features = vec![
            conv(0, ConvSpec::new(cfg.input_channels, f0, 11).same())?,
            conv(2, ConvSpec::new(f0, f0, 5).same())?,
            Stage::MaxPool2("features.4".into()),
            conv(5, ConvSpec::new(f0, f1, 5).same())?,
            conv(7, ConvSpec::new(f1, f1, 5).same())?,
            Stage::MaxPool2("features.9".into()),
            conv(
                10,
                ConvSpec::new(f1, f2, k3).dilation(cfg.dilations[0]).same(),
            )?,
            conv(
                12,
                ConvSpec::new(f2, f2, k3).dilation(cfg.dilations[1]).same(),
            )?,
            Stage::Upsample2("features.14".into()),
            conv(15, ConvSpec::new(f2, f3, 3).same())?,
            Stage::Upsample2("features.17".into()),
            conv(18, ConvSpec::new(f3, f3, 3).same())?,
        ];
        Ok(Ggcnn2 {
            cfg: cfg.clone(),
            features,
            heads: GraspHeads::new(vb, f3, 1)?,
        })
    }

    pub fn config(&self) -> &Ggcnn2Config {
        &self.cfg
    }
}

/// Parameter-free stages report themselves too, so the layer table shows every size change.
fn record(name: &str, kind: &str, x: &Tensor, y: &Tensor, flops_per_output: u64) {
    if summary::recording() {
        let flops = flops_per_output * y.elem_count() as u64;
        summary::record(LayerRecord::new(name, kind, x, y, 0, flops));
    }
}

impl GraspNet for Ggcnn2 {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<GraspMaps> {
        let (_, c, h, w) = x.dims4()?;
        // Two floor-mode pools and two exact x2 upsamplings return to H x W only for multiples of 4.
        if c != self.cfg.input_channels
            || !h.is_multiple_of(4)
            || !w.is_multiple_of(4)
            || h == 0
            || w == 0
        {
            candle_core::bail!(
                "GG-CNN2 expects [N, {}, H, W] with H, W positive multiples of 4, got {:?}",
                self.cfg.input_channels,
                x.dims()
            )
        }
        let mut x = x.clone();
        for stage in &self.features {
            x = match stage {
                Stage::ConvRelu(conv) if train => conv.forward(&x)?.relu()?,
                Stage::ConvRelu(conv) => conv.forward_fused(&x, None, Act::Relu, None)?,
                Stage::MaxPool2(name) => {
                    let y = max_pool2d(&x, (2, 2))?;
                    // Three comparisons per output pixel.
                    record(name, "MaxPool2d", &x, &y, 3);
                    y
                }
                Stage::Upsample2(name) => {
                    let (_, _, h, w) = x.dims4()?;
                    let y = resize_bilinear(&x, 2 * h, 2 * w, true)?;
                    // Four products and three sums per output pixel.
                    record(name, "UpsamplingBilinear2d", &x, &y, 7);
                    y
                }
            };
        }
        if train {
            self.heads.forward(&x)
        } else {
            self.heads.forward_eval(&x)
        }
    }
}
