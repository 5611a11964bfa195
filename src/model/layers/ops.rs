//! Linear, dropout (seeded), GELU, bilinear resize with a backward pass, and
//! channel concatenation.

use candle_core::{DType, Module, ModuleT, Result, Tensor, D};
use candle_nn::VarBuilder;

use crate::kernels;
use crate::model::summary::{self, LayerRecord};

/// `nn.Linear`: weight `[out, in]`, bias `[out]`.
#[derive(Clone, Debug)]
pub struct Linear {
    name: String,
    inner: candle_nn::Linear,
    params: usize,
}

impl Linear {
    pub fn new(
        vb: VarBuilder,
        in_features: usize,
        out_features: usize,
        bias: bool,
    ) -> Result<Self> {
        let bound = 1.0 / (in_features as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let name = vb.prefix();
        let w = vb.get_with_hints((out_features, in_features), "weight", init)?;
        let b = if bias {
            Some(vb.get_with_hints(out_features, "bias", init)?)
        } else {
            None
        };
        let params = w.elem_count() + b.as_ref().map_or(0, |b| b.elem_count());
        Ok(Linear {
            name,
            inner: candle_nn::Linear::new(w, b),
            params,
        })
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.inner.forward(x)?;
        if summary::recording() {
            let flops = 2 * (self.params as u64) * (x.elem_count() / x.dim(D::Minus1)?) as u64;
            summary::record(LayerRecord::new(
                &self.name,
                "Linear",
                x,
                &y,
                self.params,
                flops,
            ));
        }
        Ok(y)
    }
}

/// Dropout that is the identity outside training (PyTorch `nn.Dropout`).
///
/// Masks come from a per-thread seeded source once [`set_dropout_seed`] has been
/// called on the thread (training does, so a run is reproducible from its seed and
/// a checkpoint can store [`dropout_state`]); otherwise from candle's unseeded RNG.
#[derive(Clone, Copy, Debug)]
pub struct Dropout {
    pub p: f32,
}

thread_local! {
    static DROPOUT_STATE: std::cell::Cell<Option<u64>> = const { std::cell::Cell::new(None) };
}

/// Seed (or, with `None`, unseed) this thread's dropout masks.
pub fn set_dropout_seed(state: Option<u64>) {
    DROPOUT_STATE.with(|s| s.set(state));
}

/// The state of this thread's seeded dropout source, to save in a checkpoint.
pub fn dropout_state() -> Option<u64> {
    DROPOUT_STATE.with(|s| s.get())
}

impl ModuleT for Dropout {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !(train && self.p > 0.0) {
            return Ok(x.clone());
        }
        let Some(state) = dropout_state() else {
            return candle_nn::ops::dropout(x, self.p);
        };
        let mut rng = crate::rng::Rng::from_state(state);
        let scale = 1.0 / (1.0 - self.p);
        // Keep an element when its 24-bit uniform draw is >= p (probability 1 - p).
        let threshold = (self.p as f64 * (1u64 << 24) as f64) as u64;
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| {
                if rng.next_u64() >> 40 >= threshold {
                    scale
                } else {
                    0.0
                }
            })
            .collect();
        set_dropout_seed(Some(rng.state()));
        let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
        x * mask
    }
}

/// GELU with the tanh approximation (`nn.GELU(approximate="tanh")`).
pub fn gelu_tanh(x: &Tensor) -> Result<Tensor> {
    // candle's `gelu` (the tanh form too) runs single-threaded with a scalar tanh.
    kernels::gelu(x)
}

/// Max pooling of `[N, C, H, W]` over non-overlapping `(kh, kw)` windows
/// (stride = kernel, trailing rows and columns dropped, as `nn.MaxPool2d`).
///
/// candle's own `max_pool2d` backward (0.11) multiplies each window's gradient
/// by (its number of maxima) / (kh * kw) instead of dividing by the number of
/// maxima: a unique maximum gets 1/4 of its gradient through a 2x2 pool, 1/64
/// through an 8x8 one. So while gradients are tracked, CPU f32 tensors take
/// [`kernels::max_pool_train`] (the whole gradient to each window's first
/// maximum, as PyTorch); elsewhere the windows become axes of a reshape and
/// are reduced with `max`, whose backward hands the whole gradient to the
/// maximum (to each of tied maxima). Inference keeps candle's pooling kernel:
/// the forwards are the same maxima.
pub fn max_pool2d(x: &Tensor, (kh, kw): (usize, usize)) -> Result<Tensor> {
    if !x.track_op() {
        return x.max_pool2d_with_stride((kh, kw), (kh, kw));
    }
    let (n, c, h, w) = x.dims4()?;
    let (oh, ow) = (h / kh, w / kw);
    if oh == 0 || ow == 0 {
        candle_core::bail!("max pool {kh}x{kw} of a {h}x{w} input")
    }
    if kernels::serves(&[x]) {
        return kernels::max_pool_train(x, (kh, kw));
    }
    let x = if (oh * kh, ow * kw) == (h, w) {
        x.clone()
    } else {
        x.narrow(2, 0, oh * kh)?.narrow(3, 0, ow * kw)?
    };
    x.contiguous()?
        .reshape((n, c, oh, kh, ow, kw))?
        .max_keepdim(5)?
        .max_keepdim(3)?
        .reshape((n, c, oh, ow))
}

/// `x.max_keepdim(dim)` with the gradient of PyTorch's `amax`: split evenly
/// among tied maxima. candle's `max` backward gives each tied element the whole
/// gradient, so k ties pass on k times it; ties are common where the maximum is
/// taken over an upsampled map (bilinear upsampling by 4 repeats its border
/// rows and columns, as in CFAM's channel descriptor of the resized X3).
pub fn amax_keepdim(x: &Tensor, dim: usize) -> Result<Tensor> {
    let m = x.max_keepdim(dim)?;
    if !x.track_op() {
        return Ok(m);
    }
    let m = m.detach();
    let ties = x.broadcast_eq(&m)?.to_dtype(x.dtype())?;
    let share = ties.broadcast_div(&ties.sum_keepdim(dim)?)?.detach();
    let t = (x * share)?.sum_keepdim(dim)?;
    // The value stays the exact maximum (t - t is 0); the gradient is t's.
    m + (&t - t.detach())?
}

/// Bilinear resize of `[N, C, H, W]` to `(out_h, out_w)`, PyTorch
/// `F.interpolate(mode="bilinear")` semantics for either `align_corners`.
/// Both forms have a backward pass (candle's `upsample_bilinear2d` has none).
pub fn resize_bilinear(
    x: &Tensor,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    if (h, w) == (out_h, out_w) {
        return Ok(x.clone());
    }
    if kernels::serves(&[x]) {
        return kernels::resize_bilinear(x, out_h, out_w, align_corners);
    }
    kernels::resize::resize_by_matrices(x, out_h, out_w, align_corners)
}

/// Concatenate along channels, checking spatial sizes agree (a silent broadcast
/// here would be an architecture bug).
pub fn cat_channels(xs: &[&Tensor]) -> Result<Tensor> {
    kernels::cat_channels(xs)
}

/// Convert any float dtype to f32 (weights are stored f32; this is a guard for
/// callers that hand us f16/bf16 tensors).
pub fn to_f32(x: &Tensor) -> Result<Tensor> {
    if x.dtype() == DType::F32 {
        Ok(x.clone())
    } else {
        x.to_dtype(DType::F32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn max_pool_sends_the_whole_gradient_to_each_maximum() {
        // PyTorch (F.max_pool2d(x, 2) of this x, loss (pool * w).sum()):
        // x.grad is w at each window's maximum and 0 elsewhere.
        let dev = Device::Cpu;
        let x0 = Tensor::new(
            &[[[
                [1f32, 5., 2., 0.],
                [3., 4., 7., 1.],
                [0., 2., 1., 9.],
                [8., 1., 3., 2.],
                [6., 6., 6., 6.],
            ]]],
            &dev,
        )
        .unwrap();
        let x = candle_core::Var::from_tensor(&x0).unwrap();
        let w = Tensor::new(&[[[[10f32, 20.], [30., 40.]]]], &dev).unwrap();
        let y = max_pool2d(x.as_tensor(), (2, 2)).unwrap();
        // Inference (no gradient tracked) gives the same maxima.
        let eval = max_pool2d(&x0, (2, 2)).unwrap();
        let maxima: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(maxima, vec![5., 7., 8., 9.]);
        assert_eq!(
            eval.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            maxima
        );
        let grads = (y * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g: Vec<Vec<f32>> = grads
            .get(x.as_tensor())
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        let want = vec![
            vec![0f32, 10., 0., 0.],
            vec![0., 0., 20., 0.],
            vec![0., 0., 0., 40.],
            vec![30., 0., 0., 0.],
            vec![0., 0., 0., 0.],
        ];
        assert_eq!(g, want);
    }

    #[test]
    fn amax_splits_the_gradient_among_ties() {
        // PyTorch: x = tensor([[1., 3., 3.], [2., 0., 5.]], requires_grad=True)
        // (x.amax(1, keepdim=True) * tensor([[10.], [20.]])).sum().backward()
        // x.grad -> [[0, 5, 5], [0, 0, 20]]
        let dev = Device::Cpu;
        let x = candle_core::Var::new(&[[1f32, 3., 3.], [2., 0., 5.]], &dev).unwrap();
        let y = amax_keepdim(x.as_tensor(), 1).unwrap();
        assert_eq!(y.to_vec2::<f32>().unwrap(), vec![vec![3.], vec![5.]]);
        let w = Tensor::new(&[[10f32], [20.]], &dev).unwrap();
        let grads = (y * w).unwrap().sum_all().unwrap().backward().unwrap();
        let g: Vec<Vec<f32>> = grads.get(x.as_tensor()).unwrap().to_vec2().unwrap();
        assert_eq!(g, vec![vec![0., 5., 5.], vec![0., 0., 20.]]);
    }

    #[test]
    fn bilinear_align_corners_matches_pytorch_doc_example() {
        // nn.UpsamplingBilinear2d(scale_factor=2)(arange(1,5).view(1,1,2,2)) from the PyTorch docs.
        let x = Tensor::new(&[[[[1f32, 2.], [3., 4.]]]], &Device::Cpu).unwrap();
        let y = resize_bilinear(&x, 4, 4, true).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        let want = [
            1.0, 1.3333, 1.6667, 2.0, 1.6667, 2.0, 2.3333, 2.6667, 2.3333, 2.6667, 3.0, 3.3333,
            3.0, 3.3333, 3.6667, 4.0,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-4, "{got:?}");
        }
    }

    #[test]
    fn bilinear_half_pixel_matches_candle_forward() {
        let x = Tensor::arange(0f32, 2.0 * 5.0 * 7.0, &Device::Cpu)
            .unwrap()
            .reshape((1, 2, 5, 7))
            .unwrap();
        let ours = resize_bilinear(&x, 10, 14, false).unwrap();
        let theirs = x.upsample_bilinear2d(10, 14, false).unwrap();
        let d = crate::model::max_abs_diff(&ours, &theirs).unwrap();
        assert!(d < 1e-4, "max diff {d}");
    }

    #[test]
    fn seeded_dropout_is_reproducible_and_scaled() {
        let x = Tensor::ones((4, 1000), DType::F32, &Device::Cpu).unwrap();
        let d = Dropout { p: 0.25 };
        let seeded_train_pass = || -> Vec<f32> {
            set_dropout_seed(Some(9));
            let y = d.forward_t(&x, true).unwrap();
            y.flatten_all().unwrap().to_vec1().unwrap()
        };
        let a = seeded_train_pass();
        let after = dropout_state();
        let b = seeded_train_pass();
        assert_eq!(a, b);
        assert_eq!(dropout_state(), after);
        let dropped = a.iter().filter(|&&v| v == 0.0).count() as f32 / a.len() as f32;
        assert!((dropped - 0.25).abs() < 0.03, "dropped fraction {dropped}");
        assert!(a.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.75).abs() < 1e-6));
        let eval: Vec<f32> = d
            .forward_t(&x, false)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(eval.iter().all(|&v| v == 1.0));
        set_dropout_seed(None);
    }
}
