//! f64 sums over f32 planes for the training passes (BatchNorm statistics and
//! gradients, conv bias gradients).
//!
//! Each sum keeps `LANES` independent f64 accumulators: one accumulator makes
//! every add wait for the one before (about four cycles an element), while
//! independent lanes pipeline and vectorise. The sums stay in f64, so the
//! order of the additions moves results by rounding of f64 only.

use super::eltwise::{gelu_grad1, Act};

const LANES: usize = 8;

/// `(Σ f(i).0, Σ f(i).1)` over `0..len`, each in `LANES` interleaved f64
/// accumulators.
#[inline(always)]
fn lane_sum2(len: usize, f: impl Fn(usize) -> (f64, f64)) -> (f64, f64) {
    let (mut p, mut q) = ([0f64; LANES], [0f64; LANES]);
    let full = len / LANES * LANES;
    let mut i = 0;
    while i < full {
        for l in 0..LANES {
            let (a, b) = f(i + l);
            p[l] += a;
            q[l] += b;
        }
        i += LANES;
    }
    for (l, j) in (full..len).enumerate() {
        let (a, b) = f(j);
        p[l] += a;
        q[l] += b;
    }
    (p.iter().sum(), q.iter().sum())
}

/// `Σ f(i)` over `0..len`, as [`lane_sum2`] (the unused second sum compiles away).
#[inline(always)]
fn lane_sum(len: usize, f: impl Fn(usize) -> f64) -> f64 {
    lane_sum2(len, |i| (f(i), 0.0)).0
}

multiversion! {
    /// `Σ x`.
    pub(crate) fn sum(x: &[f32]) -> f64 {
        lane_sum(x.len(), |i| x[i] as f64)
    }
}

multiversion! {
    /// `Σ (x - mean)²`.
    pub(crate) fn sum_sq_dev(x: &[f32], mean: f64) -> f64 {
        lane_sum(x.len(), |i| {
            let d = x[i] as f64 - mean;
            d * d
        })
    }
}

multiversion! {
    /// `Σ a b`.
    pub(crate) fn dot(a: &[f32], b: &[f32]) -> f64 {
        let n = a.len().min(b.len());
        let (a, b) = (&a[..n], &b[..n]);
        lane_sum(n, |i| a[i] as f64 * b[i] as f64)
    }
}

/// `act'(z)` for the activations a train-mode BatchNorm may fuse.
#[inline(always)]
pub(crate) fn act_grad(act: Act, z: f32) -> f32 {
    match act {
        Act::None => 1.0,
        // PyTorch's threshold_backward: the gradient passes where the output is positive.
        Act::Relu => {
            if z > 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Act::Gelu => gelu_grad1(z),
    }
}

/// Elements whose `d` is computed in f32 before they are summed in f64.
const BLOCK: usize = 256;

/// `(Σ d, Σ d (x - mean))` with `d = g act'(scale x + shift)`, one activation.
/// `d` is formed a block at a time in f32 (a loop that vectorises like the
/// activation's own backward pass), then summed.
#[inline(always)]
fn grad_sums_with(g: &[f32], x: &[f32], mean: f64, act: Act, scale: f32, shift: f32) -> (f64, f64) {
    let n = g.len().min(x.len());
    let mut d = [0f32; BLOCK];
    let (mut sd, mut sdx) = (0f64, 0f64);
    for (gb, xb) in g[..n].chunks(BLOCK).zip(x[..n].chunks(BLOCK)) {
        let d = &mut d[..gb.len()];
        for ((d, &gv), &xv) in d.iter_mut().zip(gb).zip(xb) {
            *d = gv * act_grad(act, scale * xv + shift);
        }
        let (a, b) = lane_sum2(d.len(), |i| {
            (d[i] as f64, d[i] as f64 * (xb[i] as f64 - mean))
        });
        sd += a;
        sdx += b;
    }
    (sd, sdx)
}

multiversion! {
    /// `(Σ d, Σ d (x - mean))` with `d = g act'(scale x + shift)`: the two
    /// channel sums of BatchNorm's backward pass, through the activation that
    /// followed it (`scale`, `shift`: the forward's per-channel affine).
    pub(crate) fn grad_sums(
        g: &[f32],
        x: &[f32],
        mean: f64,
        act: Act,
        scale: f32,
        shift: f32,
    ) -> (f64, f64) {
        // One loop per activation, so none branches on it per element.
        match act {
            Act::None => grad_sums_with(g, x, mean, Act::None, scale, shift),
            Act::Relu => grad_sums_with(g, x, mean, Act::Relu, scale, shift),
            Act::Gelu => grad_sums_with(g, x, mean, Act::Gelu, scale, shift),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 1000) as f32 / 250.0 - 2.0)
            .collect()
    }

    #[test]
    fn lane_sums_equal_plain_f64_sums_at_every_tail_length() {
        for n in [0, 1, 7, 8, 9, 63, 1000] {
            let (x, g) = (data(n, 1), data(n, 2));
            let plain: f64 = x.iter().map(|&v| v as f64).sum();
            assert!((sum(&x) - plain).abs() < 1e-9, "n={n}");
            let mean = 0.3;
            let sq: f64 = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum();
            assert!((sum_sq_dev(&x, mean) - sq).abs() < 1e-9, "n={n}");
            let xg: f64 = x.iter().zip(&g).map(|(&a, &b)| a as f64 * b as f64).sum();
            assert!((dot(&x, &g) - xg).abs() < 1e-9, "n={n}");
            let (scale, shift) = (1.5f32, -0.25f32);
            for act in [Act::None, Act::Relu, Act::Gelu] {
                let (mut a, mut b) = (0f64, 0f64);
                for (&gv, &xv) in g.iter().zip(&x) {
                    let d = (gv * act_grad(act, scale * xv + shift)) as f64;
                    a += d;
                    b += d * (xv as f64 - mean);
                }
                let (ga, gb) = grad_sums(&g, &x, mean, act, scale, shift);
                assert!(
                    (ga - a).abs() < 1e-9 && (gb - b).abs() < 1e-9,
                    "n={n} {act:?}"
                );
            }
        }
    }

    #[test]
    fn relu_gradient_passes_only_where_the_output_is_positive() {
        assert_eq!(act_grad(Act::Relu, 0.5), 1.0);
        assert_eq!(act_grad(Act::Relu, 0.0), 0.0);
        assert_eq!(act_grad(Act::Relu, -0.5), 0.0);
        assert_eq!(act_grad(Act::None, -3.0), 1.0);
    }
}
