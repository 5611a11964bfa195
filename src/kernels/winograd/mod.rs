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

use super::buffers::{with_scratch, SyncPtr, Unfilled};
use super::eltwise::Act;
use super::engine::{self, Epilogue, Geom, Packed};
use super::micro;

mod transform;
use transform::{input_row, output_rows, L};

const T: usize = 5;
const XI: usize = T * T;

const G: [[f64; 3]; 5] = [
    [0.5, 0.0, 0.0],
    [-0.5, -0.5, -0.5],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 6.0, 1.0 / 3.0, 2.0 / 3.0],
    [0.0, 0.0, 1.0],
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
        // transformed tile. Without the AVX-512 tile kernel the direct conv
        // is slower and 64 x 64 wins too (an AVX2 AMD EPYC, `gr16 res`:
        // 3.8-4.3 -> 2.4-2.8 ms at batch 1, 3.4-3.8 -> 2.6-2.7 at batch 8).
        let wins = match k {
            (9, 9) => cin * cout >= 64,
            (3, 3) if micro::avx512() => cin * cout >= 128 * 128,
            (3, 3) => cin * cout >= 64 * 64,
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
        // SAFETY: `micro` is only packed where a tile kernel runs; the tile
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
    use super::transform::{AT, BT};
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
                crate::kernels::strided::slots(&mut direct),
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
                crate::kernels::strided::slots(&mut ours),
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
