//! The frame every load request carries: read from files, or a deterministic
//! synthetic tabletop so `graspd load` works with nothing on disk.

use std::io::Cursor;
use std::path::Path;

use image::{ImageBuffer, ImageFormat, Luma, Rgb};

use crate::error::{Error, Result};

/// Encoded RGB and depth images (sent as-is; the server sniffs the encoding).
#[derive(Clone, Debug)]
pub struct Frame {
    pub rgb: Vec<u8>,
    pub depth: Vec<u8>,
    pub width: u32,
    pub height: u32,
}

/// Largest synthetic frame: keeps a typo such as `--synthetic 64000x480` from
/// allocating gigabytes.
pub const MAX_SYNTHETIC_SIDE: u32 = 4096;

/// A table 0.70 m from the camera with a box (0.62 m) and a cylinder (0.66 m) on
/// it: depth PNG16 in millimetres (scale 0.001), RGB PNG with matching colours.
/// Pure function of the size, so runs are comparable.
pub fn synthetic(width: u32, height: u32) -> Result<Frame> {
    let side = 8..=MAX_SYNTHETIC_SIDE;
    if !side.contains(&width) || !side.contains(&height) {
        return Err(Error::invalid(format!(
            "synthetic frame {width}x{height} out of range 8..={MAX_SYNTHETIC_SIDE}"
        )));
    }
    let (w, h) = (width as f32, height as f32);
    let in_box = |x: f32, y: f32| (x - 0.35 * w).abs() < 0.08 * w && (y - 0.5 * h).abs() < 0.15 * h;
    let in_cyl = |x: f32, y: f32| {
        let r = 0.07 * w.min(h);
        (x - 0.68 * w).powi(2) + (y - 0.45 * h).powi(2) < r * r
    };
    let depth = ImageBuffer::<Luma<u16>, _>::from_fn(width, height, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        // The table tilts a little away from the camera towards the top rows.
        let table = 700.0 + 20.0 * (1.0 - yf / h);
        let v = if in_box(xf, yf) {
            620.0
        } else if in_cyl(xf, yf) {
            660.0
        } else {
            table
        };
        Luma([v as u16])
    });
    let rgb = ImageBuffer::<Rgb<u8>, _>::from_fn(width, height, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        if in_box(xf, yf) {
            Rgb([200, 60, 40])
        } else if in_cyl(xf, yf) {
            Rgb([40, 90, 200])
        } else {
            // Faint wood grain so the colour stream is not a flat constant.
            let g = 120 + ((x / 7 + y / 3) % 16) as u8;
            Rgb([g + 30, g, g - 40])
        }
    });
    Ok(Frame {
        rgb: encode(rgb)?,
        depth: encode(depth)?,
        width,
        height,
    })
}

fn encode<P, C>(img: ImageBuffer<P, C>) -> Result<Vec<u8>>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, ImageFormat::Png)
        .map_err(|e| Error::invalid(format!("cannot encode synthetic frame: {e}")))?;
    Ok(out.into_inner())
}

/// Reads both files; their size is left to the server (0 = take the file's).
pub fn from_files(rgb: &Path, depth: &Path) -> Result<Frame> {
    let read = |p: &Path| std::fs::read(p).map_err(|e| Error::io(p, e));
    Ok(Frame {
        rgb: read(rgb)?,
        depth: read(depth)?,
        width: 0,
        height: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_frame_is_deterministic_and_decodes() {
        let a = synthetic(64, 48).unwrap();
        let b = synthetic(64, 48).unwrap();
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.depth, b.depth);
        let d = image::load_from_memory(&a.depth).unwrap().into_luma16();
        assert_eq!(d.dimensions(), (64, 48));
        // Box centre is nearer than the table corner.
        assert_eq!(d.get_pixel(22, 24)[0], 620);
        assert!(d.get_pixel(0, 47)[0] >= 700);
        let c = image::load_from_memory(&a.rgb).unwrap().into_rgb8();
        assert_eq!(c.get_pixel(22, 24).0, [200, 60, 40]);
    }

    #[test]
    fn synthetic_sizes_are_bounded() {
        assert!(synthetic(0, 480).is_err());
        assert!(synthetic(100_000, 10).is_err());
        assert!(synthetic(8, 8).is_ok());
    }
}
