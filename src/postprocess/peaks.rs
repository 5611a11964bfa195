//! `skimage.feature.peak_local_max` (scikit-image 0.26, no labels, no custom
//! footprint, `threshold_rel=None`, `p_norm=inf`) on a float32 map.
//!
//! The steps and their tie rules, all of which decide which grasps come out:
//! 1. a pixel is a candidate when it equals the maximum of its
//!    `(2*min_distance+1)^2` window (scipy `maximum_filter`, mode 'nearest'),
//!    so every pixel of a flat-topped plateau is a candidate;
//! 2. if *every* pixel is a candidate (a flat image) there are none;
//! 3. candidates must be strictly above `threshold_abs` (f32 comparison);
//! 4. a band of `exclude_border` pixels (default `min_distance`) is cleared;
//! 5. candidates are ordered by value, highest first, ties in row-major order
//!    (stable sort of the `np.nonzero` order);
//! 6. if `min_distance > 1`, walking that order, a candidate is kept unless a
//!    kept one lies at Chebyshev distance `< min_distance` (so of two equal
//!    neighbours the earlier in row-major order survives, one per plateau);
//! 7. at most `num_peaks` are returned.
//!
//! NaN pixels are never candidates (NaN never equals the window maximum).
//!
//! Our own code on purpose: no crate reproduces these tie rules, and they decide
//! which grasps the reference returns.

use crate::map::Map2;

/// Sliding maximum over `[i - r, i + r]` (cut at the ends) of one row, in
/// O(1) per pixel (van Herk / Gil-Werman): running maxima forwards and
/// backwards within blocks of the window's length, so every window is the
/// suffix of one block joined with the prefix of the next. A maximum does not
/// depend on the order of its taps, so this equals the direct window loop
/// (inputs come from the column pass, which never yields NaN).
fn max_row(src: &[f32], dst: &mut [f32], r: usize, fwd: &mut Vec<f32>, bwd: &mut Vec<f32>) {
    let (n, k) = (src.len(), 2 * r + 1);
    let m = n + 2 * r;
    let at = |j: usize| {
        if j < r || j >= n + r {
            f32::NEG_INFINITY
        } else {
            src[j - r]
        }
    };
    fwd.clear();
    fwd.extend((0..m).map(at));
    bwd.clear();
    bwd.extend_from_slice(fwd);
    for j in 1..m {
        if j % k != 0 {
            fwd[j] = fwd[j].max(fwd[j - 1]);
        }
    }
    for j in (0..m - 1).rev() {
        if j % k != k - 1 {
            bwd[j] = bwd[j].max(bwd[j + 1]);
        }
    }
    for (i, d) in dst.iter_mut().enumerate() {
        *d = bwd[i].max(fwd[i + k - 1]);
    }
}

/// scipy `maximum_filter(img, footprint=ones((2r+1, 2r+1)), mode='nearest')`.
/// Clamped taps only repeat edge values, which cannot change a maximum, so a
/// window cut at the border gives the same result. The pass down the columns
/// sweeps whole rows (contiguous memory) in the same tap order per pixel.
fn maximum_filter(img: &Map2, r: usize) -> Vec<f32> {
    let (h, w) = (img.height, img.width);
    let mut tmp = vec![f32::NEG_INFINITY; h * w];
    for (i, tmp_row) in tmp.chunks_exact_mut(w).enumerate() {
        for k in i.saturating_sub(r)..=(i + r).min(h - 1) {
            for (m, &v) in tmp_row.iter_mut().zip(&img.data[k * w..(k + 1) * w]) {
                *m = m.max(v);
            }
        }
    }
    let mut out = vec![0.0f32; h * w];
    let (mut fwd, mut bwd) = (Vec::new(), Vec::new());
    for (src, dst) in tmp.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
        max_row(src, dst, r, &mut fwd, &mut bwd);
    }
    out
}

/// Peak coordinates `(row, col)`, best first. `exclude_border: None` is skimage's
/// `exclude_border=True` (= `min_distance`); `num_peaks: None` is unlimited.
pub fn peak_local_max(
    img: &Map2,
    min_distance: usize,
    threshold_abs: f32,
    exclude_border: Option<usize>,
    num_peaks: Option<usize>,
) -> Vec<(usize, usize)> {
    let (h, w) = (img.height, img.width);
    if h == 0 || w == 0 {
        return Vec::new();
    }
    let mut mask: Vec<bool> = if min_distance == 0 || h * w == 1 {
        // skimage skips the maximum filter (and the flat-image rule) for a 1x1 footprint.
        img.data.iter().map(|&v| v > threshold_abs).collect()
    } else {
        let maxed = maximum_filter(img, min_distance);
        let mut m: Vec<bool> = img.data.iter().zip(&maxed).map(|(v, mx)| v == mx).collect();
        if m.iter().all(|&b| b) {
            m.iter_mut().for_each(|b| *b = false);
        }
        for (b, &v) in m.iter_mut().zip(&img.data) {
            *b &= v > threshold_abs;
        }
        m
    };

    let border = exclude_border.unwrap_or(min_distance);
    if border > 0 {
        for row in 0..h {
            for col in 0..w {
                let near = row < border || row + border >= h || col < border || col + border >= w;
                if near {
                    mask[row * w + col] = false;
                }
            }
        }
    }

    let mut coords: Vec<(usize, usize)> = (0..h * w)
        .filter(|&i| mask[i])
        .map(|i| (i / w, i % w))
        .collect();
    // Stable, so equal values (0.0 and -0.0 included) keep row-major order, like
    // argsort(-v, kind="stable"); candidates are never NaN.
    coords.sort_by(|a, b| {
        let (va, vb) = (img.get(a.0, a.1), img.get(b.0, b.1));
        vb.partial_cmp(&va).unwrap_or(std::cmp::Ordering::Equal)
    });

    let limit = num_peaks.unwrap_or(usize::MAX);
    if min_distance <= 1 {
        coords.truncate(limit);
        return coords;
    }
    let mut kept: Vec<(usize, usize)> = Vec::new();
    for c in coords {
        if kept.len() >= limit {
            break;
        }
        let too_close = kept
            .iter()
            .any(|k| k.0.abs_diff(c.0).max(k.1.abs_diff(c.1)) < min_distance);
        if !too_close {
            kept.push(c);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::postprocess::test_support::hashed;

    // Expected values: `python3 tools/postprocess_cases.py` (scikit-image 0.26,
    // numpy 2.4), which builds the same arrays and prints
    // `peak_local_max(img, **kw).tolist()` for each case named below.

    fn zeros30() -> Map2 {
        Map2::filled(30, 30, 0.0)
    }

    #[test]
    fn plateau_gives_its_first_pixel_and_border_rules() {
        // a = zeros((30,30), f32); a[3:5, 3:5] = 1
        let mut a = zeros30();
        for r in 3..5 {
            for c in 3..5 {
                a.set(r, c, 1.0);
            }
        }
        // plm(a, min_distance=5, exclude_border=0) -> [[3, 3]]
        assert_eq!(peak_local_max(&a, 5, 0.0, Some(0), None), vec![(3, 3)]);
        // plm(a, min_distance=5) -> []   (default border = 5)
        assert_eq!(peak_local_max(&a, 5, 0.0, None, None), vec![]);
        // plm(a, min_distance=5, exclude_border=3) -> [[3, 3]]
        assert_eq!(peak_local_max(&a, 5, 0.0, Some(3), None), vec![(3, 3)]);
    }

    #[test]
    fn equal_peaks_spacing_is_strict_chebyshev() {
        // b = zeros; b[10,10] = b[10,14] = b[20,20] = 1
        let mut b = zeros30();
        b.set(10, 10, 1.0);
        b.set(10, 14, 1.0);
        b.set(20, 20, 1.0);
        let all = vec![(10, 10), (10, 14), (20, 20)];
        // plm(b, min_distance=3, exclude_border=0) -> [[10,10],[10,14],[20,20]]
        assert_eq!(peak_local_max(&b, 3, 0.0, Some(0), None), all);
        // plm(b, min_distance=5, exclude_border=0) -> [[10,10],[20,20]]
        assert_eq!(
            peak_local_max(&b, 5, 0.0, Some(0), None),
            vec![(10, 10), (20, 20)]
        );
        // plm(b, min_distance=4, exclude_border=0) -> all three (distance 4 is not < 4)
        assert_eq!(peak_local_max(&b, 4, 0.0, Some(0), None), all);
    }

    #[test]
    fn threshold_is_strict_and_num_peaks_cuts_by_value() {
        // c = zeros; c[5,5] = 0.2; c[15,15] = 0.3; c[25,25] = 0.25
        let mut c = zeros30();
        c.set(5, 5, 0.2);
        c.set(15, 15, 0.3);
        c.set(25, 25, 0.25);
        // plm(c, min_distance=2, threshold_abs=0.2, exclude_border=0) -> [[15,15],[25,25]]
        assert_eq!(
            peak_local_max(&c, 2, 0.2, Some(0), None),
            vec![(15, 15), (25, 25)]
        );
        // plm(c, min_distance=2, threshold_abs=0.1, exclude_border=0, num_peaks=2)
        //   -> [[15,15],[25,25]]
        assert_eq!(
            peak_local_max(&c, 2, 0.1, Some(0), Some(2)),
            vec![(15, 15), (25, 25)]
        );
    }

    #[test]
    fn maximum_filter_equals_the_direct_window_maximum() {
        for (h, w, r, m) in [
            (30, 41, 20, 7),
            (9, 5, 2, 3),
            (224, 224, 20, 101),
            (6, 50, 1, 5),
        ] {
            let g = hashed(h, w, m);
            let direct: Vec<f32> = (0..h * w)
                .map(|i| {
                    let (row, col) = (i / w, i % w);
                    let mut mx = f32::NEG_INFINITY;
                    for y in row.saturating_sub(r)..=(row + r).min(h - 1) {
                        for x in col.saturating_sub(r)..=(col + r).min(w - 1) {
                            mx = mx.max(g.get(y, x));
                        }
                    }
                    mx
                })
                .collect();
            assert_eq!(maximum_filter(&g, r), direct, "{h}x{w} r {r}");
        }
    }

    #[test]
    fn flat_image_has_no_peaks() {
        // plm(full((10,10), 0.5, f32), min_distance=1, threshold_abs=0.1) -> []
        let f = Map2::filled(10, 10, 0.5);
        assert!(peak_local_max(&f, 1, 0.1, None, None).is_empty());
        assert!(peak_local_max(&Map2::filled(0, 0, 0.0), 1, 0.1, None, None).is_empty());
    }

    #[test]
    fn hashed_map_with_many_ties_matches_skimage() {
        let h = hashed(40, 50, 97);
        // plm(h, min_distance=3, threshold_abs=0.2)
        let md3: Vec<(usize, usize)> = vec![
            (5, 15),
            (6, 22),
            (6, 36),
            (7, 43),
            (10, 9),
            (10, 23),
            (11, 30),
            (11, 44),
            (14, 10),
            (15, 17),
            (15, 31),
            (16, 38),
            (19, 4),
            (19, 18),
            (20, 25),
            (20, 39),
            (21, 46),
            (23, 5),
            (24, 12),
            (24, 26),
            (25, 33),
            (28, 13),
            (29, 20),
            (29, 34),
            (30, 41),
            (33, 7),
            (33, 21),
            (34, 28),
            (34, 42),
            (5, 7),
            (6, 28),
            (10, 15),
            (11, 36),
            (14, 4),
            (15, 23),
            (16, 44),
            (19, 10),
            (20, 31),
            (24, 18),
            (25, 39),
            (28, 5),
            (29, 26),
            (33, 13),
            (34, 34),
        ];
        assert_eq!(peak_local_max(&h, 3, 0.2, None, None), md3);
        // plm(h, min_distance=5, threshold_abs=0.5, exclude_border=0)
        let md5: Vec<(usize, usize)> = vec![
            (0, 7),
            (1, 14),
            (1, 28),
            (2, 35),
            (2, 49),
            (5, 1),
            (6, 22),
            (7, 43),
            (10, 9),
            (11, 30),
            (15, 17),
            (16, 38),
            (19, 4),
            (20, 25),
            (21, 46),
            (24, 12),
            (25, 33),
            (29, 20),
            (30, 41),
            (32, 0),
            (33, 7),
            (34, 28),
            (35, 49),
            (38, 15),
            (39, 36),
        ];
        assert_eq!(peak_local_max(&h, 5, 0.5, Some(0), None), md5);
        // plm(h, min_distance=20, threshold_abs=0.2, exclude_border=0, num_peaks=5)
        let md20 = vec![(0, 7), (1, 28), (2, 49), (23, 5), (24, 26)];
        assert_eq!(peak_local_max(&h, 20, 0.2, Some(0), Some(5)), md20);
        // min_distance=1 (3x3 window, no spacing): 132 peaks, first six below
        let md1 = peak_local_max(&h, 1, 0.9, Some(0), None);
        assert_eq!(md1.len(), 132);
        assert_eq!(
            md1[..6],
            [(0, 7), (1, 14), (1, 28), (2, 35), (2, 49), (5, 1)]
        );
        // min_distance=0 is plain `image > threshold`: 171 pixels, first four below
        let md0 = peak_local_max(&h, 0, 0.95, Some(0), None);
        assert_eq!(md0.len(), 171);
        assert_eq!(md0[..4], [(0, 7), (1, 14), (1, 28), (2, 35)]);
    }
}
