//! The AVX2 + FMA tile kernel.

use std::arch::x86_64::*;

use super::{Walk, MR, NR2};

/// [`super::avx512::band`] on AVX2 for `m <= 4` rows; `w` points at the first of them
/// inside a packed 8-row block.
///
/// # Safety
/// AVX2 and FMA must be available; otherwise as [`super::avx512::band`].
pub(super) unsafe fn band2(
    walk: &Walk<'_>,
    w: *const f32,
    m: usize,
    x: *const f32,
    cols: usize,
    z: *mut f32,
    zld: usize,
) {
    match m {
        4 => band2_m::<4>(walk, w, x, cols, z, zld),
        3 => band2_m::<3>(walk, w, x, cols, z, zld),
        2 => band2_m::<2>(walk, w, x, cols, z, zld),
        _ => band2_m::<1>(walk, w, x, cols, z, zld),
    }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn band2_m<const M: usize>(
    walk: &Walk<'_>,
    w: *const f32,
    x: *const f32,
    cols: usize,
    z: *mut f32,
    zld: usize,
) {
    let all = _mm256_set1_epi32(-1);
    let mut j = 0;
    while j + NR2 <= cols {
        tile2::<M, true>(walk, w, x.add(j), z.add(j), zld, [all; 2]);
        j += NR2;
    }
    if j < cols {
        let left = (cols - j) as i32;
        // Lane k of vector v is live where 8v + k < left.
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask = |v: i32| _mm256_cmpgt_epi32(_mm256_set1_epi32(left - 8 * v), lanes);
        tile2::<M, false>(walk, w, x.add(j), z.add(j), zld, [mask(0), mask(1)]);
    }
}

#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn load2<const FULL: bool>(p: *const f32, mask: __m256i) -> __m256 {
    if FULL {
        _mm256_loadu_ps(p)
    } else {
        // Masked lanes are not read (no fault past the band's end).
        _mm256_maskload_ps(p, mask)
    }
}

/// The AVX2 tile: `M <= 4` rows x 16 columns.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile2<const M: usize, const FULL: bool>(
    walk: &Walk<'_>,
    w: *const f32,
    x: *const f32,
    z: *mut f32,
    zld: usize,
    masks: [__m256i; 2],
) {
    let mut acc = [[_mm256_setzero_ps(); 2]; M];
    let mut wp = w;
    macro_rules! step {
        ($src:expr) => {{
            let src = $src;
            let v0 = load2::<FULL>(src, masks[0]);
            let v1 = load2::<FULL>(src.add(8), masks[1]);
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let s = _mm256_set1_ps(*wp.add(r));
                acc_r[0] = _mm256_fmadd_ps(s, v0, acc_r[0]);
                acc_r[1] = _mm256_fmadd_ps(s, v1, acc_r[1]);
            }
            // The next (tap, channel) group of the 8-row block.
            wp = wp.add(MR);
        }};
    }
    walk_taps!(walk, x, step);
    for (r, acc_r) in acc.iter().enumerate() {
        let dst = z.add(r * zld);
        for (v, &val) in acc_r.iter().enumerate() {
            if FULL {
                _mm256_storeu_ps(dst.add(8 * v), val);
            } else {
                _mm256_maskstore_ps(dst.add(8 * v), masks[v], val);
            }
        }
    }
}
