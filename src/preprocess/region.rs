//! Which part of the frame the network sees, and how it maps back.

use serde::{Deserialize, Serialize};

use super::PixelTransform;
use crate::error::{Error, Result};

/// How the network-sized input is cut from the frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum InputGeometry {
    /// Centre crop of the network size (Cornell reference): rows `(H-s)/2..+s`,
    /// cols `(W-s)/2..+s`, integer division. The frame must be at least `s` x `s`.
    #[default]
    CenterCrop,
    /// The whole frame resized to `s` x `s` (Jacquard reference, skimage resize).
    Resize,
    /// A caller rectangle, resized to `s` x `s` the same way unless it already is.
    Roi {
        x: usize,
        y: usize,
        width: usize,
        height: usize,
    },
    /// A crop of the network size centred on a point (original pixels), shifted to lie
    /// inside the frame: left = `floor(center_x) - s/2`, top = `floor(center_y) - s/2`,
    /// then clamped, as the GG-CNN Cornell dataset code crops around the grasp centre.
    CropAt { center_x: f64, center_y: f64 },
    /// The whole frame at its native scale, padded on the right and bottom
    /// (edge values repeated) to a multiple of `multiple` (the network's
    /// [`crate::model::ModelSpec::input_multiple`]), so a fully convolutional
    /// network searches every pixel in one pass. The maps are cut back to the
    /// frame before post-processing.
    Full { multiple: usize },
}

impl InputGeometry {
    /// The full-frame geometry for a network of `spec`.
    pub fn full_for(spec: &crate::model::ModelSpec) -> InputGeometry {
        InputGeometry::Full {
            multiple: spec.input_multiple(),
        }
    }
}

/// A rectangle of the frame, and the size it is resampled to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Region {
    pub x: usize,
    pub y: usize,
    pub width: usize,
    pub height: usize,
}

/// The network's view of a frame: which rectangle, at what size, in a
/// tensor of what size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct View {
    pub region: Region,
    /// The region resampled to `out_h` x `out_w` (the network size, or the
    /// region's own size for the full frame).
    pub out_h: usize,
    pub out_w: usize,
    /// The tensor side: `out` padded to the network's multiple (equal to
    /// `out` except for the full frame).
    pub pad_h: usize,
    pub pad_w: usize,
}

impl View {
    fn square(region: Region, size: usize) -> View {
        View {
            region,
            out_h: size,
            out_w: size,
            pad_h: size,
            pad_w: size,
        }
    }

    pub fn needs_resize(&self) -> bool {
        self.region.width != self.out_w || self.region.height != self.out_h
    }

    /// Reference convention: `orig = offset + scale * net` with scale = region/size
    /// (e.g. 1024/224 and offset 0 for the Jacquard resize).
    pub fn transform(&self) -> PixelTransform {
        PixelTransform {
            offset_x: self.region.x as f64,
            offset_y: self.region.y as f64,
            scale_x: self.region.width as f64 / self.out_w as f64,
            scale_y: self.region.height as f64 / self.out_h as f64,
        }
    }
}

fn too_small(kind: &str, w: usize, h: usize, size: usize) -> Error {
    Error::invalid(format!(
        "{kind} needs a frame of at least {size}x{size} but the frame is {w}x{h}; \
         use the resize geometry or an ROI instead"
    ))
}

/// The view for `geometry` on a `w` x `h` frame and network size `size`.
pub(crate) fn view(geometry: &InputGeometry, w: usize, h: usize, size: usize) -> Result<View> {
    if size == 0 {
        return Err(Error::invalid("network input size must be positive"));
    }
    if let InputGeometry::Full { multiple } = *geometry {
        if multiple == 0 {
            return Err(Error::invalid(
                "full frame: the padding multiple must be positive",
            ));
        }
        let (pad_h, pad_w) = full_frame_sides(w, h, multiple);
        let region = Region {
            x: 0,
            y: 0,
            width: w,
            height: h,
        };
        return Ok(View {
            region,
            out_h: h,
            out_w: w,
            pad_h,
            pad_w,
        });
    }
    region(geometry, w, h, size).map(|r| View::square(r, size))
}

/// The (height, width) of the network input for a `w` x `h` frame under
/// [`InputGeometry::Full`]: each side rounded up to `multiple` and to at least
/// 32 (MSFEM's deepest group pools the 1/4-size bottleneck by 8).
pub fn full_frame_sides(w: usize, h: usize, multiple: usize) -> (usize, usize) {
    let multiple = multiple.max(1);
    let pad = |n: usize| n.max(32).div_ceil(multiple) * multiple;
    (pad(h), pad(w))
}

/// The frame rectangle for a geometry other than the full frame.
fn region(geometry: &InputGeometry, w: usize, h: usize, size: usize) -> Result<Region> {
    match *geometry {
        InputGeometry::Full { .. } => unreachable!("view() handles the full frame"),
        InputGeometry::CenterCrop => {
            if w < size || h < size {
                return Err(too_small("centre crop", w, h, size));
            }
            Ok(Region {
                x: (w - size) / 2,
                y: (h - size) / 2,
                width: size,
                height: size,
            })
        }
        InputGeometry::Resize => Ok(Region {
            x: 0,
            y: 0,
            width: w,
            height: h,
        }),
        InputGeometry::Roi {
            x,
            y,
            width,
            height,
        } => {
            let inside = width > 0
                && height > 0
                && x.checked_add(width).is_some_and(|r| r <= w)
                && y.checked_add(height).is_some_and(|b| b <= h);
            if !inside {
                return Err(Error::invalid(format!(
                    "ROI x={x} y={y} {width}x{height} is empty or not inside the {w}x{h} frame"
                )));
            }
            Ok(Region {
                x,
                y,
                width,
                height,
            })
        }
        InputGeometry::CropAt { center_x, center_y } => {
            if !(center_x.is_finite() && center_y.is_finite()) {
                return Err(Error::invalid(format!(
                    "crop centre ({center_x}, {center_y}) is not a finite point"
                )));
            }
            if w < size || h < size {
                return Err(too_small("crop at a point", w, h, size));
            }
            let place = |c: f64, extent: usize| {
                let start = c.floor() - (size / 2) as f64;
                start.clamp(0.0, (extent - size) as f64) as usize
            };
            Ok(Region {
                x: place(center_x, w),
                y: place(center_y, h),
                width: size,
                height: size,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cornell_centre_crops() {
        let r = region(&InputGeometry::CenterCrop, 640, 480, 224).unwrap();
        assert_eq!((r.y, r.x), (128, 208));
        let v = view(&InputGeometry::CenterCrop, 640, 480, 300).unwrap();
        assert_eq!((v.region.y, v.region.x), (90, 170));
        assert_eq!(v.transform().to_original(0.0, 0.0), (170.0, 90.0));
        assert!(region(&InputGeometry::CenterCrop, 200, 480, 224).is_err());
    }

    #[test]
    fn crop_at_is_clamped_into_the_frame() {
        let at = |cx, cy| {
            region(
                &InputGeometry::CropAt {
                    center_x: cx,
                    center_y: cy,
                },
                640,
                480,
                300,
            )
        };
        let r = at(320.7, 240.2).unwrap();
        assert_eq!((r.x, r.y), (170, 90));
        let r = at(10.0, 470.0).unwrap();
        assert_eq!((r.x, r.y), (0, 180));
        let r = at(639.0, -5.0).unwrap();
        assert_eq!((r.x, r.y), (340, 0));
        assert!(at(f64::NAN, 1.0).is_err());
    }

    #[test]
    fn roi_and_resize() {
        let roi = InputGeometry::Roi {
            x: 100,
            y: 50,
            width: 400,
            height: 300,
        };
        let v = view(&roi, 640, 480, 224).unwrap();
        assert!(v.needs_resize());
        let t = v.transform();
        assert_eq!(t.to_original(224.0, 224.0), (500.0, 350.0));
        let bad = InputGeometry::Roi {
            x: 300,
            y: 0,
            width: 400,
            height: 300,
        };
        assert!(region(&bad, 640, 480, 224).is_err());
        let t = view(&InputGeometry::Resize, 1024, 1024, 224)
            .unwrap()
            .transform();
        assert_eq!(t.scale_x, 1024.0 / 224.0);
        assert_eq!(t.offset_x, 0.0);
    }

    #[test]
    fn full_frame_is_native_scale_padded_to_the_multiple() {
        let v = view(&InputGeometry::Full { multiple: 12 }, 640, 480, 300).unwrap();
        assert_eq!((v.out_w, v.out_h, v.pad_w, v.pad_h), (640, 480, 648, 480));
        assert!(!v.needs_resize());
        let t = v.transform();
        assert_eq!(
            (t.offset_x, t.offset_y, t.scale_x, t.scale_y),
            (0.0, 0.0, 1.0, 1.0)
        );
        // Smaller than the network size is fine; tiny frames are padded to
        // what the bottleneck needs.
        let v = view(&InputGeometry::Full { multiple: 4 }, 30, 101, 224).unwrap();
        assert_eq!((v.pad_w, v.pad_h), (32, 104));
        assert!(view(&InputGeometry::Full { multiple: 0 }, 30, 30, 224).is_err());
    }
}
