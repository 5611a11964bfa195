//! Plans for conv2d, conv_transpose2d and their weight gradients on the
//! stride-1 engine, and the output pass (bias, activation, residual).
//!
//! - conv, stride 1: padding offsets only.
//! - conv, stride s: space-to-depth; a `k x k` stride-s conv on `c` channels is
//!   a `ceil(k/s)` stride-1 conv on `c*s*s` phase planes.
//! - transposed conv, stride 1: the conv with the flipped, transposed kernel.
//! - transposed conv, stride s: sub-pixel decomposition; the `s*s` output
//!   phases share one input window of `ceil(k/s)` taps, so they are one conv
//!   with `s*s*cout` outputs whose rows the output pass interleaves.

use std::mem::MaybeUninit;

use super::buffers::SyncPtr;
use super::eltwise::{finish_inplace, finish_row, Act};
use super::engine::{self, Epilogue, Geom, Packed};

/// Conv hyper-parameters per axis (rows, cols), PyTorch semantics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvParams {
    pub stride: usize,
    pub padding: (usize, usize),
    pub dilation: usize,
}

/// Transposed-conv hyper-parameters per axis (rows, cols), PyTorch semantics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTParams {
    pub stride: usize,
    pub padding: (usize, usize),
    pub output_padding: (usize, usize),
    pub dilation: usize,
}

/// Output side of a conv, or None when the input is too small.
pub(crate) fn conv_out(len: usize, k: usize, s: usize, p: usize, d: usize) -> Option<usize> {
    let span = d * (k - 1) + 1;
    (len + 2 * p >= span).then(|| (len + 2 * p - span) / s + 1)
}

/// Output side of a transposed conv, or None when padding eats everything.
pub(crate) fn convt_out(
    len: usize,
    k: usize,
    s: usize,
    p: usize,
    op: usize,
    d: usize,
) -> Option<usize> {
    ((len - 1) * s + d * (k - 1) + op + 1)
        .checked_sub(2 * p)
        .filter(|&o| o > 0)
}

/// Conv plan: engine geometry for input `[n, c, h, w]` and kernel `kh x kw`.
/// None for the combinations the engine does not cover (stride with dilation).
pub(crate) fn conv_geom(
    (n, c, h, w): (usize, usize, usize, usize),
    (kh, kw): (usize, usize),
    p: &ConvParams,
) -> Option<Geom> {
    let (s, d) = (p.stride, p.dilation);
    if s == 0 || d == 0 || (s > 1 && d > 1) {
        return None;
    }
    let ho = conv_out(h, kh, s, p.padding.0, d)?;
    let wo = conv_out(w, kw, s, p.padding.1, d)?;
    Some(Geom {
        n,
        c,
        h,
        w,
        s,
        top: p.padding.0 as isize,
        left: p.padding.1 as isize,
        kh: kh.div_ceil(s),
        kw: kw.div_ceil(s),
        dh: d,
        dw: d,
        gh: ho,
        gw: wo,
    })
}

/// Conv weights `[o, c, kh, kw]` packed for the (space-to-depth) engine.
pub(crate) fn conv_pack(
    w: &[f32],
    (o, c, kh, kw): (usize, usize, usize, usize),
    s: usize,
) -> Packed {
    Packed::new(
        o,
        c * s * s,
        kh.div_ceil(s),
        kw.div_ceil(s),
        |oi, cp, a, b| {
            let (ci, ry, rx) = (cp / (s * s), (cp / s) % s, cp % s);
            let (ky, kx) = (s * a + ry, s * b + rx);
            if ky < kh && kx < kw {
                w[((oi * c + ci) * kh + ky) * kw + kx]
            } else {
                0.0
            }
        },
    )
}

/// One axis of a transposed conv on the engine.
#[derive(Clone, Debug)]
pub(crate) struct AxisT {
    pub out: usize,
    /// Engine taps, dilation, grid and padding offset along this axis.
    pub taps: usize,
    pub dil: usize,
    pub grid: usize,
    pub top: isize,
    /// Output index of grid position `g`, phase `f`: `s * (g + b0) + c[f]`.
    pub b0: isize,
    pub c: Vec<isize>,
}

pub(crate) fn convt_axis(
    len: usize,
    k: usize,
    s: usize,
    p: usize,
    op: usize,
    d: usize,
) -> Option<AxisT> {
    let out = convt_out(len, k, s, p, op, d)?;
    if s == 1 {
        return Some(AxisT {
            out,
            taps: k,
            dil: d,
            grid: out,
            top: (d * (k - 1)) as isize - p as isize,
            b0: 0,
            c: vec![0],
        });
    }
    if d != 1 {
        return None;
    }
    let nt = k.div_ceil(s);
    let si = s as isize;
    let c: Vec<isize> = (0..s)
        .map(|f| si * (nt as isize - 1 - ((f + p) / s) as isize) + f as isize)
        .collect();
    let lo = c
        .iter()
        .map(|&cf| (-cf).div_euclid(si) + ((-cf).rem_euclid(si) != 0) as isize);
    let hi = c.iter().map(|&cf| (out as isize - 1 - cf).div_euclid(si));
    let (b_lo, b_hi) = (lo.min()?, hi.max()?);
    Some(AxisT {
        out,
        taps: nt,
        dil: 1,
        grid: (b_hi - b_lo + 1) as usize,
        top: -b_lo,
        b0: b_lo,
        c,
    })
}

/// Transposed-conv plan for input `[n, cin, h, w]`, kernel `kh x kw`.
pub(crate) fn convt_geom(
    (n, c, h, w): (usize, usize, usize, usize),
    (kh, kw): (usize, usize),
    p: &ConvTParams,
) -> Option<(Geom, AxisT, AxisT)> {
    if p.stride == 0 || p.dilation == 0 {
        return None;
    }
    let ay = convt_axis(h, kh, p.stride, p.padding.0, p.output_padding.0, p.dilation)?;
    let ax = convt_axis(w, kw, p.stride, p.padding.1, p.output_padding.1, p.dilation)?;
    let g = Geom {
        n,
        c,
        h,
        w,
        s: 1,
        top: ay.top,
        left: ax.top,
        kh: ay.taps,
        kw: ax.taps,
        dh: ay.dil,
        dw: ax.dil,
        gh: ay.grid,
        gw: ax.grid,
    };
    Some((g, ay, ax))
}

/// Transposed-conv weights `[cin, cout, kh, kw]` packed for the engine: rows
/// `(phase_y, phase_x, cout)`, window taps in input order.
pub(crate) fn convt_pack(
    w: &[f32],
    (ci, co, kh, kw): (usize, usize, usize, usize),
    s: usize,
    p: (usize, usize),
) -> Packed {
    let (nty, ntx) = (kh.div_ceil(s), kw.div_ceil(s));
    Packed::new(s * s * co, ci, nty, ntx, |m, c, a, b| {
        let (fy, fx, o) = (m / (s * co), (m / co) % s, m % co);
        let ky = (fy + p.0) % s + (nty - 1 - a) * s;
        let kx = (fx + p.1) % s + (ntx - 1 - b) * s;
        if ky < kh && kx < kw {
            w[((c * co + o) * kh + ky) * kw + kx]
        } else {
            0.0
        }
    })
}

/// Where the engine's rows and grid land in the output tensor.
pub(crate) enum OutMap {
    /// Row `m` is channel `m`, grid position is output position.
    Direct,
    /// Sub-pixel phases (see [`AxisT`]); rows are `(phase_y, phase_x, channel)`.
    Phases { s: usize, y: AxisT, x: AxisT },
}

/// The output pass: `out = act(z + bias) + residual`, written through `map`.
pub(crate) struct OutEpi<'a> {
    pub out: SyncPtr,
    pub cout: usize,
    pub ho: usize,
    pub wo: usize,
    pub gw: usize,
    pub map: OutMap,
    pub bias: Option<&'a [f32]>,
    pub act: Act,
    pub residual: Option<&'a [f32]>,
}

impl Epilogue for OutEpi<'_> {
    fn apply(&self, n: usize, gy0: usize, rows: usize, z: &mut [f32], zld: usize, wp: usize) {
        if let OutMap::Phases { s: 2, y, x } = &self.map {
            return self.apply_phases2(n, gy0, rows, z, zld, wp, y, x);
        }
        let m = z.len() / zld;
        let plane = self.ho * self.wo;
        for mi in 0..m {
            let (fy, fx, co) = match &self.map {
                OutMap::Direct => (0, 0, mi),
                OutMap::Phases { s, .. } => {
                    (mi / (s * self.cout), (mi / self.cout) % s, mi % self.cout)
                }
            };
            let b = self.bias.map_or(0.0, |b| b[co]);
            for r in 0..rows {
                let zr = &mut z[mi * zld + r * wp..][..self.gw];
                let gy = gy0 + r;
                match &self.map {
                    OutMap::Direct => {
                        let base = (n * self.cout + co) * plane + gy * self.wo;
                        // SAFETY: each output row is written by exactly one band.
                        let dst = unsafe { row_slots(self.out, base, self.wo) };
                        finish_row(
                            dst,
                            zr,
                            b,
                            self.act,
                            self.residual.map(|res| &res[base..base + self.wo]),
                        );
                    }
                    OutMap::Phases { s, y, x } => {
                        let oy = *s as isize * (gy as isize + y.b0) + y.c[fy];
                        if oy < 0 || oy >= self.ho as isize {
                            continue;
                        }
                        finish_inplace(zr, b, self.act);
                        let base = (n * self.cout + co) * plane + oy as usize * self.wo;
                        for (gx, &v) in zr.iter().enumerate() {
                            let ox = *s as isize * (gx as isize + x.b0) + x.c[fx];
                            if ox >= 0 && (ox as usize) < self.wo {
                                let idx = base + ox as usize;
                                let v = v + self.residual.map_or(0.0, |res| res[idx]);
                                // SAFETY: each output element has exactly one (phase, grid) source.
                                unsafe { self.out.0.add(idx).write(v) };
                            }
                        }
                    }
                }
            }
        }
    }
}

impl OutEpi<'_> {
    /// Stride-2 sub-pixel phases: an output row interleaves the two column
    /// phases of one (row phase, channel), even columns from phase 0 and odd
    /// ones from phase 1 (`c[f] = f mod 2`). Writing both at once keeps the
    /// stores contiguous (the per-phase loop stores every other float).
    #[allow(clippy::too_many_arguments)]
    fn apply_phases2(
        &self,
        n: usize,
        gy0: usize,
        rows: usize,
        z: &mut [f32],
        zld: usize,
        wp: usize,
        y: &AxisT,
        x: &AxisT,
    ) {
        let plane = self.ho * self.wo;
        // Even column 2k reads grid column k + se of phase 0, odd column
        // 2k + 1 reads k + so of phase 1; the axis grid covers every column.
        let se = -(x.c[0] / 2 + x.b0);
        let so = -((x.c[1] - 1) / 2 + x.b0);
        debug_assert!(se >= 0 && so >= 0 && x.c[0] % 2 == 0 && x.c[1] % 2 == 1);
        let (se, so) = (se as usize, so as usize);
        let (pairs, odd_tail) = (self.wo / 2, self.wo % 2 == 1);
        for fy in 0..2 {
            for co in 0..self.cout {
                let b = self.bias.map_or(0.0, |b| b[co]);
                let (m0, m1) = ((2 * fy) * self.cout + co, (2 * fy + 1) * self.cout + co);
                for r in 0..rows {
                    let gy = gy0 + r;
                    let oy = 2 * (gy as isize + y.b0) + y.c[fy];
                    if oy < 0 || oy >= self.ho as isize {
                        continue;
                    }
                    finish_inplace(&mut z[m0 * zld + r * wp..][..self.gw], b, self.act);
                    finish_inplace(&mut z[m1 * zld + r * wp..][..self.gw], b, self.act);
                    let z0 = &z[m0 * zld + r * wp + se..][..pairs + odd_tail as usize];
                    let z1 = &z[m1 * zld + r * wp + so..][..pairs];
                    let base = (n * self.cout + co) * plane + oy as usize * self.wo;
                    // SAFETY: as in `apply`: one band per output row.
                    let dst = unsafe { row_slots(self.out, base, self.wo) };
                    let res = self.residual.map(|res| &res[base..base + self.wo]);
                    interleave2(dst, z0, z1, res);
                }
            }
        }
    }
}

/// `len` floats at `out + base` as write slots.
///
/// # Safety
/// They must lie in the output and be written by nobody else meanwhile;
/// `MaybeUninit` makes no claim about what they hold.
unsafe fn row_slots<'a>(out: SyncPtr, base: usize, len: usize) -> &'a mut [MaybeUninit<f32>] {
    std::slice::from_raw_parts_mut(out.ptr().add(base) as *mut MaybeUninit<f32>, len)
}

/// `dst[2k] = a[k] (+ res[2k])`, `dst[2k + 1] = b[k] (+ res[2k + 1])`.
fn interleave2(dst: &mut [MaybeUninit<f32>], a: &[f32], b: &[f32], res: Option<&[f32]>) {
    let pairs = b.len();
    let (body, tail) = dst.split_at_mut(2 * pairs);
    match res {
        None => {
            for ((d, &va), &vb) in body.chunks_exact_mut(2).zip(a).zip(b) {
                d[0].write(va);
                d[1].write(vb);
            }
            if let Some(t) = tail.first_mut() {
                t.write(a[pairs]);
            }
        }
        Some(r) => {
            let (rb, rt) = r.split_at(2 * pairs);
            for (((d, &va), &vb), rr) in body
                .chunks_exact_mut(2)
                .zip(a)
                .zip(b)
                .zip(rb.chunks_exact(2))
            {
                d[0].write(va + rr[0]);
                d[1].write(vb + rr[1]);
            }
            if let Some(t) = tail.first_mut() {
                t.write(a[pairs] + rt[0]);
            }
        }
    }
}

/// `conv2d` forward into `out` (`[n, o, ho, wo]`), with the output pass fused.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv_forward(
    x: &[f32],
    g: &Geom,
    w: &Packed,
    out: &mut [MaybeUninit<f32>],
    bias: Option<&[f32]>,
    act: Act,
    residual: Option<&[f32]>,
) {
    let epi = OutEpi {
        out: SyncPtr(out.as_mut_ptr() as *mut f32),
        cout: w.m,
        ho: g.gh,
        wo: g.gw,
        gw: g.gw,
        map: OutMap::Direct,
        bias,
        act,
        residual,
    };
    engine::forward(x, g, w, &epi);
}

/// `conv_transpose2d` forward into `out` (`[n, cout, ay.out, ax.out]`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn convt_forward(
    x: &[f32],
    (g, ay, ax): (Geom, AxisT, AxisT),
    s: usize,
    w: &Packed,
    out: &mut [MaybeUninit<f32>],
    bias: Option<&[f32]>,
    act: Act,
    residual: Option<&[f32]>,
) {
    let cout = w.m / (s * s);
    let (ho, wo) = (ay.out, ax.out);
    let map = if s == 1 {
        OutMap::Direct
    } else {
        OutMap::Phases { s, y: ay, x: ax }
    };
    let epi = OutEpi {
        out: SyncPtr(out.as_mut_ptr() as *mut f32),
        cout,
        ho,
        wo,
        gw: g.gw,
        map,
        bias,
        act,
        residual,
    };
    engine::forward(x, &g, w, &epi);
}

/// Weight gradient of `conv2d`: `x` `[n, c, h, w]`, `grad` `[n, o, ho, wo]`
/// (sizes as `g`), returns `[o, c, kh, kw]`.
pub(crate) fn conv_grad_weight(
    x: &[f32],
    g: &Geom,
    grad: &[f32],
    (o, c, kh, kw): (usize, usize, usize, usize),
) -> Vec<f32> {
    let s = g.s;
    let dwe = engine::grad_weight(x, g, grad, o);
    let kc = g.kc();
    let mut dw = vec![0f32; o * c * kh * kw];
    for oi in 0..o {
        for ci in 0..c {
            for ky in 0..kh {
                for kx in 0..kw {
                    let tap = (ky / s) * g.kw + kx / s;
                    let cp = (ci * s + ky % s) * s + kx % s;
                    dw[((oi * c + ci) * kh + ky) * kw + kx] = dwe[(tap * o + oi) * kc + cp];
                }
            }
        }
    }
    dw
}
