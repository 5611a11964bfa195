//! A re-implementation of `skimage.transform.resize(img, shape, preserve_range=True)`
//! (order 1, mode 'reflect', anti-aliasing on when down-sizing), written from the
//! behaviour of scikit-image 0.26 / SciPy 1.17 so the reference pipelines'
//! Jacquard resize is reproduced number for number:
//!
//! 1. Anti-aliasing: `ndi.gaussian_filter(img, sigma=max(0, (in/out - 1)/2), mode='mirror')`,
//!    radius `int(4 * sigma + 0.5)`, separable, rows (axis 0) first. Each pass
//!    accumulates in f64 as `centre*w0 + sum_{j=r..1} (left_j + right_j) * w_j` and stores
//!    in the image's float type (f32 for float32 depth, f64 for uint8 colour).
//! 2. `ndi.zoom(order=1, mode='mirror', grid_mode=True)`: output index `k` samples the
//!    source at `(k + 0.5) * in/out - 0.5`; weights `w0 = 1 - frac`, `w1 = 1 - w0`;
//!    the four taps are summed row-major as `(v * wy) * wx`.
//! 3. Clip to the input's [min, max] (over all channels).
//!
//! Only the filtered values the zoom actually reads are computed, which keeps a
//! 1024x1024 -> 224x224 resize to a few milliseconds.
//!
//! Our own code on purpose: `image::imageops::resize` and `fast_image_resize`
//! filter differently (no Gaussian pre-filter, other edge modes and rounding),
//! and a one-ulp difference in the network input moves the published networks'
//! outputs away from the PyTorch reference numbers the tests compare against.

/// Precision the reference stores intermediate images in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Storage {
    /// float32 inputs stay float32 (depth).
    F32,
    /// integer inputs are converted to float64 (uint8 colour).
    F64,
}

impl Storage {
    #[inline]
    fn store(self, v: f64) -> f64 {
        match self {
            Storage::F32 => v as f32 as f64,
            Storage::F64 => v,
        }
    }
}

/// A strided view of one channel of a rectangular region of an interleaved image.
#[derive(Clone, Copy)]
pub(crate) struct Channel<'a, T> {
    pub data: &'a [T],
    /// Elements per image row (full image width * channels).
    pub row_stride: usize,
    /// Elements per pixel (channels).
    pub pixel_stride: usize,
    /// Index of the region's top-left sample of this channel.
    pub origin: usize,
    pub height: usize,
    pub width: usize,
}

impl<T: Copy + Into<f64>> Channel<'_, T> {
    /// The samples of one region row, left to right.
    #[inline]
    fn row(&self, row: usize) -> impl Iterator<Item = f64> + '_ {
        self.data[self.origin + row * self.row_stride..]
            .iter()
            .step_by(self.pixel_stride)
            .take(self.width)
            .map(|&v| v.into())
    }
}

/// scipy's 'mirror' extension (reflect about the edge samples, period 2n-2).
#[inline]
fn mirror_index(i: i64, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let p = 2 * (n as i64 - 1);
    let m = i.rem_euclid(p);
    (if m >= n as i64 { p - m } else { m }) as usize
}

/// scipy's mapping of an out-of-range sampling coordinate for mode 'mirror'.
fn mirror_coordinate(c: f64, n: usize) -> f64 {
    let len = n as f64;
    if n <= 1 {
        return 0.0;
    }
    let sz2 = 2.0 * len - 2.0;
    if c < 0.0 {
        let c = sz2 * ((-c / sz2) as i64 as f64) + c;
        if c <= 1.0 - len {
            c + sz2
        } else {
            -c
        }
    } else if c > len - 1.0 {
        let c = c - sz2 * ((c / sz2) as i64 as f64);
        if c >= len {
            sz2 - c
        } else {
            c
        }
    } else {
        c
    }
}

/// The two taps and weights of linear interpolation for one output axis.
struct Axis {
    taps: Vec<[usize; 2]>,
    weights: Vec<[f64; 2]>,
}

fn axis(n_in: usize, n_out: usize) -> Axis {
    let zoom = n_in as f64 / n_out as f64;
    let mut taps = Vec::with_capacity(n_out);
    let mut weights = Vec::with_capacity(n_out);
    for k in 0..n_out {
        let c = mirror_coordinate((k as f64 + 0.5) * zoom - 0.5, n_in);
        let start = c.floor();
        let w0 = 1.0 - (c - start);
        let s = start as i64;
        taps.push([mirror_index(s, n_in), mirror_index(s + 1, n_in)]);
        weights.push([w0, 1.0 - w0]);
    }
    Axis { taps, weights }
}

/// Gaussian weights `w[0..=radius]` (centre first) as scipy's `_gaussian_kernel1d`,
/// or `None` when the axis is not filtered.
fn gaussian_half_kernel(n_in: usize, n_out: usize) -> Option<Vec<f64>> {
    let factor = n_in as f64 / n_out as f64;
    let sigma = ((factor - 1.0) / 2.0).max(0.0);
    if sigma <= 1e-15 {
        return None;
    }
    let radius = (4.0 * sigma + 0.5) as i64;
    let a = -0.5 / (sigma * sigma);
    let phi: Vec<f64> = (-radius..=radius)
        .map(|x| (a * (x * x) as f64).exp())
        .collect();
    let sum = super::normalise::pairwise_sum(&phi);
    Some(phi[radius as usize..].iter().map(|p| p / sum).collect())
}

/// Resizes one channel to `out_h` x `out_w`, returning row-major values in the
/// reference's storage precision. `clip` is the input's (min, max).
pub(crate) fn resize_channel<T: Copy + Into<f64>>(
    src: Channel<'_, T>,
    out_h: usize,
    out_w: usize,
    storage: Storage,
    clip: (f64, f64),
) -> Vec<f64> {
    let (h, w) = (src.height, src.width);
    let ay = axis(h, out_h);
    let ax = axis(w, out_w);

    // Compact index of every source row / column the zoom reads.
    let compact = |taps: &[[usize; 2]], n: usize| {
        let mut slot = vec![usize::MAX; n];
        let mut used = Vec::new();
        for &t in taps.iter().flatten() {
            if slot[t] == usize::MAX {
                slot[t] = 0;
                used.push(t);
            }
        }
        used.sort_unstable();
        for (i, &t) in used.iter().enumerate() {
            slot[t] = i;
        }
        (slot, used)
    };
    let (row_slot, rows) = compact(&ay.taps, h);
    let (col_slot, cols) = compact(&ax.taps, w);

    // Pass 1 (axis 0): needed rows, all columns. Tap rows are the outer loop so the
    // source is read row by row; each element still sums in scipy's order.
    let ky = gaussian_half_kernel(h, out_h);
    let mut pass1 = vec![0.0f64; rows.len() * w];
    for (ri, &r) in rows.iter().enumerate() {
        let line = &mut pass1[ri * w..(ri + 1) * w];
        line.iter_mut().zip(src.row(r)).for_each(|(o, v)| *o = v);
        if let Some(k) = &ky {
            line.iter_mut().for_each(|o| *o *= k[0]);
            for j in (1..k.len()).rev() {
                let up = src.row(mirror_index(r as i64 - j as i64, h));
                let down = src.row(mirror_index(r as i64 + j as i64, h));
                for (o, (a, b)) in line.iter_mut().zip(up.zip(down)) {
                    *o += (a + b) * k[j];
                }
            }
            line.iter_mut().for_each(|o| *o = storage.store(*o));
        }
    }

    // Pass 2 (axis 1): needed rows, needed columns.
    let kx = gaussian_half_kernel(w, out_w);
    let mut pass2 = vec![0.0f64; rows.len() * cols.len()];
    match &kx {
        Some(k) => {
            let radius = k.len() as i64 - 1;
            // Per needed column, its mirrored taps from -radius to +radius.
            let taps: Vec<usize> = cols
                .iter()
                .flat_map(|&c| (-radius..=radius).map(move |d| mirror_index(c as i64 + d, w)))
                .collect();
            let span = k.len() * 2 - 1;
            for ri in 0..rows.len() {
                let line = &pass1[ri * w..(ri + 1) * w];
                for (ci, t) in taps.chunks_exact(span).enumerate() {
                    let centre = k.len() - 1;
                    let mut acc = line[t[centre]] * k[0];
                    for j in (1..k.len()).rev() {
                        acc += (line[t[centre - j]] + line[t[centre + j]]) * k[j];
                    }
                    pass2[ri * cols.len() + ci] = storage.store(acc);
                }
            }
        }
        None => {
            for ri in 0..rows.len() {
                for (ci, &c) in cols.iter().enumerate() {
                    pass2[ri * cols.len() + ci] = pass1[ri * w + c];
                }
            }
        }
    }

    let nc = cols.len();
    let mut out = Vec::with_capacity(out_h * out_w);
    for (ty, wy) in ay.taps.iter().zip(&ay.weights) {
        let r0 = &pass2[row_slot[ty[0]] * nc..][..nc];
        let r1 = &pass2[row_slot[ty[1]] * nc..][..nc];
        for (tx, wx) in ax.taps.iter().zip(&ax.weights) {
            let (c0, c1) = (col_slot[tx[0]], col_slot[tx[1]]);
            let mut t = 0.0f64;
            t += r0[c0] * wy[0] * wx[0];
            t += r0[c1] * wy[0] * wx[1];
            t += r1[c0] * wy[1] * wx[0];
            t += r1[c1] * wy[1] * wx[1];
            out.push(storage.store(t).clamp(clip.0, clip.1));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_matches_scipy_convention() {
        // scipy 'mirror' on [a b c d]: ... c b | a b c d | c b a ...
        let idx: Vec<usize> = (-4..8).map(|i| mirror_index(i, 4)).collect();
        assert_eq!(idx, vec![2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1]);
        assert_eq!(mirror_coordinate(-0.25, 10), 0.25);
        // Past the last sample scipy keeps the coordinate and mirrors the tap (same value).
        assert_eq!(mirror_coordinate(9.5, 10), 9.5);
        assert_eq!(mirror_coordinate(20.5, 10), 2.5);
        assert_eq!(mirror_index(5, 1), 0);
    }

    #[test]
    fn gaussian_kernel_matches_scipy() {
        // python: scipy.ndimage._filters._gaussian_kernel1d((1024/224-1)/2, 0, 7)[7:]
        let k = gaussian_half_kernel(1024, 224).unwrap();
        assert_eq!(k.len(), 8);
        let expect = [
            2.23412373e-01,
            1.90989656e-01,
            1.19321230e-01,
            5.44792159e-02,
            1.81781308e-02,
        ];
        for (a, b) in k.iter().zip(expect) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        assert!(gaussian_half_kernel(100, 224).is_none());
    }

    // python (skimage 0.26, scipy 1.17):
    //   r, c = np.mgrid[0:h, 0:w]; a = (((r*7 + c*3) % 11) / np.float32(10)).astype(np.float32)
    //   resize(a, (oh, ow), preserve_range=True).ravel()
    const SMALL_7X5_TO_4X9: [f32; 36] = [
        0.34166446, 0.37499776, 0.5416643, 0.5183924, 0.44763592, 0.6081096, 0.6963229, 0.49549457,
        0.4553289, 0.44177565, 0.45776707, 0.5377242, 0.673838, 0.823991, 0.48277012, 0.22578476,
        0.30574152, 0.32173288, 0.6782671, 0.6942585, 0.7742152, 0.51722986, 0.17600898, 0.326162,
        0.46227586, 0.54223293, 0.5582243, 0.54467106, 0.5045054, 0.30367708, 0.39189038,
        0.5523641, 0.4816076, 0.4583357, 0.6250022, 0.65833557,
    ];
    const SMALL_5X4_TO_11X3: [f32; 33] = [
        0.2409091, 0.4909091, 0.7409091, 0.17727274, 0.47727275, 0.7772727, 0.49545455, 0.54545456,
        0.5954545, 0.71363634, 0.6136364, 0.43030304, 0.5318182, 0.6818182, 0.3318182, 0.35000002,
        0.75, 0.23333335, 0.5848485, 0.5681818, 0.46818182, 0.81969696, 0.38636366, 0.7030303,
        0.7878788, 0.40454546, 0.6045455, 0.68939394, 0.47272727, 0.4227273, 0.70909095,
        0.45909092, 0.45909092,
    ];

    fn pattern(h: usize, w: usize) -> Vec<f32> {
        (0..h * w)
            .map(|i| (((i / w) * 7 + (i % w) * 3) % 11) as f64 / 10.0)
            .map(|v| v as f32)
            .collect()
    }

    /// Mixed down/up-sampling on tiny images, where every border case is hit.
    #[test]
    fn matches_skimage_on_small_images() {
        let cases: [(usize, usize, usize, usize, &[f32]); 2] = [
            (7, 5, 4, 9, &SMALL_7X5_TO_4X9),
            (5, 4, 11, 3, &SMALL_5X4_TO_11X3),
        ];
        for (h, w, oh, ow, expect) in cases {
            let data = pattern(h, w);
            let lo = data.iter().copied().fold(f32::INFINITY, f32::min) as f64;
            let hi = data.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
            let ch = Channel {
                data: &data,
                row_stride: w,
                pixel_stride: 1,
                origin: 0,
                height: h,
                width: w,
            };
            let out = resize_channel(ch, oh, ow, Storage::F32, (lo, hi));
            for (i, (&a, &b)) in out.iter().zip(expect).enumerate() {
                assert_eq!(a as f32, b, "{h}x{w}->{oh}x{ow} [{i}]");
            }
        }
    }

    #[test]
    fn constant_stays_constant_and_upsampling_interpolates() {
        let data = vec![3.5f32; 20 * 30];
        let ch = Channel {
            data: &data,
            row_stride: 30,
            pixel_stride: 1,
            origin: 0,
            height: 20,
            width: 30,
        };
        let out = resize_channel(ch, 7, 9, Storage::F32, (3.5, 3.5));
        assert!(out.iter().all(|&v| v == 3.5));
        // 2 -> 4 upsampling of [0, 1]: samples at -0.25, 0.25, 0.75, 1.25 (mirrored).
        let data = [0.0f64, 1.0];
        let ch = Channel {
            data: &data,
            row_stride: 2,
            pixel_stride: 1,
            origin: 0,
            height: 1,
            width: 2,
        };
        let out = resize_channel(ch, 1, 4, Storage::F64, (0.0, 1.0));
        assert_eq!(out, vec![0.25, 0.25, 0.75, 0.75]);
    }
}
