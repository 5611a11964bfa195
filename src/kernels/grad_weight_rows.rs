//! The engine conv's weight gradient on the tile kernels' machines, for
//! kernels 2 to 12 taps wide.
//!
//! The general path (`engine::grad_weight_gemm`) runs one GEMM per tap,
//! `[o x cols] x [cols x kc]`, and packs the same gradient band again for
//! every tap (81 times at a 9x9 kernel); at the 9x9 input convs `kc` is 4 and
//! at GR-ConvNet3's last transposed conv 16, shapes on which the GEMM runs
//! its edge kernels. Here the gradient band is transposed once to `LANES`
//! output channels per pixel, and one pass over it sums a block of taps:
//! tap `(a, b)` of input plane `c` reads padded pixel `q + a*dh*wp + b*dw`
//! for output pixel `q`, so the `kw` taps of a kernel row read neighbouring
//! pixels, and a row of a few planes at once (`planes_for`) gives up to
//! `ACC` accumulators that stay in registers. Each pixel then costs one
//! vector load and `ACC` broadcast FMAs. 1x1 kernels keep the GEMM, whose
//! shapes there are plain matrix products.

use super::buffers::with_scratch;
use super::engine::{sum_over_bands, Geom};
use super::micro::{kernel, Kernel};

/// Kernel widths this path takes.
const WIDTHS: std::ops::RangeInclusive<usize> = 2..=ACC;
/// Accumulator registers of a pass at most (AVX2 has 16: these, the
/// gradient vector and spare).
const ACC: usize = 12;
/// Output channels per vector: AVX-512 and AVX2 lanes.
const LANES_512: usize = 16;
const LANES_256: usize = 8;

/// Output channels at most: past four vectors the GEMM's 64 x 6 tile reuses
/// each load more than a pass here does, and MCFG-Net's step, whose other
/// layers have 128 and 256, was not faster with them on this path
/// (docs/training.md, 2026-12-25).
const MAX_OUT: usize = 64;

/// Whether [`grad_weight`] takes this geometry, with `o` output channels, on
/// this machine.
pub(crate) fn applies(g: &Geom, o: usize) -> bool {
    WIDTHS.contains(&g.kw)
        && g.kc().is_multiple_of(planes_for(g.kw))
        && o <= MAX_OUT
        && kernel().is_some()
}

/// Input planes summed in one pass at kernel width `kw`: a power of two, so
/// that the engine's channel counts (multiples of 4, space-to-depth included)
/// divide into whole passes.
const fn planes_for(kw: usize) -> usize {
    match kw {
        0..=3 => 4,
        4 => 2,
        _ => 1,
    }
}

/// `dwe[(tap * o + oi) * kc + c]`, the layout of `engine::grad_weight`, from
/// the padded input `xp` and the output gradient `grad` (`[n, o, gh, gw]`).
/// Only when [`applies`] holds.
pub(crate) fn grad_weight(xp: &[f32], g: &Geom, grad: &[f32], o: usize) -> Vec<f32> {
    let lanes = match kernel() {
        Some(Kernel::Avx512) => LANES_512,
        _ => LANES_256,
    };
    grad_weight_lanes(xp, g, grad, o, lanes)
}

/// [`grad_weight`] with vectors of `lanes` output channels (16: AVX-512,
/// 8: AVX2 + FMA, which the caller checked this CPU has).
fn grad_weight_lanes(xp: &[f32], g: &Geom, grad: &[f32], o: usize, lanes: usize) -> Vec<f32> {
    let (kc, wp, plane, taps) = (g.kc(), g.wp(), g.plane(), g.taps());
    let blocks = o.div_ceil(lanes);
    // A band holds the transposed gradient and walks kc * kh input rows.
    let row_bytes = 4 * wp * (blocks * lanes + kc);
    sum_over_bands(g, row_bytes, taps * o * kc, |acc, n, gy0, rows| {
        let cols = rows * wp;
        with_scratch(blocks * cols * lanes, |gt| {
            transpose_band(grad, g, o, lanes, (n, gy0, rows), gt);
            let img = &xp[n * kc * plane..];
            let mut sums = [0f32; ACC * LANES_512];
            let planes = planes_for(g.kw);
            let span = (planes - 1) * plane + cols + (g.kw - 1) * g.dw;
            for blk in 0..blocks {
                let gtb = &gt[blk * cols * lanes..][..cols * lanes];
                let live = lanes.min(o - blk * lanes);
                for c0 in (0..kc).step_by(planes) {
                    for a in 0..g.kh {
                        let start = c0 * plane + (gy0 + a * g.dh) * wp;
                        let xr = &img[start..start + span];
                        row_sums(gtb, xr, (plane, cols, g.kw, g.dw), lanes, &mut sums);
                        for j in 0..planes {
                            for b in 0..g.kw {
                                let tap = a * g.kw + b;
                                let s = &sums[(j * g.kw + b) * lanes..][..live];
                                for (l, v) in s.iter().enumerate() {
                                    acc[(tap * o + blk * lanes + l) * kc + c0 + j] += v;
                                }
                            }
                        }
                    }
                }
            }
        });
    })
}

/// `gt[(blk * cols + q) * lanes + l]` = the gradient of output channel
/// `blk * lanes + l` at band pixel `q` (padded row width), zero in the
/// wrap-around columns and in lanes past `o`, so that both add nothing.
fn transpose_band(
    grad: &[f32],
    g: &Geom,
    o: usize,
    lanes: usize,
    (n, gy0, rows): (usize, usize, usize),
    gt: &mut [f32],
) {
    let (wp, cols) = (g.wp(), rows * g.wp());
    gt.fill(0.0);
    for oi in 0..o {
        let (blk, l) = (oi / lanes, oi % lanes);
        let dst = &mut gt[blk * cols * lanes..][..cols * lanes];
        let src = &grad[((n * o + oi) * g.gh + gy0) * g.gw..][..rows * g.gw];
        for (rr, line) in src.chunks_exact(g.gw).enumerate() {
            for (x, &v) in line.iter().enumerate() {
                dst[(rr * wp + x) * lanes + l] = v;
            }
        }
    }
}

/// `sums[(j * kw + b) * lanes + l] = Σ_q gt[q * lanes + l] * xr[j * plane + q + b * dw]`
/// for the `kw` taps `b` of one kernel row of `planes_for(kw)` input planes `j`.
fn row_sums(
    gt: &[f32],
    xr: &[f32],
    (plane, cols, kw, dw): (usize, usize, usize, usize),
    lanes: usize,
    sums: &mut [f32; ACC * LANES_512],
) {
    let planes = planes_for(kw);
    assert!(
        gt.len() >= cols * lanes
            && xr.len() >= (planes - 1) * plane + cols + (kw - 1) * dw
            && (1..=ACC).contains(&kw)
    );
    macro_rules! run {
        ($f:ident) => {
            // SAFETY: the kernel was detected on this CPU (`applies`), and the
            // assert above bounds every read.
            unsafe {
                match kw {
                    1 => $f::<1>(gt, xr, plane, cols, dw, sums),
                    2 => $f::<2>(gt, xr, plane, cols, dw, sums),
                    3 => $f::<3>(gt, xr, plane, cols, dw, sums),
                    4 => $f::<4>(gt, xr, plane, cols, dw, sums),
                    5 => $f::<5>(gt, xr, plane, cols, dw, sums),
                    6 => $f::<6>(gt, xr, plane, cols, dw, sums),
                    7 => $f::<7>(gt, xr, plane, cols, dw, sums),
                    8 => $f::<8>(gt, xr, plane, cols, dw, sums),
                    9 => $f::<9>(gt, xr, plane, cols, dw, sums),
                    10 => $f::<10>(gt, xr, plane, cols, dw, sums),
                    11 => $f::<11>(gt, xr, plane, cols, dw, sums),
                    _ => $f::<12>(gt, xr, plane, cols, dw, sums),
                }
            }
        };
    }
    #[cfg(target_arch = "x86_64")]
    {
        if lanes == LANES_512 {
            run!(row_sums_avx512)
        } else {
            run!(row_sums_avx2)
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("no tile kernel on this architecture ({lanes} lanes)")
}

/// One pass of [`row_sums`] for kernel width `KW`, in the vectors of one
/// instruction set: the same body for AVX-512 and AVX2.
macro_rules! row_sums_kernel {
    ($name:ident, $features:literal, $lanes:expr, $zero:ident, $load:ident, $fma:ident, $set1:ident, $store:ident) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        unsafe fn $name<const KW: usize>(
            gt: &[f32],
            xr: &[f32],
            plane: usize,
            cols: usize,
            dw: usize,
            sums: &mut [f32; ACC * LANES_512],
        ) {
            use std::arch::x86_64::*;
            let planes = planes_for(KW);
            let (g, x) = (gt.as_ptr(), xr.as_ptr());
            let mut acc = [$zero(); ACC];
            for q in 0..cols {
                let gv = $load(g.add(q * $lanes));
                for j in 0..planes {
                    let xj = x.add(j * plane + q);
                    for b in 0..KW {
                        let s = &mut acc[j * KW + b];
                        *s = $fma(gv, $set1(*xj.add(b * dw)), *s);
                    }
                }
            }
            for (i, s) in acc.iter().enumerate().take(planes * KW) {
                $store(sums.as_mut_ptr().add(i * $lanes), *s);
            }
        }
    };
}

row_sums_kernel!(
    row_sums_avx512,
    "avx512f",
    LANES_512,
    _mm512_setzero_ps,
    _mm512_loadu_ps,
    _mm512_fmadd_ps,
    _mm512_set1_ps,
    _mm512_storeu_ps
);
row_sums_kernel!(
    row_sums_avx2,
    "avx2,fma",
    LANES_256,
    _mm256_setzero_ps,
    _mm256_loadu_ps,
    _mm256_fmadd_ps,
    _mm256_set1_ps,
    _mm256_storeu_ps
);

#[cfg(test)]
mod tests {
    use super::super::conv::{conv_geom, ConvParams};
    use super::super::engine::{grad_weight_gemm, padded};
    use super::*;

    fn geom(n: usize, c: usize, (h, w): (usize, usize), k: usize, d: usize, s: usize) -> Geom {
        let pad = d * (k - 1) / 2;
        let p = ConvParams {
            stride: s,
            padding: (pad, pad),
            dilation: d,
        };
        conv_geom((n, c, h, w), (k, k), &p).expect("a valid conv")
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn row_sums_equal_the_per_tap_gemms() {
        if kernel().is_none() {
            eprintln!("no tile kernel on this machine: the row path never runs here");
            return;
        }
        // Output channels below, at and past one vector (with a partial
        // block), RGB-D and wider inputs, every pass shape (one plane of 5 to
        // 10 taps, 2 planes of 4, 4 planes of 3 and of 2), dilations, and
        // strides that the engine turns into planes of a narrower kernel.
        let cases = [
            (2, 4, (23, 31), 9, 1, 1, 16),
            (1, 3, (17, 19), 5, 1, 1, 5),
            (2, 5, (20, 18), 7, 2, 1, 21),
            (1, 2, (26, 22), 10, 1, 2, 33),
            (3, 16, (13, 40), 9, 1, 1, 8),
            (2, 8, (15, 17), 3, 1, 1, 64),
            (1, 8, (9, 12), 3, 1, 1, 1),
            (1, 4, (19, 21), 3, 2, 1, 17),
            (2, 6, (11, 13), 4, 1, 1, 7),
            (1, 3, (20, 22), 4, 1, 2, 20),
        ];
        for &(n, c, hw, k, d, s, o) in &cases {
            let g = geom(n, c, hw, k, d, s);
            assert!(applies(&g, o), "{g:?}");
            let x: Vec<f32> = (0..n * c * hw.0 * hw.1)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
                .collect();
            let grad: Vec<f32> = (0..n * o * g.gh * g.gw)
                .map(|i| ((i * 53 % 89) as f32 - 44.0) / 44.0)
                .collect();
            let xp = padded(&x, &g);
            let want = grad_weight_gemm(&xp, &g, &grad, o);
            let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
            // Both vector widths where the CPU has them: an AVX-512 machine
            // runs the AVX2 kernel too.
            let widths = [
                (LANES_512, std::arch::is_x86_feature_detected!("avx512f")),
                (
                    LANES_256,
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma"),
                ),
            ];
            for (lanes, _) in widths.iter().filter(|w| w.1) {
                let got = grad_weight_lanes(&xp, &g, &grad, o, *lanes);
                assert_eq!(got.len(), want.len());
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-4 * scale.max(1.0),
                        "case {:?}, {lanes} lanes, element {i}: {a} vs {b}",
                        (n, c, hw, k, d, s, o)
                    );
                }
            }
        }
    }

    #[test]
    fn one_by_one_uneven_plane_counts_and_wide_outputs_keep_the_gemm() {
        assert!(!applies(&geom(1, 8, (9, 9), 1, 1, 1), 16));
        // 3 taps a row sum 4 planes a pass: 6 planes do not divide.
        assert!(!applies(&geom(1, 6, (9, 9), 3, 1, 1), 16));
        assert!(!applies(&geom(1, 4, (30, 30), 13, 1, 1), 16));
        assert!(!applies(&geom(1, 8, (9, 9), 3, 1, 1), 65));
    }
}
