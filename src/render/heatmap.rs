//! The post-processed maps (quality, angle, opening) as a client can show or
//! read them: heat-map PNGs for people (the web viewer lays them over the
//! frame's crop) or raw little-endian f32 planes for programs. Both are base64
//! in the JSON answer and cut to the part of the network input that shows the
//! frame, so `crop` of the answer places them on the original image.
//!
//! Quality uses a fixed range [0, 1] and angle [-pi/2, pi/2] (a grasp angle is
//! defined modulo pi, so its colour wheel is cyclic); the opening map's range
//! is [0, its largest value], sent beside it so a legend can be drawn.

use std::f32::consts::FRAC_PI_2;
use std::str::FromStr;

use base64::Engine as _;
use image::{Rgb, RgbImage};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::map::Map2;
use crate::postprocess::PostMaps;

/// How the maps travel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapsFormat {
    /// 8-bit RGB heat maps (colour scales below), PNG.
    Png,
    /// Raw values, little-endian f32, row-major.
    F32,
}

impl MapsFormat {
    pub fn name(self) -> &'static str {
        match self {
            MapsFormat::Png => "png",
            MapsFormat::F32 => "f32",
        }
    }
}

impl FromStr for MapsFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<MapsFormat> {
        match s.trim().to_ascii_lowercase().as_str() {
            "png" => Ok(MapsFormat::Png),
            "f32" => Ok(MapsFormat::F32),
            other => Err(Error::invalid(format!(
                "unknown maps format {other:?}: use \"png\" (heat maps) or \"f32\" (raw values)"
            ))),
        }
    }
}

/// One map: the value range its colours (or its reader) should assume, and
/// its bytes as base64.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MapPlane {
    pub range: [f32; 2],
    pub data: String,
}

/// The `maps` object of a detect answer.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MapsOutput {
    pub format: &'static str,
    /// Network pixels; the answer's `image.crop` says where they lie in the frame.
    pub width: usize,
    pub height: usize,
    pub quality: MapPlane,
    /// Radians.
    pub angle: MapPlane,
    /// Gripper opening, network pixels.
    pub opening: MapPlane,
}

/// `maps` cut to the top-left `(width, height)` that shows the frame, encoded.
pub fn encode_maps(
    maps: &PostMaps,
    (width, height): (usize, usize),
    format: MapsFormat,
) -> Result<MapsOutput> {
    let cut = |m: &Map2| -> Result<Map2> {
        if width == 0 || height == 0 || width > m.width || height > m.height {
            return Err(Error::invalid(format!(
                "map view {width}x{height} outside a {}x{} map",
                m.width, m.height
            )));
        }
        Ok(m.clone().top_left(height, width))
    };
    let (q, a, w) = (cut(&maps.q)?, cut(&maps.angle)?, cut(&maps.width)?);
    let widest = w
        .data
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(1.0f32, f32::max);
    let plane = |m: &Map2, range: [f32; 2], colour: fn(f32) -> Rgb<u8>| -> Result<MapPlane> {
        let bytes = match format {
            MapsFormat::F32 => m.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            MapsFormat::Png => {
                let span = range[1] - range[0];
                let img = RgbImage::from_fn(m.width as u32, m.height as u32, |x, y| {
                    let v = m.get(y as usize, x as usize);
                    colour((v - range[0]) / span)
                });
                super::encode_png(&img)?
            }
        };
        Ok(MapPlane {
            range,
            data: base64::engine::general_purpose::STANDARD.encode(bytes),
        })
    };
    Ok(MapsOutput {
        format: format.name(),
        width,
        height,
        quality: plane(&q, [0.0, 1.0], sequential)?,
        angle: plane(&a, [-FRAC_PI_2, FRAC_PI_2], cyclic)?,
        opening: plane(&w, [0.0, widest], sequential)?,
    })
}

/// Stops of the sequential scale (matplotlib's viridis at 0, 1/4, .., 1):
/// perceptually even and readable by colour-blind viewers.
const SEQUENTIAL: [[f32; 3]; 5] = [
    [68.0, 1.0, 84.0],
    [59.0, 82.0, 139.0],
    [33.0, 145.0, 140.0],
    [94.0, 201.0, 98.0],
    [253.0, 231.0, 37.0],
];

/// Sequential colour of `t` in [0, 1] (clamped; NaN is the low end).
pub fn sequential(t: f32) -> Rgb<u8> {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (SEQUENTIAL.len() - 1) as f32;
    let i = (x.floor() as usize).min(SEQUENTIAL.len() - 2);
    let f = x - i as f32;
    let (a, b) = (SEQUENTIAL[i], SEQUENTIAL[i + 1]);
    Rgb(std::array::from_fn(|c| {
        (a[c] + (b[c] - a[c]) * f).round() as u8
    }))
}

/// Cyclic colour of `t` (wrapped into [0, 1)): a hue wheel at full
/// saturation, so -pi/2 and pi/2 (the same grasp axis) get the same colour.
pub fn cyclic(t: f32) -> Rgb<u8> {
    let t = if t.is_finite() {
        t.rem_euclid(1.0)
    } else {
        0.0
    };
    let h = t * 6.0;
    let f = h - h.floor();
    let (r, g, b) = match h.floor() as u32 % 6 {
        0 => (1.0, f, 0.0),
        1 => (1.0 - f, 1.0, 0.0),
        2 => (0.0, 1.0, f),
        3 => (0.0, 1.0 - f, 1.0),
        4 => (f, 0.0, 1.0),
        _ => (1.0, 0.0, 1.0 - f),
    };
    Rgb([r, g, b].map(|v: f32| (v * 255.0).round() as u8))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maps(h: usize, w: usize) -> PostMaps {
        let ramp = |scale: f32, off: f32| {
            Map2::new(
                h,
                w,
                (0..h * w)
                    .map(|i| off + scale * i as f32 / (h * w) as f32)
                    .collect(),
            )
        };
        PostMaps {
            q: ramp(1.0, 0.0),
            angle: ramp(std::f32::consts::PI, -FRAC_PI_2),
            width: ramp(40.0, 0.0),
        }
    }

    fn b64(s: &str) -> Vec<u8> {
        base64::engine::general_purpose::STANDARD.decode(s).unwrap()
    }

    #[test]
    fn f32_planes_are_the_values_cut_to_the_view() {
        let m = maps(6, 8);
        let out = encode_maps(&m, (5, 3), MapsFormat::F32).unwrap();
        assert_eq!((out.width, out.height, out.format), (5, 3, "f32"));
        let q: Vec<f32> = b64(&out.quality.data)
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(q.len(), 15);
        // Row 1, column 4 of the cut is row 1, column 4 of the 8-wide map.
        assert_eq!(q[5 + 4], m.q.get(1, 4));
        assert_eq!(out.angle.range, [-FRAC_PI_2, FRAC_PI_2]);
        // The largest opening inside the view (row 2, col 4), not the whole map's.
        let widest = m.width.get(2, 4);
        assert_eq!(out.opening.range, [0.0, widest]);
    }

    #[test]
    fn png_planes_decode_to_the_view_with_the_scale_colours() {
        let m = maps(4, 4);
        let out = encode_maps(&m, (4, 4), MapsFormat::Png).unwrap();
        let img = image::load_from_memory(&b64(&out.quality.data))
            .unwrap()
            .to_rgb8();
        assert_eq!(img.dimensions(), (4, 4));
        assert_eq!(*img.get_pixel(0, 0), sequential(0.0));
        assert_eq!(*img.get_pixel(3, 3), sequential(m.q.get(3, 3)));
        let angle = image::load_from_memory(&b64(&out.angle.data))
            .unwrap()
            .to_rgb8();
        assert_eq!(*angle.get_pixel(0, 0), cyclic(0.0));
    }

    #[test]
    fn a_view_outside_the_maps_is_refused() {
        let m = maps(4, 4);
        assert!(encode_maps(&m, (5, 4), MapsFormat::Png).is_err());
        assert!(encode_maps(&m, (0, 4), MapsFormat::F32).is_err());
    }

    #[test]
    fn colour_scales_hit_their_stops_and_wrap() {
        assert_eq!(sequential(0.0), Rgb([68, 1, 84]));
        assert_eq!(sequential(1.0), Rgb([253, 231, 37]));
        assert_eq!(sequential(f32::NAN), sequential(0.0));
        assert_eq!(sequential(7.0), sequential(1.0));
        assert_eq!(cyclic(0.0), Rgb([255, 0, 0]));
        assert_eq!(cyclic(1.0), cyclic(0.0));
        assert_eq!(cyclic(1.0 / 3.0), Rgb([0, 255, 0]));
        assert_eq!("PNG".parse::<MapsFormat>().unwrap(), MapsFormat::Png);
        assert!("jpeg".parse::<MapsFormat>().is_err());
    }
}
