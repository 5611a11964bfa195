//! Winograd F(3x3, 3x3) for stride-1, undilated convs whose kernel side is a
//! multiple of 3; graspd turns it on only where it measured faster, the 9x9
//! layers (see [`Winograd::eligible`]).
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

use rayon::prelude::*;

use super::eltwise::{finish_row, Act};
use super::engine::{self, Epilogue, Geom, Packed, SyncPtr};

const T: usize = 5;
const XI: usize = T * T;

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
    /// Whether the transform pays: 9x9 kernels, stride 1, no dilation, with
    /// enough channel pairs that the GEMMs dominate the transforms. Measured
    /// (MCFG-Net, 2 threads, batch 1): dec3 (64 -> 32 at 224) 60 -> 33 ms; the
    /// 3x3 layers lose (res 256 at 56: 14.3 -> 16.3 ms; 48 channels at 224:
    /// 15 -> 21 ms), the transforms' memory traffic outweighing the GEMM saved.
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
        !off && stride == 1 && dilation == 1 && k == (9, 9) && cin * cout >= 1024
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
                Packed::new(m, kc, q, q, |mi, c, a, b| w[(mi * kc + c) * qq + a * q + b])
            })
            .collect();
        Winograd { q, m, kc, points }
    }

    /// `out = act(conv(x) + bias) + residual` for engine geometry `g` (see
    /// [`Winograd::fits`]); `out` is `[n, m, gh, gw]`. One image at a time,
    /// so the transformed buffers stay a few tens of megabytes.
    pub fn forward(
        &self,
        x: &[f32],
        g: &Geom,
        out: &mut [f32],
        bias: &[f32],
        act: Act,
        residual: Option<&[f32]>,
    ) {
        let (ty, tx) = (g.gh.div_ceil(3), g.gw.div_ceil(3));
        let (iy, ix) = (ty + self.q - 1, tx + self.q - 1);
        let (plane_in, plane_out) = (iy * ix, ty * tx);
        // Slack: the engine's wrap-around columns read up to q-1 past a plane.
        let mut v = vec![0f32; XI * self.kc * plane_in + ix + self.q];
        let mut mm = vec![0f32; XI * self.m * plane_out];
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
        for n in 0..g.n {
            let img = &x[n * img_len..][..img_len];
            self.transform_input(img, g, &mut v, (iy, ix));
            for (xi, w) in self.points.iter().enumerate() {
                let epi = Collect {
                    dst: SyncPtr(mm[xi * self.m * plane_out..].as_mut_ptr()),
                    ty,
                    tx,
                };
                engine::forward(&v[xi * self.kc * plane_in..], &grid, w, &epi);
            }
            let res = residual.map(|r| &r[n * self.m * g.gh * g.gw..][..self.m * g.gh * g.gw]);
            let dst = &mut out[n * self.m * g.gh * g.gw..][..self.m * g.gh * g.gw];
            self.transform_output(&mm, g, dst, (ty, tx), bias, act, res);
        }
    }

    /// `V[xi][c][i][j] = (B^T d B)[xi]` of the 5x5 tile at padded `(3i, 3j)`.
    /// Rows are split by column phase first, so every pass below runs over
    /// contiguous tile columns `j` (vectorised) instead of strided gathers.
    fn transform_input(&self, img: &[f32], g: &Geom, v: &mut [f32], (iy, ix): (usize, usize)) {
        let plane_in = iy * ix;
        let vp = SyncPtr(v.as_mut_ptr());
        (0..self.kc * iy).into_par_iter().for_each(|t| {
            let (c, i) = (t / iy, t % iy);
            let src = &img[c * g.h * g.w..][..g.h * g.w];
            // ph[r][k][j] = padded row 3i + r at column 3j + k (k < 3; j <= ix):
            // each padded row is copied whole, then split by column phase.
            let len = 3 * (ix + 1);
            let mut padded = vec![0f32; len];
            let mut ph = vec![0f32; T * 3 * (ix + 1)];
            // Padded columns j with 0 <= j - left < w.
            let j0 = g.left.max(0) as usize;
            let x0 = (-g.left).max(0) as usize;
            let span = if j0 < len && x0 < g.w {
                (len - j0).min(g.w - x0)
            } else {
                0
            };
            for r in 0..T {
                let y = (3 * i + r) as isize - g.top;
                if y < 0 || y >= g.h as isize {
                    continue;
                }
                let row = &src[y as usize * g.w..][..g.w];
                padded.fill(0.0);
                padded[j0..j0 + span].copy_from_slice(&row[x0..x0 + span]);
                let (p0, rest) = ph[r * 3 * (ix + 1)..][..3 * (ix + 1)].split_at_mut(ix + 1);
                let (p1, p2) = rest.split_at_mut(ix + 1);
                for (j, t) in padded.chunks_exact(3).enumerate() {
                    p0[j] = t[0];
                    p1[j] = t[1];
                    p2[j] = t[2];
                }
            }
            // Horizontal: e[r][y][j] = sum_s BT[y][s] * d[r][s], d[r][s] at column 3j + s.
            let mut e = vec![0f32; T * T * ix];
            for r in 0..T {
                let p = |k: usize, shift: usize| &ph[(r * 3 + k) * (ix + 1) + shift..][..ix];
                let taps = [p(0, 0), p(1, 0), p(2, 0), p(0, 1), p(1, 1)];
                for (y, bt) in BT.iter().enumerate() {
                    let dst = &mut e[(r * T + y) * ix..][..ix];
                    for (s, tap) in taps.iter().enumerate() {
                        if bt[s] != 0.0 {
                            dst.iter_mut().zip(*tap).for_each(|(d, &a)| *d += bt[s] * a);
                        }
                    }
                }
            }
            // Vertical: V[x][y] = sum_r BT[x][r] * e[r][y].
            for (x, bt) in BT.iter().enumerate() {
                for y in 0..T {
                    let xi = x * T + y;
                    // SAFETY: each (xi, c, i) row of V is written by this task only.
                    let dst = unsafe {
                        std::slice::from_raw_parts_mut(
                            vp.ptr().add((xi * self.kc + c) * plane_in + i * ix),
                            ix,
                        )
                    };
                    dst.fill(0.0);
                    for (r, &b) in bt.iter().enumerate() {
                        if b != 0.0 {
                            let src = &e[(r * T + y) * ix..][..ix];
                            dst.iter_mut().zip(src).for_each(|(d, &a)| *d += b * a);
                        }
                    }
                }
            }
        });
    }

    /// `Y = A^T M A` per tile, then the output pass row by row.
    #[allow(clippy::too_many_arguments)]
    fn transform_output(
        &self,
        mm: &[f32],
        g: &Geom,
        out: &mut [f32],
        (ty, tx): (usize, usize),
        bias: &[f32],
        act: Act,
        res: Option<&[f32]>,
    ) {
        let plane_out = ty * tx;
        let op = SyncPtr(out.as_mut_ptr());
        (0..self.m * ty).into_par_iter().for_each(|t| {
            let (o, i) = (t / ty, t % ty);
            let at = |xi: usize| &mm[(xi * self.m + o) * plane_out + i * tx..][..tx];
            // Vertical: f[u][y][j] = sum_x AT[u][x] * M[x][y][j].
            let mut f = vec![0f32; 3 * T * tx];
            for (u, a) in AT.iter().enumerate() {
                for y in 0..T {
                    let dst = &mut f[(u * T + y) * tx..][..tx];
                    for (x, &ax) in a.iter().enumerate() {
                        if ax != 0.0 {
                            dst.iter_mut()
                                .zip(at(x * T + y))
                                .for_each(|(d, &m)| *d += ax * m);
                        }
                    }
                }
            }
            // Horizontal, interleaved into three output rows of width 3 * tx.
            let mut rows = vec![0f32; 3 * 3 * tx];
            let mut col = vec![0f32; tx];
            for u in 0..3 {
                for (vv, a) in AT.iter().enumerate() {
                    col.fill(0.0);
                    for (y, &ay) in a.iter().enumerate() {
                        if ay != 0.0 {
                            let src = &f[(u * T + y) * tx..][..tx];
                            col.iter_mut().zip(src).for_each(|(d, &s)| *d += ay * s);
                        }
                    }
                    for (j, &c) in col.iter().enumerate() {
                        rows[u * 3 * tx + 3 * j + vv] = c;
                    }
                }
            }
            for u in 0..3 {
                let gy = 3 * i + u;
                if gy >= g.gh {
                    break;
                }
                let base = (o * g.gh + gy) * g.gw;
                // SAFETY: each (o, gy) output row belongs to this task only.
                let dst = unsafe { std::slice::from_raw_parts_mut(op.ptr().add(base), g.gw) };
                let r = res.map(|r| &r[base..base + g.gw]);
                finish_row(dst, &rows[u * 3 * tx..][..g.gw], bias[o], act, r);
            }
        });
    }
}

/// Copies the engine's bands (rows `m`, padded width) into `[m][ty][tx]`.
struct Collect {
    dst: SyncPtr,
    ty: usize,
    tx: usize,
}

impl Epilogue for Collect {
    fn apply(&self, _n: usize, gy0: usize, rows: usize, z: &mut [f32], zld: usize, wp: usize) {
        let m = z.len() / zld;
        for mi in 0..m {
            for r in 0..rows {
                let src = &z[mi * zld + r * wp..][..self.tx];
                let at = (mi * self.ty + gy0 + r) * self.tx;
                // SAFETY: each (mi, row) of the point's plane comes from one band.
                unsafe {
                    std::ptr::copy_nonoverlapping(src.as_ptr(), self.dst.0.add(at), self.tx);
                }
            }
        }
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
    fn every_kernel_side_matches_the_direct_engine() {
        // (n, c, o, k, pad, h, w): sides 3, 6, 9; sizes off the 3x3 tile grid.
        for (case, (n, c, o, k, pad, h, w)) in [
            (1, 5, 7, 3, 1, 10, 8),
            (2, 3, 4, 6, 2, 9, 13),
            (1, 6, 5, 9, 4, 14, 11),
            (2, 4, 3, 9, 0, 12, 10),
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
                &mut direct,
                Some(&bias),
                Act::Relu,
                Some(&res),
            );
            let wino = Winograd::new(o, c, k, |m, ci, a, b| wt[((m * c + ci) * k + a) * k + b]);
            assert!(wino.fits(&g));
            let mut ours = vec![0f32; len];
            wino.forward(&x, &g, &mut ours, &bias, Act::Relu, Some(&res));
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
