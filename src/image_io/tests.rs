//! Decoding tests with fixtures encoded here (image / tiff encoders), plus one
//! tifffile-written TIFF (tools/make_tiff_fixture.py) for a layout the tiff crate
//! cannot encode.

use std::io::Cursor;

use image::{DynamicImage, ImageBuffer, ImageFormat};
use tiff::encoder::{colortype, Compression, DeflateLevel, TiffEncoder};

use super::*;
use crate::error::Error;

fn encode(img: DynamicImage, format: ImageFormat) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

fn png16(w: u32, h: u32, data: Vec<u16>) -> Vec<u8> {
    encode(
        DynamicImage::ImageLuma16(ImageBuffer::from_raw(w, h, data).unwrap()),
        ImageFormat::Png,
    )
}

fn tiff_f32(w: u32, h: u32, data: &[f32], compression: Compression) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    TiffEncoder::new(&mut out)
        .unwrap()
        .with_compression(compression)
        .write_image::<colortype::Gray32Float>(w, h, data)
        .unwrap();
    out.into_inner()
}

fn gradient_rgb(w: u32, h: u32) -> Vec<u8> {
    (0..w * h * 3).map(|i| ((i * 7) % 251) as u8).collect()
}

#[test]
fn png16_depth_is_scaled_to_metres() {
    let raw: Vec<u16> = vec![0, 1000, 1234, 65535, 500, 2];
    let bytes = png16(3, 2, raw.clone());
    for enc in [DepthEncoding::Auto, DepthEncoding::Png16] {
        let d = decode_depth(&bytes, enc, 0.001).unwrap();
        assert_eq!((d.width, d.height), (3, 2));
        let expect: Vec<f32> = raw.iter().map(|&v| v as f32 * 0.001).collect();
        assert_eq!(d.data, expect);
        assert_eq!(d.get(0, 0), 0.0, "holes stay 0");
    }
    assert!(decode_depth(&bytes, DepthEncoding::Png16, 0.0).is_err());
}

#[test]
fn eight_bit_png_is_not_depth() {
    let img = DynamicImage::ImageLuma8(ImageBuffer::from_raw(2, 2, vec![1, 2, 3, 4]).unwrap());
    let err = decode_depth(&encode(img, ImageFormat::Png), DepthEncoding::Auto, 0.001).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, Error::Decode { .. }));
    assert!(msg.contains("8-bit"), "{msg}");
}

#[test]
fn sixteen_bit_grey_png_is_refused_as_colour() {
    // A depth camera's PNG sent in the RGB field: refused, not greyed into colour.
    let depth_png = png16(3, 2, vec![0, 1000, 1234, 65535, 500, 2]);
    for enc in [RgbEncoding::Auto, RgbEncoding::Png] {
        let err = decode_rgb(&depth_png, enc).unwrap_err();
        assert!(matches!(err, Error::Decode { .. }));
        let msg = err.to_string();
        assert!(
            msg.contains("16-bit greyscale") && msg.contains("depth image"),
            "{msg}"
        );
    }
    let la16 = DynamicImage::ImageLumaA16(ImageBuffer::from_raw(1, 1, vec![9, 65535]).unwrap());
    assert!(decode_rgb(&encode(la16, ImageFormat::Png), RgbEncoding::Auto).is_err());
    // 16-bit colour is still colour.
    let rgb16 =
        DynamicImage::ImageRgb16(ImageBuffer::from_raw(1, 1, vec![0, 32896, 65535]).unwrap());
    let img = decode_rgb(&encode(rgb16, ImageFormat::Png), RgbEncoding::Auto).unwrap();
    assert_eq!(img.data, [0, 128, 255]);
}

#[test]
fn multi_page_tiff_is_refused() {
    let mut out = Cursor::new(Vec::new());
    let mut enc = TiffEncoder::new(&mut out).unwrap();
    enc.write_image::<colortype::Gray32Float>(2, 1, &[0.5, 0.6])
        .unwrap();
    enc.write_image::<colortype::Gray32Float>(2, 1, &[0.7, 0.8])
        .unwrap();
    let two_pages = out.into_inner();
    for e in [DepthEncoding::Auto, DepthEncoding::TiffF32] {
        let msg = decode_depth(&two_pages, e, 0.001).unwrap_err().to_string();
        assert!(msg.contains("more than one page"), "{msg}");
    }
    let one_page = tiff_f32(2, 1, &[0.5, 0.6], Compression::Uncompressed);
    assert_eq!(
        decode_depth(&one_page, DepthEncoding::Auto, 0.001)
            .unwrap()
            .data,
        [0.5, 0.6]
    );
}

#[test]
fn float_tiff_plain_lzw_deflate() {
    let (w, h) = (37u32, 23u32);
    let mut data: Vec<f32> = (0..w * h).map(|i| 0.4 + i as f32 * 1e-4).collect();
    data[5] = 0.0;
    data[17] = f32::NAN;
    for compression in [
        Compression::Uncompressed,
        Compression::Lzw,
        Compression::Deflate(DeflateLevel::Balanced),
    ] {
        let bytes = tiff_f32(w, h, &data, compression);
        let d = decode_depth(&bytes, DepthEncoding::Auto, 0.001).unwrap();
        assert_eq!((d.width, d.height), (w as usize, h as usize));
        assert!(d.data[17].is_nan());
        for (i, (a, b)) in d.data.iter().zip(&data).enumerate() {
            assert!(a == b || i == 17, "pixel {i}: {a} vs {b}");
        }
        // depth_scale does not apply to metric float data.
        let d2 = decode_depth(&bytes, DepthEncoding::TiffF32, 123.0).unwrap();
        assert_eq!(d2.data[0], data[0]);
    }
}

#[test]
fn tifffile_deflate_with_floating_point_predictor() {
    // tests/fixtures/depth_f32_deflate_fpredictor.tiff from tools/make_tiff_fixture.py:
    // d[r, c] = float32(0.5 + 0.01 r + 0.001 c), d[3, 4] = 0, d[5, 6] = NaN, 16x12.
    let bytes = include_bytes!("../../tests/fixtures/depth_f32_deflate_fpredictor.tiff");
    let d = decode_depth(bytes, DepthEncoding::Auto, 0.001).unwrap();
    assert_eq!((d.width, d.height), (16, 12));
    assert_eq!(d.get(3, 4), 0.0);
    assert!(d.get(5, 6).is_nan());
    assert_eq!(d.get(11, 15), (0.5f64 + 0.01 * 11.0 + 0.001 * 15.0) as f32);
    assert_eq!(d.get(0, 0), 0.5);
}

#[test]
fn raw_buffers_checked() {
    let u16s: Vec<u8> = [0u16, 1000, 2000, 3000, 4000, 5000]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let d = decode_depth(
        &u16s,
        DepthEncoding::RawU16 {
            width: 3,
            height: 2,
        },
        0.001,
    )
    .unwrap();
    assert_eq!(d.get(1, 2), 5000.0 * 0.001f32);
    assert_eq!(d.get(0, 1), 1000.0 * 0.001f32);
    let bad = decode_depth(
        &u16s,
        DepthEncoding::RawU16 {
            width: 4,
            height: 2,
        },
        0.001,
    );
    assert!(matches!(bad, Err(Error::Decode { .. })));
    assert!(decode_depth(
        &u16s[..11],
        DepthEncoding::RawU16 {
            width: 3,
            height: 2
        },
        0.001
    )
    .is_err());

    let f32s: Vec<u8> = [0.5f32, f32::NAN]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let d = decode_depth(
        &f32s,
        DepthEncoding::RawF32 {
            width: 2,
            height: 1,
        },
        1.0,
    )
    .unwrap();
    assert_eq!(d.data[0], 0.5);
    assert!(d.data[1].is_nan());
    assert!(decode_depth(
        &f32s,
        DepthEncoding::RawF32 {
            width: 1,
            height: 1
        },
        1.0
    )
    .is_err());
    assert!(decode_depth(
        &f32s,
        DepthEncoding::RawF32 {
            width: usize::MAX,
            height: 2
        },
        1.0
    )
    .is_err());
    assert!(decode_depth(
        &[],
        DepthEncoding::RawF32 {
            width: 0,
            height: 0
        },
        1.0
    )
    .is_err());

    let rgb = gradient_rgb(4, 3);
    let img = decode_rgb(
        &rgb,
        RgbEncoding::Raw {
            width: 4,
            height: 3,
        },
    )
    .unwrap();
    assert_eq!(img.data, rgb);
    assert!(decode_rgb(
        &rgb,
        RgbEncoding::Raw {
            width: 3,
            height: 3
        }
    )
    .is_err());
}

#[test]
fn corrupt_bytes_are_decode_errors() {
    let rgb_png = encode(
        DynamicImage::ImageRgb8(ImageBuffer::from_raw(8, 8, gradient_rgb(8, 8)).unwrap()),
        ImageFormat::Png,
    );
    let depth_png = png16(8, 8, vec![1000; 64]);
    let depth_tiff = tiff_f32(8, 8, &[1.0; 64], Compression::Lzw);
    let mut inputs: Vec<Vec<u8>> = vec![
        vec![],
        b"hello".to_vec(),
        vec![0xFF, 0xD8, 0xFF, 0x00, 0x01],
    ];
    for good in [&rgb_png, &depth_png, &depth_tiff] {
        inputs.push(good[..good.len() / 2].to_vec());
        let mut flipped = good.clone();
        for b in flipped.iter_mut().skip(16).step_by(5) {
            *b ^= 0x5A;
        }
        inputs.push(flipped);
    }
    for bytes in &inputs {
        let rgb = decode_rgb(bytes, RgbEncoding::Auto);
        assert!(matches!(rgb, Err(Error::Decode { .. })), "{rgb:?}");
        let depth = decode_depth(bytes, DepthEncoding::Auto, 0.001);
        assert!(matches!(depth, Err(Error::Decode { .. })), "{depth:?}");
    }
    assert!(decode_rgb(&depth_tiff, RgbEncoding::Auto).is_err());
    assert!(decode_rgb(&rgb_png, RgbEncoding::Jpeg).is_err());
    assert!(decode_depth(&rgb_png, DepthEncoding::Auto, 0.001).is_err());
}

#[test]
fn jpeg_and_colour_conversions() {
    let (w, h) = (16u32, 8u32);
    let flat: Vec<u8> = (0..w * h).flat_map(|_| [200u8, 40, 90]).collect();
    let jpg = encode(
        DynamicImage::ImageRgb8(ImageBuffer::from_raw(w, h, flat).unwrap()),
        ImageFormat::Jpeg,
    );
    for enc in [RgbEncoding::Auto, RgbEncoding::Jpeg] {
        let img = decode_rgb(&jpg, enc).unwrap();
        assert_eq!((img.width, img.height), (16, 8));
        // Lossy, but a flat colour survives within a few levels.
        for px in img.data.chunks_exact(3) {
            for (a, b) in px.iter().zip([200u8, 40, 90]) {
                assert!(a.abs_diff(b) <= 4, "{px:?}");
            }
        }
    }
    // RGBA drops alpha, grey is replicated.
    let rgba = DynamicImage::ImageRgba8(ImageBuffer::from_raw(1, 1, vec![10, 20, 30, 0]).unwrap());
    assert_eq!(
        decode_rgb(&encode(rgba, ImageFormat::Png), RgbEncoding::Png)
            .unwrap()
            .data,
        [10, 20, 30]
    );
    let grey = DynamicImage::ImageLuma8(ImageBuffer::from_raw(1, 1, vec![77]).unwrap());
    assert_eq!(
        decode_rgb(&encode(grey, ImageFormat::Png), RgbEncoding::Auto)
            .unwrap()
            .data,
        [77, 77, 77]
    );
}

#[test]
fn frame_sizes_must_match() {
    let rgb = RgbImage::new(4, 3, vec![0; 36]).unwrap();
    let depth = Map2::filled(3, 4, 1.0);
    assert!(Frame::new(Some(rgb.clone()), Some(depth)).is_ok());
    let err = Frame::new(Some(rgb.clone()), Some(Map2::filled(4, 3, 1.0))).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, Error::InvalidInput(_)));
    assert!(msg.contains("4x3") && msg.contains("3x4"), "{msg}");
    assert!(Frame::new(None, None).is_err());
    assert_eq!(Frame::new(Some(rgb), None).unwrap().size(), (4, 3));
    assert!(RgbImage::new(4, 3, vec![0; 35]).is_err());
    // Public fields can be filled by hand; the frame still checks them.
    let broken = RgbImage {
        width: 4,
        height: 3,
        data: vec![0; 10],
    };
    assert!(Frame::new(Some(broken), None).is_err());
    let broken = Map2 {
        height: 3,
        width: 4,
        data: vec![0.0; 5],
    };
    assert!(Frame::new(None, Some(broken)).is_err());
}

#[test]
fn files_are_read_and_missing_files_are_io_errors() {
    let dir = std::env::temp_dir().join(format!("graspd-image-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("d.png");
    std::fs::write(&path, png16(2, 1, vec![1500, 0])).unwrap();
    let d = read_depth_file(&path, 0.001).unwrap();
    assert_eq!(d.data, vec![1500.0 * 0.001f32, 0.0]);
    assert!(matches!(
        read_rgb_file(&dir.join("missing.png")),
        Err(Error::Io { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}
