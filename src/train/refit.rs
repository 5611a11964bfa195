//! A least-squares refit of a network's two angle heads (`cos_output`,
//! `sin_output`), every other weight kept: `graspd refit-heads`.
//!
//! Why: runs 28-34 (`models/checkpoints/runs-28-34.md`) found the default
//! MCFG-Net's sin 2θ head nearly silent (weight norm 0.10 against cos 2θ's
//! 0.67), so it answered 0° or 90°. The paper's loss is a mean over every
//! pixel, and on the ~97 % that are background the angle target is 0, which
//! pulls the heads towards 0. The trunk carries angle information that those
//! heads do not use. Each head is a 1x1 convolution, `w . f + b` at every
//! pixel over the head features `f` ([`GraspNet::head_features`]), so with
//! the trunk fixed the heads that best fit the labels are a linear least
//! squares problem, solved exactly here (normal equations in f64, a small
//! ridge, Cholesky) instead of by gradient steps through the map loss.
//!
//! The pixels: grasp pixels (pos target > 0) weigh 1. Every `stride`-th
//! background pixel weighs `stride x background_weight`, the same expected
//! weight as all of them at `background_weight`, at a `stride`-th of the cost.
//! A little background weight keeps the angle small off the objects, where
//! the served angle smoothing reads it at the edge of a grasp region.
//!
//! The width head (`width_output`) is the same kind of 1x1 head, so the same
//! normal equations solve it too when asked (`--heads cos,sin,width`). Why:
//! a fine-tune can leave the trunk's angle better and its width worse; run
//! 35's epoch 4 predicted openings about 1.6x the labels' on held-out synthetic
//! scenes, and the thin synthetic rectangles (jaw 0.02 m) then miss the IoU
//! of 0.25 at the right place and angle (`models/checkpoints/runs-37-38.md`).

use candle_core::Tensor;

use super::augment::{prepare, Draw};
use super::targets::TargetStyle;
use super::{FullAug, SampleSource};
use crate::error::{Error, Result};
use crate::model::{GraspNet, ModelSpec};

/// The heads this refit can solve, in the order of [`NormalEquations::solve`]
/// and of the target planes [`NormalEquations::add_frame`] takes.
pub const HEADS: [&str; 3] = ["cos_output", "sin_output", "width_output"];

/// How many heads [`HEADS`] names.
pub const HEAD_COUNT: usize = HEADS.len();

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefitConfig {
    /// The background's weight per pixel against a grasp pixel's 1
    /// (0: grasp pixels only).
    pub background_weight: f64,
    /// One background pixel in this many is taken.
    pub background_stride: usize,
    /// Added to the normal matrix's diagonal: keeps it positive definite
    /// when feature channels are constant or collinear.
    pub ridge: f64,
}

impl Default for RefitConfig {
    /// As the refit of runs 28-34 was made.
    fn default() -> Self {
        RefitConfig {
            background_weight: 0.05,
            background_stride: 7,
            ridge: 1e-3,
        }
    }
}

/// One 1x1 head: `weight . features + bias`.
#[derive(Clone, Debug, PartialEq)]
pub struct Head {
    pub weight: Vec<f32>,
    pub bias: f32,
}

impl Head {
    /// A head as stored: weight `[1, D, 1, 1]`, bias `[1]`.
    pub fn from_tensors(weight: &Tensor, bias: &Tensor) -> Result<Head> {
        let bias: Vec<f32> = bias.flatten_all()?.to_vec1()?;
        Ok(Head {
            weight: weight.flatten_all()?.to_vec1()?,
            bias: bias.first().copied().unwrap_or(0.0),
        })
    }

    pub fn tensors(&self) -> Result<(Tensor, Tensor)> {
        let d = self.weight.len();
        let dev = candle_core::Device::Cpu;
        Ok((
            Tensor::from_slice(&self.weight, (1, d, 1, 1), &dev)?,
            Tensor::from_slice(&[self.bias], 1, &dev)?,
        ))
    }

    pub fn norm(&self) -> f64 {
        self.weight
            .iter()
            .map(|&v| (v as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    }
}

/// The weighted normal equations `A = sum w x x^T`, `b = sum w x y` of the
/// three targets of [`HEADS`], over feature vectors `x` with a trailing 1
/// (the bias). `A` is shared: the pixels and their weights are the same.
#[derive(Clone, Debug)]
pub struct NormalEquations {
    dim: usize,
    /// Upper triangle, row-major `dim x dim`; mirrored when solved.
    ata: Vec<f64>,
    atb: [Vec<f64>; HEAD_COUNT],
    /// `sum w y^2` of each target, for the fit's error.
    yty: [f64; HEAD_COUNT],
    weight_sum: f64,
    pub grasp_pixels: usize,
    pub background_pixels: usize,
    pub frames: usize,
}

impl NormalEquations {
    pub fn new(features: usize) -> Self {
        let dim = features + 1;
        NormalEquations {
            dim,
            ata: vec![0.0; dim * dim],
            atb: std::array::from_fn(|_| vec![0.0; dim]),
            yty: [0.0; HEAD_COUNT],
            weight_sum: 0.0,
            grasp_pixels: 0,
            background_pixels: 0,
            frames: 0,
        }
    }

    /// One frame: `features` is `D` planes of `pos.len()` pixels, channel
    /// first; `pos` and `targets` (cos 2θ, sin 2θ, width, as [`HEADS`]) are
    /// the frame's target planes.
    pub fn add_frame(
        &mut self,
        features: &[f32],
        pos: &[f32],
        targets: [&[f32]; HEAD_COUNT],
        cfg: &RefitConfig,
    ) -> Result<()> {
        let (d, plane) = (self.dim - 1, pos.len());
        if features.len() != d * plane || targets.iter().any(|t| t.len() != plane) {
            return Err(Error::invalid(format!(
                "refit: {} features for {d} channels of {plane} pixels",
                features.len()
            )));
        }
        let stride = cfg.background_stride.max(1);
        let mut x = vec![0f64; self.dim];
        x[d] = 1.0;
        for px in 0..plane {
            let w = if pos[px] > 0.0 {
                self.grasp_pixels += 1;
                1.0
            } else if cfg.background_weight > 0.0 && px % stride == 0 {
                self.background_pixels += 1;
                cfg.background_weight * stride as f64
            } else {
                continue;
            };
            for (c, v) in x.iter_mut().take(d).enumerate() {
                *v = features[c * plane + px] as f64;
            }
            let y = targets.map(|t| t[px] as f64);
            for r in 0..self.dim {
                let wr = w * x[r];
                let row = &mut self.ata[r * self.dim..(r + 1) * self.dim];
                for (a, &xc) in row[r..].iter_mut().zip(&x[r..]) {
                    *a += wr * xc;
                }
                for (atb, &y) in self.atb.iter_mut().zip(&y) {
                    atb[r] += wr * y;
                }
            }
            for (yty, &y) in self.yty.iter_mut().zip(&y) {
                *yty += w * y * y;
            }
            self.weight_sum += w;
        }
        self.frames += 1;
        Ok(())
    }

    fn matrix(&self) -> nalgebra::DMatrix<f64> {
        let n = self.dim;
        nalgebra::DMatrix::from_fn(n, n, |r, c| {
            let (lo, hi) = if r <= c { (r, c) } else { (c, r) };
            self.ata[lo * n + hi]
        })
    }

    /// The least-squares heads of [`HEADS`], in that order.
    pub fn solve(&self, ridge: f64) -> Result<[Head; HEAD_COUNT]> {
        if self.grasp_pixels == 0 {
            return Err(Error::invalid(
                "refit: no grasp pixel in the frames (do they have labels?)",
            ));
        }
        let d = self.dim - 1;
        let mut m = self.matrix();
        for i in 0..d {
            m[(i, i)] += ridge;
        }
        let chol = m.cholesky().ok_or_else(|| {
            Error::invalid("refit: the normal equations are singular; raise the ridge")
        })?;
        let head = |t: usize| {
            let sol = chol.solve(&nalgebra::DVector::from_column_slice(&self.atb[t]));
            Head {
                weight: sol.iter().take(d).map(|&v| v as f32).collect(),
                bias: sol[d] as f32,
            }
        };
        Ok(std::array::from_fn(head))
    }

    /// The weighted mean squared error of `heads` (in [`HEADS`] order) over
    /// the pixels added: `(w^T A w - 2 w^T b + y^T y) / sum w` for each.
    pub fn mean_squared_error(&self, heads: &[Head; HEAD_COUNT]) -> [f64; HEAD_COUNT] {
        let m = self.matrix();
        std::array::from_fn(|t| {
            let mut v: Vec<f64> = heads[t].weight.iter().map(|&x| x as f64).collect();
            v.push(heads[t].bias as f64);
            let v = nalgebra::DVector::from_vec(v);
            let b = nalgebra::DVector::from_column_slice(&self.atb[t]);
            let sse = (v.transpose() * &m * &v)[(0, 0)] - 2.0 * v.dot(&b) + self.yty[t];
            sse.max(0.0) / self.weight_sum.max(f64::MIN_POSITIVE)
        })
    }
}

/// Add the deployment views of `frames` of `source` (`graspd detect` and
/// `serve`'s view: Cornell centre crop, Jacquard whole frame, unrotated, at
/// scale 1) to `eq`, reading the features through `net`. Frames without a
/// grasp still add background. Returns how many frames were added.
pub fn add_source(
    eq: &mut NormalEquations,
    net: &dyn GraspNet,
    spec: &ModelSpec,
    source: &dyn SampleSource,
    frames: &[usize],
    cfg: &RefitConfig,
    mut progress: impl FnMut(),
) -> Result<usize> {
    let s = spec.input_size;
    let device = candle_core::Device::Cpu;
    let draw = Draw::Full(FullAug {
        frame_centred: true,
        ..FullAug::IDENTITY
    });
    for &i in frames {
        let raw = source.load(i)?;
        let p = prepare(
            &raw.frame,
            &raw.rects,
            source.pipeline(),
            spec,
            draw,
            TargetStyle::REFERENCE,
        )?;
        let x = Tensor::from_slice(&p.input, (1, spec.in_channels(), s, s), &device)?;
        let f = net.head_features(&x)?.ok_or_else(|| {
            Error::invalid(format!(
                "{:?}'s heads are not 1x1 convolutions over one feature map: \
                 refit-heads takes MCFG-Net weights",
                spec.arch
            ))
        })?;
        let (_, _, h, w) = f.dims4()?;
        if (h, w) != (s, s) {
            return Err(Error::invalid(format!(
                "refit: features of {h}x{w} for targets of {s}x{s}"
            )));
        }
        let f: Vec<f32> = f.flatten_all()?.to_vec1()?;
        let t = &p.targets;
        eq.add_frame(&f, &t.pos, [&t.cos, &t.sin, &t.width], cfg)?;
        progress();
    }
    Ok(frames.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Features of `d` channels on `plane` pixels, uniform in [-1, 1).
    fn features(d: usize, plane: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::new(seed);
        (0..d * plane)
            .map(|_| rng.uniform_in(-1.0, 1.0) as f32)
            .collect()
    }

    fn apply(h: &Head, f: &[f32], plane: usize, px: usize) -> f32 {
        h.weight
            .iter()
            .enumerate()
            .map(|(c, w)| w * f[c * plane + px])
            .sum::<f32>()
            + h.bias
    }

    #[test]
    fn heads_that_fit_the_grasp_pixels_exactly_are_recovered() {
        let (d, plane) = (5, 400);
        let truth = [
            Head {
                weight: vec![0.5, -1.0, 0.25, 0.0, 2.0],
                bias: 0.1,
            },
            Head {
                weight: vec![-0.3, 0.0, 1.5, 0.7, -0.2],
                bias: -0.05,
            },
            Head {
                weight: vec![0.02, 0.1, 0.0, -0.04, 0.03],
                bias: 0.2,
            },
        ];
        let f = features(d, plane, 3);
        // Grasp pixels follow the true heads; the background is noise that a
        // background weight of 0 must ignore.
        let pos: Vec<f32> = (0..plane).map(|p| (p % 3 == 0) as u8 as f32).collect();
        let target = |h: &Head| -> Vec<f32> {
            (0..plane)
                .map(|p| {
                    if pos[p] > 0.0 {
                        apply(h, &f, plane, p)
                    } else {
                        9.0
                    }
                })
                .collect()
        };
        let cfg = RefitConfig {
            background_weight: 0.0,
            ridge: 1e-9,
            ..RefitConfig::default()
        };
        let mut eq = NormalEquations::new(d);
        let [cos, sin, width] = truth.each_ref().map(target);
        eq.add_frame(&f, &pos, [&cos, &sin, &width], &cfg).unwrap();
        assert_eq!((eq.grasp_pixels, eq.background_pixels), (134, 0));
        let got = eq.solve(cfg.ridge).unwrap();
        for (g, t) in got.iter().zip(&truth) {
            for (a, b) in g.weight.iter().zip(&t.weight) {
                assert!((a - b).abs() < 1e-4, "{g:?} vs {t:?}");
            }
            assert!((g.bias - t.bias).abs() < 1e-4);
        }
        let err = eq.mean_squared_error(&got);
        assert!(err.iter().all(|&e| e < 1e-8), "{err:?}");
        // Any other head fits worse.
        let zero = Head {
            weight: vec![0.0; d],
            bias: 0.0,
        };
        let worse = eq.mean_squared_error(&[zero.clone(), zero.clone(), zero]);
        assert!(worse.iter().all(|&e| e > 0.01), "{worse:?}");
    }

    #[test]
    fn the_error_of_given_heads_matches_a_direct_computation() {
        let (d, plane) = (3, 210);
        let f = features(d, plane, 11);
        let pos: Vec<f32> = (0..plane).map(|p| (p % 5 == 1) as u8 as f32).collect();
        let cos: Vec<f32> = (0..plane).map(|p| (p as f32 * 0.1).cos()).collect();
        let sin: Vec<f32> = (0..plane).map(|p| (p as f32 * 0.1).sin()).collect();
        let width: Vec<f32> = (0..plane).map(|p| (p % 13) as f32 / 50.0).collect();
        let cfg = RefitConfig {
            background_weight: 0.2,
            background_stride: 7,
            ridge: 1e-3,
        };
        let mut eq = NormalEquations::new(d);
        eq.add_frame(&f, &pos, [&cos, &sin, &width], &cfg).unwrap();
        // Background pixels: multiples of 7 that are not grasp pixels.
        let bg = (0..plane).filter(|p| p % 7 == 0 && p % 5 != 1).count();
        assert_eq!((eq.grasp_pixels, eq.background_pixels), (42, bg));
        let h = Head {
            weight: vec![0.3, -0.2, 0.9],
            bias: 0.05,
        };
        let (mut sse, mut wsum) = ([0f64; 3], 0f64);
        for p in 0..plane {
            let w = if pos[p] > 0.0 {
                1.0
            } else if p % 7 == 0 {
                0.2 * 7.0
            } else {
                continue;
            };
            let e = apply(&h, &f, plane, p) as f64;
            sse[0] += w * (e - cos[p] as f64).powi(2);
            sse[1] += w * (e - sin[p] as f64).powi(2);
            sse[2] += w * (e - width[p] as f64).powi(2);
            wsum += w;
        }
        let got = eq.mean_squared_error(&[h.clone(), h.clone(), h]);
        for t in 0..3 {
            assert!((got[t] - sse[t] / wsum).abs() < 1e-6, "{got:?}");
        }
        // The solution is never worse than those heads.
        let best = eq.mean_squared_error(&eq.solve(cfg.ridge).unwrap());
        assert!(
            best.iter().zip(&got).all(|(b, g)| b <= g),
            "{best:?} {got:?}"
        );
    }

    #[test]
    fn frames_without_a_grasp_pixel_cannot_be_refitted() {
        let mut eq = NormalEquations::new(2);
        let f = features(2, 16, 1);
        let (one, zero) = ([1.0; 16], [0.0; 16]);
        eq.add_frame(&f, &zero, [&one, &zero, &zero], &RefitConfig::default())
            .unwrap();
        assert!(eq.solve(1e-3).is_err());
        assert!(eq
            .add_frame(&f[..8], &zero, [&zero; 3], &RefitConfig::default())
            .is_err());
        // A target plane of the wrong size is refused too.
        assert!(eq
            .add_frame(
                &f,
                &zero,
                [&zero, &zero, &one[..8]],
                &RefitConfig::default()
            )
            .is_err());
    }
}
