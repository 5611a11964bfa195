//! Multi-scale spatial feature enhancement module (MSFEM), the bottleneck
//! stage of MCFG-Net: split the channels into groups, look at group `i` at
//! `1/2^i` of the resolution (adaptive max pooling), enhance each group with a
//! depthwise-separable conv and a 1x5 / 5x1 asymmetric pair, bring every group
//! back to full size, concatenate and mix with a 1x1 conv; the module output
//! is added to its input.

use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::VarBuilder;

use super::blocks::adaptive_max_pool2d;
use crate::kernels::Act;
use crate::model::layers::{cat_channels, resize_bilinear, BatchNorm2d, Conv2d, ConvSpec};

/// Width and split of an MSFEM.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MsfemConfig {
    /// Input and output channels.
    pub channels: usize,
    /// Channel groups; group `i` is pooled by `2^i` (group 0 stays at full size).
    pub groups: usize,
}

/// One group's path: `d = GELU(BN(pw(dw(pool(x)))))`, `y = d + conv5x1(conv1x5(d))`.
/// Keys: `dw`, `pw`, `bn`, `conv1x5`, `conv5x1`.
#[derive(Clone, Debug)]
pub struct MsfemBranch {
    /// Pooling factor of this group (1, 2, 4, 8 for the paper's four groups).
    factor: usize,
    dw: Conv2d,
    pw: Conv2d,
    bn: BatchNorm2d,
    conv1x5: Conv2d,
    conv5x1: Conv2d,
}

impl MsfemBranch {
    pub fn new(vb: VarBuilder, channels: usize, factor: usize) -> Result<Self> {
        let c = channels;
        Ok(MsfemBranch {
            factor,
            dw: Conv2d::new(vb.pp("dw"), ConvSpec::new(c, c, 3).same().groups(c))?,
            pw: Conv2d::new(vb.pp("pw"), ConvSpec::new(c, c, 1))?,
            bn: BatchNorm2d::new(vb.pp("bn"), c)?,
            conv1x5: Conv2d::new(
                vb.pp("conv1x5"),
                ConvSpec::new(c, c, 1).kernel_hw(1, 5).same(),
            )?,
            conv5x1: Conv2d::new(
                vb.pp("conv5x1"),
                ConvSpec::new(c, c, 1).kernel_hw(5, 1).same(),
            )?,
        })
    }
}

impl ModuleT for MsfemBranch {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (_, _, h, w) = x.dims4()?;
        let (ph, pw) = (h / self.factor, w / self.factor);
        if ph == 0 || pw == 0 {
            candle_core::bail!(
                "MSFEM: a {h}x{w} bottleneck cannot be pooled by {}",
                self.factor
            )
        }
        let p = if self.factor == 1 {
            x.clone()
        } else {
            adaptive_max_pool2d(x, ph, pw)?
        };
        let y = if train {
            let d = self.pw.forward(&self.dw.forward(&p)?)?;
            let d = self.bn.forward_act(&d, train, Act::Gelu)?;
            (&d + self.conv5x1.forward(&self.conv1x5.forward(&d)?)?)?
        } else {
            let d = self.dw.forward(&p)?;
            let d = self.pw.forward_fused(&d, Some(&self.bn), Act::Gelu, None)?;
            let e = self.conv1x5.forward_fused(&d, None, Act::None, None)?;
            self.conv5x1.forward_fused(&e, None, Act::None, Some(&d))?
        };
        if self.factor == 1 {
            Ok(y)
        } else {
            resize_bilinear(&y, h, w, false)
        }
    }
}

/// The module. Keys: `branches.<i>.*`, `fuse`.
#[derive(Clone, Debug)]
pub struct Msfem {
    group_channels: usize,
    branches: Vec<MsfemBranch>,
    fuse: Conv2d,
}

impl Msfem {
    pub fn new(vb: VarBuilder, cfg: &MsfemConfig) -> Result<Self> {
        if cfg.groups == 0 || !cfg.channels.is_multiple_of(cfg.groups) {
            candle_core::bail!(
                "MSFEM: {} channels do not split into {} groups",
                cfg.channels,
                cfg.groups
            )
        }
        let group_channels = cfg.channels / cfg.groups;
        let vbb = vb.pp("branches");
        let branches = (0..cfg.groups)
            .map(|i| MsfemBranch::new(vbb.pp(i.to_string()), group_channels, 1 << i))
            .collect::<Result<Vec<_>>>()?;
        let fuse = Conv2d::new(vb.pp("fuse"), ConvSpec::new(cfg.channels, cfg.channels, 1))?;
        Ok(Msfem {
            group_channels,
            branches,
            fuse,
        })
    }

    /// Smallest bottleneck side the deepest group can pool.
    pub fn min_side(&self) -> usize {
        1 << (self.branches.len().saturating_sub(1))
    }
}

impl ModuleT for Msfem {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let outs = self
            .branches
            .iter()
            .enumerate()
            .map(|(i, b)| {
                b.forward_t(
                    &x.narrow(1, i * self.group_channels, self.group_channels)?,
                    train,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let joined = cat_channels(&outs.iter().collect::<Vec<_>>())?;
        if train {
            return x + self.fuse.forward(&joined)?;
        }
        // The residual add in the conv's output pass: candle's add is one
        // more pass over the bottleneck, on one thread.
        self.fuse.forward_fused(&joined, None, Act::None, Some(x))
    }
}
