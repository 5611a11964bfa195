//! Image and depth decoding (PNG, JPEG, 16-bit PNG, float TIFF, raw buffers).
//!
//! Colour images always come out as 8-bit RGB: grey, grey+alpha and RGBA files are
//! converted (alpha dropped, grey replicated), 16-bit colour PNGs are scaled to 8 bits.
//! Depth always comes out in metres as a [`Map2`]; holes (0 or NaN in the file) are
//! kept as they are, the preprocessing inpaints them.

mod depth;

use std::path::Path;

use crate::error::{Error, Result};
use crate::map::Map2;

pub use depth::{decode_depth, depth_dimensions};

/// An 8-bit RGB image, row-major, interleaved (`data[(row * width + col) * 3 + channel]`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Checks the buffer length, so a malformed image never reaches the pipeline.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<RgbImage> {
        let expected = width.checked_mul(height).and_then(|n| n.checked_mul(3));
        if expected != Some(data.len()) || width == 0 || height == 0 {
            return Err(Error::invalid(format!(
                "RGB buffer of {} bytes does not hold a {width}x{height} RGB8 image",
                data.len()
            )));
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }

    #[inline]
    pub fn pixel(&self, row: usize, col: usize) -> [u8; 3] {
        let i = (row * self.width + col) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// How a colour buffer is encoded. `Auto` looks at the magic bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RgbEncoding {
    #[default]
    Auto,
    Png,
    Jpeg,
    /// Interleaved RGB8, no header.
    Raw {
        width: usize,
        height: usize,
    },
}

/// How a depth buffer is encoded. `Auto` looks at the magic bytes (PNG or TIFF).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DepthEncoding {
    #[default]
    Auto,
    /// 16-bit grey PNG, value times the depth scale gives metres.
    Png16,
    /// Single-channel float TIFF in metres (uncompressed, LZW or deflate).
    TiffF32,
    /// Little-endian u16, times the depth scale.
    RawU16 { width: usize, height: usize },
    /// Little-endian f32 in metres.
    RawF32 { width: usize, height: usize },
}

/// Container formats recognised by their first bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Magic {
    Png,
    Jpeg,
    Tiff,
}

pub(crate) fn sniff(bytes: &[u8]) -> Option<Magic> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some(Magic::Png)
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(Magic::Jpeg)
    } else if bytes.starts_with(b"II*\0")
        || bytes.starts_with(b"MM\0*")
        || bytes.starts_with(b"II+\0")
        || bytes.starts_with(b"MM\0+")
    {
        Some(Magic::Tiff)
    } else {
        None
    }
}

/// The container format `decode_rgb` decodes `bytes` with; `None` for raw RGB.
fn rgb_format(bytes: &[u8], encoding: RgbEncoding) -> Result<Option<image::ImageFormat>> {
    Ok(Some(match encoding {
        RgbEncoding::Raw { .. } => return Ok(None),
        RgbEncoding::Png => image::ImageFormat::Png,
        RgbEncoding::Jpeg => image::ImageFormat::Jpeg,
        RgbEncoding::Auto => match sniff(bytes) {
            Some(Magic::Png) => image::ImageFormat::Png,
            Some(Magic::Jpeg) => image::ImageFormat::Jpeg,
            Some(Magic::Tiff) => {
                return Err(Error::decode(
                    "RGB image",
                    "TIFF colour images are not supported, send PNG or JPEG",
                ))
            }
            None => {
                return Err(Error::decode(
                    "RGB image",
                    "neither PNG nor JPEG (unknown magic bytes)",
                ))
            }
        },
    }))
}

/// Width and height of an encoded colour image as the decoder that
/// [`decode_rgb`] would use reads them from the header, without decoding any
/// pixel; `None` for raw buffers (their size is given, not read). The request
/// path checks its pixel limit with this, so it must be the same parser as the
/// decoder's: a generic format guess can fail on bytes the explicit decoder
/// accepts, which once let a 752-byte "JPEG" declaring 76 MP past the limit.
pub fn rgb_dimensions(bytes: &[u8], encoding: RgbEncoding) -> Result<Option<(usize, usize)>> {
    let Some(format) = rgb_format(bytes, encoding)? else {
        return Ok(None);
    };
    header_dimensions(bytes, format, &format!("{format:?} RGB image")).map(Some)
}

fn header_dimensions(
    bytes: &[u8],
    format: image::ImageFormat,
    what: &str,
) -> Result<(usize, usize)> {
    let (w, h) = image::ImageReader::with_format(std::io::Cursor::new(bytes), format)
        .into_dimensions()
        .map_err(|e| Error::decode(what, e))?;
    Ok((w as usize, h as usize))
}

/// Decodes a colour image to RGB8.
pub fn decode_rgb(bytes: &[u8], encoding: RgbEncoding) -> Result<RgbImage> {
    if let RgbEncoding::Raw { width, height } = encoding {
        return RgbImage::new(width, height, bytes.to_vec())
            .map_err(|e| Error::decode("raw RGB image", e));
    }
    let format = rgb_format(bytes, encoding)?.expect("raw handled above");
    let what = format!("{format:?} RGB image");
    let img =
        image::load_from_memory_with_format(bytes, format).map_err(|e| Error::decode(&what, e))?;
    if matches!(img.color(), image::ColorType::L16 | image::ColorType::La16) {
        // 16-bit grey is how depth cameras' PNGs come; converting it to colour
        // would feed the network a depth map as RGB.
        return Err(Error::decode(
            &what,
            "this PNG is 16-bit greyscale, which is a depth image: send it as the \
             depth image, and an 8-bit colour image as RGB",
        ));
    }
    let rgb = img.into_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    RgbImage::new(w, h, rgb.into_raw()).map_err(|e| Error::decode(&what, e))
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Reads and decodes a PNG or JPEG file (format from its content).
pub fn read_rgb_file(path: &Path) -> Result<RgbImage> {
    decode_rgb(&read_file(path)?, RgbEncoding::Auto)
}

/// Reads a 16-bit PNG (times `depth_scale`) or float TIFF (metres) depth file.
pub fn read_depth_file(path: &Path, depth_scale: f32) -> Result<Map2> {
    decode_depth(&read_file(path)?, DepthEncoding::Auto, depth_scale)
}

/// One camera frame: colour and/or depth of the same size.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub rgb: Option<RgbImage>,
    pub depth: Option<Map2>,
}

impl Frame {
    /// Refuses colour and depth of different sizes: silently resizing one of them would
    /// misalign the channels the network sees.
    pub fn new(rgb: Option<RgbImage>, depth: Option<Map2>) -> Result<Frame> {
        let frame = Frame { rgb, depth };
        frame.validate()?;
        Ok(frame)
    }

    /// The checks of [`Frame::new`], for frames built from the public fields.
    pub fn validate(&self) -> Result<()> {
        if self.rgb.is_none() && self.depth.is_none() {
            return Err(Error::invalid(
                "a frame needs an RGB image, a depth image or both",
            ));
        }
        if let (Some(c), Some(d)) = (&self.rgb, &self.depth) {
            if (c.width, c.height) != (d.width, d.height) {
                return Err(Error::invalid(format!(
                    "RGB image is {}x{} but depth image is {}x{} (width x height); they must match",
                    c.width, c.height, d.width, d.height
                )));
            }
        }
        if let Some(c) = &self.rgb {
            if c.width == 0 || c.height == 0 || c.data.len() != c.width * c.height * 3 {
                return Err(Error::invalid(
                    "RGB image is empty or its buffer length is wrong",
                ));
            }
        }
        if let Some(d) = &self.depth {
            if d.width == 0 || d.height == 0 || d.data.len() != d.width * d.height {
                return Err(Error::invalid(
                    "depth map is empty or its buffer length is wrong",
                ));
            }
        }
        Ok(())
    }

    /// (width, height) of the frame.
    pub fn size(&self) -> (usize, usize) {
        match (&self.rgb, &self.depth) {
            (Some(c), _) => (c.width, c.height),
            (None, Some(d)) => (d.width, d.height),
            (None, None) => (0, 0),
        }
    }
}

#[cfg(test)]
mod tests;
