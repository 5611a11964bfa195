//! Strided row reads: every `s`-th float of a row into a contiguous run. The
//! space-to-depth split of strided convs (`s` = 2, 3) and the column phases
//! of the Winograd input transform (`s` = 3) are this; as scalar loops they
//! were a quarter of a 4x4/s2 conv (GR-ConvNet3's conv2, one thread), so
//! AVX-512 machines pick the lanes with two-source permutes instead.

use std::mem::MaybeUninit;

/// `dst[j] = row[start + s * j]` where that index lies inside `row`, else 0.
pub(crate) fn gather(dst: &mut [MaybeUninit<f32>], row: &[f32], start: isize, s: usize) {
    assert!(s > 0, "stride 0");
    let (n, len) = (dst.len(), row.len() as isize);
    // The destination range whose source indices are in the row: [lo, hi).
    let lo = if start >= 0 {
        0
    } else {
        start.unsigned_abs().div_ceil(s)
    }
    .min(n);
    let hi = if len <= start {
        0
    } else {
        ((len - start) as usize).div_ceil(s)
    }
    .clamp(lo, n);
    dst[..lo].fill(MaybeUninit::new(0.0));
    dst[hi..].fill(MaybeUninit::new(0.0));
    if lo < hi {
        let first = (start + (s * lo) as isize) as usize;
        interior(&mut dst[lo..hi], &row[first..], s);
    }
}

/// `dst[j] = src[s * j]`; `src` holds at least `s * (dst.len() - 1) + 1` floats.
fn interior(dst: &mut [MaybeUninit<f32>], src: &[f32], s: usize) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if (s == 2 || s == 3) && super::micro::avx512() {
        // SAFETY: AVX-512F was detected; the function reads and writes only
        // inside the two slices.
        done = unsafe { interior_avx512(dst, src, s) };
    }
    for (j, d) in dst.iter_mut().enumerate().skip(done) {
        d.write(src[s * j]);
    }
}

const L: usize = 16;

/// Permute indices picking lanes `s * k` for output lane `k`: `first` over the
/// two vectors `src[0..32]` (index 16 + i is the second's lane i); for s = 3,
/// `second` keeps those (lane k) and brings in the lanes of `src[32..48]`.
const fn pick_index(s: usize, second: bool) -> [i32; L] {
    let mut idx = [0i32; L];
    let mut k = 0;
    while k < L {
        let at = s * k;
        idx[k] = match (second, at < 2 * L) {
            (false, true) => at as i32,
            (false, false) => 0,
            (true, true) => k as i32,
            (true, false) => (L + at - 2 * L) as i32,
        };
        k += 1;
    }
    idx
}

/// Whole groups of 16 outputs whose full-width loads stay inside `src`;
/// returns how many outputs it wrote (the rest is the caller's).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn interior_avx512(dst: &mut [MaybeUninit<f32>], src: &[f32], s: usize) -> usize {
    use std::arch::x86_64::*;
    const I2: [i32; L] = pick_index(2, false);
    const I3: [[i32; L]; 2] = [pick_index(3, false), pick_index(3, true)];
    let span = s * L;
    let (sp, dp) = (src.as_ptr(), dst.as_mut_ptr() as *mut f32);
    let mut j = 0;
    if s == 2 {
        let idx = _mm512_loadu_si512(I2.as_ptr().cast());
        while j + L <= dst.len() && s * j + span <= src.len() {
            let p = sp.add(s * j);
            let v = _mm512_permutex2var_ps(_mm512_loadu_ps(p), idx, _mm512_loadu_ps(p.add(L)));
            _mm512_storeu_ps(dp.add(j), v);
            j += L;
        }
    } else {
        let (i0, i1) = (
            _mm512_loadu_si512(I3[0].as_ptr().cast()),
            _mm512_loadu_si512(I3[1].as_ptr().cast()),
        );
        while j + L <= dst.len() && s * j + span <= src.len() {
            let p = sp.add(s * j);
            let ab = _mm512_permutex2var_ps(_mm512_loadu_ps(p), i0, _mm512_loadu_ps(p.add(L)));
            let v = _mm512_permutex2var_ps(ab, i1, _mm512_loadu_ps(p.add(2 * L)));
            _mm512_storeu_ps(dp.add(j), v);
            j += L;
        }
    }
    j
}

/// Initialised floats as write slots, for callers whose buffer is not
/// uninitialised memory.
pub(crate) fn slots(v: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: `MaybeUninit<f32>` has the layout of `f32`, and every value
    // written through the view is a valid `f32`.
    unsafe { &mut *(v as *mut [f32] as *mut [MaybeUninit<f32>]) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(n: usize, row: &[f32], start: isize, s: usize) -> Vec<f32> {
        (0..n)
            .map(|j| {
                let i = start + (s * j) as isize;
                if i >= 0 && (i as usize) < row.len() {
                    row[i as usize]
                } else {
                    0.0
                }
            })
            .collect()
    }

    #[test]
    fn gather_equals_the_indexed_read_at_every_offset_and_length() {
        let row: Vec<f32> = (0..157).map(|i| i as f32 * 0.5 - 3.0).collect();
        for s in 1..=4 {
            for n in [0, 1, 15, 16, 17, 40, 53, 80] {
                for start in [-7isize, -3, -1, 0, 1, 2, 5, 100, 156, 157, 200] {
                    for len in [0, 1, 31, 32, 33, 47, 48, 49, 157] {
                        let row = &row[..len];
                        let mut got = vec![f32::NAN; n];
                        gather(slots(&mut got), row, start, s);
                        let want = reference(n, row, start, s);
                        assert_eq!(got, want, "s {s} n {n} start {start} len {len}");
                    }
                }
            }
        }
    }

    #[test]
    fn pick_indices_select_every_third_lane_across_three_vectors() {
        let [a, b] = [pick_index(3, false), pick_index(3, true)];
        // Lane 10 reads src[30] from the first pair; lane 11 reads src[33],
        // lane 1 of the third vector.
        assert_eq!((a[10], b[10]), (30, 10));
        assert_eq!(b[11], 17);
        assert_eq!(pick_index(2, false)[15], 30);
    }
}
