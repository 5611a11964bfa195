//! Element-wise work: the conv output pass (bias + activation + residual) and
//! a multithreaded GELU with its backward pass.
//!
//! The loops are plain scalar code written to vectorise; `multiversion!`
//! compiles each for AVX-512 and AVX2+FMA and picks one at run time, so the
//! binary stays portable (no target-cpu flags).

use std::mem::MaybeUninit;

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Activation applied in a conv's output pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    None,
    Relu,
    /// GELU, tanh approximation (`nn.GELU(approximate="tanh")`).
    Gelu,
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const GELU_C: f32 = 0.044_715;

/// `exp(x)` to ~2e-7 relative, branch-free so it vectorises.
#[inline(always)]
fn exp_fast(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    // Round x / ln2 to the nearest integer with the 1.5 * 2^23 trick.
    let t = x * std::f32::consts::LOG2_E + 12_582_912.0;
    let n = t - 12_582_912.0;
    // Cody-Waite: ln2 split so n * LN2_HI is exact.
    let f = x - n * 0.693_145_75 - n * 1.428_606_8e-6;
    let p = 1.0 / 5040.0;
    let p = p * f + 1.0 / 720.0;
    let p = p * f + 1.0 / 120.0;
    let p = p * f + 1.0 / 24.0;
    let p = p * f + 1.0 / 6.0;
    let p = p * f + 0.5;
    let p = p * f + 1.0;
    let p = p * f + 1.0;
    // 2^n from t's bits: t lies in [2^23, 2^24), where the float's ulp is 1,
    // so its mantissa holds n + 2^22 exactly. (`n as i32` would be a
    // saturating cast, which the compiler does lane by lane in scalar code.)
    let n_int = t.to_bits().wrapping_sub(0x4B40_0000);
    let bits = n_int.wrapping_add(127) << 23;
    p * f32::from_bits(bits)
}

/// `sigmoid(2u)` with `u` the GELU tanh argument: GELU is `x * sigmoid(2u)`.
#[inline(always)]
fn gelu_gate(x: f32) -> f32 {
    let u = SQRT_2_OVER_PI * (x + GELU_C * x * x * x);
    1.0 / (1.0 + exp_fast(-2.0 * u))
}

#[inline(always)]
pub(crate) fn gelu1(x: f32) -> f32 {
    x * gelu_gate(x)
}

#[inline(always)]
pub(crate) fn gelu_grad1(x: f32) -> f32 {
    let s = gelu_gate(x);
    let du = SQRT_2_OVER_PI * (1.0 + 3.0 * GELU_C * x * x);
    s + x * s * (1.0 - s) * 2.0 * du
}

multiversion! {
    /// `dst = act(src + b) (+ res)`; `dst` may be unwritten memory.
    pub(crate) fn finish_row(
        dst: &mut [MaybeUninit<f32>],
        src: &[f32],
        b: f32,
        act: Act,
        res: Option<&[f32]>,
    ) {
        let n = dst.len().min(src.len());
        let (dst, src) = (&mut dst[..n], &src[..n]);
        match (act, res) {
            (Act::None, None) => dst.iter_mut().zip(src).for_each(|(d, &s)| {
                d.write(s + b);
            }),
            (Act::Relu, None) => dst.iter_mut().zip(src).for_each(|(d, &s)| {
                d.write((s + b).max(0.0));
            }),
            (Act::Gelu, None) => dst.iter_mut().zip(src).for_each(|(d, &s)| {
                d.write(gelu1(s + b));
            }),
            (Act::None, Some(r)) => {
                let r = &r[..n];
                dst.iter_mut().zip(src).zip(r).for_each(|((d, &s), &r)| {
                    d.write(s + b + r);
                })
            }
            (Act::Relu, Some(r)) => {
                let r = &r[..n];
                dst.iter_mut().zip(src).zip(r).for_each(|((d, &s), &r)| {
                    d.write((s + b).max(0.0) + r);
                })
            }
            (Act::Gelu, Some(r)) => {
                let r = &r[..n];
                dst.iter_mut().zip(src).zip(r).for_each(|((d, &s), &r)| {
                    d.write(gelu1(s + b) + r);
                })
            }
        }
    }
}

multiversion! {
    /// `z = act(z + b)` in place.
    pub(crate) fn finish_inplace(z: &mut [f32], b: f32, act: Act) {
        match act {
            Act::None => z.iter_mut().for_each(|v| *v += b),
            Act::Relu => z.iter_mut().for_each(|v| *v = (*v + b).max(0.0)),
            Act::Gelu => z.iter_mut().for_each(|v| *v = gelu1(*v + b)),
        }
    }
}

multiversion! {
    fn gelu_chunk(dst: &mut [f32], src: &[f32]) {
        dst.iter_mut().zip(src).for_each(|(d, &s)| *d = gelu1(s));
    }
}

multiversion! {
    fn gelu_bwd_chunk(dst: &mut [f32], x: &[f32], g: &[f32]) {
        dst.iter_mut().zip(x).zip(g).for_each(|((d, &x), &g)| *d = g * gelu_grad1(x));
    }
}

const CHUNK: usize = 1 << 14;

/// GELU (tanh) over a slice on the rayon pool.
pub fn gelu_slice(src: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; src.len()];
    out.par_chunks_mut(CHUNK)
        .zip(src.par_chunks(CHUNK))
        .for_each(|(d, s)| gelu_chunk(d, s));
    out
}

pub(crate) fn contiguous_slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("kernels: expected a contiguous tensor"),
    }
}

/// GELU (tanh) as a candle op with a backward pass.
pub(crate) struct GeluOp;

impl CustomOp1 for GeluOp {
    fn name(&self) -> &'static str {
        "graspd-gelu"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_slice(s, l)?;
        Ok((CpuStorage::F32(gelu_slice(x)), l.shape().clone()))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = arg
            .contiguous()?
            .apply_op2_no_bwd(&grad.contiguous()?, &GeluBwd)?;
        Ok(Some(g))
    }
}

/// `grad * gelu'(x)`, arguments `(x, grad)`.
struct GeluBwd;

impl CustomOp2 for GeluBwd {
    fn name(&self) -> &'static str {
        "graspd-gelu-bwd"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, g) = (contiguous_slice(s1, l1)?, contiguous_slice(s2, l2)?);
        if x.len() != g.len() {
            candle_core::bail!("gelu backward: shape mismatch")
        }
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK).zip(g.par_chunks(CHUNK)))
            .for_each(|(d, (x, g))| gelu_bwd_chunk(d, x, g));
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_fast_is_accurate() {
        let mut worst = 0f32;
        let mut x = -80f32;
        while x < 80.0 {
            let rel = ((exp_fast(x) - x.exp()) / x.exp()).abs();
            worst = worst.max(rel);
            x += 0.01;
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
    }

    #[test]
    fn gelu_matches_tanh_formula_and_its_derivative() {
        let mut x = -12f32;
        while x < 12.0 {
            let want = 0.5 * x * (1.0 + (SQRT_2_OVER_PI * (x + GELU_C * x * x * x)).tanh());
            assert!((gelu1(x) - want).abs() < 1e-6 * (1.0 + want.abs()), "x={x}");
            let h = 1e-3f64;
            let f =
                |v: f64| 0.5 * v * (1.0 + (0.7978845608028654 * (v + 0.044715 * v * v * v)).tanh());
            let num = (f(x as f64 + h) - f(x as f64 - h)) / (2.0 * h);
            assert!((gelu_grad1(x) as f64 - num).abs() < 1e-4, "x={x}");
            x += 0.05;
        }
    }
}
