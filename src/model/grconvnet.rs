//! GR-ConvNet3: `GenerativeResnet` of skumra/robotic-grasping
//! (`inference/models/grconvnet3.py`), written from its model card.
//!
//! Encoder (9x9 conv, two stride-2 4x4 convs, each BN + ReLU), five residual
//! blocks at 1/4 resolution, decoder of three transposed convs, then four 2x2
//! heads. With the published `output_padding`s the decoder overshoots to
//! `H + 1` and the unpadded 2x2 heads bring the maps back to `H x W`.

use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::VarBuilder;

use super::layers::{
    forward_stacked, BatchNorm2d, Conv2d, ConvSpec, ConvTranspose2d, ConvTransposeSpec, Dropout,
};
use super::{GraspMaps, GraspNet, ModelSpec};
use crate::kernels::{Act, PrepCache};

/// Constructor arguments of `GenerativeResnet` that the weights depend on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrConvNetConfig {
    pub input_channels: usize,
    /// Width of the first stage; the bottleneck has `4 * channel_size` channels.
    pub channel_size: usize,
    /// Dropout before each head, active only while training (0 disables it).
    pub dropout: f32,
}

impl GrConvNetConfig {
    pub fn from_spec(spec: &ModelSpec) -> Self {
        GrConvNetConfig {
            input_channels: spec.in_channels(),
            channel_size: spec.channel_size,
            dropout: spec.dropout,
        }
    }
}

/// A convolution, BatchNorm and an activation (`Act::None` for the second
/// half of a residual block); in training the activation runs inside the
/// BatchNorm op.
fn conv_bn(
    x: &Tensor,
    conv: &impl Module,
    bn: &BatchNorm2d,
    train: bool,
    act: Act,
) -> Result<Tensor> {
    bn.forward_act(&conv.forward(x)?, train, act)
}

/// `ResidualBlock`: two 3x3 conv + BN, ReLU between them, identity skip and no
/// ReLU after the addition (as in the original).
#[derive(Clone, Debug)]
pub struct ResidualBlock {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
}

impl ResidualBlock {
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        let spec = ConvSpec::new(channels, channels, 3).padding(1);
        Ok(ResidualBlock {
            conv1: Conv2d::new(vb.pp("conv1"), spec)?,
            bn1: BatchNorm2d::new(vb.pp("bn1"), channels)?,
            conv2: Conv2d::new(vb.pp("conv2"), spec)?,
            bn2: BatchNorm2d::new(vb.pp("bn2"), channels)?,
        })
    }
}

impl ModuleT for ResidualBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            let y = self
                .conv1
                .forward_fused(x, Some(&self.bn1), Act::Relu, None)?;
            return self
                .conv2
                .forward_fused(&y, Some(&self.bn2), Act::None, Some(x));
        }
        let y = conv_bn(x, &self.conv1, &self.bn1, train, Act::Relu)?;
        let y = conv_bn(&y, &self.conv2, &self.bn2, train, Act::None)?;
        y + x
    }
}

/// The four 1-channel output convolutions shared by the reference networks,
/// under the state_dict names `pos_output`, `cos_output`, `sin_output`, `width_output`.
#[derive(Clone, Debug)]
pub struct GraspHeads {
    pos: Conv2d,
    cos: Conv2d,
    sin: Conv2d,
    width: Conv2d,
    /// The four heads as one conv (eval).
    fused: PrepCache,
}

impl GraspHeads {
    pub fn new(vb: VarBuilder, in_channels: usize, kernel: usize) -> Result<Self> {
        let spec = ConvSpec::new(in_channels, 1, kernel);
        Ok(GraspHeads {
            pos: Conv2d::new(vb.pp("pos_output"), spec)?,
            cos: Conv2d::new(vb.pp("cos_output"), spec)?,
            sin: Conv2d::new(vb.pp("sin_output"), spec)?,
            width: Conv2d::new(vb.pp("width_output"), spec)?,
            fused: PrepCache::default(),
        })
    }

    /// Every head on the same features.
    pub fn forward(&self, x: &Tensor) -> Result<GraspMaps> {
        self.forward_each(|_| Ok(x.clone()))
    }

    /// Every head on the same features, as one stacked conv (inference).
    pub fn forward_eval(&self, x: &Tensor) -> Result<GraspMaps> {
        let convs = [&self.pos, &self.cos, &self.sin, &self.width];
        let mut it = forward_stacked(&convs, &self.fused, x)?.into_iter();
        let mut next = || {
            it.next()
                .ok_or_else(|| candle_core::Error::Msg("heads: four outputs expected".into()))
        };
        Ok(GraspMaps {
            pos: next()?,
            cos: next()?,
            sin: next()?,
            width: next()?,
        })
    }

    /// Each head on its own view of the features (e.g. an independent dropout mask per head).
    pub fn forward_each(
        &self,
        mut input: impl FnMut(usize) -> Result<Tensor>,
    ) -> Result<GraspMaps> {
        Ok(GraspMaps {
            pos: self.pos.forward(&input(0)?)?,
            cos: self.cos.forward(&input(1)?)?,
            sin: self.sin.forward(&input(2)?)?,
            width: self.width.forward(&input(3)?)?,
        })
    }
}

#[derive(Clone, Debug)]
pub struct GrConvNet3 {
    cfg: GrConvNetConfig,
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
    conv3: Conv2d,
    bn3: BatchNorm2d,
    res: Vec<ResidualBlock>,
    conv4: ConvTranspose2d,
    bn4: BatchNorm2d,
    conv5: ConvTranspose2d,
    bn5: BatchNorm2d,
    conv6: ConvTranspose2d,
    heads: GraspHeads,
    dropout: Dropout,
}

impl GrConvNet3 {
    pub fn new(vb: VarBuilder, cfg: &GrConvNetConfig) -> Result<Self> {
        let c = cfg.channel_size;
        if c == 0 || cfg.input_channels == 0 {
            candle_core::bail!(
                "GR-ConvNet3 needs channel_size > 0 and input_channels > 0, got {cfg:?}"
            )
        }
        let res = (1..=5)
            .map(|i| ResidualBlock::new(vb.pp(format!("res{i}")), 4 * c))
            .collect::<Result<Vec<_>>>()?;
        Ok(GrConvNet3 {
            cfg: *cfg,
            conv1: Conv2d::new(
                vb.pp("conv1"),
                ConvSpec::new(cfg.input_channels, c, 9).padding(4),
            )?,
            bn1: BatchNorm2d::new(vb.pp("bn1"), c)?,
            conv2: Conv2d::new(
                vb.pp("conv2"),
                ConvSpec::new(c, 2 * c, 4).stride(2).padding(1),
            )?,
            bn2: BatchNorm2d::new(vb.pp("bn2"), 2 * c)?,
            conv3: Conv2d::new(
                vb.pp("conv3"),
                ConvSpec::new(2 * c, 4 * c, 4).stride(2).padding(1),
            )?,
            bn3: BatchNorm2d::new(vb.pp("bn3"), 4 * c)?,
            res,
            conv4: ConvTranspose2d::new(
                vb.pp("conv4"),
                ConvTransposeSpec::new(4 * c, 2 * c, 4)
                    .stride(2)
                    .padding(1)
                    .output_padding(1),
            )?,
            bn4: BatchNorm2d::new(vb.pp("bn4"), 2 * c)?,
            conv5: ConvTranspose2d::new(
                vb.pp("conv5"),
                ConvTransposeSpec::new(2 * c, c, 4)
                    .stride(2)
                    .padding(2)
                    .output_padding(1),
            )?,
            bn5: BatchNorm2d::new(vb.pp("bn5"), c)?,
            conv6: ConvTranspose2d::new(
                vb.pp("conv6"),
                ConvTransposeSpec::new(c, c, 9).padding(4),
            )?,
            heads: GraspHeads::new(vb, c, 2)?,
            dropout: Dropout { p: cfg.dropout },
        })
    }

    pub fn config(&self) -> &GrConvNetConfig {
        &self.cfg
    }
}

impl GraspNet for GrConvNet3 {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<GraspMaps> {
        let (_, c, h, w) = x.dims4()?;
        if c != self.cfg.input_channels || !h.is_multiple_of(4) || !w.is_multiple_of(4) {
            candle_core::bail!(
                "GR-ConvNet3 expects [N, {}, H, W] with H, W divisible by 4, got {:?}",
                self.cfg.input_channels,
                x.dims()
            )
        }
        if !train {
            let x = self
                .conv1
                .forward_fused(x, Some(&self.bn1), Act::Relu, None)?;
            let x = self
                .conv2
                .forward_fused(&x, Some(&self.bn2), Act::Relu, None)?;
            let mut x = self
                .conv3
                .forward_fused(&x, Some(&self.bn3), Act::Relu, None)?;
            for block in &self.res {
                x = block.forward_t(&x, false)?;
            }
            let x = self
                .conv4
                .forward_fused(&x, Some(&self.bn4), Act::Relu, None)?;
            let x = self
                .conv5
                .forward_fused(&x, Some(&self.bn5), Act::Relu, None)?;
            let x = self.conv6.forward_fused(&x, None, Act::None, None)?;
            return self.heads.forward_eval(&x);
        }
        let x = conv_bn(x, &self.conv1, &self.bn1, train, Act::Relu)?;
        let x = conv_bn(&x, &self.conv2, &self.bn2, train, Act::Relu)?;
        let mut x = conv_bn(&x, &self.conv3, &self.bn3, train, Act::Relu)?;
        for block in &self.res {
            x = block.forward_t(&x, train)?;
        }
        let x = conv_bn(&x, &self.conv4, &self.bn4, train, Act::Relu)?;
        let x = conv_bn(&x, &self.conv5, &self.bn5, train, Act::Relu)?;
        let x = self.conv6.forward(&x)?;
        // One nn.Dropout per head in the original: each draws its own mask.
        self.heads
            .forward_each(|_| self.dropout.forward_t(&x, train))
    }
}
