//! Grasps drawn over a frame, for `POST /v1/detect` with `Accept: image/png`.
//!
//! Pure functions: an image and rectangles in, a new image out. Each rectangle's
//! two opening edges (parallel to the closing axis, `opening_px` long) are drawn
//! in [`OPENING`]; its two jaw edges (where the fingers sit, `jaw_px` long) in a
//! colour that runs from red (quality 0) to green (quality 1), so the best grasps
//! stand out; its 1-based rank is written at its centre in [`LABEL`]. Grasps a
//! camera limit filtered out are drawn dashed in [`FILTERED`] and unlabelled.

pub mod heatmap;

use image::{Rgb, RgbImage};
use imageproc::drawing::BresenhamLineIter;

use crate::error::{Error, Result};
use crate::image_io::Frame;
use crate::pipeline::Detection;

/// Opening edges of accepted grasps.
pub const OPENING: Rgb<u8> = Rgb([0, 128, 255]);
/// Every edge of a filtered grasp.
pub const FILTERED: Rgb<u8> = Rgb([128, 128, 128]);
/// Rank numbers.
pub const LABEL: Rgb<u8> = Rgb([255, 255, 255]);
/// Dash and gap length, in pixels along the major axis, of filtered edges.
const DASH: i64 = 4;

/// One rectangle to draw, in the image's pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct DrawnGrasp {
    /// In the order of `PixelGrasp::corners`: 0-1 and 2-3 are the opening
    /// edges, 1-2 and 3-0 the jaw edges.
    pub corners: [[f32; 2]; 4],
    pub quality: f32,
    pub filtered: bool,
}

impl From<&Detection> for DrawnGrasp {
    fn from(d: &Detection) -> Self {
        DrawnGrasp {
            corners: d.image.corners(),
            quality: d.image.quality,
            filtered: d.pose.as_ref().is_some_and(|p| p.filtered_reason.is_some()),
        }
    }
}

/// Jaw-edge colour for a quality: red at 0, yellow at 0.5, green at 1.
pub fn quality_colour(q: f32) -> Rgb<u8> {
    let q = if q.is_finite() {
        q.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let r = (2.0 * (1.0 - q)).min(1.0);
    let g = (2.0 * q).min(1.0);
    Rgb([(r * 255.0).round() as u8, (g * 255.0).round() as u8, 0])
}

/// `grasps` (best first; rank = index + 1) drawn over a copy of `rgb`.
/// Filtered grasps are drawn first so accepted ones are never hidden under them.
pub fn draw_grasps(rgb: &RgbImage, grasps: &[DrawnGrasp]) -> RgbImage {
    let mut img = rgb.clone();
    let order = grasps
        .iter()
        .enumerate()
        .filter(|(_, g)| g.filtered)
        .chain(grasps.iter().enumerate().filter(|(_, g)| !g.filtered));
    for (i, g) in order {
        let c = g.corners.map(|[x, y]| (x.round() as i64, y.round() as i64));
        if g.filtered {
            for k in 0..4 {
                line(&mut img, c[k], c[(k + 1) % 4], FILTERED, true);
            }
            continue;
        }
        let jaw = quality_colour(g.quality);
        line(&mut img, c[0], c[1], OPENING, false);
        line(&mut img, c[2], c[3], OPENING, false);
        // Jaws last, so the corners they share with the opening edges show the quality.
        line(&mut img, c[1], c[2], jaw, false);
        line(&mut img, c[3], c[0], jaw, false);
        let cx = g.corners.iter().map(|p| p[0]).sum::<f32>() / 4.0;
        let cy = g.corners.iter().map(|p| p[1]).sum::<f32>() / 4.0;
        label(&mut img, cx.round() as i64, cy.round() as i64, i + 1);
    }
    img
}

/// The picture a frame's grasps are drawn on: its colour image, or else its
/// depth stretched to grey between the nearest and farthest valid sample
/// (near = bright), holes black.
pub fn frame_background(frame: &Frame) -> Result<RgbImage> {
    if let Some(c) = &frame.rgb {
        return RgbImage::from_raw(c.width as u32, c.height as u32, c.data.clone())
            .ok_or_else(|| Error::invalid("RGB buffer does not match its size"));
    }
    let d = frame
        .depth
        .as_ref()
        .ok_or_else(|| Error::invalid("a frame needs an RGB or a depth image"))?;
    let valid = |v: f32| v.is_finite() && v > 0.0;
    let (lo, hi) = d
        .data
        .iter()
        .copied()
        .filter(|&v| valid(v))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let span = if hi > lo { hi - lo } else { 1.0 };
    let grey = d.data.iter().map(|&v| {
        if valid(v) {
            (255.0 * (1.0 - (v - lo) / span)).round().clamp(0.0, 255.0) as u8
        } else {
            0
        }
    });
    let data: Vec<u8> = grey.flat_map(|g| [g, g, g]).collect();
    RgbImage::from_raw(d.width as u32, d.height as u32, data)
        .ok_or_else(|| Error::invalid("depth map does not match its size"))
}

/// PNG bytes of `img`.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| Error::invalid(format!("encoding PNG: {e}")))?;
    Ok(out.into_inner())
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && x < img.width() as i64 && y < img.height() as i64 {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// The pixels from `a` to `b`, both ends included (imageproc's Bresenham
/// walk); points off the image are skipped, so rectangles that leave the
/// frame are drawn as far as they can be. Dashes are counted along the major
/// axis from the end with the smaller coordinate on it.
fn line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: Rgb<u8>, dashed: bool) {
    // Corners of absurd grasps can be far off; don't walk millions of pixels.
    let lim = 4 * (img.width() as i64 + img.height() as i64);
    if [a.0, a.1, b.0, b.1].iter().any(|v| v.abs() > lim) {
        return;
    }
    let walk = BresenhamLineIter::new((a.0 as f32, a.1 as f32), (b.0 as f32, b.1 as f32));
    for (step, (x, y)) in walk.enumerate() {
        if !dashed || (step as i64 / DASH) % 2 == 0 {
            put(img, x as i64, y as i64, c);
        }
    }
}

/// Rank labels keep their own 3x5 digits: imageproc's text drawing needs a
/// font file, and ranks are only ever digits.
/// 3x5 digit glyphs, one row per `u8` (bit 2 = left column).
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

/// `n` in 3x5 digits at scale 2, centred on (`cx`, `cy`).
fn label(img: &mut RgbImage, cx: i64, cy: i64, n: usize) {
    const S: i64 = 2;
    let text = n.to_string();
    let width = text.len() as i64 * 4 * S - S;
    let (x0, y0) = (cx - width / 2, cy - 5 * S / 2);
    for (k, ch) in text.bytes().enumerate() {
        let glyph = DIGITS[(ch - b'0') as usize];
        let gx = x0 + k as i64 * 4 * S;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for (u, v) in (0..S).flat_map(|u| (0..S).map(move |v| (u, v))) {
                        put(img, gx + col * S + u, y0 + row as i64 * S + v, LABEL);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
