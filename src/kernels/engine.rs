//! The stride-1 convolution engine every kernel reduces to.
//!
//! The input is gathered once into a zero-padded buffer (`Geom` says how:
//! padding offsets, and a space-to-depth phase split for strided convs), so
//! that output pixel `(gy, gx)` of tap `(a, b)` reads padded pixel
//! `(gy + a*dh, gx + b*dw)`. With the padded row width `wp` as the output row
//! stride, one tap over a band of output rows is then one GEMM over a
//! contiguous span of the padded buffer (no im2col matrix); the columns past
//! the grid width are wrap-around garbage that the epilogue never reads.

use gemm::Parallelism;

use super::buffers::{with_scratch, SyncPtr, Unfilled};
use super::micro;
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Geometry of one engine call. The padded buffer has `n * kc` planes of
/// `hp x wp`, plane `(c, ry, rx)` of image `n` holding
/// `x[n, c, s*i + ry - top, s*j + rx - left]` (zero outside the input).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geom {
    pub n: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub s: usize,
    pub top: isize,
    pub left: isize,
    pub kh: usize,
    pub kw: usize,
    pub dh: usize,
    pub dw: usize,
    pub gh: usize,
    pub gw: usize,
}

impl Geom {
    pub fn kc(&self) -> usize {
        self.c * self.s * self.s
    }
    pub fn hp(&self) -> usize {
        self.gh + self.dh * (self.kh - 1)
    }
    pub fn wp(&self) -> usize {
        self.gw + self.dw * (self.kw - 1)
    }
    pub fn plane(&self) -> usize {
        self.hp() * self.wp()
    }
    pub fn taps(&self) -> usize {
        self.kh * self.kw
    }
    /// The input already is the padded buffer (no copy needed).
    fn is_identity(&self) -> bool {
        self.s == 1 && self.top == 0 && self.left == 0 && self.hp() == self.h && self.wp() == self.w
    }
}

/// The padded buffer of `x` (`[n, c, h, w]`), or `x` itself when no padding
/// is needed and `x` already extends past the last plane by the slack the
/// wrap-around columns read (a 1x1 kernel needs none). Without that slack
/// those reads would leave the slice: garbage the output pass drops, but the
/// weight gradient multiplies it by the zeroed gradient columns, and 0 * NaN
/// from whatever memory follows is NaN.
pub(crate) fn padded<'a>(x: &'a [f32], g: &Geom) -> std::borrow::Cow<'a, [f32]> {
    if g.is_identity() && x.len() >= g.n * g.kc() * g.plane() + (g.kw - 1) * g.dw {
        return std::borrow::Cow::Borrowed(x);
    }
    let (hp, wp, s) = (g.hp(), g.wp(), g.s);
    // Slack past the last plane: the last band's garbage columns read up to
    // (kw-1)*dw elements beyond it. Every element is written below (zeros
    // only where padding is), so the buffer is not zero-filled first: that
    // would be a second pass over tens of megabytes.
    let body = g.n * g.kc() * hp * wp;
    let mut buf = Unfilled::new(body + wp);
    let (planes, slack) = buf.slots().split_at_mut(body);
    slack.fill(MaybeUninit::new(0.0));
    let planes = planes.par_chunks_mut(hp * wp);
    planes.enumerate().for_each(|(pi, plane)| {
        let (n, cp) = (pi / g.kc(), pi % g.kc());
        let (c, ry, rx) = (cp / (s * s), (cp / s) % s, cp % s);
        let src = &x[(n * g.c + c) * g.h * g.w..][..g.h * g.w];
        for i in 0..hp {
            let y = (s * i + ry) as isize - g.top;
            let dst = &mut plane[i * wp..][..wp];
            if y < 0 || y >= g.h as isize {
                dst.fill(MaybeUninit::new(0.0));
                continue;
            }
            let row = &src[y as usize * g.w..][..g.w];
            if s == 1 {
                // Padded columns j with 0 <= j - left < w.
                let j0 = (g.left.max(0) as usize).min(wp);
                let x0 = (-g.left).max(0) as usize;
                let len = if x0 < g.w { (wp - j0).min(g.w - x0) } else { 0 };
                dst[..j0].fill(MaybeUninit::new(0.0));
                for (d, &v) in dst[j0..j0 + len].iter_mut().zip(&row[x0..x0 + len]) {
                    d.write(v);
                }
                dst[j0 + len..].fill(MaybeUninit::new(0.0));
            } else {
                // Padded column j is input column s*j + rx - left.
                super::strided::gather(dst, row, rx as isize - g.left, s);
            }
        }
    });
    // SAFETY: the loop above wrote every element of every plane, and the slack.
    std::borrow::Cow::Owned(unsafe { buf.assume_init() })
}

/// `dst[m x n] (= dst +) lhs[m x k] * rhs[k x n]`, strides in elements.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) unsafe fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: isize,
    dst_cs: isize,
    accumulate: bool,
    lhs: *const f32,
    lhs_rs: isize,
    lhs_cs: isize,
    rhs: *const f32,
    rhs_rs: isize,
    rhs_cs: isize,
    par: Parallelism,
) {
    gemm::gemm(
        m, n, k, dst, dst_cs, dst_rs, accumulate, lhs, lhs_cs, lhs_rs, rhs, rhs_cs, rhs_rs, 1.0,
        1.0, false, false, false, par,
    )
}

/// Rows per band so that one task's working set stays within about `budget` bytes,
/// then evened out so the batch's bands split well over the threads.
pub(crate) fn band_rows(gh: usize, n: usize, row_bytes: usize, budget: usize) -> usize {
    let threads = super::num_threads();
    let mut r = (budget / row_bytes.max(1)).clamp(1, gh.max(1));
    let mut nb = gh.div_ceil(r);
    if n * nb < 4 * threads {
        nb = (4 * threads).div_ceil(n).min(gh.max(1));
    }
    r = gh.div_ceil(nb.max(1));
    r.max(1)
}

/// Packed weights for the engine: `taps` blocks of `[m][kc]`, tap-major
/// (`(a, b)` row-major over the engine kernel).
pub(crate) struct Packed {
    pub m: usize,
    pub kc: usize,
    pub kh: usize,
    pub kw: usize,
    /// GEMM layout (machines without a tile kernel, and channels past its limit).
    pub data: Vec<f32>,
    /// Tile-kernel layout (see [`super::micro::pack`]), where a tile kernel runs.
    pub micro: Option<Vec<f32>>,
    /// The taps with any non-zero weight where some are all-zero (both
    /// layouts skip the others); None where every tap is live.
    pub taps: Option<micro::TapRows>,
}

impl Packed {
    /// `get(m, c, a, b)` is the engine weight of output row `m`, channel `c`, tap `(a, b)`.
    pub fn new(
        m: usize,
        kc: usize,
        kh: usize,
        kw: usize,
        get: impl Fn(usize, usize, usize, usize) -> f32,
    ) -> Packed {
        // The tile kernel reads each channel's rows in place: with many
        // channels and few taps per row the GEMM's packed panels win. Both
        // kernels measured it: past 64 channels AVX2 lost too (MCFG-Net's
        // dec1 47-50 ms at 64 against 53-54 at 128, fuse3 15-18 against 22).
        Self::with_tile_limit(m, kc, kh, kw, 64, get)
    }

    /// [`Packed::new`] that takes the tile kernel up to `max_kc` channels
    /// (where a tile kernel runs): for operands that are small and cache-resident
    /// anyway, where the GEMM's per-call packing would cost more than it saves.
    pub fn with_tile_limit(
        m: usize,
        kc: usize,
        kh: usize,
        kw: usize,
        max_kc: usize,
        get: impl Fn(usize, usize, usize, usize) -> f32,
    ) -> Packed {
        // Taps whose weights are all zero are left out of the walk.
        let live: micro::TapRows = (0..kh)
            .map(|a| {
                let live =
                    (0..kw).filter(|&b| (0..m).any(|mi| (0..kc).any(|c| get(mi, c, a, b) != 0.0)));
                (a, live.collect::<Vec<_>>())
            })
            .filter(|(_, bs)| !bs.is_empty())
            .collect();
        let n_live: usize = live.iter().map(|(_, bs)| bs.len()).sum();
        let taps = (n_live < kh * kw).then_some(live);
        // On AVX2 the GEMM path also keeps kernels with all-zero taps (CFAM's
        // three dilated convs as one 7x7): their tile walk visits seven
        // kernel rows of every channel per 16 columns, and lost (MCFG-Net's
        // summed conv 99 ms on GEMM against 108 on the tile kernel).
        let sparse_on_avx2 = taps.is_some() && micro::kernel() == Some(micro::Kernel::Avx2);
        if micro::available() && kc <= max_kc && !sparse_on_avx2 {
            return Packed {
                m,
                kc,
                kh,
                kw,
                data: Vec::new(),
                micro: Some(micro::pack(m, kc, kh, kw, taps.as_ref(), &get)),
                taps,
            };
        }
        let mut data = vec![0f32; kh * kw * m * kc];
        for a in 0..kh {
            for b in 0..kw {
                let blk = &mut data[(a * kw + b) * m * kc..][..m * kc];
                for mi in 0..m {
                    for c in 0..kc {
                        blk[mi * kc + c] = get(mi, c, a, b);
                    }
                }
            }
        }
        Packed {
            m,
            kc,
            kh,
            kw,
            data,
            micro: None,
            taps,
        }
    }
}

/// Writes one finished band: `z` holds `m` rows of `rows * wp` values
/// (row stride `zld`) for grid rows `gy0..gy0 + rows` of image `n`.
pub(crate) trait Epilogue: Sync {
    fn apply(&self, n: usize, gy0: usize, rows: usize, z: &mut [f32], zld: usize, wp: usize);

    /// Where the engine may write the products itself instead of handing
    /// bands to [`Epilogue::apply`]: `[n][m][gh * wp]` floats from this
    /// pointer, garbage columns included. For consumers that only re-read
    /// the products (Winograd's points), this saves copying every band.
    fn target(&self) -> Option<SyncPtr> {
        None
    }
}

/// `z = conv(x)` band by band on the engine, handing each band to `epi`.
pub(crate) fn forward(x: &[f32], g: &Geom, w: &Packed, epi: &dyn Epilogue) {
    debug_assert_eq!(w.kc, g.kc());
    debug_assert_eq!((w.kh, w.kw), (g.kh, g.kw));
    let (kc, m, wp, plane) = (g.kc(), w.m, g.wp(), g.plane());
    // An unpadded input that lacks only the slack past its last plane (a
    // "valid" conv such as GR-ConvNet3's 2x2 heads) is read in place; only
    // the last band, whose garbage columns would read past it, works on a
    // copy of its own rows. Copying the whole input for those few floats
    // cost more than the conv.
    let short = g.is_identity() && x.len() < g.n * kc * plane + (g.kw - 1) * g.dw;
    let xp = if short {
        std::borrow::Cow::Borrowed(x)
    } else {
        padded(x, g)
    };
    let xp: &[f32] = &xp;
    let row_bytes = 4 * wp * (m + kc);
    let r = band_rows(g.gh, g.n, row_bytes, 1 << 20);
    let nb = g.gh.div_ceil(r);
    // The GEMM path's taps, listed once rather than per band.
    let live: Vec<(usize, usize)> = match (&w.micro, &w.taps) {
        (Some(_), _) => Vec::new(),
        (None, Some(t)) => t
            .iter()
            .flat_map(|(a, bs)| bs.iter().map(|&b| (*a, b)))
            .collect(),
        (None, None) => (0..g.kh)
            .flat_map(|a| (0..g.kw).map(move |b| (a, b)))
            .collect(),
    };
    (0..g.n * nb).into_par_iter().for_each(|t| {
        let (n, gy0) = (t / nb, (t % nb) * r);
        let rows = r.min(g.gh - gy0);
        let cols = rows * wp;
        // z: the band's products, `m` rows of stride zld.
        let (target, zld) = match epi.target() {
            // SAFETY: rows gy0..gy0 + rows of every channel of image n lie in
            // the target (see `Epilogue::target`) and belong to this band only.
            Some(p) => (
                Some(unsafe { p.ptr().add((n * m * g.gh + gy0) * wp) }),
                g.gh * wp,
            ),
            None => (None, cols),
        };
        // The band's input: rows gy0.. of each channel plane, and the floats
        // its wrap-around columns read past the band.
        let span = (rows + (g.kh - 1) * g.dh) * wp + (g.kw - 1) * g.dw;
        let local = short && n + 1 == g.n && gy0 + rows == g.gh;
        let stride = span.div_ceil(16) * 16;
        let z_len = if target.is_some() { 0 } else { m * cols };
        let copy_len = if local { kc * stride } else { 0 };
        with_scratch(z_len + copy_len, |buf| {
            let (scratch, copy) = buf.split_at_mut(z_len);
            let z = target.unwrap_or(scratch.as_mut_ptr());
            // img[row0 * wp..] is the band's first row; channels `plane` apart.
            let (img, row0, plane) = if local {
                let base = n * kc * plane + gy0 * wp;
                for (c, dst) in copy.chunks_exact_mut(stride).enumerate() {
                    let from = (base + c * plane).min(xp.len());
                    let have = (xp.len() - from).min(span);
                    dst[..have].copy_from_slice(&xp[from..][..have]);
                    dst[have..].fill(0.0);
                }
                (&copy[..], 0, stride)
            } else {
                (&xp[n * kc * plane..], gy0, plane)
            };
            #[cfg(target_arch = "x86_64")]
            if let Some(mw) = &w.micro {
                let walk = micro::Walk {
                    kc,
                    kh: g.kh,
                    kw: g.kw,
                    taps: w.taps.as_deref(),
                    dh: g.dh,
                    dw: g.dw,
                    plane,
                    wp,
                };
                // SAFETY: `micro` is only packed where a tile kernel runs;
                // the band's reads stay inside the padded buffer (see `padded`),
                // and z has m rows of stride zld with cols floats each.
                unsafe { micro::all_rows(&walk, mw, m, img[row0 * wp..].as_ptr(), cols, z, zld) }
                if target.is_none() {
                    epi.apply(n, gy0, rows, scratch, cols, wp);
                }
                return;
            }
            if live.is_empty() {
                // All-zero weights: no product to accumulate into z.
                for mi in 0..m {
                    // SAFETY: row mi of z holds cols floats (as above).
                    unsafe { std::ptr::write_bytes(z.add(mi * zld), 0, cols) };
                }
            }
            for (i, &(a, b)) in live.iter().enumerate() {
                let tap = a * g.kw + b;
                let off = (row0 + a * g.dh) * wp + b * g.dw;
                // SAFETY: reads stay within the padded buffer plus its slack
                // (see `padded`); z has m rows of stride zld with cols floats.
                unsafe {
                    sgemm(
                        m,
                        cols,
                        kc,
                        z,
                        zld as isize,
                        1,
                        i > 0,
                        w.data[tap * m * kc..].as_ptr(),
                        kc as isize,
                        1,
                        img[off..].as_ptr(),
                        plane as isize,
                        1,
                        Parallelism::None,
                    )
                }
            }
            if target.is_none() {
                epi.apply(n, gy0, rows, scratch, cols, wp);
            }
        });
    });
}

/// Weight gradient of the engine conv: `dw[tap][o][c] = sum G[n,o,gy,gx] *
/// xpad[n,c,gy+a*dh,gx+b*dw]`, with `grad` `[n, o, gh, gw]`. Bands of output
/// rows are the reduction chunks, so each stays in cache for all taps.
/// Long kernel rows take `grad_weight_rows` where a tile kernel runs.
pub(crate) fn grad_weight(x: &[f32], g: &Geom, grad: &[f32], o: usize) -> Vec<f32> {
    let xp = padded(x, g);
    if super::grad_weight_rows::applies(g, o) {
        return super::grad_weight_rows::grad_weight(&xp, g, grad, o);
    }
    grad_weight_gemm(&xp, g, grad, o)
}

/// [`grad_weight`] as one GEMM per tap over each band, from the padded input.
pub(crate) fn grad_weight_gemm(xp: &[f32], g: &Geom, grad: &[f32], o: usize) -> Vec<f32> {
    let (kc, wp, plane, taps) = (g.kc(), g.wp(), g.plane(), g.taps());
    let row_bytes = 4 * wp * (o + kc);
    sum_over_bands(g, row_bytes, taps * o * kc, |acc, n, gy0, rows| {
        let cols = rows * wp;
        with_scratch(o * cols, |gb| {
            // The band of the gradient at the padded row width, zero in
            // the garbage columns so they contribute nothing.
            for oi in 0..o {
                let src = &grad[((n * o + oi) * g.gh + gy0) * g.gw..];
                let dst = &mut gb[oi * cols..][..cols];
                for rr in 0..rows {
                    let d = &mut dst[rr * wp..][..wp];
                    d[..g.gw].copy_from_slice(&src[rr * g.gw..][..g.gw]);
                    d[g.gw..].fill(0.0);
                }
            }
            let img = &xp[n * kc * plane..];
            for a in 0..g.kh {
                for b in 0..g.kw {
                    let tap = a * g.kw + b;
                    let off = (gy0 + a * g.dh) * wp + b * g.dw;
                    // SAFETY: as in `forward`; acc has taps * o * kc elements.
                    unsafe {
                        sgemm(
                            o,
                            kc,
                            cols,
                            acc[tap * o * kc..].as_mut_ptr(),
                            kc as isize,
                            1,
                            true,
                            gb.as_ptr(),
                            cols as isize,
                            1,
                            img[off..].as_ptr(),
                            1,
                            plane as isize,
                            Parallelism::None,
                        )
                    }
                }
            }
        });
    })
}

/// A weight gradient summed over bands of output rows: `band(acc, n, gy0,
/// rows)` adds image `n`'s rows `gy0..gy0 + rows` into `acc` (`size` long),
/// one accumulator per rayon task, the tasks' sums added at the end. Bands
/// are sized from `row_bytes` per output row (`band_rows`), so each stays in
/// cache while every tap reads it.
pub(crate) fn sum_over_bands(
    g: &Geom,
    row_bytes: usize,
    size: usize,
    band: impl Fn(&mut [f32], usize, usize, usize) + Sync,
) -> Vec<f32> {
    let r = band_rows(g.gh, g.n, row_bytes, 1 << 20);
    let nb = g.gh.div_ceil(r);
    (0..g.n * nb)
        .into_par_iter()
        .fold(
            || vec![0f32; size],
            |mut acc, t| {
                let (n, gy0) = (t / nb, (t % nb) * r);
                band(&mut acc, n, gy0, r.min(g.gh - gy0));
                acc
            },
        )
        .reduce(
            || vec![0f32; size],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_gradient_never_reads_past_an_unpadded_input() {
        // A 3x3 "valid" conv: the engine needs no padding, so it may work on
        // the input in place; the memory after it holds NaN here.
        let g = Geom {
            n: 2,
            c: 3,
            h: 6,
            w: 7,
            s: 1,
            top: 0,
            left: 0,
            kh: 3,
            kw: 3,
            dh: 1,
            dw: 1,
            gh: 4,
            gw: 5,
        };
        let len = g.n * g.c * g.h * g.w;
        let mut buf: Vec<f32> = (0..len).map(|i| (i % 7) as f32 * 0.25 - 0.5).collect();
        buf.extend(std::iter::repeat_n(f32::NAN, 64));
        let o = 2;
        let grad: Vec<f32> = (0..g.n * o * g.gh * g.gw)
            .map(|i| (i % 5) as f32 - 2.0)
            .collect();
        let dw = grad_weight(&buf[..len], &g, &grad, o);
        assert!(dw.iter().all(|v| v.is_finite()), "{dw:?}");
        // And it equals the direct sum.
        for (tap, oi, ci) in [(0, 0, 0), (4, 1, 2), (8, 0, 1)] {
            let (a, b) = (tap / 3, tap % 3);
            let mut want = 0f32;
            for n in 0..g.n {
                for y in 0..g.gh {
                    for x in 0..g.gw {
                        let gv = grad[((n * o + oi) * g.gh + y) * g.gw + x];
                        want += gv * buf[((n * g.c + ci) * g.h + y + a) * g.w + x + b];
                    }
                }
            }
            let got = dw[(tap * o + oi) * g.c + ci];
            assert!((got - want).abs() < 1e-4, "tap {tap}: {got} vs {want}");
        }
    }
}
