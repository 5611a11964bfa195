//! The plain building blocks of MCFG-Net: CBG (conv + BN + GELU) for the
//! encoder, TBG (transposed conv + BN + GELU) for the decoder, the residual
//! block of the bottleneck, and the pooling helpers the two modules share.

use candle_core::{Module, ModuleT, Result, Tensor, D};
use candle_nn::VarBuilder;

use crate::kernels::Act;
use crate::model::layers::{
    amax_keepdim, max_pool2d, BatchNorm2d, Conv2d, ConvSpec, ConvTranspose2d, ConvTransposeSpec,
};

/// Conv + BatchNorm + GELU (tanh). Keys: `<name>.conv.*`, `<name>.bn.*`.
#[derive(Clone, Debug)]
pub struct CbgBlock {
    conv: Conv2d,
    bn: BatchNorm2d,
}

impl CbgBlock {
    pub fn new(vb: VarBuilder, cfg: ConvSpec) -> Result<Self> {
        let conv = Conv2d::new(vb.pp("conv"), cfg)?;
        let bn = BatchNorm2d::new(vb.pp("bn"), cfg.out_channels)?;
        Ok(CbgBlock { conv, bn })
    }
}

impl ModuleT for CbgBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if train {
            self.bn
                .forward_act(&self.conv.forward(x)?, train, Act::Gelu)
        } else {
            self.conv.forward_fused(x, Some(&self.bn), Act::Gelu, None)
        }
    }
}

/// Transposed conv + BatchNorm + GELU (tanh). Keys: `<name>.conv.*`, `<name>.bn.*`.
#[derive(Clone, Debug)]
pub struct TbgBlock {
    conv: ConvTranspose2d,
    bn: BatchNorm2d,
}

impl TbgBlock {
    pub fn new(vb: VarBuilder, cfg: ConvTransposeSpec) -> Result<Self> {
        let conv = ConvTranspose2d::new(vb.pp("conv"), cfg)?;
        let bn = BatchNorm2d::new(vb.pp("bn"), cfg.out_channels)?;
        Ok(TbgBlock { conv, bn })
    }
}

impl ModuleT for TbgBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if train {
            self.bn
                .forward_act(&self.conv.forward(x)?, train, Act::Gelu)
        } else {
            self.conv.forward_fused(x, Some(&self.bn), Act::Gelu, None)
        }
    }
}

/// GR-ConvNet-style residual block, `x + BN(conv(GELU(BN(conv(x)))))`, 3x3
/// "same" convs at constant width. Keys: `conv1`, `bn1`, `conv2`, `bn2`.
#[derive(Clone, Debug)]
pub struct ResBlock {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
}

impl ResBlock {
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        let spec = ConvSpec::new(channels, channels, 3).same();
        Ok(ResBlock {
            conv1: Conv2d::new(vb.pp("conv1"), spec)?,
            bn1: BatchNorm2d::new(vb.pp("bn1"), channels)?,
            conv2: Conv2d::new(vb.pp("conv2"), spec)?,
            bn2: BatchNorm2d::new(vb.pp("bn2"), channels)?,
        })
    }
}

impl ModuleT for ResBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            let y = self
                .conv1
                .forward_fused(x, Some(&self.bn1), Act::Gelu, None)?;
            return self
                .conv2
                .forward_fused(&y, Some(&self.bn2), Act::None, Some(x));
        }
        let y = self
            .bn1
            .forward_act(&self.conv1.forward(x)?, train, Act::Gelu)?;
        let y = self.bn2.forward_t(&self.conv2.forward(&y)?, train)?;
        x + y
    }
}

/// `F.adaptive_max_pool2d(x, (out_h, out_w))`. Integer ratios take the fast
/// (and backward-capable) strided max pool; other sizes use PyTorch's windows
/// `[floor(i*n/o), ceil((i+1)*n/o))`, built from narrows so they also backprop.
pub fn adaptive_max_pool2d(x: &Tensor, out_h: usize, out_w: usize) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    if out_h == 0 || out_w == 0 || out_h > h || out_w > w {
        candle_core::bail!("adaptive max pool {h}x{w} -> {out_h}x{out_w} is not a reduction")
    }
    if h % out_h == 0 && w % out_w == 0 {
        let k = (h / out_h, w / out_w);
        return max_pool2d(x, k);
    }
    let rows = adaptive_max_1d(x, 2, out_h)?;
    adaptive_max_1d(&rows, 3, out_w)
}

fn adaptive_max_1d(x: &Tensor, dim: usize, out: usize) -> Result<Tensor> {
    let n = x.dim(dim)?;
    if n == out {
        return Ok(x.clone());
    }
    let parts = (0..out)
        .map(|i| {
            let start = i * n / out;
            let end = ((i + 1) * n).div_ceil(out);
            x.narrow(dim, start, end - start)?.max_keepdim(dim)
        })
        .collect::<Result<Vec<_>>>()?;
    Tensor::cat(&parts, dim)
}

/// Global average and max over the spatial axes: two `[N, C]` tensors (the
/// max with `amax`'s gradient: CFAM takes it over maps with tied maxima).
pub fn global_avg_max(x: &Tensor) -> Result<(Tensor, Tensor)> {
    let flat = x.flatten_from(2)?;
    Ok((flat.mean(D::Minus1)?, amax_keepdim(&flat, 2)?.squeeze(2)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn adaptive_pool_uneven_windows_match_pytorch() {
        // PyTorch's adaptive windows, in numpy (torch is not installed here):
        //   x = np.arange(25.).reshape(5, 5); win = lambda n, o: [(i*n//o, -(-(i+1)*n//o)) for i in range(o)]
        //   [[x[a:b, c:d].max() for c, d in win(5, 3)] for a, b in win(5, 2)]  # [[11,13,14],[21,23,24]]
        let x = Tensor::arange(0f32, 25.0, &Device::Cpu)
            .unwrap()
            .reshape((1, 1, 5, 5))
            .unwrap();
        let y = adaptive_max_pool2d(&x, 2, 3).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(got, vec![11., 13., 14., 21., 23., 24.]);
    }

    #[test]
    fn adaptive_pool_integer_ratio_is_max_pool() {
        let x = Tensor::arange(0f32, 16.0, &Device::Cpu)
            .unwrap()
            .reshape((1, 1, 4, 4))
            .unwrap();
        let y = adaptive_max_pool2d(&x, 2, 2).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(got, vec![5., 7., 13., 15.]);
        assert!(adaptive_max_pool2d(&x, 8, 2).is_err());
    }
}
