//! Bilinear resizing (PyTorch `F.interpolate(mode="bilinear")`) as one
//! parallel pass, with a backward pass.
//!
//! As two matrix products with dense interpolation matrices (the composed
//! form) a 16-channel 56 -> 224 resize did about fifty times the needed
//! work; here every output pixel reads its four neighbours.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::buffers::Unfilled;
use super::eltwise::contiguous_slice;

/// One output position of 1-D linear interpolation: it blends inputs `i0`
/// and `i1` as `(1 - frac) * x[i0] + frac * x[i1]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tap {
    pub i0: usize,
    pub i1: usize,
    pub frac: f32,
}

/// The taps of resizing `inp` samples to `out`, PyTorch's source positions:
/// `align_corners` maps the end samples onto each other; otherwise pixel
/// centres are aligned (half-pixel offsets), clamped at 0 as PyTorch does.
pub fn interp_taps(inp: usize, out: usize, align_corners: bool) -> Vec<Tap> {
    (0..out)
        .map(|o| {
            let src = if align_corners {
                if out > 1 {
                    o as f64 * (inp as f64 - 1.0) / (out as f64 - 1.0)
                } else {
                    0.0
                }
            } else {
                ((o as f64 + 0.5) * inp as f64 / out as f64 - 0.5).max(0.0)
            };
            let i0 = (src.floor() as usize).min(inp - 1);
            Tap {
                i0,
                i1: (i0 + 1).min(inp - 1),
                frac: (src - i0 as f64) as f32,
            }
        })
        .collect()
}

/// Row-stochastic `[out, inp]` matrix of the same interpolation.
pub fn interp_matrix(inp: usize, out: usize, align_corners: bool) -> Vec<f32> {
    let mut m = vec![0f32; out * inp];
    for (o, t) in interp_taps(inp, out, align_corners).into_iter().enumerate() {
        m[o * inp + t.i0] += 1.0 - t.frac;
        m[o * inp + t.i1] += t.frac;
    }
    m
}

/// `a[nc, p, q] -> ah . a . aw^T` with `ah` `[out_p, p]` and `aw` `[out_q, q]`:
/// the resize as two matrix products (any device, candle autograd).
pub fn resize_by_matrices(
    x: &Tensor,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let dev = x.device();
    let ah = Tensor::from_vec(interp_matrix(h, out_h, align_corners), (out_h, h), dev)?
        .to_dtype(x.dtype())?;
    let awt = Tensor::from_vec(interp_matrix(w, out_w, align_corners), (out_w, w), dev)?
        .to_dtype(x.dtype())?
        .t()?;
    let flat = x.reshape((n * c, h, w))?;
    // [out_h, h] x [nc, h, w] -> [nc, out_h, w]; then x [w, out_w] -> [nc, out_h, out_w]
    let rows = ah.broadcast_left(n * c)?.matmul(&flat.contiguous()?)?;
    let out = rows.broadcast_matmul(&awt.contiguous()?)?;
    out.reshape((n, c, out_h, out_w))
}

/// Bilinear resize of a CPU f32 `[n, c, h, w]` tensor to `(out_h, out_w)`
/// in one pass; its backward pass applies the transposed matrices.
pub(crate) fn resize_bilinear(
    x: &Tensor,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Result<Tensor> {
    x.contiguous()?.apply_op1(ResizeBilinear {
        out: (out_h, out_w),
        align_corners,
    })
}

struct ResizeBilinear {
    out: (usize, usize),
    align_corners: bool,
}

impl CustomOp1 for ResizeBilinear {
    fn name(&self) -> &'static str {
        "graspd-resize-bilinear"
    }

    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l.shape().dims4()?;
        let (oh, ow) = self.out;
        if h == 0 || w == 0 || oh == 0 || ow == 0 {
            candle_core::bail!("resize: {h}x{w} -> {oh}x{ow} has an empty side")
        }
        let x = contiguous_slice(st, l)?;
        let ty = interp_taps(h, oh, self.align_corners);
        let tx = interp_taps(w, ow, self.align_corners);
        let mut out = Unfilled::new(n * c * oh * ow);
        out.slots()
            .par_chunks_mut(ow)
            .enumerate()
            .for_each(|(row, dst)| {
                let (p, oy) = (row / oh, row % oh);
                let t = ty[oy];
                let r0 = &x[(p * h + t.i0) * w..][..w];
                let r1 = &x[(p * h + t.i1) * w..][..w];
                for (d, tx) in dst.iter_mut().zip(&tx) {
                    let a = r0[tx.i0] + tx.frac * (r0[tx.i1] - r0[tx.i0]);
                    let b = r1[tx.i0] + tx.frac * (r1[tx.i1] - r1[tx.i0]);
                    d.write(a + t.frac * (b - a));
                }
            });
        // SAFETY: every output row was written above.
        let out = unsafe { out.assume_init() };
        Ok((CpuStorage::F32(out), Shape::from((n, c, oh, ow))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        // The forward is `ah . x . aw^T`, so the input gradient is `ah^T . g . aw`.
        let (n, c, h, w) = arg.dims4()?;
        let (oh, ow) = self.out;
        let dev = arg.device();
        let aht = Tensor::from_vec(interp_matrix(h, oh, self.align_corners), (oh, h), dev)?
            .t()?
            .contiguous()?;
        let aw = Tensor::from_vec(interp_matrix(w, ow, self.align_corners), (ow, w), dev)?;
        let g = grad.reshape((n * c, oh, ow))?.contiguous()?;
        let rows = aht.broadcast_left(n * c)?.matmul(&g)?;
        let dx = rows.broadcast_matmul(&aw)?;
        Ok(Some(dx.reshape((n, c, h, w))?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn one_pass_resize_and_its_gradient_match_the_matrix_form() {
        let dev = Device::Cpu;
        for ((h, w), (oh, ow)) in [((7, 5), (28, 20)), ((9, 13), (4, 6)), ((3, 1), (6, 4))] {
            for align in [false, true] {
                let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 3, h, w), &dev).unwrap())
                    .unwrap();
                let ours = resize_bilinear(x.as_tensor(), oh, ow, align).unwrap();
                let want = resize_by_matrices(x.as_tensor(), oh, ow, align).unwrap();
                let d = (&ours - &want).unwrap().abs().unwrap().max_all().unwrap();
                assert!(d.to_scalar::<f32>().unwrap() < 1e-5, "{h}x{w} -> {oh}x{ow}");
                let r = Tensor::randn(0f32, 1.0, ours.dims(), &dev).unwrap();
                let g1 = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let g2 = (&want * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let (g1, g2) = (g1.get(&x).unwrap(), g2.get(&x).unwrap());
                let d = (g1 - g2).unwrap().abs().unwrap().max_all().unwrap();
                assert!(
                    d.to_scalar::<f32>().unwrap() < 1e-5,
                    "grad {h}x{w} -> {oh}x{ow}"
                );
            }
        }
    }

    #[test]
    fn taps_follow_pytorch_source_positions() {
        // Half-pixel: 2 -> 4 samples at -0.25 (clamped to 0), 0.25, 0.75,
        // 1.25; the last blends sample 1 with itself.
        let t = interp_taps(2, 4, false);
        let f: Vec<f32> = t.iter().map(|t| t.frac).collect();
        assert_eq!(f, [0.0, 0.25, 0.75, 0.25]);
        assert_eq!((t[3].i0, t[3].i1), (1, 1));
        // Corners aligned: 3 -> 5 samples at 0, 0.5, 1, 1.5, 2.
        let t = interp_taps(3, 5, true);
        let f: Vec<f32> = t.iter().map(|t| t.frac).collect();
        assert_eq!(f, [0.0, 0.5, 0.0, 0.5, 0.0]);
        assert_eq!(t[4].i0, 2);
    }
}
