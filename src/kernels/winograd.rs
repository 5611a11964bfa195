//! Winograd F(3x3, 3x3) for stride-1, undilated convs whose kernel side is a
//! multiple of 3; graspd turns it on only where it measured faster: the 9x9
//! layers and the wide 3x3 ones (see [`Winograd::eligible`]).
//!
//! Every 3x3 output tile comes from a 5x5 input tile: `Y = A^T [U . V] A`
//! with `U = G g G^T` (weights, once at load) and `V = B^T d B` (input), 25
//! multiplies per channel pair and tile instead of 81. A `3q x 3q` kernel is
//! `q x q` blocks of 3x3 at offsets of 3 pixels, which is exactly the input
//! tile stride, so in the transformed domain each of the 25 points is a
//! `q x q` stride-1 conv over the grid of input tiles: the engine runs those
//! (for the 9x9 layers 81/25 = 3.24x fewer multiplies than direct).
//!
//! The matrices are Toom-Cook with the points 0, 1, -1, 2 and infinity;
//! derived (and checked exact) with:
//!
//! ```python
//! P = [0, 1, -1, 2]; m = r = 3; a = 5
//! AT[i][k] = P[k]**i, AT[2][4] = 1; G[k][j] = P[k]**j / prod(P[k] - P[l], l != k), G[4][2] = 1
//! # B^T: columns solving sum_k AT[i][k] G[k][j] BT[k][l] = (l == i + j) (exact, residual 2e-15)
//! ```
//!
//! In f32 a 3x3 tile differs from the direct sum by about 1e-6 of its scale.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::eltwise::{finish_row, Act};
use super::engine::{self, with_scratch, Epilogue, Geom, Packed, SyncPtr, Unfilled};
use super::micro;
use super::strided;

const T: usize = 5;
const XI: usize = T * T;

/// B^T and A^T as matrices; [`bt5`] and [`at5`] are their products written
/// out, and a test holds them equal.
#[cfg(test)]
const BT: [[f32; 5]; 5] = [
    [2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 1.0, 0.0],
    [0.0, 2.0, -3.0, 1.0, 0.0],
    [0.0, -1.0, 0.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0],
];

const G: [[f64; 3]; 5] = [
    [0.5, 0.0, 0.0],
    [-0.5, -0.5, -0.5],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 6.0, 1.0 / 3.0, 2.0 / 3.0],
    [0.0, 0.0, 1.0],
];

#[cfg(test)]
const AT: [[f32; 5]; 3] = [
    [1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 1.0],
];

/// Transformed weights of one conv, one engine weight set per Winograd point.
pub(crate) struct Winograd {
    q: usize,
    m: usize,
    kc: usize,
    points: Vec<Packed>,
}

impl Winograd {
    /// Whether the transform pays: stride 1, no dilation, and the kernel
    /// sides and channel counts below, where the products it saves outweigh
    /// the transforms' work and memory traffic.
    /// The code serves any side 3q (q <= 3); the tests run q = 1, 2 directly.
    /// `GRASPD_WINOGRAD=off` turns it off (direct engine only), for comparisons.
    pub fn eligible(
        k: (usize, usize),
        stride: usize,
        dilation: usize,
        cin: usize,
        cout: usize,
    ) -> bool {
        static OFF: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let off = *OFF.get_or_init(|| std::env::var("GRASPD_WINOGRAD").is_ok_and(|v| v == "off"));
        // Measured with `kernel_bench layers` (2 threads, batch 1, min of 3
        // alternating rounds), since the transforms run as AVX-512: every 9x9
        // layer of the networks wins, down to 4 -> 16 channels (GR-ConvNet3's
        // conv1 1.93 -> 1.55 ms; 4 -> 32 5.99 -> 4.30; 16 -> 16 transposed
        // 7.02 -> 4.89; MCFG-Net's enc1 4 -> 64 7.76 -> 6.65). 3x3 wins at
        // 128 x 128 and more but not at 64 x 64 (GR-ConvNet3 ch16's residual
        // convs at 56: 0.97 -> 1.04 ms), where there are too few products per
        // transformed tile.
        let wins = match k {
            (9, 9) => cin * cout >= 64,
            (3, 3) => cin * cout >= 128 * 128,
            _ => false,
        };
        !off && stride == 1 && dilation == 1 && wins
    }

    /// The transformed weights of a layer where [`Winograd::eligible`] holds,
    /// else None; `get` as in [`Winograd::new`].
    pub fn for_layer(
        k: (usize, usize),
        stride: usize,
        dilation: usize,
        (cin, cout): (usize, usize),
        get: impl Fn(usize, usize, usize, usize) -> f32,
    ) -> Option<Self> {
        Self::eligible(k, stride, dilation, cin, cout).then(|| Self::new(cout, cin, k.0, get))
    }

    /// Whether an engine geometry is one this transform computes.
    pub fn fits(&self, g: &Geom) -> bool {
        g.s == 1
            && g.dh == 1
            && g.dw == 1
            && g.kh == 3 * self.q
            && g.kw == 3 * self.q
            && g.c == self.kc
    }

    /// `get(m, c, a, b)`: the engine weight of output `m`, input `c`, tap `(a, b)`
    /// of a `k x k` stride-1 kernel.
    pub fn new(
        m: usize,
        kc: usize,
        k: usize,
        get: impl Fn(usize, usize, usize, usize) -> f32,
    ) -> Self {
        let q = k / 3;
        let qq = q * q;
        // u[xi][mi][c][block]: G g G^T of each 3x3 block, in f64 then rounded.
        let mut u = vec![0f32; XI * m * kc * qq];
        for mi in 0..m {
            for c in 0..kc {
                for blk in 0..qq {
                    let (ba, bb) = (3 * (blk / q), 3 * (blk % q));
                    let mut gg = [[0f64; 3]; 5];
                    for (x, row) in gg.iter_mut().enumerate() {
                        for (j, v) in row.iter_mut().enumerate() {
                            *v = (0..3)
                                .map(|i| G[x][i] * get(mi, c, ba + i, bb + j) as f64)
                                .sum();
                        }
                    }
                    for x in 0..T {
                        for y in 0..T {
                            let v: f64 = (0..3).map(|j| gg[x][j] * G[y][j]).sum();
                            u[(((x * T + y) * m + mi) * kc + c) * qq + blk] = v as f32;
                        }
                    }
                }
            }
        }
        let points = (0..XI)
            .map(|xi| {
                let w = &u[xi * m * kc * qq..][..m * kc * qq];
                let get = |mi, c, a, b| w[(mi * kc + c) * qq + a * q + b];
                // 3x3 layers multiply band-sized, cache-resident blocks per point
                // (see `forward_banded`): the tile kernel at any width.
                let limit = if q == 1 { usize::MAX } else { 64 };
                Packed::with_tile_limit(m, kc, q, q, limit, get)
            })
            .collect();
        Winograd { q, m, kc, points }
    }

    /// `out = act(conv(x) + bias) + residual` for engine geometry `g` (see
    /// [`Winograd::fits`]); `out` is `[n, m, gh, gw]`.
    pub fn forward(
        &self,
        x: &[f32],
        g: &Geom,
        out: &mut [MaybeUninit<f32>],
        bias: &[f32],
        act: Act,
        residual: Option<&[f32]>,
    ) {
        if self.q == 1 {
            self.forward_banded(x, g, out, bias, act, residual)
        } else {
            self.forward_planes(x, g, out, bias, act, residual)
        }
    }

    /// Larger kernels (`q > 1`): each Winograd point is a `q x q` conv over the
    /// whole tile grid, so whole transformed planes go through the engine. One
    /// image at a time, so the transformed buffers stay a few tens of megabytes.
    fn forward_planes(
        &self,
        x: &[f32],
        g: &Geom,
        out: &mut [MaybeUninit<f32>],
        bias: &[f32],
        act: Act,
        residual: Option<&[f32]>,
    ) {
        let (ty, tx) = (g.gh.div_ceil(3), g.gw.div_ceil(3));
        let (iy, ix) = (ty + self.q - 1, tx + self.q - 1);
        // The engine writes each point's products at its padded row width ix
        // (garbage past tx), straight into mm.
        let (plane_in, plane_out) = (iy * ix, ty * ix);
        // Both buffers are wholly written before they are read (every (c, i)
        // row of every point by the input transform, every band by the
        // engine), so neither is zero-filled: for a 9x9 layer at 224 that was
        // over 50 MB of memset per frame. Slack: the engine's wrap-around
        // columns read up to q-1 past a plane, and must not meet NaN.
        let v_len = XI * self.kc * plane_in;
        let mut v = Unfilled::new(v_len + ix + self.q);
        v.slots()[v_len..].fill(MaybeUninit::new(0.0));
        // Slack: the output transform reads whole groups of 16 products.
        let mm_len = XI * self.m * plane_out;
        let mut mm = Unfilled::new(mm_len + L);
        mm.slots()[mm_len..].fill(MaybeUninit::new(0.0));
        let grid = Geom {
            n: 1,
            c: self.kc,
            h: iy,
            w: ix,
            s: 1,
            top: 0,
            left: 0,
            kh: self.q,
            kw: self.q,
            dh: 1,
            dw: 1,
            gh: ty,
            gw: tx,
        };
        let img_len = g.c * g.h * g.w;
        let out_len = self.m * g.gh * g.gw;
        for n in 0..g.n {
            let img = &x[n * img_len..][..img_len];
            let vp = SyncPtr(v.slots().as_mut_ptr() as *mut f32);
            (0..self.kc * iy).into_par_iter().for_each(|t| {
                let (c, i) = (t / iy, t % iy);
                // SAFETY: each (c, i) row of every point's plane is this task's only.
                unsafe {
                    input_row(
                        img,
                        g,
                        c,
                        i,
                        0..ix,
                        vp,
                        self.kc * plane_in,
                        c * plane_in + i * ix,
                    )
                };
            });
            // SAFETY: the input transform above wrote every element of v.
            let vr = unsafe { v.assume_init_ref() };
            let mp = mm.slots().as_mut_ptr() as *mut f32;
            for (xi, w) in self.points.iter().enumerate() {
                // SAFETY: point xi's products are `[m][ty * ix]` from here.
                let epi = Direct(SyncPtr(unsafe { mp.add(xi * self.m * plane_out) }));
                engine::forward(&vr[xi * self.kc * plane_in..], &grid, w, &epi);
            }
            // SAFETY: the engine wrote every band of every point.
            let mm = unsafe { mm.assume_init_ref() };
            let res = residual.map(|r| &r[n * out_len..][..out_len]);
            let op = SyncPtr(out[n * out_len..].as_mut_ptr() as *mut f32);
            (0..self.m * ty).into_par_iter().for_each(|t| {
                let (o, i) = (t / ty, t % ty);
                // Readable past tx: the row's garbage columns, later rows, slack.
                let at = |xi: usize| mm[(xi * self.m + o) * plane_out + i * ix..].as_ptr();
                // SAFETY: output rows 3i..3i+3 of channel o are this task's only.
                unsafe { output_rows(at, g, o, i, 0..tx, op, bias[o], act, res) };
            });
        }
    }

    /// 3x3 kernels (`q = 1`): each point is a plain `m x kc` matrix product over
    /// the tiles. The batch's tiles, row-major over images and tile rows, are cut
    /// into chunks of whole tile-kernel widths (48 columns: no mostly-masked
    /// tiles on narrow layers); each chunk goes through input transform, the 25
    /// products and output transform in one task, so its transformed tiles (25/9
    /// of the input) stay in cache instead of making three trips through memory.
    fn forward_banded(
        &self,
        x: &[f32],
        g: &Geom,
        out: &mut [MaybeUninit<f32>],
        bias: &[f32],
        act: Act,
        residual: Option<&[f32]>,
    ) {
        let (ty, tx) = (g.gh.div_ceil(3), g.gw.div_ceil(3));
        let (m, kc) = (self.m, self.kc);
        let tiles = g.n * ty * tx;
        let per_tile = 4 * XI * (m + kc);
        let chunk = ((1usize << 20) / per_tile / micro::NR).max(1) * micro::NR;
        let img_len = g.c * g.h * g.w;
        let out_len = m * g.gh * g.gw;
        let op = SyncPtr(out.as_mut_ptr() as *mut f32);
        (0..tiles.div_ceil(chunk)).into_par_iter().for_each(|t| {
            let t0 = t * chunk;
            let cols = chunk.min(tiles - t0);
            // The chunk's pieces of tile rows: (image, tile row, first j, end j, column).
            let mut pieces = Vec::new();
            let mut at = t0;
            while at < t0 + cols {
                let (n, rest) = (at / (ty * tx), at % (ty * tx));
                let (i, j) = (rest / tx, rest % tx);
                let end = tx.min(j + t0 + cols - at);
                pieces.push((n, i, j, end, at - t0));
                at += end - j;
            }
            // v: [xi][c][cols] transformed input, mm: [xi][m][cols] products,
            // both wholly overwritten: the thread's scratch, not fresh zeros.
            // Slack after mm: the output transform reads whole groups of 16.
            with_scratch(XI * (kc + m) * cols + L, |buf| {
                let (v, mm) = buf.split_at_mut(XI * kc * cols);
                let vp = SyncPtr(v.as_mut_ptr());
                for c in 0..kc {
                    for &(n, i, ja, jb, col) in &pieces {
                        let img = &x[n * img_len..][..img_len];
                        // SAFETY: each (c, piece) writes its own columns of v.
                        unsafe { input_row(img, g, c, i, ja..jb, vp, kc * cols, c * cols + col) };
                    }
                }
                for (xi, w) in self.points.iter().enumerate() {
                    point_product(
                        w,
                        &v[xi * kc * cols..][..kc * cols],
                        cols,
                        &mut mm[xi * m * cols..][..m * cols],
                    );
                }
                for &(n, i, ja, jb, col) in &pieces {
                    let res = residual.map(|r| &r[n * out_len..][..out_len]);
                    // SAFETY: image n's output lies inside `out`.
                    let op = SyncPtr(unsafe { op.ptr().add(n * out_len) });
                    for o in 0..m {
                        // Readable past jb - ja: later columns and rows, slack.
                        let at = |xi: usize| mm[(xi * m + o) * cols + col..].as_ptr();
                        // SAFETY: the piece's output columns belong to this task only.
                        unsafe { output_rows(at, g, o, i, ja..jb, op, bias[o], act, res) };
                    }
                }
            });
        });
    }
}

/// `mm[m][cols] = W[m][kc] . v[kc][cols]` for one Winograd point of a 3x3 layer.
fn point_product(w: &Packed, v: &[f32], cols: usize, mm: &mut [f32]) {
    let (m, kc) = (w.m, w.kc);
    #[cfg(target_arch = "x86_64")]
    if let Some(mw) = &w.micro {
        let walk = micro::Walk {
            kc,
            kh: 1,
            kw: 1,
            taps: w.taps.as_deref(),
            dh: 1,
            dw: 1,
            plane: cols,
            wp: cols,
        };
        // SAFETY: `micro` is only packed where AVX-512F was detected; the tile
        // kernel reads kc rows of `cols` (masked at the end) and writes m rows of mm.
        unsafe { micro::all_rows(&walk, mw, m, v.as_ptr(), cols, mm.as_mut_ptr(), cols) }
        return;
    }
    // SAFETY: the slices hold m x kc, kc x cols and m x cols values.
    unsafe {
        engine::sgemm(
            m,
            cols,
            kc,
            mm.as_mut_ptr(),
            cols as isize,
            1,
            false,
            w.data.as_ptr(),
            kc as isize,
            1,
            v.as_ptr(),
            cols as isize,
            1,
            gemm::Parallelism::None,
        )
    }
}

/// Tiles transformed together: one 16-lane vector per matrix entry.
const L: usize = 16;

/// `V[xi][c][i][j] = (B^T d B)[xi]` for tiles `j` in `js` of tile row `i` of
/// channel `c` (5x5 tiles at padded `(3i, 3j)`), tile `j` written at
/// `dst + xi * xi_stride + off + j - js.start`.
/// Groups of 16 tiles are gathered into fixed-width lanes, so the transform
/// itself is straight vector arithmetic without remainders, however narrow
/// the image.
///
/// # Safety
/// For every `xi < 25` the `js.len()` floats at `dst + xi * xi_stride + off`
/// must be valid and written by nobody else meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn input_row(
    img: &[f32],
    g: &Geom,
    c: usize,
    i: usize,
    js: std::ops::Range<usize>,
    dst: SyncPtr,
    xi_stride: usize,
    off: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        return input_row_v4(img, g, c, i, js, dst, xi_stride, off);
    }
    input_row_body::<false>(img, g, c, i, js, dst, xi_stride, off)
}

/// [`input_row`] compiled for AVX-512: the 16-lane arithmetic of the
/// transform is then one instruction per step, where the baseline build
/// spends four SSE ones (the transforms were most of a 128-channel layer).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn input_row_v4(
    img: &[f32],
    g: &Geom,
    c: usize,
    i: usize,
    js: std::ops::Range<usize>,
    dst: SyncPtr,
    xi_stride: usize,
    off: usize,
) {
    input_row_body::<true>(img, g, c, i, js, dst, xi_stride, off)
}

/// Whether the AVX-512 builds of the transforms may run (not under
/// `GRASPD_KERNELS=gemm`, so that setting also tests the baseline build).
#[cfg(target_arch = "x86_64")]
fn avx512() -> bool {
    static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OK.get_or_init(|| {
        micro::available()
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    })
}

/// The body of [`input_row`]; `V4`: inlined into the AVX-512 build.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn input_row_body<const V4: bool>(
    img: &[f32],
    g: &Geom,
    c: usize,
    i: usize,
    js: std::ops::Range<usize>,
    dst: SyncPtr,
    xi_stride: usize,
    off: usize,
) {
    let src = &img[c * g.h * g.w..][..g.h * g.w];
    // The five padded rows over the tiles' columns, zero-extended to whole
    // lane groups and split by column phase: ph[r][k][j] = padded pixel
    // (3i + r, 3(js.start + j) + k), so the tiles' columns are contiguous loads.
    let ix = js.len();
    let width = ix.div_ceil(L) * L + 1;
    let mut ph = vec![0f32; T * 3 * width];
    // Padded column p = 3 * js.start + q is input column p - left.
    let first = (3 * js.start) as isize - g.left;
    for r in 0..T {
        let y = (3 * i + r) as isize - g.top;
        if y < 0 || y >= g.h as isize {
            continue;
        }
        let row = &src[y as usize * g.w..][..g.w];
        let phases = strided::slots(&mut ph[r * 3 * width..][..3 * width]);
        for (k, p) in phases.chunks_exact_mut(width).enumerate() {
            strided::gather(p, row, first + k as isize, 3);
        }
    }
    for j0 in (0..ix).step_by(L) {
        let lanes = L.min(ix - j0);
        // d(r, s): padded pixels (3i + r, 3(j0 + l) + s) for the 16 lanes l.
        let d = |r: usize, s: usize| -> &[f32; L] {
            let at = (r * 3 + s % 3) * width + j0 + s / 3;
            ph[at..at + L].try_into().expect("16 lanes")
        };
        // e[y][r] = sum_s BT[y][s] d[r][s]; V[x][y] = sum_r BT[x][r] e[y][r].
        // The products by B^T are written out (`bt5`): looping over the
        // matrix's entries kept them as loaded coefficients, each step a
        // broadcast, a multiply and a store.
        let mut e = [[[0f32; L]; T]; T];
        for r in 0..T {
            let t = bt5([d(r, 0), d(r, 1), d(r, 2), d(r, 3), d(r, 4)]);
            for (ey, ty) in e.iter_mut().zip(t) {
                ey[r] = ty;
            }
        }
        for (y, ey) in e.iter().enumerate() {
            let v = bt5([&ey[0], &ey[1], &ey[2], &ey[3], &ey[4]]);
            for (x, vx) in v.iter().enumerate() {
                // SAFETY: the caller hands this row to this call only.
                let out = dst.ptr().add((x * T + y) * xi_stride + off + j0);
                copy_lanes::<V4>(vx, out, lanes);
            }
        }
    }
}

/// `B^T d` over 16 lanes: rows of [`BT`], written out.
#[inline(always)]
fn bt5(d: [&[f32; L]; T]) -> [[f32; L]; T] {
    let mut o = [[0f32; L]; T];
    for l in 0..L {
        let (d0, d1, d2, d3, d4) = (d[0][l], d[1][l], d[2][l], d[3][l], d[4][l]);
        o[0][l] = 2.0 * (d0 - d2) - d1 + d3;
        o[1][l] = d3 - d2 - 2.0 * d1;
        o[2][l] = 2.0 * d1 - 3.0 * d2 + d3;
        o[3][l] = d3 - d1;
        o[4][l] = 2.0 * (d1 - d3) - d2 + d4;
    }
    o
}

/// `A^T m` over 16 lanes: rows of [`AT`], written out.
#[inline(always)]
fn at5(m: [&[f32; L]; T]) -> [[f32; L]; 3] {
    let mut o = [[0f32; L]; 3];
    for l in 0..L {
        let (m0, m1, m2, m3, m4) = (m[0][l], m[1][l], m[2][l], m[3][l], m[4][l]);
        o[0][l] = m0 + m1 + m2 + m3;
        o[1][l] = m1 - m2 + 2.0 * m3;
        o[2][l] = m1 + m2 + 4.0 * m3 + m4;
    }
    o
}

/// The first `lanes` of `v` to `out`: a fixed-size store for whole groups
/// (a variable-length copy is a memmove call, 25 per group of tiles).
///
/// # Safety
/// `out` must be valid for `lanes` floats.
#[inline(always)]
unsafe fn copy_lanes<const V4: bool>(v: &[f32; L], out: *mut f32, lanes: usize) {
    if lanes == L {
        std::ptr::write_unaligned(out as *mut [f32; L], *v);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if V4 {
        // A masked store: a variable-length copy is a memmove call.
        use std::arch::x86_64::*;
        let mask = ((1u32 << lanes) - 1) as u16;
        _mm512_mask_storeu_ps(out, mask, _mm512_loadu_ps(v.as_ptr()));
        return;
    }
    std::ptr::copy_nonoverlapping(v.as_ptr(), out, lanes);
}

/// `Y = A^T M A` for tiles `js` of tile row `i` of output channel `o` (`at(xi)`
/// is point `xi`'s products for them), then the output pass into their columns
/// of output rows `3i..3i+3` of `[m, gh, gw]` at `out`.
///
/// # Safety
/// Those output rows must be valid and written by nobody else meanwhile;
/// `at(xi)` must be readable for `js.len()` rounded up to 16 floats (the
/// lanes past `js.len()` are read whole and dropped: no partial copies).
#[allow(clippy::too_many_arguments)]
unsafe fn output_rows(
    at: impl Fn(usize) -> *const f32,
    g: &Geom,
    o: usize,
    i: usize,
    js: std::ops::Range<usize>,
    out: SyncPtr,
    bias: f32,
    act: Act,
    res: Option<&[f32]>,
) {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        return output_rows_v4(at, g, o, i, js, out, bias, act, res);
    }
    output_rows_body(at, g, o, i, js, out, bias, act, res)
}

/// [`output_rows`] compiled for AVX-512 (see [`input_row_v4`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn output_rows_v4(
    at: impl Fn(usize) -> *const f32,
    g: &Geom,
    o: usize,
    i: usize,
    js: std::ops::Range<usize>,
    out: SyncPtr,
    bias: f32,
    act: Act,
    res: Option<&[f32]>,
) {
    output_rows_body(at, g, o, i, js, out, bias, act, res)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn output_rows_body(
    at: impl Fn(usize) -> *const f32,
    g: &Geom,
    o: usize,
    i: usize,
    js: std::ops::Range<usize>,
    out: SyncPtr,
    bias: f32,
    act: Act,
    res: Option<&[f32]>,
) {
    // Three output rows of width 3 * tx, interleaved from the tiles.
    let tx = js.len();
    let mut rows = vec![0f32; 3 * 3 * tx];
    for j0 in (0..tx).step_by(L) {
        let lanes = L.min(tx - j0);
        // SAFETY: the caller makes whole groups of 16 readable.
        let mv = |xi: usize| -> &[f32; L] { &*(at(xi).add(j0) as *const [f32; L]) };
        // f[u][y] = sum_x AT[u][x] M[x][y]; Y[u][v] = sum_y AT[v][y] f[u][y].
        let mut f = [[[0f32; L]; T]; 3];
        for y in 0..T {
            let t = at5([
                mv(y),
                mv(T + y),
                mv(2 * T + y),
                mv(3 * T + y),
                mv(4 * T + y),
            ]);
            for (fu, tu) in f.iter_mut().zip(t) {
                fu[y] = tu;
            }
        }
        for (u, fu) in f.iter().enumerate() {
            let y = at5([&fu[0], &fu[1], &fu[2], &fu[3], &fu[4]]);
            let row = &mut rows[u * 3 * tx..][..3 * tx];
            if lanes == L {
                let dst: &mut [f32; 3 * L] = (&mut row[3 * j0..3 * j0 + 3 * L])
                    .try_into()
                    .expect("48 columns");
                interleave3(&y, dst);
            } else {
                for l in 0..lanes {
                    for (vv, yv) in y.iter().enumerate() {
                        row[3 * (j0 + l) + vv] = yv[l];
                    }
                }
            }
        }
    }
    for u in 0..3 {
        let gy = 3 * i + u;
        if gy >= g.gh {
            break;
        }
        let x0 = 3 * js.start;
        let len = (3 * js.end).min(g.gw) - x0;
        let base = (o * g.gh + gy) * g.gw + x0;
        // SAFETY: the caller hands these columns of output row (o, gy) to this call only.
        let dst = std::slice::from_raw_parts_mut(out.ptr().add(base) as *mut MaybeUninit<f32>, len);
        let r = res.map(|r| &r[base..base + len]);
        finish_row(dst, &rows[u * 3 * tx..][..len], bias, act, r);
    }
}

/// `dst[3l + v] = y[v][l]`: a tile group's three output columns, interleaved.
/// Scalar stride-3 stores here were a large part of the output transform;
/// AVX-512 does it with six two-source permutes.
fn interleave3(y: &[[f32; L]; 3], dst: &mut [f32; 3 * L]) {
    #[cfg(target_arch = "x86_64")]
    if micro::available() {
        // SAFETY: AVX-512F was detected (`micro::available`).
        unsafe { interleave3_avx512(y, dst) };
        return;
    }
    for l in 0..L {
        for v in 0..3 {
            dst[3 * l + v] = y[v][l];
        }
    }
}

/// Permute indices for output vector `q` of [`interleave3`]: the first picks
/// the `y[0]` / `y[1]` lanes (16 + l for `y[1]`), the second keeps those
/// (lane k) and brings in the `y[2]` lanes (16 + l).
const fn interleave3_index(q: usize, second: bool) -> [i32; L] {
    let mut idx = [0i32; L];
    let mut k = 0;
    while k < L {
        let g = q * L + k;
        let (l, v) = ((g / 3) as i32, g % 3);
        idx[k] = match (second, v) {
            (false, 0) => l,
            (false, 1) => 16 + l,
            (false, _) => 0,
            (true, 2) => 16 + l,
            (true, _) => k as i32,
        };
        k += 1;
    }
    idx
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn interleave3_avx512(y: &[[f32; L]; 3], dst: &mut [f32; 3 * L]) {
    use std::arch::x86_64::*;
    const IDX: [[[i32; L]; 2]; 3] = [
        [interleave3_index(0, false), interleave3_index(0, true)],
        [interleave3_index(1, false), interleave3_index(1, true)],
        [interleave3_index(2, false), interleave3_index(2, true)],
    ];
    let (a, b, c) = (
        _mm512_loadu_ps(y[0].as_ptr()),
        _mm512_loadu_ps(y[1].as_ptr()),
        _mm512_loadu_ps(y[2].as_ptr()),
    );
    for (q, [first, second]) in IDX.iter().enumerate() {
        let ab = _mm512_permutex2var_ps(a, _mm512_loadu_si512(first.as_ptr().cast()), b);
        let abc = _mm512_permutex2var_ps(ab, _mm512_loadu_si512(second.as_ptr().cast()), c);
        _mm512_storeu_ps(dst.as_mut_ptr().add(q * L), abc);
    }
}

/// Lets the engine write a point's products into the transform's buffer
/// itself (see [`Epilogue::target`]): nothing is left to do per band.
struct Direct(SyncPtr);

impl Epilogue for Direct {
    fn apply(&self, _: usize, _: usize, _: usize, _: &mut [f32], _: usize, _: usize) {}

    fn target(&self) -> Option<SyncPtr> {
        Some(self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv::{conv_forward, conv_geom, conv_pack, ConvParams};

    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    #[test]
    fn written_out_transforms_equal_the_matrices() {
        // Column k of each product is the product with unit vector k.
        let unit = |k: usize| -> [[f32; L]; T] {
            std::array::from_fn(|i| [if i == k { 1.0 } else { 0.0 }; L])
        };
        for k in 0..T {
            let e = unit(k);
            let refs = [&e[0], &e[1], &e[2], &e[3], &e[4]];
            let (b, a) = (bt5(refs), at5(refs));
            for (row, got) in BT.iter().zip(&b) {
                assert!(got.iter().all(|&v| v == row[k]), "B^T column {k}");
            }
            for (row, got) in AT.iter().zip(&a) {
                assert!(got.iter().all(|&v| v == row[k]), "A^T column {k}");
            }
        }
    }

    #[test]
    fn every_kernel_side_matches_the_direct_engine() {
        // (n, c, o, k, pad, h, w): sides 3, 6, 9; sizes off the 3x3 tile grid.
        for (case, (n, c, o, k, pad, h, w)) in [
            (1, 5, 7, 3, 1, 10, 8),
            (2, 3, 4, 6, 2, 9, 13),
            (1, 6, 5, 9, 4, 14, 11),
            (2, 4, 3, 9, 0, 12, 10),
            // 3x3 layers take the banded path: several bands per image, and
            // more than 64 channels (the GEMM instead of the tile kernel).
            (2, 13, 11, 3, 1, 61, 47),
            (1, 70, 9, 3, 0, 20, 23),
        ]
        .into_iter()
        .enumerate()
        {
            let p = ConvParams {
                stride: 1,
                padding: (pad, pad),
                dilation: 1,
            };
            let x = values(n * c * h * w, 3 * case as u64 + 1);
            let wt = values(o * c * k * k, 3 * case as u64 + 2);
            let bias = values(o, 3 * case as u64 + 3);
            let g = conv_geom((n, c, h, w), (k, k), &p).unwrap();
            let len = n * o * g.gh * g.gw;
            let res = values(len, 99);
            let mut direct = vec![0f32; len];
            let packed = conv_pack(&wt, (o, c, k, k), 1);
            conv_forward(
                &x,
                &g,
                &packed,
                strided::slots(&mut direct),
                Some(&bias),
                Act::Relu,
                Some(&res),
            );
            let wino = Winograd::new(o, c, k, |m, ci, a, b| wt[((m * c + ci) * k + a) * k + b]);
            assert!(wino.fits(&g));
            let mut ours = vec![0f32; len];
            wino.forward(
                &x,
                &g,
                strided::slots(&mut ours),
                &bias,
                Act::Relu,
                Some(&res),
            );
            let scale = direct.iter().fold(1f32, |m, v| m.max(v.abs()));
            let worst = ours
                .iter()
                .zip(&direct)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                worst / scale < 1e-5,
                "case {case} (k {k}): {worst} of {scale}"
            );
        }
    }

    #[test]
    fn interleave3_puts_column_v_of_tile_l_at_3l_plus_v() {
        let y: [[f32; L]; 3] =
            std::array::from_fn(|v| std::array::from_fn(|l| (10 * l + v) as f32));
        let mut dst = [0f32; 3 * L];
        interleave3(&y, &mut dst);
        for (k, &d) in dst.iter().enumerate() {
            assert_eq!(d, (10 * (k / 3) + k % 3) as f32, "column {k}");
        }
    }

    #[test]
    fn one_tile_equals_the_direct_correlation() {
        // 1-D F(3, 3) on integers: exact in f32.
        let (g, d) = ([1.0f64, -2.0, 3.0], [4.0f32, -1.0, 2.0, 5.0, -3.0]);
        let gt: Vec<f64> = G
            .iter()
            .map(|r| r.iter().zip(&g).map(|(a, b)| a * b).sum())
            .collect();
        let dt: Vec<f32> = BT
            .iter()
            .map(|r| r.iter().zip(&d).map(|(a, b)| a * b).sum())
            .collect();
        let prod: Vec<f32> = gt.iter().zip(&dt).map(|(&a, &b)| a as f32 * b).collect();
        for (i, a) in AT.iter().enumerate() {
            let y: f32 = a.iter().zip(&prod).map(|(a, b)| a * b).sum();
            let direct: f32 = (0..3).map(|j| g[j] as f32 * d[i + j]).sum();
            assert!((y - direct).abs() < 1e-5, "output {i}: {y} vs {direct}");
        }
    }
}
