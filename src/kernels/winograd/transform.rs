//! The Winograd F(3x3, 3x3) transforms: input tiles to the 25 points
//! (`V = B^T d B`) and the points' products back to output tiles
//! (`Y = A^T M A`), 16 tiles at a time as one vector per matrix entry.
//! Built for AVX-512 at run time where the CPU has it; the baseline build
//! serves other machines.

use std::mem::MaybeUninit;

use super::T;
use crate::kernels::buffers::SyncPtr;
use crate::kernels::eltwise::{finish_row, Act};
use crate::kernels::engine::Geom;
use crate::kernels::{micro, strided};

/// B^T and A^T as matrices; [`bt5`] and [`at5`] are their products written
/// out, and a test holds them equal.
#[cfg(test)]
pub(super) const BT: [[f32; 5]; 5] = [
    [2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 1.0, 0.0],
    [0.0, 2.0, -3.0, 1.0, 0.0],
    [0.0, -1.0, 0.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0],
];

#[cfg(test)]
pub(super) const AT: [[f32; 5]; 3] = [
    [1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 1.0],
];

/// Tiles transformed together: one 16-lane vector per matrix entry.
pub(super) const L: usize = 16;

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
pub(super) unsafe fn input_row(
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
    match isa() {
        Isa::Avx512 => return input_row_v4(img, g, c, i, js, dst, xi_stride, off),
        Isa::Avx2 => return input_row_v3(img, g, c, i, js, dst, xi_stride, off),
        Isa::Baseline => {}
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

/// [`input_row`] compiled for AVX2 and FMA: 8-lane steps where the
/// baseline build spends two SSE ones (AMD Zen and older Intel machines).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn input_row_v3(
    img: &[f32],
    g: &Geom,
    c: usize,
    i: usize,
    js: std::ops::Range<usize>,
    dst: SyncPtr,
    xi_stride: usize,
    off: usize,
) {
    input_row_body::<false>(img, g, c, i, js, dst, xi_stride, off)
}

/// Which build of the transforms runs.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, PartialEq)]
enum Isa {
    Avx512,
    Avx2,
    Baseline,
}

/// The widest build the CPU runs. `GRASPD_KERNELS=gemm` keeps the baseline
/// build, so that setting also tests it.
#[cfg(target_arch = "x86_64")]
fn isa() -> Isa {
    static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    *ISA.get_or_init(|| {
        let avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        if !micro::enabled() || !avx2 {
            Isa::Baseline
        } else if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            Isa::Avx512
        } else {
            Isa::Avx2
        }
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
pub(super) unsafe fn output_rows(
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
    match isa() {
        Isa::Avx512 => return output_rows_v4(at, g, o, i, js, out, bias, act, res),
        Isa::Avx2 => return output_rows_v3(at, g, o, i, js, out, bias, act, res),
        Isa::Baseline => {}
    }
    output_rows_body(at, g, o, i, js, out, bias, act, res)
}

/// [`output_rows`] compiled for AVX2 and FMA (see [`input_row_v3`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn output_rows_v3(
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
    if micro::avx512() {
        // SAFETY: AVX-512F was detected (`micro::avx512`).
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn interleave3_puts_column_v_of_tile_l_at_3l_plus_v() {
        let y: [[f32; L]; 3] =
            std::array::from_fn(|v| std::array::from_fn(|l| (10 * l + v) as f32));
        let mut dst = [0f32; 3 * L];
        interleave3(&y, &mut dst);
        for (k, &d) in dst.iter().enumerate() {
            assert_eq!(d, (10 * (k / 3) + k % 3) as f32, "column {k}");
        }
    }
}
