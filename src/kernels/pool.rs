//! Max pooling over non-overlapping windows with a backward pass, for
//! training (the forward is [`gates::max_pool`]'s).
//!
//! Composed from candle ops (a reshape and two `max_keepdim`), the pool and its
//! adjoint cost several passes over the input and candle's strided
//! reductions. Here the backward pass routes each window's gradient to its
//! first maximum in row-major order, as PyTorch's `max_pool2d` does (candle's
//! `max` backward hands it to every tied element).

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::eltwise::contiguous_slice;
use super::gates::MaxPool;

/// `nn.MaxPool2d(k, stride = k)` of `[n, c, h, w]` (trailing rows and
/// columns dropped), with a backward pass.
pub fn max_pool_train(x: &Tensor, k: (usize, usize)) -> Result<Tensor> {
    x.contiguous()?.apply_op1(MaxPoolTrain(k))
}

struct MaxPoolTrain((usize, usize));

impl CustomOp1 for MaxPoolTrain {
    fn name(&self) -> &'static str {
        "graspd-max-pool-train"
    }
    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        MaxPool(self.0).cpu_fwd(st, l)
    }
    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        // The forward's maxima (`res`) tell each window which element won.
        let dx = arg.contiguous()?.apply_op3_no_bwd(
            &res.contiguous()?,
            &grad.contiguous()?,
            &MaxPoolGrad(self.0),
        )?;
        Ok(Some(dx))
    }
}

/// `dx` of the pool; arguments `(x, maxima, dy)`.
struct MaxPoolGrad((usize, usize));

impl CustomOp3 for MaxPoolGrad {
    fn name(&self) -> &'static str {
        "graspd-max-pool-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l1.shape().dims4()?;
        let (kh, kw) = self.0;
        let (ho, wo) = (h / kh, w / kw);
        let x = contiguous_slice(s1, l1)?;
        let (maxima, dy) = (contiguous_slice(s2, l2)?, contiguous_slice(s3, l3)?);
        let pooled = n * c * ho * wo;
        if maxima.len() != pooled || dy.len() != pooled {
            candle_core::bail!(
                "max pool backward: {pooled} windows, {} maxima, {} gradients",
                maxima.len(),
                dy.len()
            )
        }
        let mut dx = vec![0f32; x.len()];
        dx.par_chunks_mut(h * w).enumerate().for_each(|(p, dst)| {
            let src = &x[p * h * w..][..h * w];
            for oy in 0..ho {
                for ox in 0..wo {
                    let o = (p * ho + oy) * wo + ox;
                    let m = maxima[o];
                    // Row-major scan of the window; the first element equal
                    // to the forward's maximum takes the whole gradient.
                    let hit = (0..kh)
                        .flat_map(|r| (0..kw).map(move |q| (oy * kh + r) * w + ox * kw + q))
                        .find(|&i| src[i] == m);
                    if let Some(i) = hit {
                        dst[i] = dy[o];
                    }
                }
            }
        });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn gradient_goes_to_the_first_maximum_of_each_window() {
        // One 4x5 plane, 2x2 windows (the last column dropped); the top-right
        // window has a tie, which PyTorch resolves to the first in row-major order.
        #[rustfmt::skip]
        let v = vec![
            1.0f32, 5.0, 2.0, 7.0, 9.0,
            3.0,    4.0, 7.0, 0.0, 9.0,
            0.0,    0.0, 1.0, 1.0, 9.0,
            8.0,    2.0, 1.0, 3.0, 9.0,
        ];
        let x =
            Var::from_tensor(&Tensor::from_vec(v, (1, 1, 4, 5), &Device::Cpu).unwrap()).unwrap();
        let y = max_pool_train(x.as_tensor(), (2, 2)).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(got, vec![5.0, 7.0, 8.0, 3.0]);
        let r =
            Tensor::from_vec(vec![10f32, 20.0, 30.0, 40.0], (1, 1, 2, 2), &Device::Cpu).unwrap();
        let grads = (y * r).unwrap().sum_all().unwrap().backward().unwrap();
        let dx: Vec<f32> = grads
            .get(x.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        #[rustfmt::skip]
        let want = vec![
            0.0f32, 10.0, 0.0, 20.0, 0.0,
            0.0,    0.0,  0.0, 0.0,  0.0,
            0.0,    0.0,  0.0, 0.0,  0.0,
            30.0,   0.0,  0.0, 40.0, 0.0,
        ];
        assert_eq!(dx, want);
    }
}
