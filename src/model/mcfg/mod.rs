//! MCFG-Net (Huang, Xu, Cai, Shen, "A Multi-Scale Cross-Layer Fusion Method
//! for Robotic Grasping Detection", Technologies 2025, 13(8), 357).
//!
//! Encoder of three CBG blocks (X1 at full size, X2 at 1/2, X3 at 1/4), a
//! bottleneck of a residual block plus (variants `full`, `ii`) a residual
//! MSFEM, a decoder of three TBG blocks that concatenates one skip tensor
//! before each of its last two stages (X2 and X1, or with CFAM — variants
//! `full`, `iii` — X4 and X5 of the same widths), and four 1x1 heads.
//! Where the paper leaves a detail open, docs/mcfg-net.md says what was chosen.

pub mod blocks;
pub mod cfam;
pub mod msfem;

use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::VarBuilder;

use super::layers::{cat_channels, forward_stacked, Conv2d, ConvSpec, ConvTransposeSpec, Dropout};
use super::{GraspMaps, GraspNet, McfgVariant, ModelSpec};
use crate::kernels::PrepCache;
pub use blocks::{CbgBlock, ResBlock, TbgBlock};
pub use cfam::{Cfam, CfamConfig};
pub use msfem::{Msfem, MsfemBranch, MsfemConfig};

/// Everything that shapes an MCFG-Net.
#[derive(Clone, Debug, PartialEq)]
pub struct McfgConfig {
    pub variant: McfgVariant,
    pub in_channels: usize,
    /// Dropout before each head, training only.
    pub dropout: f32,
    /// Square input side the network is meant for (informative: any side
    /// divisible by 4 whose bottleneck the MSFEM can pool is accepted).
    pub input_size: usize,
    /// Widths of X1, X2, X3.
    pub enc_channels: [usize; 3],
    /// Widths of the three TBG stages.
    pub dec_channels: [usize; 3],
    pub msfem_groups: usize,
    pub cfam_reduced: usize,
    pub cfam_fc_ratio: usize,
}

impl McfgConfig {
    pub fn from_spec(spec: &ModelSpec) -> McfgConfig {
        McfgConfig {
            variant: spec.variant,
            in_channels: spec.in_channels(),
            dropout: spec.dropout,
            input_size: spec.input_size,
            enc_channels: [64, 128, 256],
            dec_channels: [128, 64, 32],
            msfem_groups: 4,
            cfam_reduced: 16,
            cfam_fc_ratio: 16,
        }
    }
}

/// The network. State-dict keys: `enc1..3.{conv,bn}`, `res.*`, `msfem.*`,
/// `cfam.*`, `dec1..3.{conv,bn}`, `{pos,cos,sin,width}_output`.
#[derive(Clone, Debug)]
pub struct McfgNet {
    in_channels: usize,
    enc1: CbgBlock,
    enc2: CbgBlock,
    enc3: CbgBlock,
    res: ResBlock,
    msfem: Option<Msfem>,
    cfam: Option<Cfam>,
    dec1: TbgBlock,
    dec2: TbgBlock,
    fuse3: CbgBlock,
    dec3: TbgBlock,
    heads: [Conv2d; 4],
    /// The four heads as one conv (eval).
    heads_fused: PrepCache,
    dropout: Dropout,
}

impl McfgNet {
    pub fn new(vb: VarBuilder, cfg: &McfgConfig) -> Result<Self> {
        let [e1, e2, e3] = cfg.enc_channels;
        let [d1, d2, d3] = cfg.dec_channels;
        if cfg.in_channels == 0 {
            candle_core::bail!("MCFG-Net needs at least one input channel")
        }
        let down = |i, o| ConvSpec::new(i, o, 4).stride(2).padding(1);
        let up = |i, o| ConvTransposeSpec::new(i, o, 4).stride(2).padding(1);
        let msfem = if cfg.variant.has_msfem() {
            let mc = MsfemConfig {
                channels: e3,
                groups: cfg.msfem_groups,
            };
            Some(Msfem::new(vb.pp("msfem"), &mc)?)
        } else {
            None
        };
        let cfam = if cfg.variant.has_cfam() {
            let cc = CfamConfig {
                in_channels: cfg.enc_channels,
                reduced: cfg.cfam_reduced,
                fc_ratio: cfg.cfam_fc_ratio,
                out_channels: [e2, e1],
            };
            Some(Cfam::new(vb.pp("cfam"), &cc)?)
        } else {
            None
        };
        let head = |name: &str| Conv2d::new(vb.pp(name), ConvSpec::new(d3, 1, 1));
        Ok(McfgNet {
            in_channels: cfg.in_channels,
            enc1: CbgBlock::new(vb.pp("enc1"), ConvSpec::new(cfg.in_channels, e1, 9).same())?,
            enc2: CbgBlock::new(vb.pp("enc2"), down(e1, e2))?,
            enc3: CbgBlock::new(vb.pp("enc3"), down(e2, e3))?,
            res: ResBlock::new(vb.pp("res"), e3)?,
            msfem,
            cfam,
            dec1: TbgBlock::new(vb.pp("dec1"), up(e3, d1))?,
            dec2: TbgBlock::new(vb.pp("dec2"), up(d1 + e2, d2))?,
            // The full-resolution skip is fused by a 1x1 CBG so that the 9x9
            // TBG runs on d2 channels: at d2 + e1 it alone would cost half of
            // the network's FLOPs (33 of 67 GFLOP at 224).
            fuse3: CbgBlock::new(vb.pp("fuse3"), ConvSpec::new(d2 + e1, d2, 1))?,
            dec3: TbgBlock::new(vb.pp("dec3"), ConvTransposeSpec::new(d2, d3, 9).padding(4))?,
            heads: [
                head("pos_output")?,
                head("cos_output")?,
                head("sin_output")?,
                head("width_output")?,
            ],
            heads_fused: PrepCache::default(),
            dropout: Dropout { p: cfg.dropout },
        })
    }

    fn check_input(&self, x: &Tensor) -> Result<()> {
        let (_, c, h, w) = x.dims4()?;
        if c != self.in_channels {
            candle_core::bail!(
                "MCFG-Net expects {} input channels, got {c}",
                self.in_channels
            )
        }
        // Two stride-2 stages must invert exactly for the skip concatenations.
        if h % 4 != 0 || w % 4 != 0 {
            candle_core::bail!("MCFG-Net needs an input side divisible by 4, got {h}x{w}")
        }
        if let Some(m) = &self.msfem {
            let min = 4 * m.min_side();
            if h < min || w < min {
                candle_core::bail!(
                    "MCFG-Net with MSFEM needs an input of at least {min}x{min}, got {h}x{w}"
                )
            }
        }
        Ok(())
    }
}

impl McfgNet {
    /// Everything before the heads: the last decoder stage's output.
    fn trunk_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.check_input(x)?;
        let x1 = self.enc1.forward_t(x, train)?;
        let x2 = self.enc2.forward_t(&x1, train)?;
        let x3 = self.enc3.forward_t(&x2, train)?;

        let mut b = self.res.forward_t(&x3, train)?;
        if let Some(m) = &self.msfem {
            b = m.forward_t(&b, train)?;
        }
        let (skip_half, skip_full) = match &self.cfam {
            Some(c) => c.forward_t(&x1, &x2, &x3, train)?,
            None => (x2, x1),
        };

        let y = self.dec1.forward_t(&b, train)?;
        let y = self
            .dec2
            .forward_t(&cat_channels(&[&y, &skip_half])?, train)?;
        let y = self
            .fuse3
            .forward_t(&cat_channels(&[&y, &skip_full])?, train)?;
        self.dec3.forward_t(&y, train)
    }
}

impl GraspNet for McfgNet {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<GraspMaps> {
        let y = self.trunk_t(x, train)?;
        if !train {
            let h = &self.heads;
            let [pos, cos, sin, width]: [Tensor; 4] =
                forward_stacked(&[&h[0], &h[1], &h[2], &h[3]], &self.heads_fused, &y)?
                    .try_into()
                    .map_err(|_| candle_core::Error::Msg("MCFG-Net: four heads expected".into()))?;
            return Ok(GraspMaps {
                pos,
                cos,
                sin,
                width,
            });
        }
        let head = |i: usize| -> Result<Tensor> {
            self.heads[i].forward(&self.dropout.forward_t(&y, train)?)
        };
        Ok(GraspMaps {
            pos: head(0)?,
            cos: head(1)?,
            sin: head(2)?,
            width: head(3)?,
        })
    }

    fn head_features(&self, x: &Tensor) -> Result<Option<Tensor>> {
        // Dropout is the identity in eval mode, so the heads read exactly this.
        self.trunk_t(x, false).map(Some)
    }
}
