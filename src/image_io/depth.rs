//! Depth decoding to metres.

use std::io::Cursor;

use tiff::decoder::{Decoder, DecodingResult};

use super::{sniff, DepthEncoding, Magic};
use crate::error::{Error, Result};
use crate::map::Map2;

/// Decodes a depth buffer to metres. Integer encodings (16-bit PNG, raw u16, 16-bit
/// TIFF) are multiplied by `depth_scale` (metres per unit, e.g. 0.001 for RealSense
/// millimetres); float encodings are taken as metres and `depth_scale` is ignored.
pub fn decode_depth(bytes: &[u8], encoding: DepthEncoding, depth_scale: f32) -> Result<Map2> {
    match encoding {
        DepthEncoding::Png16 => decode_png16(bytes, depth_scale),
        DepthEncoding::TiffF32 => decode_tiff(bytes, depth_scale),
        DepthEncoding::RawU16 { width, height } => {
            let n = raw_len("raw u16 depth", bytes, width, height, 2)?;
            check_scale(depth_scale)?;
            let data = bytes
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]) as f32 * depth_scale)
                .collect::<Vec<_>>();
            debug_assert_eq!(data.len(), n);
            Ok(Map2::new(height, width, data))
        }
        DepthEncoding::RawF32 { width, height } => {
            raw_len("raw f32 depth", bytes, width, height, 4)?;
            let data = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            Ok(Map2::new(height, width, data))
        }
        DepthEncoding::Auto => match sniff(bytes) {
            Some(Magic::Png) => decode_png16(bytes, depth_scale),
            Some(Magic::Tiff) => decode_tiff(bytes, depth_scale),
            Some(Magic::Jpeg) => Err(Error::decode(
                "depth image",
                "JPEG cannot carry depth; send a 16-bit PNG, a float TIFF or a raw buffer",
            )),
            None => Err(Error::decode(
                "depth image",
                "neither PNG nor TIFF (unknown magic bytes); raw buffers need an explicit encoding with width and height",
            )),
        },
    }
}

/// Width and height of an encoded depth image as the decoder that
/// [`decode_depth`] would use reads them from the header, without decoding any
/// sample; `None` for raw buffers. See [`super::rgb_dimensions`] for why this
/// is the decoder's own parser.
pub fn depth_dimensions(bytes: &[u8], encoding: DepthEncoding) -> Result<Option<(usize, usize)>> {
    let png = |b| super::header_dimensions(b, image::ImageFormat::Png, "16-bit PNG depth");
    let tiff = |b: &[u8]| {
        let err = |e: tiff::TiffError| Error::decode("TIFF depth", e);
        let (w, h) = Decoder::new(Cursor::new(b))
            .map_err(err)?
            .dimensions()
            .map_err(err)?;
        Ok((w as usize, h as usize))
    };
    match encoding {
        DepthEncoding::RawU16 { .. } | DepthEncoding::RawF32 { .. } => Ok(None),
        DepthEncoding::Png16 => png(bytes).map(Some),
        DepthEncoding::TiffF32 => tiff(bytes).map(Some),
        // Auto's refusals (JPEG, unknown bytes) are decode_depth's to word.
        DepthEncoding::Auto => match sniff(bytes) {
            Some(Magic::Png) => png(bytes).map(Some),
            Some(Magic::Tiff) => tiff(bytes).map(Some),
            _ => Ok(None),
        },
    }
}

/// Integer depth is useless without a sensible scale; catch a zero/NaN scale early.
fn check_scale(depth_scale: f32) -> Result<()> {
    if depth_scale.is_finite() && depth_scale > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(format!(
            "depth scale must be a positive number, got {depth_scale}"
        )))
    }
}

fn raw_len(what: &str, bytes: &[u8], width: usize, height: usize, bpp: usize) -> Result<usize> {
    let n = width.checked_mul(height).filter(|&n| n > 0);
    match n.and_then(|n| n.checked_mul(bpp)) {
        Some(len) if len == bytes.len() => Ok(n.unwrap_or(0)),
        _ => Err(Error::decode(
            what,
            format!(
                "{} bytes given but {width}x{height} at {bpp} bytes per pixel needs {}",
                bytes.len(),
                width.saturating_mul(height).saturating_mul(bpp)
            ),
        )),
    }
}

fn decode_png16(bytes: &[u8], depth_scale: f32) -> Result<Map2> {
    const WHAT: &str = "16-bit PNG depth";
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| Error::decode(WHAT, e))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    match img {
        image::DynamicImage::ImageLuma16(buf) => {
            check_scale(depth_scale)?;
            let data = buf
                .into_raw()
                .into_iter()
                .map(|v| v as f32 * depth_scale)
                .collect();
            Ok(Map2::new(h, w, data))
        }
        image::DynamicImage::ImageLuma8(_) => Err(Error::decode(
            WHAT,
            "this PNG is 8-bit greyscale, which cannot hold metric depth (256 levels); \
             send a 16-bit greyscale PNG or a float TIFF",
        )),
        other => Err(Error::decode(
            WHAT,
            format!(
                "expected a single-channel 16-bit PNG, got colour type {:?}",
                other.color()
            ),
        )),
    }
}

fn decode_tiff(bytes: &[u8], depth_scale: f32) -> Result<Map2> {
    const WHAT: &str = "TIFF depth";
    let err = |e: tiff::TiffError| Error::decode(WHAT, e);
    let mut dec = Decoder::new(Cursor::new(bytes)).map_err(err)?;
    // A stack (frames of a recording, depth beside confidence) would otherwise
    // be served from its first page without a word.
    if dec.more_images() {
        return Err(Error::decode(
            WHAT,
            "this TIFF has more than one page (image directory); send one depth \
             image per frame as a single-page TIFF",
        ));
    }
    let (w, h) = dec.dimensions().map_err(err)?;
    let (w, h) = (w as usize, h as usize);
    match dec.colortype().map_err(err)? {
        tiff::ColorType::Gray(_) => {}
        other => {
            return Err(Error::decode(
                WHAT,
                format!("expected a single-channel TIFF, got {other:?}"),
            ))
        }
    }
    let data: Vec<f32> = match dec.read_image().map_err(err)? {
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::U16(v) => {
            check_scale(depth_scale)?;
            v.into_iter().map(|x| x as f32 * depth_scale).collect()
        }
        _ => {
            return Err(Error::decode(
                WHAT,
                "unsupported sample type; expected float32/float64 metres or 16-bit integers",
            ))
        }
    };
    if data.len() != w * h || w == 0 || h == 0 {
        return Err(Error::decode(
            WHAT,
            format!("{} samples for a {w}x{h} image", data.len()),
        ));
    }
    Ok(Map2::new(h, w, data))
}
