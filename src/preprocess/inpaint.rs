//! Depth-hole filling: cascadic multigrid solution of Laplace's equation over the holes.
//!
//! Valid pixels are fixed; hole pixels end up (approximately) the average of their
//! four neighbours, i.e. a membrane stretched over the valid rim. That reproduces any
//! plane exactly at convergence and never overshoots the surrounding values. To make
//! large holes converge quickly the problem is first solved on a 2x coarser grid
//! (a coarse pixel is valid when any of its 2x2 children is, with their mean), the
//! result seeds the holes of the finer grid, and a few Gauss-Seidel sweeps over the
//! hole pixels finish each level.
//!
//! Our own code: no maintained pure-Rust crate inpaints depth (imageproc has no
//! inpainting; OpenCV's `inpaint` would bring the C++ library and its bindings
//! into every build), and the harmonic fill is the behaviour docs/preprocessing.md
//! specifies and the tests check.

/// Gauss-Seidel sweeps per pyramid level; the finest level gets more, it matters most.
const SWEEPS: usize = 12;
const FINE_SWEEPS: usize = 40;

/// Fills `values[i]` wherever `hole[i]`; `values` is row-major `h` x `w`.
/// Returns false (and leaves `values` alone) if there is no valid pixel at all.
pub(crate) fn inpaint(values: &mut [f32], hole: &[bool], h: usize, w: usize) -> bool {
    debug_assert_eq!(values.len(), h * w);
    debug_assert_eq!(hole.len(), h * w);
    if hole.iter().all(|&x| x) {
        return false;
    }
    if hole.iter().any(|&x| x) {
        fill(values, hole, h, w, FINE_SWEEPS);
    }
    true
}

fn fill(v: &mut [f32], hole: &[bool], h: usize, w: usize, sweeps: usize) {
    let holes: Vec<usize> = (0..h * w).filter(|&i| hole[i]).collect();
    if holes.is_empty() {
        return;
    }
    // Seed from the coarser level (which always keeps at least one valid pixel).
    let (ch, cw) = (h.div_ceil(2), w.div_ceil(2));
    if ch * cw < h * w {
        let mut cv = vec![0.0f32; ch * cw];
        let mut chole = vec![true; ch * cw];
        let mut count = vec![0u32; ch * cw];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if !hole[i] {
                    let c = (y / 2) * cw + x / 2;
                    cv[c] += v[i];
                    count[c] += 1;
                }
            }
        }
        for c in 0..ch * cw {
            if count[c] > 0 {
                cv[c] /= count[c] as f32;
                chole[c] = false;
            }
        }
        fill(&mut cv, &chole, ch, cw, SWEEPS);
        for &i in &holes {
            let (y, x) = (i / w, i % w);
            v[i] = cv[(y / 2) * cw + x / 2];
        }
    } else {
        // A 1x1 grid with a hole cannot happen (the caller guarantees a valid pixel);
        // stay defined anyway.
        let valid: Vec<f32> = (0..h * w).filter(|&i| !hole[i]).map(|i| v[i]).collect();
        let mean = valid.iter().sum::<f32>() / valid.len().max(1) as f32;
        holes.iter().for_each(|&i| v[i] = mean);
    }
    for _ in 0..sweeps {
        for &i in &holes {
            let (y, x) = (i / w, i % w);
            let mut sum = 0.0f32;
            let mut n = 0.0f32;
            if y > 0 {
                sum += v[i - w];
                n += 1.0;
            }
            if y + 1 < h {
                sum += v[i + w];
                n += 1.0;
            }
            if x > 0 {
                sum += v[i - 1];
                n += 1.0;
            }
            if x + 1 < w {
                sum += v[i + 1];
                n += 1.0;
            }
            if n > 0.0 {
                v[i] = sum / n;
            }
        }
    }
}

/// A depth sample the network must not see: missing (0), invalid (negative) or NaN/inf.
#[inline]
pub(crate) fn is_hole(d: f32) -> bool {
    !(d.is_finite() && d > 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(y: usize, x: usize) -> f32 {
        0.8 + 0.002 * x as f32 - 0.001 * y as f32
    }

    #[test]
    fn plane_with_holes_is_reconstructed() {
        let (h, w) = (120, 160);
        let mut v: Vec<f32> = (0..h * w).map(|i| plane(i / w, i % w)).collect();
        let truth = v.clone();
        let mut hole = vec![false; h * w];
        // A big square hole, a thin scratch and scattered single pixels; NaN and zero.
        for y in 30..70 {
            for x in 40..90 {
                hole[y * w + x] = true;
            }
        }
        for x in 10..150 {
            hole[100 * w + x] = true;
        }
        for i in (0..h * w).step_by(97) {
            hole[i] = true;
        }
        for (i, &is) in hole.iter().enumerate() {
            if is {
                v[i] = if i % 2 == 0 { f32::NAN } else { 0.0 };
            }
        }
        assert!(inpaint(&mut v, &hole, h, w));
        let err = v
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(v.iter().all(|x| x.is_finite()));
        // The plane spans 0.68..1.12 m; a millimetre is well within sensor noise.
        assert!(err < 1e-3, "max error {err}");
        for (i, &is) in hole.iter().enumerate() {
            if !is {
                assert_eq!(v[i], truth[i]);
            }
        }
    }

    #[test]
    fn all_holes_is_refused_and_no_holes_is_untouched() {
        let mut v = vec![0.0f32; 12];
        assert!(!inpaint(&mut v, &[true; 12], 3, 4));
        let mut v: Vec<f32> = (1..=12).map(|x| x as f32).collect();
        let before = v.clone();
        assert!(inpaint(&mut v, &[false; 12], 3, 4));
        assert_eq!(v, before);
    }

    #[test]
    fn single_valid_pixel_fills_everything() {
        let mut v = vec![f32::NAN; 7 * 5];
        let mut hole = vec![true; 7 * 5];
        v[17] = 1.25;
        hole[17] = false;
        assert!(inpaint(&mut v, &hole, 7, 5));
        assert!(v.iter().all(|&x| (x - 1.25).abs() < 1e-6));
    }
}
