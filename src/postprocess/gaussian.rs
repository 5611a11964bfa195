//! `scipy.ndimage.gaussian_filter(x, sigma, mode="nearest", truncate=t)` on a
//! float32 map, reproduced operation for operation so results match bit for bit:
//! one 1-D pass per axis (rows axis first), each accumulated in f64 and stored
//! as f32 before the next pass, exactly as scipy's line buffers do.
//!
//! Our own code on purpose: general blurs (imageproc's `gaussian_blur_f32`) do
//! not promise scipy's kernel radius, `nearest` edges and accumulation order, and
//! the filtered maps decide which peaks (grasps) come out, so they must equal
//! scipy's bit for bit.

use crate::error::{Error, Result};
use crate::map::Map2;

/// numpy's pairwise summation (8 accumulators below 128 elements), so the
/// kernel normalisation rounds like `phi.sum()` does.
fn numpy_sum(a: &[f64]) -> f64 {
    if a.len() < 8 {
        return a.iter().fold(0.0, |s, &v| s + v);
    }
    if a.len() > 128 {
        let half = (a.len() / 2) / 8 * 8;
        return numpy_sum(&a[..half]) + numpy_sum(&a[half..]);
    }
    let mut r = [0.0f64; 8];
    r.copy_from_slice(&a[..8]);
    let full = a.len() - a.len() % 8;
    for chunk in a[8..full].chunks_exact(8) {
        for (acc, v) in r.iter_mut().zip(chunk) {
            *acc += v;
        }
    }
    let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for v in &a[full..] {
        s += v;
    }
    s
}

/// Kernel radius as scipy computes it: `int(truncate * sigma + 0.5)`.
pub fn kernel_radius(sigma: f64, truncate: f64) -> usize {
    (truncate * sigma + 0.5).floor() as usize
}

/// Normalised 1-D gaussian weights, index 0 = offset `-radius`.
pub fn gaussian_kernel1d(sigma: f64, radius: usize) -> Vec<f64> {
    let c = -0.5 / (sigma * sigma);
    let r = radius as i64;
    let phi: Vec<f64> = (-r..=r).map(|x| (c * (x * x) as f64).exp()).collect();
    let sum = numpy_sum(&phi);
    phi.iter().map(|v| v / sum).collect()
}

/// The 1-D pass along axis 0 (down the columns), all columns at once.
///
/// Each output pixel sees scipy's operation order for its `symmetric > 0` loop
/// (centre tap first, then the pairs from the outermost inwards, in f64), so
/// the result is bit-identical to filtering column by column; sweeping whole
/// rows instead keeps memory access contiguous and lets the adds vectorise.
fn correlate_columns(src: &[f32], h: usize, w: usize, wts: &[f64]) -> Vec<f32> {
    let r = wts.len() / 2;
    let row = |i: isize| {
        let k = i.clamp(0, h as isize - 1) as usize;
        &src[k * w..(k + 1) * w]
    };
    let mut out = vec![0.0f32; h * w];
    let mut acc = vec![0.0f64; w];
    for (i, out_row) in out.chunks_exact_mut(w).enumerate() {
        let i = i as isize;
        for (a, &v) in acc.iter_mut().zip(row(i)) {
            *a = v as f64 * wts[r];
        }
        for j in (1..=r).rev() {
            let (above, below, wj) = (row(i - j as isize), row(i + j as isize), wts[r - j]);
            for ((a, &u), &d) in acc.iter_mut().zip(above).zip(below) {
                *a += (u as f64 + d as f64) * wj;
            }
        }
        for (o, &a) in out_row.iter_mut().zip(&acc) {
            *o = a as f32;
        }
    }
    out
}

/// The 1-D pass along axis 1 (along each row), same per-pixel order as above,
/// over an edge-clamped f64 copy of the row.
fn correlate_rows(src: &[f32], w: usize, wts: &[f64]) -> Vec<f32> {
    let r = wts.len() / 2;
    let mut out = vec![0.0f32; src.len()];
    let mut padded = vec![0.0f64; w + 2 * r];
    let mut acc = vec![0.0f64; w];
    for (src_row, out_row) in src.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
        for (k, p) in padded.iter_mut().enumerate() {
            *p = src_row[k.saturating_sub(r).min(w - 1)] as f64;
        }
        for (a, &v) in acc.iter_mut().zip(&padded[r..r + w]) {
            *a = v * wts[r];
        }
        for j in (1..=r).rev() {
            let (left, right, wj) = (
                &padded[r - j..r - j + w],
                &padded[r + j..r + j + w],
                wts[r - j],
            );
            for ((a, &l), &rt) in acc.iter_mut().zip(left).zip(right) {
                *a += (l + rt) * wj;
            }
        }
        for (o, &a) in out_row.iter_mut().zip(&acc) {
            *o = a as f32;
        }
    }
    out
}

/// Gaussian filter of a map; `sigma` and `truncate` as in scipy (sigma <= 1e-15 is a copy).
pub fn gaussian_filter(img: &Map2, sigma: f64, truncate: f64) -> Result<Map2> {
    if !(sigma.is_finite() && sigma >= 0.0 && truncate.is_finite() && truncate >= 0.0) {
        return Err(Error::invalid(format!(
            "gaussian filter needs sigma, truncate >= 0 (got {sigma}, {truncate})"
        )));
    }
    let (h, w) = (img.height, img.width);
    if sigma <= 1e-15 || h == 0 || w == 0 {
        return Ok(img.clone());
    }
    let weights = gaussian_kernel1d(sigma, kernel_radius(sigma, truncate));
    let tmp = correlate_columns(&img.data, h, w, &weights);
    Ok(Map2::new(h, w, correlate_rows(&tmp, w, &weights)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::postprocess::test_support::hashed;

    #[test]
    fn radius_and_kernel_match_scipy() {
        assert_eq!(kernel_radius(2.0, 4.0), 8);
        assert_eq!(kernel_radius(1.0, 4.0), 4);
        assert_eq!(kernel_radius(0.3, 4.0), 1);
        // repr(scipy.ndimage._filters._gaussian_kernel1d(1.0, 0, 4)[4]) -> 0.39894346935609776
        // repr(scipy.ndimage._filters._gaussian_kernel1d(2.0, 0, 8)[8]) -> 0.199474647864745
        let k = gaussian_kernel1d(1.0, 4);
        assert_eq!(k.len(), 9);
        assert!((k[4] - 0.39894346935609776).abs() < 1e-16, "{}", k[4]);
        assert!((gaussian_kernel1d(2.0, 8)[8] - 0.199474647864745).abs() < 1e-16);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn small_map_matches_scipy_bit_for_bit() {
        // python3 tools/postprocess_cases.py ->
        //   g = hashed(7, 5, 13); out = gaussian_filter(g, s, mode="nearest", truncate=4.0)
        //   [float(v) for v in out.ravel()[[0, 6, 17, 34]]], float(np.abs(out.astype(f64)).sum())
        // (radius 8 > both sizes: every tap past the edge is clamped)
        let cases: [(f64, [f64; 4], f64); 2] = [
            (
                1.0,
                [
                    0.2761707305908203,
                    0.3990952670574188,
                    0.49812954664230347,
                    0.620514452457428,
                ],
                16.718558996915817,
            ),
            (
                2.0,
                [
                    0.3403532803058624,
                    0.4224870800971985,
                    0.4883796274662018,
                    0.5987305045127869,
                ],
                16.91047179698944,
            ),
        ];
        let g = hashed(7, 5, 13);
        for (sigma, picks, abs_sum) in cases {
            let out = gaussian_filter(&g, sigma, 4.0).unwrap();
            for (idx, want) in [0usize, 6, 17, 34].into_iter().zip(picks) {
                assert_eq!(out.data[idx] as f64, want, "sigma {sigma} index {idx}");
            }
            let s: f64 = out.data.iter().map(|&v| (v as f64).abs()).sum();
            assert!(
                (s - abs_sum).abs() < 1e-9,
                "sigma {sigma}: {s} vs {abs_sum}"
            );
        }
    }

    /// scipy's line loop transcribed pixel by pixel: the oracle for the
    /// row-sweeping passes above.
    fn scipy_line_order(img: &Map2, sigma: f64, truncate: f64) -> Vec<f32> {
        let wts = gaussian_kernel1d(sigma, kernel_radius(sigma, truncate));
        let r = wts.len() / 2;
        let line = |src: &[f32], dst: &mut [f32], base: usize, n: usize, stride: usize| {
            let at = |i: isize| src[base + i.clamp(0, n as isize - 1) as usize * stride] as f64;
            for i in 0..n as isize {
                let mut acc = at(i) * wts[r];
                for j in (1..=r as isize).rev() {
                    acc += (at(i - j) + at(i + j)) * wts[r - j as usize];
                }
                dst[base + i as usize * stride] = acc as f32;
            }
        };
        let (h, w) = (img.height, img.width);
        let (mut tmp, mut out) = (vec![0.0f32; h * w], vec![0.0f32; h * w]);
        for col in 0..w {
            line(&img.data, &mut tmp, col, h, w);
        }
        for row in 0..h {
            line(&tmp, &mut out, row * w, w, 1);
        }
        out
    }

    #[test]
    fn row_sweeps_equal_scipys_line_order_bit_for_bit() {
        for (h, w, sigma) in [(224, 224, 2.0), (37, 53, 1.0), (3, 40, 2.0), (1, 1, 2.0)] {
            let g = hashed(h, w, 101);
            let fast = gaussian_filter(&g, sigma, 4.0).unwrap();
            let oracle = scipy_line_order(&g, sigma, 4.0);
            let same = fast
                .data
                .iter()
                .zip(&oracle)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "{h}x{w} sigma {sigma}");
        }
    }

    #[test]
    fn zero_sigma_copies_and_bad_sigma_errors() {
        let g = hashed(4, 3, 7);
        assert_eq!(gaussian_filter(&g, 0.0, 4.0).unwrap(), g);
        assert!(gaussian_filter(&g, -1.0, 4.0).is_err());
        assert!(gaussian_filter(&g, f64::NAN, 4.0).is_err());
    }
}
