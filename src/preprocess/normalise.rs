//! The reference training normalisation, in numpy's float32 arithmetic.
//!
//! numpy's `float32_array.mean()` of a contiguous array is a float32 pairwise sum
//! (8 accumulators, blocks of 128 elements, halving above) divided in float32 by the
//! count. Reproducing it keeps the network input bit-identical to the references that
//! normalised a contiguous crop (GR-ConvNet3 Cornell, GG-CNN2 Jacquard); the GG-CNN
//! Cornell reference took the mean of a strided crop view, which numpy sums through
//! its 8192-element iteration buffer (pairwise per buffer, buffers added in turn); that
//! mean differs from ours by one float32 ulp.
//!
//! Our own code on purpose: a plain or Kahan sum gives another float32 mean, and
//! the network input would no longer be bit-identical to the references'.

/// numpy's pairwise summation (8 accumulators, blocks of 128), in the element
/// type itself as numpy does for float32 and float64 arrays.
pub(crate) fn pairwise_sum<T>(a: &[T]) -> T
where
    T: Copy + Default + std::ops::Add<Output = T> + std::ops::AddAssign,
{
    let n = a.len();
    if n < 8 {
        a.iter().fold(T::default(), |s, &v| s + v)
    } else if n <= 128 {
        let mut r = [T::default(); 8];
        r.copy_from_slice(&a[..8]);
        let full = n - n % 8;
        for chunk in a[8..full].chunks_exact(8) {
            for (acc, &v) in r.iter_mut().zip(chunk) {
                *acc += v;
            }
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &v in &a[full..] {
            res += v;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

/// `np.float32(a).mean()` for a contiguous array.
pub(crate) fn mean_f32(a: &[f32]) -> f32 {
    pairwise_sum(a) / a.len() as f32
}

/// `clip(d - mean(d), -1, 1)` into `out`; returns the mean.
pub(crate) fn normalise_depth(d: &[f32], out: &mut [f32]) -> f32 {
    let mean = mean_f32(d);
    for (o, &v) in out.iter_mut().zip(d) {
        *o = (v - mean).clamp(-1.0, 1.0);
    }
    mean
}

/// `rgb/255 - mean(rgb/255)` with one scalar mean over all pixels and channels,
/// written planar (R, G, B planes of `s*s`) into `out`; returns the mean.
pub(crate) fn normalise_rgb(rgb: &[u8], out: &mut [f32]) -> f32 {
    let scaled: Vec<f32> = rgb.iter().map(|&v| v as f32 / 255.0).collect();
    let mean = mean_f32(&scaled);
    let plane = rgb.len() / 3;
    for (i, px) in scaled.chunks_exact(3).enumerate() {
        for (c, &v) in px.iter().enumerate() {
            out[c * plane + i] = v - mean;
        }
    }
    mean
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairwise_sum_matches_numpy() {
        // python: a = np.arange(5000, dtype=np.float32) * np.float32(0.37); a.sum()
        //   -> np.float32(4.624075e+06); a sequential float32 loop gives 4.624074e+06.
        let a: Vec<f32> = (0..5000).map(|i| i as f32 * 0.37f32).collect();
        assert_eq!(pairwise_sum(&a), 4.624075e6f32);
        assert_ne!(a.iter().fold(0.0f32, |s, &v| s + v), 4.624075e6f32);
        assert_eq!(pairwise_sum(&[1.0, 2.0, 3.0]), 6.0);
        assert_eq!(mean_f32(&[1.0, 2.0, 3.0, 6.0]), 3.0);
    }

    #[test]
    fn depth_is_clipped_around_the_mean() {
        let d = [0.0f32, 1.0, 2.0, 5.0];
        let mut out = [0.0f32; 4];
        let m = normalise_depth(&d, &mut out);
        assert_eq!(m, 2.0);
        assert_eq!(out, [-1.0, -1.0, 0.0, 1.0]);
    }
}
