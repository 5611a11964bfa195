//! Image bytes as the request path sees them: the size limits, then decoding
//! (PNG, 16-bit PNG, JPEG, TIFF, raw). Byte 0 picks the RGB / depth slot and
//! the encoding; bytes 1-4 are a raw image's width and height.
#![no_main]
use graspd::service::{decode_images, ImageEncoding, ImageInput, ServiceLimits};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 5 {
        return;
    }
    let (w, h) = (
        u16::from_le_bytes([data[1], data[2]]) as usize,
        u16::from_le_bytes([data[3], data[4]]) as usize,
    );
    let bytes = data[5..].to_vec();
    let encoding = match data[0] % 8 {
        0 => ImageEncoding::Auto,
        1 => ImageEncoding::Png,
        2 => ImageEncoding::Jpeg,
        3 => ImageEncoding::Png16,
        4 => ImageEncoding::TiffF32,
        5 => ImageEncoding::RawU16 {
            width: w,
            height: h,
        },
        6 => ImageEncoding::RawF32 {
            width: w,
            height: h,
        },
        _ => ImageEncoding::RawRgb8 {
            width: w,
            height: h,
        },
    };
    let img = if data[0] & 0x80 != 0 {
        ImageInput::with_declared(bytes, encoding, w, h)
    } else {
        ImageInput::new(bytes, encoding)
    };
    let lim = ServiceLimits::default();
    let _ = if data[0] & 0x40 != 0 {
        decode_images(&lim, Some(img), None, 0.001)
    } else {
        decode_images(&lim, None, Some(img), 0.001)
    };
});
