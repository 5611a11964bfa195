//! AVX-512 tile kernel of the engine: a direct convolution that keeps an
//! 8-row x 48-column output tile in 24 registers across every tap and
//! channel, reading the padded input in place (no packing, no im2col).
//! Per (tap, channel) step: 3 input loads, 8 weight broadcasts, 24 FMAs.
//!
//! Selected at run time; machines without AVX-512 use the GEMM path.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Output rows per tile (weights are packed in blocks of this many rows).
pub(crate) const MR: usize = 8;
/// Output columns per tile: three 16-lane vectors.
pub(crate) const NR: usize = 48;

pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        // `GRASPD_KERNELS=gemm` keeps the GEMM path, for comparisons.
        *OK.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::env::var("GRASPD_KERNELS").map_or(true, |v| v != "gemm")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// The taps a tile walks, by kernel row: `(a, [b, ...])`, rows and taps in
/// increasing order. Dense kernels list every tap; a kernel whose taps are
/// partly all-zero (three dilated 3x3 convs summed into one 7x7) lists only
/// the others, so the zeros cost nothing.
pub(crate) type TapRows = Vec<(usize, Vec<usize>)>;

/// Weights `get(m, c, a, b)` packed as `[m / MR][a][c][b][MR]` (rows past
/// `m` zero), over the taps of `taps` where given, else all `kh x kw`.
pub(crate) fn pack(
    m: usize,
    kc: usize,
    kh: usize,
    kw: usize,
    taps: Option<&TapRows>,
    get: &impl Fn(usize, usize, usize, usize) -> f32,
) -> Vec<f32> {
    let dense: TapRows;
    let taps = match taps {
        Some(t) => t,
        None => {
            dense = (0..kh).map(|a| (a, (0..kw).collect())).collect();
            &dense
        }
    };
    let blocks = m.div_ceil(MR);
    let n_taps: usize = taps.iter().map(|(_, bs)| bs.len()).sum();
    let mut out = vec![0f32; blocks * n_taps * kc * MR];
    let mut i = 0;
    for blk in 0..blocks {
        for (a, bs) in taps {
            for c in 0..kc {
                for &b in bs {
                    for r in 0..MR {
                        let mi = blk * MR + r;
                        if mi < m {
                            out[i] = get(mi, c, *a, b);
                        }
                        i += 1;
                    }
                }
            }
        }
    }
    out
}

/// Shape of the taps and channels a tile walks: every tap of `kh x kw`, or
/// only those of `taps` where that is given.
#[derive(Clone, Copy)]
pub(crate) struct Walk<'a> {
    pub kc: usize,
    pub kh: usize,
    pub kw: usize,
    pub taps: Option<&'a [(usize, Vec<usize>)]>,
    pub dh: usize,
    pub dw: usize,
    pub plane: usize,
    pub wp: usize,
}

impl Walk<'_> {
    /// Floats of one packed row block.
    fn block_len(&self) -> usize {
        let n_taps = match self.taps {
            Some(t) => t.iter().map(|(_, bs)| bs.len()).sum(),
            None => self.kh * self.kw,
        };
        n_taps * self.kc * MR
    }
}

/// `z[r][j] = sum w * x` for `m` rows (at most MR) and `cols` columns of one band.
///
/// # Safety
/// AVX-512F must be available; `x` must be readable for every column below
/// `cols` shifted by every tap and channel; `w` is one packed row block;
/// `z` has `m` rows of stride `zld` and at least `cols` columns.
#[cfg(target_arch = "x86_64")]
unsafe fn band(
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

/// [`band`] for all `m` rows: one call per packed row block of `w` (the
/// tile-kernel packing of all `m` rows for `walk`).
///
/// # Safety
/// As [`band`], for every row block; `z` has `m` rows of stride `zld`.
#[cfg(target_arch = "x86_64")]
pub(crate) unsafe fn all_rows(
    walk: &Walk<'_>,
    w: &[f32],
    m: usize,
    x: *const f32,
    cols: usize,
    z: *mut f32,
    zld: usize,
) {
    let blk = walk.block_len();
    for (bi, m0) in (0..m).step_by(MR).enumerate() {
        band(
            walk,
            w[bi * blk..].as_ptr(),
            (m - m0).min(MR),
            x,
            cols,
            z.add(m0 * zld),
            zld,
        )
    }
}

#[cfg(target_arch = "x86_64")]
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

#[cfg(target_arch = "x86_64")]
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

#[cfg(target_arch = "x86_64")]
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
    match walk.taps {
        // 1x1 kernels (and Winograd's point products): one loop over channels.
        None if walk.kh == 1 && walk.kw == 1 => {
            for c in 0..walk.kc {
                step!(x.add(c * walk.plane));
            }
        }
        // Dense kernels keep the plain tap loop (no tap list to read).
        None => {
            for a in 0..walk.kh {
                let row0 = x.add(a * walk.dh * walk.wp);
                for c in 0..walk.kc {
                    let row = row0.add(c * walk.plane);
                    for b in 0..walk.kw {
                        step!(row.add(b * walk.dw));
                    }
                }
            }
        }
        Some(taps) => {
            for (a, bs) in taps {
                let row0 = x.add(a * walk.dh * walk.wp);
                for c in 0..walk.kc {
                    let row = row0.add(c * walk.plane);
                    for &b in bs {
                        step!(row.add(b * walk.dw));
                    }
                }
            }
        }
    }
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
