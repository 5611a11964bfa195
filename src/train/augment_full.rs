//! The generalising augmentation (`graspd train --augment full`): one affine
//! view per draw, rotation by any angle, scale jitter and a horizontal flip,
//! placed anywhere that keeps the grasps inside the crop (not centred on them,
//! which taught the reference recipe that an object always sits in the middle);
//! then depth noise, dropout holes, a depth offset and tilt, and colour jitter.
//!
//! Geometry: an output pixel `o` (0..size, pixel centres at integers) reads the
//! source at `p = C + M^-1 (o - c)` with `M = scale * R(angle) * F` (`F` mirrors
//! x when flipped) and `c` the crop centre; rectangles map forward, corner by
//! corner and without rounding, through `o = c + M (p - C)`, so a rectangle
//! stays exactly where its pixels went. Outside the frame the source reflects
//! about its edges ('symmetric', as the reference recipe). Depth is sampled
//! bilinearly except next to holes, which stay holes for the inpainting.

use std::f32::consts::PI;

use crate::data::GraspRect;
use crate::image_io::{Frame, RgbImage};
use crate::map::Map2;
use crate::preprocess::inpaint::is_hole;
use crate::rng::Rng;

/// Ranges of one draw (fixed here; changing them changes the recipe).
const SCALE_RANGE: (f64, f64) = (0.8, 1.5);
const DEPTH_SIGMA_MAX_M: f64 = 0.002;
const DEPTH_OFFSET_MAX_M: f64 = 0.03;
/// Largest depth change across half the crop from the tilt, metres.
const DEPTH_TILT_MAX_M: f64 = 0.01;
const MAX_HOLES: usize = 4;
const HOLE_RADIUS_PX: (f64, f64) = (2.0, 10.0);
const BRIGHTNESS: (f64, f64) = (0.75, 1.25);
const CONTRAST: (f64, f64) = (0.75, 1.25);
const CHANNEL_GAIN: (f64, f64) = (0.9, 1.1);

/// One draw of the full recipe; every random number of a sample is here, so a
/// run stays a function of its seed whichever thread prepares the batch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FullAug {
    /// Rotation, radians (any angle).
    pub angle: f32,
    /// Magnification over the dataset's base scale.
    pub scale: f32,
    /// Mirror x before rotating.
    pub flip: bool,
    /// Where in the feasible range of crop positions, per axis, in [0, 1).
    pub place: [f32; 2],
    pub depth_sigma: f32,
    pub depth_offset: f32,
    /// Depth change per pixel along x and y, metres.
    pub depth_tilt: [f32; 2],
    /// Seed of the per-pixel depth noise and the holes.
    pub noise_seed: u64,
    pub brightness: f32,
    pub contrast: f32,
    pub gains: [f32; 3],
    /// The deployment view instead of a placed one: the crop centred on the
    /// frame's centre (Cornell's centre crop; Jacquard's whole resized frame),
    /// with no rotation or scale (`draw_deploy`).
    pub frame_centred: bool,
}

impl FullAug {
    /// The identity: no rotation, flip, jitter or noise; crop centred on the grasps.
    pub const IDENTITY: FullAug = FullAug {
        angle: 0.0,
        scale: 1.0,
        flip: false,
        place: [0.5, 0.5],
        depth_sigma: 0.0,
        depth_offset: 0.0,
        depth_tilt: [0.0, 0.0],
        noise_seed: 0,
        brightness: 1.0,
        contrast: 1.0,
        gains: [1.0, 1.0, 1.0],
        frame_centred: false,
    };

    pub fn draw(rng: &mut Rng, size: usize) -> FullAug {
        let mut u = |r: (f64, f64)| rng.uniform_in(r.0, r.1) as f32;
        let angle = u((-PI as f64, PI as f64));
        let scale = u((SCALE_RANGE.0.ln(), SCALE_RANGE.1.ln())).exp();
        let flip = u((0.0, 1.0)) < 0.5;
        let place = [u((0.0, 1.0)), u((0.0, 1.0))];
        let depth_sigma = u((0.0, DEPTH_SIGMA_MAX_M));
        let depth_offset = u((-DEPTH_OFFSET_MAX_M, DEPTH_OFFSET_MAX_M));
        let per_px = DEPTH_TILT_MAX_M / (size as f64 / 2.0);
        let depth_tilt = [u((-per_px, per_px)), u((-per_px, per_px))];
        let brightness = u(BRIGHTNESS);
        let contrast = u(CONTRAST);
        let gains = [u(CHANNEL_GAIN), u(CHANNEL_GAIN), u(CHANNEL_GAIN)];
        FullAug {
            angle,
            scale,
            flip,
            place,
            depth_sigma,
            depth_offset,
            depth_tilt,
            noise_seed: rng.next_u64(),
            brightness,
            contrast,
            gains,
            frame_centred: false,
        }
    }

    /// A draw of the view `graspd detect` makes of the frame (what users get):
    /// frame-centred, no rotation or scale; the flip and the depth and colour
    /// jitter are drawn as in [`FullAug::draw`].
    pub fn draw_deploy(rng: &mut Rng, size: usize) -> FullAug {
        FullAug {
            angle: 0.0,
            scale: 1.0,
            frame_centred: true,
            ..FullAug::draw(rng, size)
        }
    }
}

/// The affine map of one view: `o = c + m (p - src_center)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewTransform {
    /// Row-major 2x2 `M`.
    pub m: [f32; 4],
    pub src_center: [f32; 2],
    pub out_center: f32,
}

impl ViewTransform {
    pub fn forward(&self, [x, y]: [f32; 2]) -> [f32; 2] {
        let (dx, dy) = (x - self.src_center[0], y - self.src_center[1]);
        let m = self.m;
        [
            self.out_center + m[0] * dx + m[1] * dy,
            self.out_center + m[2] * dx + m[3] * dy,
        ]
    }

    pub fn inverse(&self, [x, y]: [f32; 2]) -> [f32; 2] {
        let m = self.m;
        let det = m[0] * m[3] - m[1] * m[2];
        let (dx, dy) = (x - self.out_center, y - self.out_center);
        [
            self.src_center[0] + (m[3] * dx - m[1] * dy) / det,
            self.src_center[1] + (-m[2] * dx + m[0] * dy) / det,
        ]
    }

    pub fn rect(&self, r: &GraspRect) -> GraspRect {
        GraspRect::new(r.corners.map(|p| self.forward(p)))
    }
}

/// `M` of a draw at `base` scale (source pixels -> output pixels).
fn linear(aug: &FullAug, base: f32) -> [f32; 4] {
    let s = base * aug.scale;
    let (sin, cos) = aug.angle.sin_cos();
    let fx = if aug.flip { -1.0 } else { 1.0 };
    [s * cos * fx, -s * sin, s * sin * fx, s * cos]
}

/// Place the crop: the translation `T = M C` lies where every corner of every
/// rectangle lands inside `0..size` (else every centre; else the rectangles'
/// extent is centred), at `place` of that range. Frames with no rectangles
/// are cropped anywhere inside the frame (reflection fills what is left).
pub fn place_view(
    aug: &FullAug,
    base: f32,
    frame_size: (usize, usize),
    rects: &[GraspRect],
    size: usize,
) -> ViewTransform {
    let m = linear(aug, base);
    let c = (size as f32 - 1.0) / 2.0;
    let mut t = ViewTransform {
        m,
        src_center: [0.0, 0.0],
        out_center: c,
    };
    if aug.frame_centred {
        // The deployment centre crop starts at `(n - size) / 2` (integer
        // division), so its centre pixel lies there plus (size - 1) / 2: whole
        // source pixels, and the warp copies them exactly. (A frame smaller than
        // the view is centred; reflection fills the rest.)
        let centre = |n: usize| match n.checked_sub(size) {
            Some(d) => (d / 2) as f32 + (size as f32 - 1.0) / 2.0,
            None => (n as f32 - 1.0) / 2.0,
        };
        t.src_center = [centre(frame_size.0), centre(frame_size.1)];
        return t;
    }
    let hi = size as f32 - 1.0;
    let range = |pts: &[[f32; 2]], axis: usize| -> (f32, f32) {
        // o = c + q - T must lie in [0, hi]: T in [c + max q - hi, c + min q].
        let q = pts.iter().map(|&p| t.forward(p)[axis] - c);
        let (lo_q, hi_q) = q.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        (c + hi_q - hi, c + lo_q)
    };
    if rects.is_empty() {
        // Any crop centre whose crop fits the frame (the frame centre if none does).
        let half = (size as f32 / 2.0) / (base * aug.scale);
        let pick = |n: usize, u: f32| {
            let (lo, hi) = (half - 0.5, n as f32 - half - 0.5);
            if lo <= hi {
                lo + u * (hi - lo)
            } else {
                (n as f32 - 1.0) / 2.0
            }
        };
        t.src_center = [
            pick(frame_size.0, aug.place[0]),
            pick(frame_size.1, aug.place[1]),
        ];
        return t;
    }
    let corners: Vec<[f32; 2]> = rects.iter().flat_map(|r| r.corners).collect();
    let centres: Vec<[f32; 2]> = rects.iter().map(|r| r.center()).collect();
    let mut target = [0f32; 2];
    for (axis, slot) in target.iter_mut().enumerate() {
        let (mut lo, mut hi) = range(&corners, axis);
        if lo > hi {
            (lo, hi) = range(&centres, axis);
        }
        *slot = if lo <= hi {
            lo + aug.place[axis] * (hi - lo)
        } else {
            (lo + hi) / 2.0
        };
    }
    // With a zero source centre inverse(o) = M^-1 (o - c), so C = M^-1 T.
    t.src_center = t.inverse([c + target[0], c + target[1]]);
    t
}

/// numpy 'symmetric' padding index of a continuous coordinate's integer tap.
fn reflect(i: i64, n: usize) -> usize {
    let n = n as i64;
    let m = i.rem_euclid(2 * n);
    (if m < n { m } else { 2 * n - 1 - m }) as usize
}

/// Bilinear taps of source point `p`: four (x, y, weight).
fn taps(p: [f32; 2], w: usize, h: usize) -> [(usize, usize, f32); 4] {
    let (x0, y0) = (p[0].floor(), p[1].floor());
    let (fx, fy) = (p[0] - x0, p[1] - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let (xa, xb) = (reflect(x0, w), reflect(x0 + 1, w));
    let (ya, yb) = (reflect(y0, h), reflect(y0 + 1, h));
    [
        (xa, ya, (1.0 - fx) * (1.0 - fy)),
        (xb, ya, fx * (1.0 - fy)),
        (xa, yb, (1.0 - fx) * fy),
        (xb, yb, fx * fy),
    ]
}

/// The `size` x `size` view of `frame` through `t` (raw units), before jitter.
pub fn warp(frame: &Frame, t: &ViewTransform, size: usize) -> crate::error::Result<Frame> {
    let (w, h) = frame.size();
    let src: Vec<[f32; 2]> = (0..size * size)
        .map(|i| t.inverse([(i % size) as f32, (i / size) as f32]))
        .collect();
    let depth = frame.depth.as_ref().map(|d| {
        let data = src
            .iter()
            .map(|&p| {
                let mut acc = 0f32;
                for (x, y, wt) in taps(p, w, h) {
                    let v = d.data[y * d.width + x];
                    if wt > 0.0 {
                        if is_hole(v) {
                            return 0.0;
                        }
                        acc += wt * v;
                    }
                }
                acc
            })
            .collect();
        Map2::new(size, size, data)
    });
    let rgb = match &frame.rgb {
        Some(c) => {
            let mut data = Vec::with_capacity(size * size * 3);
            for &p in &src {
                let mut acc = [0f32; 3];
                for (x, y, wt) in taps(p, w, h) {
                    let px = c.pixel(y, x);
                    for (a, v) in acc.iter_mut().zip(px) {
                        *a += wt * v as f32;
                    }
                }
                data.extend(acc.map(|v| v.round().clamp(0.0, 255.0) as u8));
            }
            Some(RgbImage::new(size, size, data)?)
        }
        None => None,
    };
    Frame::new(rgb, depth)
}

/// Depth noise, holes, offset and tilt; colour jitter. In place on a view.
pub fn jitter(view: &mut Frame, aug: &FullAug) {
    let mut rng = Rng::new(aug.noise_seed);
    if let Some(d) = view.depth.as_mut() {
        let (w, h) = (d.width, d.height);
        let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
        for (i, v) in d.data.iter_mut().enumerate() {
            if is_hole(*v) {
                continue;
            }
            let (x, y) = ((i % w) as f32 - cx, (i / w) as f32 - cy);
            let noise = aug.depth_sigma * rng.normal() as f32;
            *v += aug.depth_offset + aug.depth_tilt[0] * x + aug.depth_tilt[1] * y + noise;
            // A surface never comes to or behind the camera from jitter alone.
            *v = v.max(1e-3);
        }
        for _ in 0..rng.below(MAX_HOLES + 1) {
            let (hx, hy) = (
                rng.uniform() as f32 * w as f32,
                rng.uniform() as f32 * h as f32,
            );
            let r = rng.uniform_in(HOLE_RADIUS_PX.0, HOLE_RADIUS_PX.1) as f32;
            for y in (hy - r).max(0.0) as usize..((hy + r).ceil() as usize).min(h) {
                for x in (hx - r).max(0.0) as usize..((hx + r).ceil() as usize).min(w) {
                    if (x as f32 - hx).powi(2) + (y as f32 - hy).powi(2) <= r * r {
                        d.data[y * w + x] = 0.0;
                    }
                }
            }
        }
    }
    if let Some(c) = view.rgb.as_mut() {
        let mean = c.data.iter().map(|&v| v as f32).sum::<f32>() / c.data.len().max(1) as f32;
        for (i, v) in c.data.iter_mut().enumerate() {
            let x = ((*v as f32 - mean) * aug.contrast + mean) * aug.brightness * aug.gains[i % 3];
            *v = x.round().clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
#[path = "augment_full_tests.rs"]
mod tests;
