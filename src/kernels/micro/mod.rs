//! Tile kernels of the engine: a direct convolution that keeps an output
//! tile in registers across every tap and channel, reading the padded input
//! in place (no packing, no im2col).
//!
//! - AVX-512: 8 rows x 48 columns in 24 registers. Per (tap, channel) step:
//!   3 input loads, 8 weight broadcasts, 24 FMAs.
//! - AVX2 + FMA (AMD Zen, older Intel): 4 rows x 16 columns in 8 of the 16
//!   registers, each 8-row weight block walked as two halves. Per step: 2
//!   input loads, 4 broadcasts, 8 FMAs. (4 x 24 needs all 16 registers;
//!   the compiler then shuffled and spilled them in the loop, and it lost
//!   to the GEMM path.)
//!
//! Selected at run time; other machines, and `GRASPD_KERNELS=gemm`, use the
//! GEMM path.

/// Output rows per weight block (weights are packed in blocks of this many rows).
pub(crate) const MR: usize = 8;
/// Output columns per AVX-512 tile: three 16-lane vectors. Callers that
/// chunk columns use it as the unit (a multiple of the AVX2 tile's 16).
pub(crate) const NR: usize = 48;
/// Rows and columns of the AVX2 tile.
const MR2: usize = 4;
const NR2: usize = 16;

/// Which tile kernel this machine runs.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Kernel {
    Avx512,
    Avx2,
}

/// Whether the tile kernels (and the other hand-vectorised kernels) may run:
/// `GRASPD_KERNELS=gemm` turns them all off, so that the GEMM path and the
/// baseline builds can be compared and tested on any machine.
pub(crate) fn enabled() -> bool {
    static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OK.get_or_init(|| std::env::var("GRASPD_KERNELS").map_or(true, |v| v != "gemm"))
}

/// The tile kernel of this machine, if any.
pub(crate) fn kernel() -> Option<Kernel> {
    #[cfg(target_arch = "x86_64")]
    {
        static K: std::sync::OnceLock<Option<Kernel>> = std::sync::OnceLock::new();
        *K.get_or_init(|| {
            if !enabled() {
                None
            } else if std::arch::is_x86_feature_detected!("avx512f") {
                Some(Kernel::Avx512)
            } else if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                Some(Kernel::Avx2)
            } else {
                None
            }
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// Whether a tile kernel (of either kind) runs here.
pub(crate) fn available() -> bool {
    kernel().is_some()
}

/// Whether the AVX-512 tile kernel runs here (and with it the other
/// AVX-512 kernels: strided gathers, Winograd interleaves).
pub(crate) fn avx512() -> bool {
    kernel() == Some(Kernel::Avx512)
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

/// Runs `$step!(input pointer)` for every (tap, channel) of `$walk` in the
/// packing's order, from input `$x`. A macro, not a closure: closures do not
/// inherit `target_feature`, and the step must inline into the tile.
macro_rules! walk_taps {
    ($walk:expr, $x:expr, $step:ident) => {{
        let (walk, x) = ($walk, $x);
        match walk.taps {
            // 1x1 kernels (and Winograd's point products): one loop over channels.
            None if walk.kh == 1 && walk.kw == 1 => {
                for c in 0..walk.kc {
                    $step!(x.add(c * walk.plane));
                }
            }
            // Dense kernels keep the plain tap loop (no tap list to read).
            None => {
                for a in 0..walk.kh {
                    let row0 = x.add(a * walk.dh * walk.wp);
                    for c in 0..walk.kc {
                        let row = row0.add(c * walk.plane);
                        for b in 0..walk.kw {
                            $step!(row.add(b * walk.dw));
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
                            $step!(row.add(b * walk.dw));
                        }
                    }
                }
            }
        }
    }};
}

// The tiles, one module per instruction set (`walk_taps!` above is in
// scope in both).
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;

/// [`avx512::band`] for all `m` rows: one call per packed row block of `w` (the
/// tile-kernel packing of all `m` rows for `walk`), on this machine's kernel.
///
/// # Safety
/// [`available`] must hold; as [`avx512::band`], for every row block; `z` has `m`
/// rows of stride `zld`.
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
    let kernel = kernel().expect("tile weights are packed only where a tile kernel runs");
    all_rows_on(kernel, walk, w, m, x, cols, z, zld)
}

/// [`all_rows`] on a given kernel (the tests run both where the CPU has them).
///
/// # Safety
/// As [`all_rows`], with `kernel`'s features available.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
unsafe fn all_rows_on(
    kernel: Kernel,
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
        let (wb, rows, zb) = (w[bi * blk..].as_ptr(), (m - m0).min(MR), z.add(m0 * zld));
        match kernel {
            Kernel::Avx512 => avx512::band(walk, wb, rows, x, cols, zb, zld),
            // The block's two 4-row halves; each reads its rows of every
            // packed 8-row weight group.
            Kernel::Avx2 => {
                for h in (0..rows).step_by(MR2) {
                    avx2::band2(
                        walk,
                        wb.add(h),
                        (rows - h).min(MR2),
                        x,
                        cols,
                        zb.add(h * zld),
                        zld,
                    );
                }
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    /// Every kernel this CPU has, whatever `GRASPD_KERNELS` says.
    fn kernels_here() -> Vec<Kernel> {
        let mut k = Vec::new();
        if std::arch::is_x86_feature_detected!("avx512f") {
            k.push(Kernel::Avx512);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            k.push(Kernel::Avx2);
        }
        k
    }

    #[test]
    fn tile_kernels_equal_the_direct_sum() {
        // Dense (dilated) 3x3, a sparse tap list, and 1x1; row counts that
        // leave partial 8-row blocks and 4-row halves; column counts that
        // end inside a vector and inside a tile of either kernel.
        let sparse: TapRows = vec![(0, vec![0, 2]), (2, vec![1])];
        let cases: [(usize, usize, usize, Option<&TapRows>); 3] =
            [(3, 3, 2, None), (3, 3, 1, Some(&sparse)), (1, 1, 1, None)];
        for kernel in kernels_here() {
            for &(kh, kw, d, taps) in &cases {
                for (m, kc, cols) in [(13, 5, 37), (8, 3, 48), (3, 2, 1), (5, 7, 100), (16, 4, 23)]
                {
                    let wp = cols + d * (kw - 1) + 3;
                    let rows = cols.div_ceil(wp) + d * (kh - 1) + 1;
                    let plane = rows * wp + 8;
                    let x: Vec<f32> = (0..kc * plane)
                        .map(|i| ((i * 37 % 101) as f32 - 50.0) / 64.0)
                        .collect();
                    let wt = |mi: usize, c: usize, a: usize, b: usize| {
                        let live = taps
                            .is_none_or(|t| t.iter().any(|(ta, bs)| *ta == a && bs.contains(&b)));
                        if live {
                            ((mi * 7 + c * 3 + a * 5 + b) % 11) as f32 / 8.0 - 0.6
                        } else {
                            0.0
                        }
                    };
                    let packed = pack(m, kc, kh, kw, taps, &wt);
                    let walk = Walk {
                        kc,
                        kh,
                        kw,
                        taps: taps.map(|t| t.as_slice()),
                        dh: d,
                        dw: d,
                        plane,
                        wp,
                    };
                    let zld = cols + 5;
                    let mut z = vec![f32::NAN; m * zld];
                    // SAFETY: the kernel's features were detected; every read
                    // (column < cols shifted by a tap) lies inside x, and z
                    // holds m rows of zld >= cols.
                    unsafe {
                        all_rows_on(
                            kernel,
                            &walk,
                            &packed,
                            m,
                            x.as_ptr(),
                            cols,
                            z.as_mut_ptr(),
                            zld,
                        )
                    };
                    for mi in 0..m {
                        for j in 0..cols {
                            let mut want = 0f64;
                            for c in 0..kc {
                                for a in 0..kh {
                                    for b in 0..kw {
                                        let v = x[c * plane + a * d * wp + b * d + j];
                                        want += wt(mi, c, a, b) as f64 * v as f64;
                                    }
                                }
                            }
                            let got = z[mi * zld + j];
                            assert!(
                                (got as f64 - want).abs() < 1e-4,
                                "{kernel:?} {kh}x{kw} d{d} taps {:?} m {m} kc {kc} cols {cols}: z[{mi}][{j}] = {got}, want {want}",
                                taps.is_some()
                            );
                        }
                        // Columns past `cols` are not written.
                        assert!(z[mi * zld + cols..(mi + 1) * zld]
                            .iter()
                            .all(|v| v.is_nan()));
                    }
                }
            }
        }
    }
}
