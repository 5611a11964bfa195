//! GG-CNN: class `GGCNN` of dougsm/ggcnn (`models/ggcnn.py`), written from its
//! model card. Three strided convs down to 1/12 resolution, three transposed
//! convs back up (to `H + 1`), ReLU after each of the six, and four unpadded
//! 2x2 heads that land on `H x W`. No BatchNorm, no dropout: `train` only picks the
//! autograd-capable (unfused) path.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::grconvnet::GraspHeads;
use super::layers::{Conv2d, ConvSpec, ConvTranspose2d, ConvTransposeSpec};
use super::{GraspMaps, GraspNet};
use crate::kernels::Act;

#[derive(Clone, Debug)]
pub struct Ggcnn {
    input_channels: usize,
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    convt1: ConvTranspose2d,
    convt2: ConvTranspose2d,
    convt3: ConvTranspose2d,
    heads: GraspHeads,
}

impl Ggcnn {
    pub fn new(vb: VarBuilder, input_channels: usize) -> Result<Self> {
        if input_channels == 0 {
            candle_core::bail!("GG-CNN needs input_channels > 0")
        }
        let down = |name: &str, cin, cout, k, s, p| {
            Conv2d::new(
                vb.pp(name),
                ConvSpec::new(cin, cout, k).stride(s).padding(p),
            )
        };
        let up = |name: &str, cin, cout, k, s, p| {
            ConvTranspose2d::new(
                vb.pp(name),
                ConvTransposeSpec::new(cin, cout, k)
                    .stride(s)
                    .padding(p)
                    .output_padding(1),
            )
        };
        Ok(Ggcnn {
            input_channels,
            conv1: down("conv1", input_channels, 32, 9, 3, 3)?,
            conv2: down("conv2", 32, 16, 5, 2, 2)?,
            conv3: down("conv3", 16, 8, 3, 2, 1)?,
            convt1: up("convt1", 8, 8, 3, 2, 1)?,
            convt2: up("convt2", 8, 16, 5, 2, 2)?,
            convt3: up("convt3", 16, 32, 9, 3, 3)?,
            heads: GraspHeads::new(vb, 32, 2)?,
        })
    }
}

impl GraspNet for Ggcnn {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<GraspMaps> {
        let (_, c, h, w) = x.dims4()?;
        // The decoder only lands back on H x W when H and W are multiples of 12.
        if c != self.input_channels || !h.is_multiple_of(12) || !w.is_multiple_of(12) {
            candle_core::bail!(
                "GG-CNN expects [N, {}, H, W] with H, W divisible by 12, got {:?}",
                self.input_channels,
                x.dims()
            )
        }
        if !train {
            let relu = |c: &Conv2d, x: &Tensor| c.forward_fused(x, None, Act::Relu, None);
            let relu_t =
                |c: &ConvTranspose2d, x: &Tensor| c.forward_fused(x, None, Act::Relu, None);
            let x = relu(&self.conv3, &relu(&self.conv2, &relu(&self.conv1, x)?)?)?;
            let x = relu_t(
                &self.convt3,
                &relu_t(&self.convt2, &relu_t(&self.convt1, &x)?)?,
            )?;
            return self.heads.forward_eval(&x);
        }
        let x = self.conv1.forward(x)?.relu()?;
        let x = self.conv2.forward(&x)?.relu()?;
        let x = self.conv3.forward(&x)?.relu()?;
        let x = self.convt1.forward(&x)?.relu()?;
        let x = self.convt2.forward(&x)?.relu()?;
        let x = self.convt3.forward(&x)?.relu()?;
        self.heads.forward(&x)
    }
}
