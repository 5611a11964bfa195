//! One-pass CPU kernels for the attention gates of MCFG-Net's CFAM, used at
//! inference (no backward; training uses [`super::gates_train`], whose ops
//! share the gated sum's forward with this module).
//!
//! Composed from candle ops, each gate costs several full passes over a
//! `[n, 48, 224, 224]` tensor: channel mean, channel max, a concatenation, a
//! 1x1 conv and a sigmoid for the spatial gate; two broadcast products and a
//! sum to apply both gates. Each kernel here is one parallel pass.

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::buffers::Unfilled;
use super::eltwise::contiguous_slice;

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// `sigmoid(w[0] * mean_c(s) + w[1] * max_c(s) + bias)`: `[n, c, h, w] -> [n, 1, h, w]`.
pub fn channel_pool_gate(s: &Tensor, w: [f32; 2], bias: f32) -> Result<Tensor> {
    s.contiguous()?
        .apply_op1_no_bwd(&ChannelPoolGate { w, bias })
}

struct ChannelPoolGate {
    w: [f32; 2],
    bias: f32,
}

impl CustomOp1 for ChannelPoolGate {
    fn name(&self) -> &'static str {
        "graspd-channel-pool-gate"
    }
    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l.shape().dims4()?;
        let x = contiguous_slice(st, l)?;
        let plane = h * w;
        let mut out = vec![0f32; n * plane];
        // Row chunks: each task sums its pixels over all channels, reading
        // every channel's row contiguously.
        out.par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(row, dst)| {
                let (img, y) = (row / h, row % h);
                let mut sum = vec![0f32; w];
                let mut max = vec![f32::NEG_INFINITY; w];
                for ci in 0..c {
                    let src = &x[(img * c + ci) * plane + y * w..][..w];
                    for ((s, m), &v) in sum.iter_mut().zip(max.iter_mut()).zip(src) {
                        *s += v;
                        *m = m.max(v);
                    }
                }
                for ((d, &s), &m) in dst.iter_mut().zip(&sum).zip(&max) {
                    *d = sigmoid(self.w[0] * (s / c as f32) + self.w[1] * m + self.bias);
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((n, 1, h, w))))
    }
}

/// Spatial mean and max of every channel, stacked as `[2n, c]`: rows `0..n`
/// the means, rows `n..2n` the maxima (one shared FC then sees both).
pub fn global_mean_max(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&GlobalMeanMax)
}

struct GlobalMeanMax;

impl CustomOp1 for GlobalMeanMax {
    fn name(&self) -> &'static str {
        "graspd-global-mean-max"
    }
    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l.shape().dims4()?;
        let x = contiguous_slice(st, l)?;
        let plane = h * w;
        let stats: Vec<(f32, f32)> = (0..n * c)
            .into_par_iter()
            .map(|p| {
                let src = &x[p * plane..][..plane];
                let sum: f32 = src.iter().sum();
                let max = src.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                (sum / plane as f32, max)
            })
            .collect();
        let mut out = vec![0f32; 2 * n * c];
        for (p, (mean, max)) in stats.into_iter().enumerate() {
            out[p] = mean;
            out[n * c + p] = max;
        }
        Ok((CpuStorage::F32(out), Shape::from((2 * n, c))))
    }
}

/// CFAM's gated sum `s * spatial + f * channel` (paper 3.4: the dilated sum
/// `s` under the spatial gate, the fused features `f` under the channel gate)
/// with `spatial` `[n, 1, h, w]` and `channel` `[n, c]`, in one pass. candle's
/// custom ops take at most three tensors, so the two gates travel as one
/// `[n, h*w + c]` tensor (they are small next to `s` and `f`).
pub fn apply_gates(s: &Tensor, f: &Tensor, spatial: &Tensor, channel: &Tensor) -> Result<Tensor> {
    let n = spatial.dim(0)?;
    let gates = Tensor::cat(&[&spatial.reshape((n, ()))?, &channel.contiguous()?], 1)?;
    s.contiguous()?
        .apply_op3_no_bwd(&f.contiguous()?, &gates.contiguous()?, &ApplyGates)
}

pub(crate) struct ApplyGates;

impl CustomOp3 for ApplyGates {
    fn name(&self) -> &'static str {
        "graspd-apply-gates"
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
        let plane = h * w;
        if l2.shape() != l1.shape() || l3.shape().dims() != [n, plane + c] {
            candle_core::bail!(
                "apply_gates: features {:?} and gates {:?} do not fit {:?}",
                l2.shape(),
                l3.shape(),
                l1.shape()
            )
        }
        let (s, f, gates) = (
            contiguous_slice(s1, l1)?,
            contiguous_slice(s2, l2)?,
            contiguous_slice(s3, l3)?,
        );
        let mut out = Unfilled::new(f.len());
        out.slots()
            .par_chunks_mut(plane.max(1))
            .enumerate()
            .for_each(|(p, dst)| {
                let img = p / c;
                let row = &gates[img * (plane + c)..][..plane + c];
                let (sp, g) = (&row[..plane], row[plane + p % c]);
                let (src_s, src_f) = (&s[p * plane..][..plane], &f[p * plane..][..plane]);
                for (((d, &vs), &vf), &a) in dst.iter_mut().zip(src_s).zip(src_f).zip(sp) {
                    d.write(vs * a + vf * g);
                }
            });
        // SAFETY: every plane was written above.
        let out = unsafe { out.assume_init() };
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Max pooling over `kh x kw` windows at stride `(kh, kw)` (CFAM's adaptive
/// max pool where the sizes divide): one parallel pass; candle's CPU max
/// pool runs on one thread and was most of the X4 branch's time.
pub fn max_pool(x: &Tensor, k: (usize, usize)) -> Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&MaxPool(k))
}

pub(crate) struct MaxPool(pub(crate) (usize, usize));

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "graspd-max-pool"
    }
    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l.shape().dims4()?;
        let (kh, kw) = self.0;
        if kh == 0 || kw == 0 || kh > h || kw > w {
            candle_core::bail!("max_pool: window {kh}x{kw} does not fit {h}x{w}")
        }
        let x = contiguous_slice(st, l)?;
        let (ho, wo) = (h / kh, w / kw);
        let mut out = Unfilled::new(n * c * ho * wo);
        out.slots()
            .par_chunks_mut(wo)
            .enumerate()
            .for_each(|(row, dst)| {
                let (p, oy) = (row / ho, row % ho);
                let rows = &x[p * h * w + oy * kh * w..][..kh * w];
                for (ox, d) in dst.iter_mut().enumerate() {
                    let mut m = f32::NEG_INFINITY;
                    for r in rows.chunks_exact(w) {
                        for &v in &r[ox * kw..ox * kw + kw] {
                            m = m.max(v);
                        }
                    }
                    d.write(m);
                }
            });
        // SAFETY: every output row was written above.
        let out = unsafe { out.assume_init() };
        Ok((CpuStorage::F32(out), Shape::from((n, c, ho, wo))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, D};

    fn values(shape: &[usize], seed: u32) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n as u32)
            .map(|i| {
                ((i.wrapping_mul(2654435761).wrapping_add(seed) >> 8) % 2001) as f32 / 1000.0 - 1.0
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn gates_match_the_composed_candle_ops() {
        let (n, c, h, w) = (2, 5, 7, 9);
        let f = values(&[n, c, h, w], 1);
        let s = values(&[n, c, h, w], 2);

        let pooled = Tensor::cat(
            &[&s.mean_keepdim(1).unwrap(), &s.max_keepdim(1).unwrap()],
            1,
        )
        .unwrap();
        let mixed = ((pooled.narrow(1, 0, 1).unwrap() * 0.7).unwrap()
            + (pooled.narrow(1, 1, 1).unwrap() * -1.3).unwrap())
        .unwrap();
        let want = candle_nn::ops::sigmoid(&(mixed + 0.25).unwrap()).unwrap();
        let got = channel_pool_gate(&s, [0.7, -1.3], 0.25).unwrap();
        assert!(max_diff(&got, &want) < 1e-6);

        let flat = f.flatten_from(2).unwrap();
        let want = Tensor::cat(
            &[
                &flat.mean(D::Minus1).unwrap(),
                &flat.max(D::Minus1).unwrap(),
            ],
            0,
        )
        .unwrap();
        assert!(max_diff(&global_mean_max(&f).unwrap(), &want) < 1e-6);

        let spatial = values(&[n, 1, h, w], 3);
        let channel = values(&[n, c], 4);
        // The spatial gate weighs the dilated sum `s`, the channel gate `f`.
        let want = (s.broadcast_mul(&spatial).unwrap()
            + f.broadcast_mul(&channel.reshape((n, c, 1, 1)).unwrap())
                .unwrap())
        .unwrap();
        assert_eq!(
            max_diff(&apply_gates(&s, &f, &spatial, &channel).unwrap(), &want),
            0.0
        );
        assert!(apply_gates(&s, &f, &channel, &spatial).is_err());

        for k in [(2, 2), (1, 3), (7, 1)] {
            let want = f.max_pool2d_with_stride(k, k).unwrap();
            assert_eq!(max_diff(&max_pool(&f, k).unwrap(), &want), 0.0, "{k:?}");
        }
    }
}
