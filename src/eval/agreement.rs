//! Agreement of two models' top grasps, frame by frame, by the rectangle
//! metric: how often a student's best grasp would count as a success if its
//! teacher's best grasp were the only ground truth. It needs no labels, so it
//! measures on frames that no network trained on. Both sides come from `graspd
//! eval` reports of the same dataset and protocol; grasps are compared in
//! original-image pixels (`top_grasp`), where two networks of different input
//! sizes still see the same frame.

use serde::Serialize;

use super::{match_grasps, EvalReport, ImageResult};
use crate::data::GraspRect;
use crate::error::{Error, Result};
use crate::postprocess::PixelGrasp;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Agreement {
    /// Frames in both reports.
    pub frames: usize,
    /// Frames where both models found a grasp.
    pub both_found: usize,
    /// Frames where the first model's top grasp matches the second's.
    pub agree: usize,
    /// `agree / frames`.
    pub rate: f64,
}

fn rect(g: &PixelGrasp) -> GraspRect {
    GraspRect::from_center(g.center_x, g.center_y, g.angle_rad, g.opening_px, g.jaw_px)
}

/// Agreement of `a`'s top grasps with `b`'s, over the frames both report.
pub fn agreement(a: &[ImageResult], b: &[ImageResult]) -> Agreement {
    let mut out = Agreement {
        frames: 0,
        both_found: 0,
        agree: 0,
        rate: 0.0,
    };
    for ia in a {
        let Some(ib) = b.iter().find(|ib| ib.id == ia.id) else {
            continue;
        };
        out.frames += 1;
        if let (Some(ga), Some(gb)) = (&ia.top_grasp, &ib.top_grasp) {
            out.both_found += 1;
            if match_grasps(&[rect(ga)], &[rect(gb)], 1).success {
                out.agree += 1;
            }
        }
    }
    out.rate = if out.frames == 0 {
        0.0
    } else {
        out.agree as f64 / out.frames as f64
    };
    out
}

/// Refuse reports that did not look at the same frames the same way.
pub fn check_comparable(a: &EvalReport, b: &EvalReport) -> Result<()> {
    if a.dataset != b.dataset || a.protocol != b.protocol || a.split != b.split {
        return Err(Error::invalid(format!(
            "the reports differ in dataset, protocol or split ({} {} {} vs {} {} {})",
            a.dataset, a.protocol, a.split, b.dataset, b.protocol, b.split
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(id: &str, g: Option<(f32, f32, f32)>) -> ImageResult {
        ImageResult {
            id: id.into(),
            top_grasp: g.map(|(x, y, a)| PixelGrasp {
                center_x: x,
                center_y: y,
                angle_rad: a,
                opening_px: 40.0,
                jaw_px: 20.0,
                quality: 0.9,
            }),
            top_grasp_network: None,
            best_iou: 0.0,
            angle_error_deg: None,
            success: false,
            gt_count: 0,
        }
    }

    #[test]
    fn matches_by_the_rectangle_metric() {
        let a = [
            image("same", Some((100.0, 100.0, 0.1))),
            image("turned", Some((100.0, 100.0, 0.1 + 40f32.to_radians()))),
            image("moved", Some((160.0, 100.0, 0.1))),
            image("none", None),
            image("only-a", Some((1.0, 1.0, 0.0))),
        ];
        let b = [
            image("same", Some((103.0, 98.0, 0.15))),
            image("turned", Some((100.0, 100.0, 0.1))),
            image("moved", Some((100.0, 100.0, 0.1))),
            image("none", Some((100.0, 100.0, 0.1))),
        ];
        let r = agreement(&a, &b);
        assert_eq!((r.frames, r.both_found, r.agree), (4, 3, 1));
        assert_eq!(r.rate, 0.25);
    }
}
