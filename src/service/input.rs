//! What a detect request carries, transport-neutral, and the decoding of its
//! images into a [`Frame`] (run on the blocking pool by the request path).

use bytes::Bytes;
use tokio::time::Instant;

use super::errors::ServiceError;
use super::request::ServiceLimits;
use crate::geometry::CameraProfile;
use crate::image_io::{
    decode_depth, decode_rgb, depth_dimensions, rgb_dimensions, DepthEncoding, Frame, RgbEncoding,
};
use crate::preprocess::InputGeometry;

/// How an image's bytes are encoded (the proto's `ImageEncoding`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ImageEncoding {
    /// Recognised by magic bytes (PNG, JPEG, TIFF).
    #[default]
    Auto,
    Png,
    Jpeg,
    /// 16-bit grey PNG depth, times the depth scale.
    Png16,
    TiffF32,
    RawU16 {
        width: usize,
        height: usize,
    },
    RawF32 {
        width: usize,
        height: usize,
    },
    RawRgb8 {
        width: usize,
        height: usize,
    },
}

impl ImageEncoding {
    fn rgb(self) -> Result<RgbEncoding, ServiceError> {
        Ok(match self {
            ImageEncoding::Auto => RgbEncoding::Auto,
            ImageEncoding::Png => RgbEncoding::Png,
            ImageEncoding::Jpeg => RgbEncoding::Jpeg,
            ImageEncoding::RawRgb8 { width, height } => RgbEncoding::Raw { width, height },
            other => {
                return Err(ServiceError::invalid(format!(
                    "{other:?} is not a colour encoding"
                )))
            }
        })
    }

    fn depth(self) -> Result<DepthEncoding, ServiceError> {
        Ok(match self {
            ImageEncoding::Auto => DepthEncoding::Auto,
            // A depth PNG can only be the 16-bit kind.
            ImageEncoding::Png | ImageEncoding::Png16 => DepthEncoding::Png16,
            ImageEncoding::TiffF32 => DepthEncoding::TiffF32,
            ImageEncoding::RawU16 { width, height } => DepthEncoding::RawU16 { width, height },
            ImageEncoding::RawF32 { width, height } => DepthEncoding::RawF32 { width, height },
            other => {
                return Err(ServiceError::invalid(format!(
                    "{other:?} is not a depth encoding"
                )))
            }
        })
    }

    pub(crate) fn raw_dims(self) -> Option<(usize, usize)> {
        match self {
            ImageEncoding::RawU16 { width, height }
            | ImageEncoding::RawF32 { width, height }
            | ImageEncoding::RawRgb8 { width, height } => Some((width, height)),
            _ => None,
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct ImageInput {
    /// Shared, not owned: a frame arrives as one buffer of the transport
    /// (the HTTP body's part, the gRPC message's field) and is read in place.
    pub bytes: Bytes,
    pub encoding: ImageEncoding,
    /// Width and height the client declared for an encoded (PNG, JPEG, TIFF)
    /// image, which must then be its decoded size; `None` takes the file's
    /// (raw buffers carry theirs in the encoding).
    pub declared_size: Option<(usize, usize)>,
}

impl ImageInput {
    /// An image whose size comes from its bytes (or its raw encoding).
    pub fn new(bytes: impl Into<Bytes>, encoding: ImageEncoding) -> Self {
        ImageInput {
            bytes: bytes.into(),
            encoding,
            declared_size: None,
        }
    }

    /// The transports' `width`/`height` fields: for raw encodings they are
    /// already in `encoding`; for encoded images 0 x 0 means "the file's size"
    /// and anything else is a size the decoded image must have.
    pub fn with_declared(
        bytes: impl Into<Bytes>,
        encoding: ImageEncoding,
        w: usize,
        h: usize,
    ) -> Self {
        let declared = encoding.raw_dims().is_none() && (w, h) != (0, 0);
        ImageInput {
            declared_size: declared.then_some((w, h)),
            ..ImageInput::new(bytes, encoding)
        }
    }
}

/// Refuses an encoded image whose decoded size is not the declared one: the
/// client meant another image, or another camera mode.
fn check_declared(
    what: &str,
    declared: Option<(usize, usize)>,
    got: (usize, usize),
) -> Result<(), ServiceError> {
    match declared {
        Some((w, h)) if (w, h) != got => Err(ServiceError::invalid(format!(
            "the {what} image was declared {w}x{h} but decodes to {}x{}; \
             set width and height to 0 to take the file's size",
            got.0, got.1
        ))),
        _ => Ok(()),
    }
}

/// Region of interest in original pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Debug, Default)]
pub struct DetectInput {
    /// Names a camera profile: its depth scale applies and poses are computed.
    pub camera_id: Option<String>,
    pub rgb: Option<ImageInput>,
    pub depth: Option<ImageInput>,
    /// Metres per depth unit; overrides the camera's.
    pub depth_scale: Option<f64>,
    /// 0 = the server default.
    pub top_k: u32,
    pub min_quality: Option<f32>,
    pub roi: Option<Roi>,
    /// A named view (`geometry`): overrides the camera's `roi` and the
    /// server's geometry; exclusive with `roi`.
    pub view: Option<RequestView>,
    pub request_id: Option<String>,
    /// Fairness key; the camera id when absent.
    pub client_id: Option<String>,
    /// The authenticated token's name, set by the transport: the rate-limit
    /// key when present (a client cannot pick another `client_id` to dodge it).
    pub principal: Option<String>,
    /// Capped by the server's maximum; the server default when absent.
    pub deadline: Option<Instant>,
    /// "grpc" or "http", for the request's log span; empty in-process.
    pub protocol: &'static str,
    /// Keep the post-processed maps in the outcome (OIP's QUALITY, ANGLE and
    /// WIDTH outputs); off, they are dropped after grasp detection.
    pub want_maps: bool,
    /// The caller's trace context (W3C `traceparent`): the request's span is
    /// its child. `None` when tracing is off or the caller sent none.
    pub trace_parent: Option<opentelemetry::Context>,
}

/// Width times height as declared by the encoding or read from the header by
/// the decoder that will decode it. A header that decoder cannot read is
/// refused here with its reason (decoding would fail on it the same way).
fn declared_pixels(img: &ImageInput, slot: Slot) -> Result<u64, ServiceError> {
    if let Some((w, h)) = img.encoding.raw_dims() {
        // Saturating: a declared size whose product overflows is over any limit.
        return Ok((w as u64).saturating_mul(h as u64));
    }
    let dims = match slot {
        Slot::Rgb => rgb_dimensions(&img.bytes, img.encoding.rgb()?)?,
        Slot::Depth => depth_dimensions(&img.bytes, img.encoding.depth()?)?,
    };
    Ok(dims.map_or(0, |(w, h)| (w as u64).saturating_mul(h as u64)))
}

/// Which field of the request an image came in.
#[derive(Clone, Copy, Debug)]
enum Slot {
    Rgb,
    Depth,
}

pub(crate) fn decode(
    rgb: Option<ImageInput>,
    depth: Option<ImageInput>,
    depth_scale: f32,
    camera: Option<&CameraProfile>,
) -> Result<Frame, ServiceError> {
    let rgb = rgb
        .map(|i| {
            let img = decode_rgb(&i.bytes, i.encoding.rgb()?)?;
            check_declared("RGB", i.declared_size, (img.width, img.height))?;
            Ok::<_, ServiceError>(img)
        })
        .transpose()?;
    let depth = depth
        .map(|i| {
            let map = decode_depth(&i.bytes, i.encoding.depth()?, depth_scale)?;
            check_declared("depth", i.declared_size, (map.width, map.height))?;
            Ok::<_, ServiceError>(map)
        })
        .transpose()?;
    let frame = Frame::new(rgb, depth)?;
    if let Some(c) = camera {
        let (w, h) = frame.size();
        if (w, h) != (c.width as usize, c.height as usize) {
            return Err(ServiceError::invalid(format!(
                "the frame is {w}x{h} but camera {:?} is calibrated for {}x{}",
                c.id, c.width, c.height
            )));
        }
    }
    Ok(frame)
}

/// The request's size limits on its images, checked before any decoding: the
/// bytes of both together, and each one's pixels as its header declares them
/// (an unreadable header is refused here, so nothing is decoded unchecked).
pub(crate) fn check_image_limits(
    lim: &ServiceLimits,
    rgb: Option<&ImageInput>,
    depth: Option<&ImageInput>,
) -> Result<(), ServiceError> {
    let bytes: u64 = [rgb, depth]
        .iter()
        .flatten()
        .map(|i| i.bytes.len() as u64)
        .sum();
    if bytes > lim.max_body_bytes {
        return Err(ServiceError::PayloadTooLarge(format!(
            "images total {bytes} bytes, the limit is {}",
            lim.max_body_bytes
        )));
    }
    for (what, slot, img) in [("rgb", Slot::Rgb, rgb), ("depth", Slot::Depth, depth)] {
        let Some(img) = img else { continue };
        if let Some((0, _) | (_, 0)) = img.encoding.raw_dims() {
            return Err(ServiceError::invalid(format!(
                "the {what} image: raw encodings need a non-zero width and height"
            )));
        }
        let px = declared_pixels(img, slot)?;
        if px > lim.max_image_pixels {
            return Err(ServiceError::invalid(format!(
                "the {what} image has {px} pixels, the limit is {}",
                lim.max_image_pixels
            )));
        }
    }
    Ok(())
}

/// What the request path does with a request's image bytes, without a model:
/// the limits, then decoding into a frame. The fuzz targets' way in.
pub fn decode_images(
    lim: &ServiceLimits,
    rgb: Option<ImageInput>,
    depth: Option<ImageInput>,
    depth_scale: f32,
) -> Result<Frame, ServiceError> {
    check_image_limits(lim, rgb.as_ref(), depth.as_ref())?;
    decode(rgb, depth, depth_scale, None)
}

/// The views a request can name (JSON / multipart `geometry`, gRPC
/// `Geometry`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RequestView {
    /// The centre crop of the network size.
    Crop,
    /// The whole frame resized to the network size.
    Resize,
    /// The whole frame at native scale, padded to what the network needs.
    Full,
}

impl std::str::FromStr for RequestView {
    type Err = ServiceError;
    fn from_str(s: &str) -> Result<RequestView, ServiceError> {
        match s {
            "crop" => Ok(RequestView::Crop),
            "resize" => Ok(RequestView::Resize),
            "full" => Ok(RequestView::Full),
            _ => Err(ServiceError::invalid(format!(
                "geometry {s:?}: expected \"crop\", \"resize\" or \"full\" \
                 (a rectangle goes in \"roi\")"
            ))),
        }
    }
}

impl RequestView {
    pub fn geometry(self, spec: &crate::model::ModelSpec) -> InputGeometry {
        match self {
            RequestView::Crop => InputGeometry::CenterCrop,
            RequestView::Resize => InputGeometry::Resize,
            RequestView::Full => InputGeometry::full_for(spec),
        }
    }
}

pub(crate) fn roi_geometry(r: Roi, (w, h): (usize, usize)) -> Result<InputGeometry, ServiceError> {
    let (x, y, rw, rh) = (
        r.x as usize,
        r.y as usize,
        r.width as usize,
        r.height as usize,
    );
    if rw == 0 || rh == 0 || x + rw > w || y + rh > h {
        return Err(ServiceError::invalid(format!(
            "roi {rw}x{rh} at ({x}, {y}) is empty or not inside the {w}x{h} frame"
        )));
    }
    Ok(InputGeometry::Roi {
        x,
        y,
        width: rw,
        height: rh,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The image_decode fuzz finding (docs/fuzzing.md): a JPEG whose marker
    /// after SOI is corrupt, so a generic format guess cannot read its size,
    /// while the JPEG decoder reads 2056 x 37190 and used to decode all of it.
    #[test]
    fn a_jpeg_over_the_pixel_limit_is_refused_before_decoding_even_if_a_generic_probe_cannot_read_it(
    ) {
        let file = include_bytes!("../../fuzz/corpus/image_decode/regress-jpeg-76mp-header-unread");
        let bytes = file[5..].to_vec();
        let lim = ServiceLimits::default();
        for encoding in [ImageEncoding::Jpeg, ImageEncoding::Auto] {
            let img = ImageInput::new(bytes.clone(), encoding);
            let e = check_image_limits(&lim, Some(&img), None)
                .unwrap_err()
                .to_string();
            let want = match encoding {
                ImageEncoding::Jpeg => "76462640 pixels, the limit is",
                // Not JPEG's magic (FF D8 FF), so Auto refuses it by name.
                _ => "unknown magic bytes",
            };
            assert!(e.contains(want), "{encoding:?}: {e}");
        }
        // Under a limit it fits, the same bytes pass the check and decode.
        let big = ServiceLimits {
            max_image_pixels: 80_000_000,
            ..lim
        };
        let img = ImageInput::new(bytes, ImageEncoding::Jpeg);
        assert!(check_image_limits(&big, Some(&img), None).is_ok());
    }

    #[test]
    fn an_unreadable_header_is_refused_by_the_limit_check_with_the_decoders_reason() {
        let lim = ServiceLimits::default();
        let png = ImageInput::new(b"\x89PNG\r\n\x1a\nnot chunks".to_vec(), ImageEncoding::Auto);
        let e = check_image_limits(&lim, None, Some(&png))
            .unwrap_err()
            .to_string();
        assert!(e.contains("16-bit PNG depth"), "{e}");
        let tiff = ImageInput::new(b"II*\0\xff\xff\xff\x7f".to_vec(), ImageEncoding::Auto);
        let e = check_image_limits(&lim, None, Some(&tiff))
            .unwrap_err()
            .to_string();
        assert!(e.contains("TIFF depth"), "{e}");
        // Raw buffers have no header; their given size is what is checked.
        let raw = ImageInput::new(
            vec![0; 8],
            ImageEncoding::RawU16 {
                width: 2,
                height: 2,
            },
        );
        assert!(check_image_limits(&lim, None, Some(&raw)).is_ok());
    }
}
