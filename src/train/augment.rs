//! Frame + rectangles -> network input + targets, per dataset convention.
//!
//! Cornell (GR-ConvNet `CornellDataset`): rotate the whole frame and the
//! rectangles by a multiple of 90° about the ground-truth centre (the mean of all
//! corners, truncated), crop the network size around that centre (shifted to lie
//! inside the frame), then zoom by `f` about the crop centre (cut the central `f`
//! fraction and resize it back up, bilinear). Jacquard: the whole frame resized to
//! the network size, no augmentation. The resulting frame then goes through the
//! inference preprocessing ([`crate::preprocess::preprocess`]: hole inpainting,
//! `clip(d - mean, -1, 1)`, `rgb/255 - mean`, channels [depth, R, G, B]), so the
//! network trains on exactly what it will see when serving.
//!
//! That is the reference recipe (`--augment reference`), kept for parity runs;
//! [`Recipe::Full`] (the default) draws [`FullAug`]s instead, for Jacquard-style
//! frames too (see [`super::augment_full`]).
//!
//! Rotations are exact pixel permutations with symmetric ('reflect about the
//! edge') borders, as skimage's `rotate(mode='symmetric')` at multiples of 90°
//! up to its floating-point rounding. Rectangle coordinates are truncated after
//! each transform as the reference's `astype(int)` does.

use std::fmt;
use std::str::FromStr;

use super::augment_full::{jitter, place_view, warp, FullAug};
use super::targets::{draw_targets, TargetStyle, Targets};
use crate::data::GraspRect;
use crate::error::{Error, Result};
use crate::image_io::{Frame, RgbImage};
use crate::map::Map2;
use crate::model::{Modality, ModelSpec};
use crate::preprocess::{preprocess, InputGeometry};

/// How a dataset's frames become network inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pipeline {
    /// Crop around the grasps (with rotation/zoom augmentation when training).
    Cornell,
    /// Resize the whole frame.
    Jacquard,
}

/// Which augmentation a run trains with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Recipe {
    /// None: Cornell frames cropped around their grasps, Jacquard resized.
    None,
    /// The reference implementations' (quarter turns, zoom, crop on the grasps).
    Reference,
    /// Any-angle rotation, scale, flip, crop anywhere that keeps the grasps,
    /// depth and colour jitter, on every dataset.
    Full,
}

impl Recipe {
    pub fn name(self) -> &'static str {
        match self {
            Recipe::None => "none",
            Recipe::Reference => "reference",
            Recipe::Full => "full",
        }
    }
}

impl fmt::Display for Recipe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Recipe {
    type Err = Error;
    fn from_str(s: &str) -> Result<Recipe> {
        match s {
            "none" => Ok(Recipe::None),
            "reference" => Ok(Recipe::Reference),
            "full" => Ok(Recipe::Full),
            other => Err(Error::invalid(format!(
                "unknown augmentation '{other}' (none, reference, full)"
            ))),
        }
    }
}

/// One sample's augmentation draw, of either recipe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Draw {
    Reference(Aug),
    Full(FullAug),
}

impl From<Aug> for Draw {
    fn from(a: Aug) -> Draw {
        Draw::Reference(a)
    }
}

impl Recipe {
    /// One sample's draw from the run's random stream. The reference recipe and
    /// none always take the same two numbers, so their stream does not depend
    /// on the datasets (and runs made before the full recipe replay the same).
    ///
    /// `deploy_views` (full recipe only) is the share of draws that are the
    /// deployment view ([`FullAug::draw_deploy`]); at 0 no extra number is
    /// taken, so runs without it replay as before.
    pub fn draw(
        self,
        pipeline: Pipeline,
        rng: &mut crate::rng::Rng,
        size: usize,
        deploy_views: f64,
    ) -> Draw {
        if self == Recipe::Full {
            if deploy_views > 0.0 && rng.uniform() < deploy_views {
                return Draw::Full(FullAug::draw_deploy(rng, size));
            }
            return Draw::Full(FullAug::draw(rng, size));
        }
        let (q, z) = (rng.below(4) as u8, rng.uniform_in(0.5, 1.0) as f32);
        Draw::Reference(
            if self == Recipe::Reference && pipeline == Pipeline::Cornell {
                Aug {
                    quarter_turns: q,
                    zoom: z,
                }
            } else {
                Aug::NONE
            },
        )
    }
}

/// One draw of the reference recipe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aug {
    /// Counter-clockwise quarter turns (as seen in the image), 0..4.
    pub quarter_turns: u8,
    /// Zoom factor in (0, 1]; 1 is none.
    pub zoom: f32,
}

impl Aug {
    pub const NONE: Aug = Aug {
        quarter_turns: 0,
        zoom: 1.0,
    };
}

/// A network-ready sample.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// `channels * size * size`, planar.
    pub input: Vec<f32>,
    pub targets: Targets,
    /// Ground-truth rectangles in network pixels (full length, for the metric).
    pub rects: Vec<GraspRect>,
    /// What the network input was made from (raw units), for teachers, which
    /// resize it to their own input size.
    pub view: Frame,
}

pub fn prepare(
    frame: &Frame,
    rects: &[GraspRect],
    pipeline: Pipeline,
    spec: &ModelSpec,
    draw: impl Into<Draw>,
    style: TargetStyle,
) -> Result<Prepared> {
    let size = spec.input_size;
    let rects: Vec<GraspRect> = rects
        .iter()
        .filter(|r| r.corners.iter().flatten().all(|v| v.is_finite()))
        .copied()
        .collect();
    let aug = match draw.into() {
        Draw::Reference(a) => a,
        Draw::Full(f) => return prepare_full(frame, &rects, pipeline, spec, &f, style),
    };
    let (view, geometry, rects) = match pipeline {
        Pipeline::Cornell => {
            let (view, rects) = cornell_view(frame, &rects, size, aug)?;
            (view, InputGeometry::CenterCrop, rects)
        }
        Pipeline::Jacquard => (
            frame.clone(),
            InputGeometry::Resize,
            resized_rects(frame, &rects, size),
        ),
    };
    let pre = preprocess(&view, spec.modality, size, &geometry)?;
    Ok(Prepared {
        input: pre.data,
        targets: draw_targets(&rects, size, spec.width_scale, style),
        rects,
        view,
    })
}

/// The full recipe: Jacquard-style frames are first resized whole to the
/// network size (as deployment does, anti-aliased), so both pipelines warp at
/// a base scale of one network pixel per frame pixel.
fn prepare_full(
    frame: &Frame,
    rects: &[GraspRect],
    pipeline: Pipeline,
    spec: &ModelSpec,
    aug: &FullAug,
    style: TargetStyle,
) -> Result<Prepared> {
    let size = spec.input_size;
    let (base, rects) = match pipeline {
        Pipeline::Cornell => (frame.clone(), rects.to_vec()),
        Pipeline::Jacquard => (resize_raw(frame, size)?, resized_rects(frame, rects, size)),
    };
    let t = place_view(aug, 1.0, base.size(), &rects, size);
    let mut view = warp(&base, &t, size)?;
    jitter(&mut view, aug);
    let rects: Vec<GraspRect> = rects.iter().map(|r| t.rect(r)).collect();
    let pre = preprocess(&view, spec.modality, size, &InputGeometry::CenterCrop)?;
    Ok(Prepared {
        input: pre.data,
        targets: draw_targets(&rects, size, spec.width_scale, style),
        rects,
        view,
    })
}

/// `rects` of `frame` in the pixels of the frame resized whole to `size` x `size`.
fn resized_rects(frame: &Frame, rects: &[GraspRect], size: usize) -> Vec<GraspRect> {
    let (w, h) = frame.size();
    let (sx, sy) = (size as f32 / w as f32, size as f32 / h as f32);
    rects
        .iter()
        .map(|r| map(r, |x, y| (x * sx, y * sy)))
        .collect()
}

/// The whole frame resized to `size` x `size` in raw units (metres, u8), with
/// the deployment resize; whichever of depth and colour the frame has.
fn resize_raw(frame: &Frame, size: usize) -> Result<Frame> {
    let modality = match (&frame.rgb, &frame.depth) {
        (Some(_), Some(_)) => Modality::Rgbd,
        (None, Some(_)) => Modality::Depth,
        _ => Modality::Rgb,
    };
    let pre = preprocess(frame, modality, size, &InputGeometry::Resize)?;
    Frame::new(pre.rgb_crop, pre.depth_crop)
}

/// The Cornell reference view: rotated, cropped and zoomed frame of `size` x
/// `size` (raw units: metres, u8 colour) and the rectangles in its pixels.
pub fn cornell_view(
    frame: &Frame,
    rects: &[GraspRect],
    size: usize,
    aug: Aug,
) -> Result<(Frame, Vec<GraspRect>)> {
    let (w, h) = frame.size();
    if w < size || h < size {
        return Err(Error::invalid(format!(
            "a Cornell-style frame must be at least the network size {size}x{size}, got {w}x{h}"
        )));
    }
    if !(aug.zoom > 0.0 && aug.zoom <= 1.0) {
        return Err(Error::invalid(format!("zoom {} not in (0, 1]", aug.zoom)));
    }
    // The reference centre: mean of every corner, truncated; the frame centre
    // when there are no rectangles.
    let pts: Vec<[f32; 2]> = rects.iter().flat_map(|r| r.corners).collect();
    let (cx, cy) = if pts.is_empty() {
        ((w / 2) as i64, (h / 2) as i64)
    } else {
        let n = pts.len() as f32;
        let mx = pts.iter().map(|p| p[0]).sum::<f32>() / n;
        let my = pts.iter().map(|p| p[1]).sum::<f32>() / n;
        (mx.trunc() as i64, my.trunc() as i64)
    };
    let half = (size / 2) as i64;
    let left = (cx - half).min((w - size) as i64).max(0) as usize;
    let top = (cy - half).min((h - size) as i64).max(0) as usize;
    let k = aug.quarter_turns % 4;

    // Output pixel (xo, yo) reads input (xi, yi) = R(k*90°)(o - c) + c.
    let src = |xo: i64, yo: i64| -> (usize, usize) {
        let (dx, dy) = (xo - cx, yo - cy);
        let (xi, yi) = match k {
            0 => (xo, yo),
            1 => (cx - dy, cy + dx),
            2 => (cx - dx, cy - dy),
            _ => (cx + dy, cy - dx),
        };
        (reflect(xi, w), reflect(yi, h))
    };
    // Rotating, then cropping, is reading the crop's pixels through `src`.
    let crop_src = |x: usize, y: usize| src((left + x) as i64, (top + y) as i64);
    let depth = frame.depth.as_ref().map(|d| {
        let data = (0..size * size)
            .map(|i| {
                let (xi, yi) = crop_src(i % size, i / size);
                d.data[yi * d.width + xi]
            })
            .collect();
        zoom_depth(&Map2::new(size, size, data), aug.zoom)
    });
    let rgb = match &frame.rgb {
        Some(c) => {
            let mut data = Vec::with_capacity(size * size * 3);
            for i in 0..size * size {
                let (xi, yi) = crop_src(i % size, i / size);
                data.extend_from_slice(&c.pixel(yi, xi));
            }
            Some(zoom_rgb(&RgbImage::new(size, size, data)?, aug.zoom)?)
        }
        None => None,
    };
    let view = Frame::new(rgb, depth)?;

    // Reference rectangle rotation (points as (row, col)), offset and zoom, with
    // the exact cos/sin of quarter turns (so the truncation cannot drop a pixel
    // that the image permutation keeps).
    let (cxf, cyf) = (cx as f32, cy as f32);
    let (cos, sin) = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][k as usize];
    let zc = (size / 2) as f32;
    let out = rects
        .iter()
        .map(|r| {
            map(r, |x, y| {
                let (dr, dc) = (y - cyf, x - cxf);
                let row = (cos * dr - sin * dc + cyf).trunc() - top as f32;
                let col = (sin * dr + cos * dc + cxf).trunc() - left as f32;
                (
                    ((col - zc) / aug.zoom + zc).trunc(),
                    ((row - zc) / aug.zoom + zc).trunc(),
                )
            })
        })
        .collect();
    Ok((view, out))
}

/// Map every corner through `f`.
fn map(r: &GraspRect, f: impl Fn(f32, f32) -> (f32, f32)) -> GraspRect {
    GraspRect::new(r.corners.map(|[x, y]| {
        let (nx, ny) = f(x, y);
        [nx, ny]
    }))
}

/// numpy 'symmetric' padding index: ... 1 0 | 0 1 ... n-1 | n-1 n-2 ...
fn reflect(i: i64, n: usize) -> usize {
    let n = n as i64;
    let m = i.rem_euclid(2 * n);
    (if m < n { m } else { 2 * n - 1 - m }) as usize
}

/// The reference `Image.zoom`: cut `int(n * (1 - f)) // 2` from each side and
/// resize back (bilinear, half-pixel centres, edge-clamped, as skimage's
/// order-1 resize with symmetric borders when enlarging).
fn zoom_axes(h: usize, w: usize, f: f32) -> (usize, usize, usize, usize) {
    let sr = ((h as f64 * (1.0 - f as f64)) as usize) / 2;
    let sc = ((w as f64 * (1.0 - f as f64)) as usize) / 2;
    (sr, h - 2 * sr, sc, w - 2 * sc)
}

/// (low index, high index, weight of high) of output `o` reading an inner
/// window `[start, start + n)` stretched to `out` samples.
fn tap(o: usize, start: usize, n: usize, out: usize) -> (usize, usize, f64) {
    let s = ((o as f64 + 0.5) * n as f64 / out as f64 - 0.5).clamp(0.0, (n - 1) as f64);
    let i0 = s.floor() as usize;
    let i1 = (i0 + 1).min(n - 1);
    (start + i0, start + i1, s - i0 as f64)
}

fn zoom_depth(d: &Map2, f: f32) -> Map2 {
    if f >= 1.0 {
        return d.clone();
    }
    let (h, w) = (d.height, d.width);
    let (sr, nr, sc, nc) = zoom_axes(h, w, f);
    let mut out = vec![0f32; h * w];
    for r in 0..h {
        let (r0, r1, fr) = tap(r, sr, nr, h);
        for c in 0..w {
            let (c0, c1, fc) = tap(c, sc, nc, w);
            let taps = [
                (r0, c0, (1.0 - fr) * (1.0 - fc)),
                (r0, c1, (1.0 - fr) * fc),
                (r1, c0, fr * (1.0 - fc)),
                (r1, c1, fr * fc),
            ];
            let mut acc = 0f64;
            let mut hole = false;
            for (rr, cc, wt) in taps {
                let v = d.data[rr * w + cc];
                if wt > 0.0 {
                    // Blending a hole (0 / NaN) into real depth would invent
                    // surfaces; keep it a hole for the inpainting.
                    hole |= !(v.is_finite() && v > 0.0);
                    acc += wt * v as f64;
                }
            }
            out[r * w + c] = if hole { 0.0 } else { acc as f32 };
        }
    }
    Map2::new(h, w, out)
}

fn zoom_rgb(img: &RgbImage, f: f32) -> Result<RgbImage> {
    if f >= 1.0 {
        return Ok(img.clone());
    }
    let (h, w) = (img.height, img.width);
    let (sr, nr, sc, nc) = zoom_axes(h, w, f);
    let mut out = vec![0u8; h * w * 3];
    for r in 0..h {
        let (r0, r1, fr) = tap(r, sr, nr, h);
        for c in 0..w {
            let (c0, c1, fc) = tap(c, sc, nc, w);
            for ch in 0..3 {
                let at = |rr: usize, cc: usize| img.data[(rr * w + cc) * 3 + ch] as f64;
                let v = (1.0 - fr) * ((1.0 - fc) * at(r0, c0) + fc * at(r0, c1))
                    + fr * ((1.0 - fc) * at(r1, c0) + fc * at(r1, c1));
                // skimage returns floats; the reference casts back with astype(uint8).
                out[(r * w + c) * 3 + ch] = v.clamp(0.0, 255.0) as u8;
            }
        }
    }
    RgbImage::new(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A depth frame of 1.0 m with one marked pixel (2.0 m) and one rectangle
    /// whose corner sits on that pixel.
    fn marked(w: usize, h: usize, mark: (usize, usize)) -> Frame {
        let mut d = Map2::filled(h, w, 1.0);
        d.set(mark.1, mark.0, 2.0);
        let mut rgb = vec![10u8; w * h * 3];
        rgb[(mark.1 * w + mark.0) * 3] = 200;
        Frame::new(Some(RgbImage::new(w, h, rgb).unwrap()), Some(d)).unwrap()
    }

    #[test]
    fn a_share_of_deployment_views_takes_one_number_more_and_only_when_asked() {
        let size = 32;
        // Share 0 replays the draws made before the option existed.
        let (mut a, mut b) = (Rng::new(3), Rng::new(3));
        for _ in 0..50 {
            let d = Recipe::Full.draw(Pipeline::Cornell, &mut a, size, 0.0);
            assert_eq!(d, Draw::Full(FullAug::draw(&mut b, size)));
        }
        let count = |share: f64| {
            let mut rng = Rng::new(9);
            (0..1000)
                .filter(|_| {
                    matches!(
                        Recipe::Full.draw(Pipeline::Jacquard, &mut rng, size, share),
                        Draw::Full(f) if f.frame_centred
                    )
                })
                .count()
        };
        assert_eq!(count(0.0), 0);
        assert_eq!(count(1.0), 1000);
        let half = count(0.5);
        assert!((430..570).contains(&half), "{half} of 1000");
        // The other recipes ignore it.
        let mut rng = Rng::new(1);
        let d = Recipe::Reference.draw(Pipeline::Cornell, &mut rng, size, 1.0);
        assert!(matches!(d, Draw::Reference(_)));
    }

    #[test]
    fn rotation_keeps_rectangles_on_the_marked_pixel() {
        let (w, h, size) = (48, 40, 32);
        let mark = (20usize, 14usize);
        let frame = marked(w, h, mark);
        // A rectangle with its first corner on the marked pixel.
        let r = GraspRect::new([[20.0, 14.0], [30.0, 14.0], [30.0, 20.0], [20.0, 20.0]]);
        for k in 0..4u8 {
            let aug = Aug {
                quarter_turns: k,
                zoom: 1.0,
            };
            let (view, rects) = cornell_view(&frame, &[r], size, aug).unwrap();
            let [x, y] = rects[0].corners[0];
            let d = view.depth.as_ref().unwrap();
            assert_eq!(d.get(y as usize, x as usize), 2.0, "quarter turns {k}");
            assert_eq!(
                view.rgb.as_ref().unwrap().pixel(y as usize, x as usize)[0],
                200
            );
            assert_eq!(d.data.iter().filter(|&&v| v == 2.0).count(), 1);
            // The grasp angle turns with the image (counter-clockwise).
            let want = (k as f32 * std::f32::consts::FRAC_PI_2 + std::f32::consts::FRAC_PI_2)
                .rem_euclid(std::f32::consts::PI)
                - std::f32::consts::FRAC_PI_2;
            let got = rects[0].angle();
            assert!(
                (got - want).abs() < 1e-5 || (got - want).abs() > std::f32::consts::PI - 1e-3,
                "k {k}: {got}"
            );
        }
    }

    #[test]
    fn zoom_keeps_rectangles_on_the_marked_pixel() {
        // A marked 3x3 block so the bilinear zoom keeps a full-strength centre.
        let (w, h, size) = (32, 32, 32);
        let mut d = Map2::filled(h, w, 1.0);
        for y in 19..=21 {
            for x in 21..=23 {
                d.set(y, x, 2.0);
            }
        }
        let frame = Frame::new(None, Some(d)).unwrap();
        // Rectangle centred on the frame centre so the crop is the whole frame,
        // first corner at the block centre (22, 20).
        let r = GraspRect::new([[22.0, 20.0], [10.0, 20.0], [10.0, 12.0], [22.0, 12.0]]);
        let aug = Aug {
            quarter_turns: 0,
            zoom: 0.5,
        };
        let (view, rects) = cornell_view(&frame, &[r], size, aug).unwrap();
        let [x, y] = rects[0].corners[0];
        // (22 - 16) / 0.5 + 16 = 28, (20 - 16) / 0.5 + 16 = 24.
        assert_eq!([x, y], [28.0, 24.0]);
        let v = view.depth.as_ref().unwrap().get(y as usize, x as usize);
        assert!(v > 1.9, "zoomed mark reads {v}");
    }

    #[test]
    fn symmetric_reflection() {
        let got: Vec<usize> = (-3..7).map(|i| reflect(i, 4)).collect();
        assert_eq!(got, vec![2, 1, 0, 0, 1, 2, 3, 3, 2, 1]);
    }
}
