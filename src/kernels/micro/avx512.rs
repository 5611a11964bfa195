//! The AVX-512 tile kernel.

use std::arch::x86_64::*;

use super::{Walk, MR, NR};

/// `z[r][j] = sum w * x` for `m` rows (at most MR) and `cols` columns of one band.
///
/// # Safety
/// AVX-512F must be available; `x` must be readable for every column below
/// `cols` shifted by every tap and channel; `w` is one packed row block;
/// `z` has `m` rows of stride `zld` and at least `cols` columns.
pub(super) unsafe fn band(
    walk: &Walk<'_>,
    w: *const f32,
    m: usize,
    x: *const f32,
    cols: usize,
    z: *mut f32,
    zld: usize,
) {
    match m {
        8 => band_m::<8>(walk, w, x, cols, z, zld),
        7 => band_m::<7>(walk, w, x, cols, z, zld),
        6 => band_m::<6>(walk, w, x, cols, z, zld),
        5 => band_m::<5>(walk, w, x, cols, z, zld),
        4 => band_m::<4>(walk, w, x, cols, z, zld),
        3 => band_m::<3>(walk, w, x, cols, z, zld),
        2 => band_m::<2>(walk, w, x, cols, z, zld),
        _ => band_m::<1>(walk, w, x, cols, z, zld),
    }
}

#[target_feature(enable = "avx512f")]
unsafe fn band_m<const M: usize>(
    walk: &Walk<'_>,
    w: *const f32,
    x: *const f32,
    cols: usize,
    z: *mut f32,
    zld: usize,
) {
    let mut j = 0;
    while j + NR <= cols {
        tile::<M, true>(walk, w, x.add(j), z.add(j), zld, [0xffff; 3]);
        j += NR;
    }
    if j < cols {
        let left = cols - j;
        let mask = |v: usize| -> u16 {
            let n = left.saturating_sub(16 * v).min(16);
            ((1u32 << n) - 1) as u16
        };
        tile::<M, false>(
            walk,
            w,
            x.add(j),
            z.add(j),
            zld,
            [mask(0), mask(1), mask(2)],
        );
    }
}

#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn load<const FULL: bool>(p: *const f32, mask: u16) -> __m512 {
    if FULL {
        _mm512_loadu_ps(p)
    } else {
        // Masked lanes are not read, so the band's end needs no slack.
        _mm512_maskz_loadu_ps(mask, p)
    }
}

#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn tile<const M: usize, const FULL: bool>(
    walk: &Walk<'_>,
    w: *const f32,
    x: *const f32,
    z: *mut f32,
    zld: usize,
    masks: [u16; 3],
) {
    let mut acc = [[_mm512_setzero_ps(); 3]; M];
    let mut wp = w;
    // One (tap, channel) step: 3 input loads, M weight broadcasts, 3M FMAs.
    // A macro, not a closure: closures do not inherit `target_feature`.
    macro_rules! step {
        ($src:expr) => {{
            let src = $src;
            let v0 = load::<FULL>(src, masks[0]);
            let v1 = load::<FULL>(src.add(16), masks[1]);
            let v2 = load::<FULL>(src.add(32), masks[2]);
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let s = _mm512_set1_ps(*wp.add(r));
                acc_r[0] = _mm512_fmadd_ps(s, v0, acc_r[0]);
                acc_r[1] = _mm512_fmadd_ps(s, v1, acc_r[1]);
                acc_r[2] = _mm512_fmadd_ps(s, v2, acc_r[2]);
            }
            wp = wp.add(MR);
        }};
    }
    walk_taps!(walk, x, step);
    for (r, acc_r) in acc.iter().enumerate() {
        let dst = z.add(r * zld);
        for (v, &val) in acc_r.iter().enumerate() {
            if FULL {
                _mm512_storeu_ps(dst.add(16 * v), val);
            } else {
                _mm512_mask_storeu_ps(dst.add(16 * v), masks[v], val);
            }
        }
    }
}
