//! Where the network looks in each dataset frame, and the ground truth in network
//! pixels.
//!
//! `reference` reproduces the reference dataset classes (dougsm/ggcnn,
//! skumra/robotic-grasping `utils/data/{cornell,jacquard}_data.py`) with no
//! augmentation (rot 0, zoom 1):
//! - Cornell: a crop of the network size around `center` = the integer-truncated
//!   mean of all GT corners, `left = max(0, min(cx - s/2, W - s))` (the reference
//!   hard-codes W = 640, H = 480; we use the frame's size), GT shifted into the crop;
//! - Jacquard: the whole frame resized to `s`, GT scaled by `s / 1024` (here `s / W`,
//!   `s / H`) and then truncated to integers by the reference's no-op
//!   `rotate(0, (s/2, s/2))` (which computes `(p - c) + c` and `astype(int)`). Its
//!   depth is normalised *before* the resize, on the whole frame.
//!
//! `deploy` places the view without looking at the GT, as `graspd detect` does: the
//! centre crop for Cornell, the whole frame resized for Jacquard (and for any frame
//! smaller than the network input); the GT goes through the inverse of the
//! preprocessing transform, unrounded.

use std::fmt;
use std::str::FromStr;

use crate::data::{DatasetFormat, GraspRect};
use crate::error::{Error, Result};
use crate::preprocess::{InputGeometry, PixelTransform};

/// Rectangle corners [x, y] in f64, as the reference's numpy arrays hold them.
pub type Corners64 = [[f64; 2]; 4];

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Protocol {
    #[default]
    Reference,
    Deploy,
    /// As `deploy`, with the whole frame at native scale as the view
    /// (`--geometry full` of `graspd detect`).
    Full,
}

impl FromStr for Protocol {
    type Err = Error;
    fn from_str(s: &str) -> Result<Protocol> {
        match s {
            "reference" => Ok(Protocol::Reference),
            "deploy" => Ok(Protocol::Deploy),
            "full" => Ok(Protocol::Full),
            _ => Err(Error::invalid(format!(
                "protocol '{s}': expected reference, deploy or full"
            ))),
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Protocol::Reference => "reference",
            Protocol::Deploy => "deploy",
            Protocol::Full => "full",
        })
    }
}

/// The reference `GraspRectangles.center`: mean of every corner, truncated (x, y).
pub fn gt_center(gt: &[Corners64]) -> Option<(f64, f64)> {
    if gt.is_empty() {
        return None;
    }
    let n = (gt.len() * 4) as f64;
    let sx: f64 = gt.iter().flatten().map(|p| p[0]).sum();
    let sy: f64 = gt.iter().flatten().map(|p| p[1]).sum();
    Some(((sx / n).trunc(), (sy / n).trunc()))
}

/// The reference Cornell crop origin (left, top) for a `w` x `h` frame.
pub fn cornell_crop_origin(
    gt: &[Corners64],
    w: usize,
    h: usize,
    size: usize,
) -> Result<(usize, usize)> {
    if w < size || h < size {
        return Err(Error::invalid(format!(
            "the reference Cornell crop needs a frame of at least {size}x{size}, got {w}x{h}"
        )));
    }
    let (cx, cy) = gt_center(gt)
        .ok_or_else(|| Error::invalid("no ground-truth rectangle to centre the crop on"))?;
    let half = (size / 2) as f64;
    let place = |c: f64, extent: usize| (c - half).min((extent - size) as f64).max(0.0) as usize;
    Ok((place(cx, w), place(cy, h)))
}

impl Protocol {
    /// The network view of a `w` x `h` frame for a network of side `size`
    /// whose input sides must be multiples of `multiple`.
    pub fn geometry(
        self,
        format: DatasetFormat,
        gt: &[Corners64],
        (w, h): (usize, usize),
        (size, multiple): (usize, usize),
    ) -> Result<InputGeometry> {
        match (self, format) {
            (Protocol::Full, _) => Ok(InputGeometry::Full { multiple }),
            (Protocol::Reference, DatasetFormat::Cornell) => {
                let (x, y) = cornell_crop_origin(gt, w, h, size)?;
                Ok(InputGeometry::Roi {
                    x,
                    y,
                    width: size,
                    height: size,
                })
            }
            (Protocol::Deploy, DatasetFormat::Cornell) if w >= size && h >= size => {
                Ok(InputGeometry::CenterCrop)
            }
            _ => Ok(InputGeometry::Resize),
        }
    }

    /// Whether the depth channel is normalised on the whole frame before the resize
    /// (the reference Jacquard `get_depth`) instead of on the network input.
    pub fn normalises_full_frame(self, format: DatasetFormat) -> bool {
        self == Protocol::Reference && format == DatasetFormat::Jacquard
    }

    /// The GT rectangles in network pixels, given the transform the preprocessing
    /// reported for the view chosen by [`Protocol::geometry`].
    pub fn network_gt(
        self,
        format: DatasetFormat,
        gt: &[Corners64],
        t: &PixelTransform,
        (w, h): (usize, usize),
        size: usize,
    ) -> Vec<GraspRect> {
        let to_rect = |c: Corners64| GraspRect::new(c.map(|[x, y]| [x as f32, y as f32]));
        match (self, format) {
            (Protocol::Reference, DatasetFormat::Cornell) => gt
                .iter()
                .map(|c| to_rect(c.map(|[x, y]| [x - t.offset_x, y - t.offset_y])))
                .collect(),
            (Protocol::Reference, DatasetFormat::Jacquard) => {
                let (sx, sy) = (size as f64 / w as f64, size as f64 / h as f64);
                let c = (size / 2) as f64;
                // The f64 round trip through the rotation centre, then astype(int).
                let snap = |v: f64| ((v - c) + c).trunc();
                gt.iter()
                    .map(|q| to_rect(q.map(|[x, y]| [snap(x * sx), snap(y * sy)])))
                    .collect()
            }
            (Protocol::Deploy | Protocol::Full, _) => gt
                .iter()
                .map(|q| {
                    to_rect(q.map(|[x, y]| {
                        let (nx, ny) = t.to_network(x, y);
                        [nx, ny]
                    }))
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sq(x0: f64, y0: f64, x1: f64, y1: f64) -> Corners64 {
        [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    }

    #[test]
    fn cornell_crop_is_centred_on_the_truncated_gt_mean_and_clamped() {
        // Mean of the corners: x = (300+311)/2 = 305.5 -> 305, y = (200+211)/2 -> 205.
        let gt = [sq(300.0, 200.0, 311.0, 211.0)];
        assert_eq!(gt_center(&gt), Some((305.0, 205.0)));
        assert_eq!(cornell_crop_origin(&gt, 640, 480, 224).unwrap(), (193, 93));
        // Near the top-left corner: clamped at 0; near the bottom-right: at W-s, H-s.
        let tl = [sq(10.0, 5.0, 20.0, 15.0)];
        assert_eq!(cornell_crop_origin(&tl, 640, 480, 300).unwrap(), (0, 0));
        let br = [sq(600.0, 450.0, 630.0, 470.0)];
        assert_eq!(cornell_crop_origin(&br, 640, 480, 300).unwrap(), (340, 180));
        // The real frame size, not 640x480.
        assert_eq!(cornell_crop_origin(&br, 700, 500, 300).unwrap(), (400, 200));
        assert!(cornell_crop_origin(&br, 200, 480, 300).is_err());
        assert!(cornell_crop_origin(&[], 640, 480, 300).is_err());
        let g = Protocol::Reference
            .geometry(DatasetFormat::Cornell, &gt, (640, 480), (224, 4))
            .unwrap();
        assert_eq!(
            g,
            InputGeometry::Roi {
                x: 193,
                y: 93,
                width: 224,
                height: 224
            }
        );
        let t = PixelTransform {
            offset_x: 193.0,
            offset_y: 93.0,
            scale_x: 1.0,
            scale_y: 1.0,
        };
        let net = Protocol::Reference.network_gt(DatasetFormat::Cornell, &gt, &t, (640, 480), 224);
        assert_eq!(net[0].corners[0], [107.0, 107.0]);
    }

    #[test]
    fn jacquard_gt_is_scaled_then_truncated() {
        // x = 512.9 * 300/1024 = 150.26... -> 150; y = 100.1 * 300/1024 = 29.33 -> 29.
        let gt = [sq(512.9, 100.1, 600.0, 200.0)];
        let t = PixelTransform {
            offset_x: 0.0,
            offset_y: 0.0,
            scale_x: 1024.0 / 300.0,
            scale_y: 1024.0 / 300.0,
        };
        let r = Protocol::Reference.network_gt(DatasetFormat::Jacquard, &gt, &t, (1024, 1024), 300);
        assert_eq!(r[0].corners[0], [150.0, 29.0]);
        assert_eq!(r[0].corners[2], [175.0, 58.0]);
        let d = Protocol::Deploy.network_gt(DatasetFormat::Jacquard, &gt, &t, (1024, 1024), 300);
        assert!((d[0].corners[0][0] - 150.263_67).abs() < 1e-3);
        assert!(Protocol::Reference.normalises_full_frame(DatasetFormat::Jacquard));
        assert!(!Protocol::Deploy.normalises_full_frame(DatasetFormat::Jacquard));
    }

    #[test]
    fn deploy_geometry() {
        let g = |f, wh| Protocol::Deploy.geometry(f, &[], wh, (300, 12)).unwrap();
        assert_eq!(
            g(DatasetFormat::Cornell, (640, 480)),
            InputGeometry::CenterCrop
        );
        assert_eq!(g(DatasetFormat::Cornell, (200, 480)), InputGeometry::Resize);
        assert_eq!(
            g(DatasetFormat::Jacquard, (1024, 1024)),
            InputGeometry::Resize
        );
        assert!("other".parse::<Protocol>().is_err());
        assert_eq!("deploy".parse::<Protocol>().unwrap().to_string(), "deploy");
        // Full: the whole frame at native scale, whatever the dataset; the GT
        // goes through the (identity) transform as under deploy.
        let full = Protocol::Full.geometry(DatasetFormat::Jacquard, &[], (1024, 1024), (300, 12));
        assert_eq!(full.unwrap(), InputGeometry::Full { multiple: 12 });
        assert_eq!("full".parse::<Protocol>().unwrap().to_string(), "full");
        let t = PixelTransform {
            offset_x: 0.0,
            offset_y: 0.0,
            scale_x: 1.0,
            scale_y: 1.0,
        };
        let gt = [sq(10.0, 20.0, 30.0, 40.0)];
        let n = Protocol::Full.network_gt(DatasetFormat::Cornell, &gt, &t, (640, 480), 224);
        assert_eq!(n[0].corners[2], [30.0, 40.0]);
    }
}
