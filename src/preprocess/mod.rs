//! Frame -> network input: geometry (crop / resize / ROI), hole inpainting, normalisation.
//!
//! Exact against the reference pipelines (see docs/preprocessing.md): the crop
//! offsets of the Cornell `CameraData`, skimage's anti-aliased bilinear resize for
//! Jacquard, and the *training* normalisation `clip(d - mean, -1, 1)` for depth and
//! `rgb/255 - mean` (one scalar mean) for colour, in numpy's float32 arithmetic.

pub(crate) mod inpaint;
mod normalise;
mod region;
mod resize;
pub mod transform;

pub use region::{full_frame_sides, InputGeometry};
pub use transform::PixelTransform;

use candle_core::{Device, Tensor};

use crate::error::{Error, Result};
use crate::image_io::{Frame, RgbImage};
use crate::map::Map2;
use crate::model::Modality;
use region::{Region, View};
use resize::{resize_channel, Channel, Storage};

/// One frame ready for the network.
#[derive(Clone, Debug, PartialEq)]
pub struct Preprocessed {
    /// `channels * height * width`, planar, channels [depth, R, G, B] / [depth] / [R, G, B].
    pub data: Vec<f32>,
    pub channels: usize,
    /// The tensor's sides: the network size, or for the full frame the frame
    /// padded to the network's multiple.
    pub height: usize,
    pub width: usize,
    /// The top-left part of the tensor that shows the frame (the rest is
    /// padding, cut off the maps before post-processing); equal to `height` x
    /// `width` except for the full frame.
    pub valid_height: usize,
    pub valid_width: usize,
    /// Network pixel -> original frame pixel.
    pub transform: PixelTransform,
    /// `valid_height * valid_width`, row-major: the network pixel was a depth
    /// hole (filled by inpainting). All false for RGB-only input.
    pub hole_mask: Vec<bool>,
    /// Depth in metres after crop/resize, before inpainting and normalisation
    /// (holes as in the file; for resized input holes read 0, see the docs).
    pub depth_crop: Option<Map2>,
    /// Colour after crop/resize.
    pub rgb_crop: Option<RgbImage>,
    /// The mean subtracted from depth (metres), if depth is used.
    pub depth_mean: Option<f32>,
    /// The scalar mean subtracted from rgb/255, if colour is used.
    pub rgb_mean: Option<f32>,
}

/// Cuts, resizes, inpaints and normalises `frame` into a `size` x `size` network
/// input (for [`InputGeometry::Full`], the whole frame padded to the multiple).
pub fn preprocess(
    frame: &Frame,
    modality: Modality,
    size: usize,
    geometry: &InputGeometry,
) -> Result<Preprocessed> {
    if modality.uses_depth() && frame.depth.is_none() {
        return Err(Error::invalid(format!(
            "the {} model needs a depth image",
            modality.name()
        )));
    }
    if modality.uses_rgb() && frame.rgb.is_none() {
        return Err(Error::invalid(format!(
            "the {} model needs an RGB image",
            modality.name()
        )));
    }
    frame.validate()?;
    let (w, h) = frame.size();
    let view = region::view(geometry, w, h, size)?;
    let plane = view.out_h * view.out_w;
    let mut data = vec![0.0f32; modality.channels() * plane];
    let mut out = Preprocessed {
        data: Vec::new(),
        channels: modality.channels(),
        height: view.pad_h,
        width: view.pad_w,
        valid_height: view.out_h,
        valid_width: view.out_w,
        transform: view.transform(),
        hole_mask: vec![false; plane],
        depth_crop: None,
        rgb_crop: None,
        depth_mean: None,
        rgb_mean: None,
    };
    let mut next = 0;
    if let (true, Some(depth)) = (modality.uses_depth(), &frame.depth) {
        let (crop, filled, mask) = depth_input(depth, view)?;
        out.depth_mean = Some(normalise::normalise_depth(&filled, &mut data[..plane]));
        out.depth_crop = Some(crop);
        out.hole_mask = mask;
        next = plane;
    }
    if let (true, Some(rgb)) = (modality.uses_rgb(), &frame.rgb) {
        let crop = rgb_input(rgb, view);
        out.rgb_mean = Some(normalise::normalise_rgb(
            &crop.data,
            &mut data[next..next + 3 * plane],
        ));
        out.rgb_crop = Some(crop);
    }
    out.data = pad_planes(data, out.channels, view);
    Ok(out)
}

/// Pads each `out_h` x `out_w` plane to `pad_h` x `pad_w` on the right and
/// bottom by repeating the last column and row: a constant border would be an
/// edge the network reads as an object boundary.
fn pad_planes(data: Vec<f32>, channels: usize, v: View) -> Vec<f32> {
    if (v.pad_h, v.pad_w) == (v.out_h, v.out_w) {
        return data;
    }
    let mut out = Vec::with_capacity(channels * v.pad_h * v.pad_w);
    for plane in data.chunks_exact(v.out_h * v.out_w) {
        for r in 0..v.pad_h {
            let row = &plane[r.min(v.out_h - 1) * v.out_w..][..v.out_w];
            out.extend_from_slice(row);
            out.extend(std::iter::repeat_n(row[v.out_w - 1], v.pad_w - v.out_w));
        }
    }
    out
}

/// Copies the region out of a row-major map.
fn crop_map(m: &Map2, r: Region) -> Map2 {
    let mut data = Vec::with_capacity(r.width * r.height);
    for y in r.y..r.y + r.height {
        data.extend_from_slice(&m.data[y * m.width + r.x..][..r.width]);
    }
    Map2::new(r.height, r.width, data)
}

/// (depth crop with holes, inpainted network-size depth, hole mask).
///
/// Holes are filled at the region's own resolution before any resize, so a resize
/// never blends a hole value (0 or NaN) into its valid neighbours.
fn depth_input(depth: &Map2, view: View) -> Result<(Map2, Vec<f32>, Vec<bool>)> {
    let reg = view.region;
    let (out_h, out_w) = (view.out_h, view.out_w);
    let mut region = crop_map(depth, reg);
    let hole: Vec<bool> = region.data.iter().map(|&d| inpaint::is_hole(d)).collect();
    let any_hole = hole.iter().any(|&x| x);
    // Only a crop reports the raw holes; a resize reports them as 0 (see the docs).
    let raw = (any_hole && !view.needs_resize()).then(|| region.clone());
    if !inpaint::inpaint(&mut region.data, &hole, reg.height, reg.width) {
        return Err(Error::invalid(
            "the depth image has no valid pixel in the network's view (all 0 or NaN)",
        ));
    }
    if !view.needs_resize() {
        return Ok((raw.unwrap_or_else(|| region.clone()), region.data, hole));
    }
    let (lo, hi) = min_max(region.data.iter().map(|&v| v as f64));
    let ch = Channel {
        data: &region.data,
        row_stride: reg.width,
        pixel_stride: 1,
        origin: 0,
        height: reg.height,
        width: reg.width,
    };
    let filled: Vec<f32> = resize_channel(ch, out_h, out_w, Storage::F32, (lo, hi))
        .into_iter()
        .map(|v| v as f32)
        .collect();
    let mask = resize_mask(&hole, view);
    let crop = filled
        .iter()
        .zip(&mask)
        .map(|(&v, &m)| if m { 0.0 } else { v })
        .collect();
    Ok((Map2::new(out_h, out_w, crop), filled, mask))
}

/// Nearest-neighbour resize of the hole mask, sampling where the resize samples.
fn resize_mask(hole: &[bool], view: View) -> Vec<bool> {
    let reg = view.region;
    let idx = |k: usize, n: usize, out: usize| {
        let c = (k as f64 + 0.5) * (n as f64 / out as f64) - 0.5;
        (c.round().max(0.0) as usize).min(n - 1)
    };
    let mut mask = Vec::with_capacity(view.out_h * view.out_w);
    for r in 0..view.out_h {
        let y = idx(r, reg.height, view.out_h);
        for c in 0..view.out_w {
            mask.push(hole[y * reg.width + idx(c, reg.width, view.out_w)]);
        }
    }
    mask
}

fn min_max(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

/// The colour region at network size; resized like skimage on uint8 then truncated.
fn rgb_input(rgb: &RgbImage, view: View) -> RgbImage {
    let reg = view.region;
    let (out_h, out_w) = (view.out_h, view.out_w);
    if !view.needs_resize() {
        let mut data = Vec::with_capacity(out_h * out_w * 3);
        for y in reg.y..reg.y + out_h {
            data.extend_from_slice(&rgb.data[(y * rgb.width + reg.x) * 3..][..out_w * 3]);
        }
        return RgbImage {
            width: out_w,
            height: out_h,
            data,
        };
    }
    // skimage clips to the min/max over every channel of the (region) input.
    let mut lo = u8::MAX;
    let mut hi = u8::MIN;
    for y in reg.y..reg.y + reg.height {
        for &v in &rgb.data[(y * rgb.width + reg.x) * 3..][..reg.width * 3] {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let mut data = vec![0u8; out_h * out_w * 3];
    for c in 0..3 {
        let ch = Channel {
            data: &rgb.data,
            row_stride: rgb.width * 3,
            pixel_stride: 3,
            origin: (reg.y * rgb.width + reg.x) * 3 + c,
            height: reg.height,
            width: reg.width,
        };
        let plane = resize_channel(ch, out_h, out_w, Storage::F64, (lo as f64, hi as f64));
        for (i, v) in plane.into_iter().enumerate() {
            // numpy's float64 -> uint8 astype truncates.
            data[i * 3 + c] = v as u8;
        }
    }
    RgbImage {
        width: out_w,
        height: out_h,
        data,
    }
}

/// Stacks preprocessed frames into an `[N, C, H, W]` f32 tensor.
pub fn to_batch_tensor(items: &[&Preprocessed], device: &Device) -> candle_core::Result<Tensor> {
    let Some(first) = items.first() else {
        candle_core::bail!("to_batch_tensor: empty batch");
    };
    let (c, h, w) = (first.channels, first.height, first.width);
    let mut data = Vec::with_capacity(items.len() * c * h * w);
    for p in items {
        if (p.channels, p.height, p.width) != (c, h, w) || p.data.len() != c * h * w {
            candle_core::bail!(
                "to_batch_tensor: frames differ ({}x{}x{} vs {c}x{h}x{w})",
                p.channels,
                p.height,
                p.width
            );
        }
        data.extend_from_slice(&p.data);
    }
    Tensor::from_vec(data, (items.len(), c, h, w), device)
}

#[cfg(test)]
mod tests;
