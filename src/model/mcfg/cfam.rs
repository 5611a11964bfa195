//! Cascade fusion attention module (CFAM): fuses the three encoder stages
//! X1, X2, X3 into the two skip tensors X4 (X2's size and width) and X5 (X1's
//! size and width) that replace X2 and X1 on the skip connections.
//!
//! Reduce each stage with a 1x1 conv, bring them to X1's resolution,
//! concatenate (F); weight F by a spatial map (three dilated 3x3 convs summed,
//! channel-wise mean and max, 1x1 conv, sigmoid) and, separately, by channel
//! weights (global mean and max through one shared two-layer FC, summed,
//! sigmoid); add the two weighted copies and project with 1x1 convs.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::blocks::{adaptive_max_pool2d, global_avg_max};
use crate::kernels::{self, gates, Act, PrepCache};
use crate::model::layers::{
    amax_keepdim, cat_channels, forward_summed, gelu_tanh, resize_bilinear, Conv2d, ConvSpec,
    Linear,
};

/// Widths of a CFAM.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CfamConfig {
    /// Channels of X1, X2, X3.
    pub in_channels: [usize; 3],
    /// Width each stage is reduced to before the concatenation.
    pub reduced: usize,
    /// Hidden width of the shared FC is `3 * reduced / fc_ratio` (at least 1).
    pub fc_ratio: usize,
    /// Channels of X4 (joins the decoder at X2's size) and X5 (at X1's size).
    pub out_channels: [usize; 2],
}

/// The module. Keys: `reduce_x1..3`, `dilated.{0,1,2}`, `spatial`, `fc1`, `fc2`, `out_x4`, `out_x5`.
#[derive(Clone, Debug)]
pub struct Cfam {
    reduce: [Conv2d; 3],
    dilated: Vec<Conv2d>,
    /// The three dilated convs packed as one (see [`forward_summed`]).
    dilated_sum: PrepCache,
    spatial: Conv2d,
    fc1: Linear,
    fc2: Linear,
    out_x4: Conv2d,
    out_x5: Conv2d,
}

impl Cfam {
    pub fn new(vb: VarBuilder, cfg: &CfamConfig) -> Result<Self> {
        let r = cfg.reduced;
        let fused = 3 * r;
        let hidden = (fused / cfg.fc_ratio.max(1)).max(1);
        let reduce_one = |i: usize| {
            Conv2d::new(
                vb.pp(format!("reduce_x{}", i + 1)),
                ConvSpec::new(cfg.in_channels[i], r, 1),
            )
        };
        let vbd = vb.pp("dilated");
        let dilated = (1..=3)
            .map(|d| {
                Conv2d::new(
                    vbd.pp((d - 1).to_string()),
                    ConvSpec::new(fused, fused, 3).dilation(d).same(),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Cfam {
            reduce: [reduce_one(0)?, reduce_one(1)?, reduce_one(2)?],
            dilated,
            dilated_sum: PrepCache::default(),
            spatial: Conv2d::new(vb.pp("spatial"), ConvSpec::new(2, 1, 1))?,
            fc1: Linear::new(vb.pp("fc1"), fused, hidden, true)?,
            fc2: Linear::new(vb.pp("fc2"), hidden, fused, true)?,
            out_x4: Conv2d::new(
                vb.pp("out_x4"),
                ConvSpec::new(fused, cfg.out_channels[0], 1),
            )?,
            out_x5: Conv2d::new(
                vb.pp("out_x5"),
                ConvSpec::new(fused, cfg.out_channels[1], 1),
            )?,
        })
    }

    fn shared_fc(&self, v: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&gelu_tanh(&self.fc1.forward(v)?)?)
    }

    /// `(X1, X2, X3) -> (X4, X5)`; X4 has X2's spatial size, X5 has X1's.
    /// At inference on CPU the convs run fused (cached weights, the dilated
    /// sum as one conv) and the gates as one-pass kernels ([`gates`]); the
    /// composed candle ops remain for training (autograd) and other devices.
    pub fn forward_t(
        &self,
        x1: &Tensor,
        x2: &Tensor,
        x3: &Tensor,
        train: bool,
    ) -> Result<(Tensor, Tensor)> {
        let fast = !train && kernels::serves(&[x1, x2, x3]);
        let conv = |c: &Conv2d, x: &Tensor, res: Option<&Tensor>| -> Result<Tensor> {
            match (fast, res) {
                (true, _) => c.forward_fused(x, None, Act::None, res),
                (false, None) => c.forward(x),
                (false, Some(r)) => c.forward(x)? + r,
            }
        };
        let (_, _, h, w) = x1.dims4()?;
        let (_, _, h2, w2) = x2.dims4()?;
        // A 1x1 conv commutes with bilinear resizing, so reduce first and
        // resize the narrow tensors.
        let r1 = conv(&self.reduce[0], x1, None)?;
        let r2 = resize_bilinear(&conv(&self.reduce[1], x2, None)?, h, w, false)?;
        let r3 = resize_bilinear(&conv(&self.reduce[2], x3, None)?, h, w, false)?;
        let f = cat_channels(&[&r1, &r2, &r3])?;

        let s = if fast {
            let convs: Vec<&Conv2d> = self.dilated.iter().collect();
            forward_summed(&convs, &self.dilated_sum, &f)?
        } else {
            let mut s = conv(&self.dilated[0], &f, None)?;
            for c in &self.dilated[1..] {
                s = conv(c, &f, Some(&s))?;
            }
            s
        };
        let (n, c) = (f.dim(0)?, f.dim(1)?);
        let g = if fast {
            let wv: Vec<f32> = self.spatial.weight().flatten_all()?.to_vec1()?;
            let b = match self.spatial.bias() {
                Some(b) => b.to_vec1::<f32>()?[0],
                None => 0.0,
            };
            let spatial = gates::channel_pool_gate(&s, [wv[0], wv[1]], b)?;
            // The gate kernel is this 1x1 conv (with the pooling and sigmoid).
            self.spatial.record(&s, &spatial)?;
            let both = self.shared_fc(&gates::global_mean_max(&f)?)?;
            let channel =
                candle_nn::ops::sigmoid(&(both.narrow(0, 0, n)? + both.narrow(0, n, n)?)?)?;
            gates::apply_gates(&s, &f, &spatial, &channel)?
        } else {
            // Training (or another device): autograd through the gates. On
            // the CPU kernels the channel pooling and the gated sum are ops
            // with their own backward passes (`kernels::gates_train`).
            let kernel_gates = kernels::serves(&[&s, &f]);
            let pooled = if kernel_gates {
                kernels::channel_mean_max(&s)?
            } else {
                cat_channels(&[&s.mean_keepdim(1)?, &amax_keepdim(&s, 1)?])?
            };
            let spatial = candle_nn::ops::sigmoid(&self.spatial.forward(&pooled)?)?;
            let (avg, max) = global_avg_max(&f)?;
            // One call on both descriptors: the FC is shared, and the layer table
            // must list its parameters once. Rows do not mix, so frames stay apart.
            let both = self.shared_fc(&Tensor::cat(&[&avg, &max], 0)?)?;
            let channel =
                candle_nn::ops::sigmoid(&(both.narrow(0, 0, n)? + both.narrow(0, n, n)?)?)?;
            if kernel_gates {
                kernels::apply_gates_train(&s, &f, &spatial, &channel)?
            } else {
                // Paper 3.4: X_spatial = X_multi (x) W_spatial, the dilated sum gated.
                let fs = s.broadcast_mul(&spatial)?;
                (fs + f.broadcast_mul(&channel.reshape((n, c, 1, 1))?)?)?
            }
        };
        let x5 = conv(&self.out_x5, &g, None)?;
        let pooled = if fast && h % h2 == 0 && w % w2 == 0 {
            gates::max_pool(&g, (h / h2, w / w2))?
        } else {
            adaptive_max_pool2d(&g, h2, w2)?
        };
        let x4 = conv(&self.out_x4, &pooled, None)?;
        Ok((x4, x5))
    }
}
