//! BatchNorm2d with PyTorch key names, recorded for `model-info`.

use candle_core::{ModuleT, Result, Tensor};
use candle_nn::{BatchNormConfig, VarBuilder};

use crate::model::summary::{self, LayerRecord};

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
