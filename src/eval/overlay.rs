//! Failure overlays: the network's view with the GT rectangles (green) and the
//! predictions (red, the top one drawn last so it stays visible).

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::data::GraspRect;
use crate::error::{Error, Result};
use crate::preprocess::Preprocessed;

pub const GT_COLOUR: [u8; 3] = [0, 220, 0];
pub const PRED_COLOUR: [u8; 3] = [230, 0, 0];

/// The network input as a picture: its colour crop, else its depth (near = bright).
pub fn base_image(pre: &Preprocessed) -> RgbImage {
    let (w, h) = (pre.valid_width, pre.valid_height);
    if let Some(rgb) = &pre.rgb_crop {
        if let Some(img) = RgbImage::from_raw(rgb.width as u32, rgb.height as u32, rgb.data.clone())
        {
            return img;
        }
    }
    // The depth plane's frame part (the tensor may be padded on the right).
    let plane = &pre.data[..(pre.height * pre.width).min(pre.data.len())];
    let at = |x: usize, y: usize| plane.get(y * pre.width + x).copied();
    let (lo, hi) = plane
        .iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    let span = if hi > lo { hi - lo } else { 1.0 };
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let v = at(x as usize, y as usize).unwrap_or(lo);
        let g = (255.0 * (1.0 - (v - lo) / span)).clamp(0.0, 255.0) as u8;
        Rgb([g, g, g])
    })
}

/// A line from `a` to `b` (pixel coordinates [x, y]), clipped to the image.
pub fn draw_line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], colour: [u8; 3]) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let steps = dx.abs().max(dy.abs()).ceil().clamp(1.0, 1e5) as usize;
    for k in 0..=steps {
        let t = k as f32 / steps as f32;
        let (x, y) = ((a[0] + t * dx).round(), (a[1] + t * dy).round());
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, Rgb(colour));
        }
    }
}

pub fn draw_rect(img: &mut RgbImage, r: &GraspRect, colour: [u8; 3]) {
    if r.corners.iter().flatten().any(|v| !v.is_finite()) {
        return;
    }
    for i in 0..4 {
        draw_line(img, r.corners[i], r.corners[(i + 1) % 4], colour);
    }
}

pub fn render(pre: &Preprocessed, gt: &[GraspRect], preds: &[GraspRect]) -> RgbImage {
    let mut img = base_image(pre);
    for r in gt {
        draw_rect(&mut img, r, GT_COLOUR);
    }
    for r in preds.iter().rev() {
        draw_rect(&mut img, r, PRED_COLOUR);
    }
    img
}

pub fn save(img: &RgbImage, path: &Path) -> Result<()> {
    img.save(path).map_err(|e| match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        other => Error::invalid(format!("{}: {other}", path.display())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_and_rectangles_are_drawn_and_clipped() {
        let mut img = RgbImage::new(20, 20);
        let r = GraspRect::new([[2.0, 2.0], [12.0, 2.0], [12.0, 8.0], [2.0, 8.0]]);
        draw_rect(&mut img, &r, GT_COLOUR);
        assert_eq!(img.get_pixel(7, 2).0, GT_COLOUR);
        assert_eq!(img.get_pixel(12, 5).0, GT_COLOUR);
        assert_eq!(img.get_pixel(7, 5).0, [0, 0, 0], "the inside stays");
        draw_line(&mut img, [-5.0, 10.0], [30.0, 10.0], PRED_COLOUR);
        assert_eq!(img.get_pixel(0, 10).0, PRED_COLOUR);
        assert_eq!(img.get_pixel(19, 10).0, PRED_COLOUR);
    }
}
