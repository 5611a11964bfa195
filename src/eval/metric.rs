//! The rectangle metric of the reference evaluation (`evaluation.calculate_iou_match`,
//! `GraspRectangle.iou`, `Grasp.max_iou`): a predicted rectangle matches a ground-truth
//! one when their angles differ by at most 30 degrees (modulo pi) and the IoU of
//! their rasterised polygons (skimage `draw.polygon`, pixel counts) exceeds 0.25.
//!
//! The polygon rasterisation is our own code on purpose: the IoU is a ratio of
//! pixel counts, so which boundary pixels count must be skimage's rule, which
//! general polygon fills (imageproc's `draw_polygon`) do not promise; the
//! published accuracies the tests reproduce depend on it.

use crate::data::rect::{polygon_pixels, wrap_half_pi};
use crate::data::GraspRect;

/// The reference `angle_threshold`: pi/6. A pair exactly 30 degrees apart still counts.
pub const ANGLE_THRESHOLD: f64 = std::f64::consts::FRAC_PI_6;
/// IoU must be strictly greater than this.
pub const IOU_THRESHOLD: f64 = 0.25;
/// Rasterisation stops at this coordinate, so a corrupt file with huge coordinates
/// cannot make the metric scan a gigapixel canvas. Larger than any real image.
const MAX_COORD: usize = 1 << 15;

/// Angle of the first edge in f64 (the reference's property, unrounded).
fn angle64(r: &GraspRect) -> f64 {
    let [a, b] = [r.corners[0], r.corners[1]];
    let (dx, dy) = ((b[0] - a[0]) as f64, (b[1] - a[1]) as f64);
    wrap_half_pi((-dy).atan2(dx))
}

/// Angle between two rectangles' first edges, radians in [0, pi/2], wrapping modulo pi.
pub fn angle_difference(a: &GraspRect, b: &GraspRect) -> f64 {
    wrap_half_pi(angle64(a) - angle64(b)).abs()
}

/// IoU of the rasterised rectangles, ignoring angles. Both polygons are drawn
/// without an upper clip (negative coordinates clipped at 0, as skimage does); an
/// empty polygon gives 0 (the reference catches the empty `max()`).
pub fn raster_iou(a: &GraspRect, b: &GraspRect) -> f64 {
    let shape = (MAX_COORD, MAX_COORD);
    let pa = polygon_pixels(&a.corners, shape);
    let pb = polygon_pixels(&b.corners, shape);
    if pa.is_empty() || pb.is_empty() {
        return 0.0;
    }
    // Both lists are row-major sorted without repeats: merge-count the common pixels.
    let (mut i, mut j, mut inter) = (0, 0, 0usize);
    while i < pa.len() && j < pb.len() {
        match pa[i].cmp(&pb[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                inter += 1;
                i += 1;
                j += 1;
            }
        }
    }
    let union = pa.len() + pb.len() - inter;
    inter as f64 / union as f64
}

/// The reference `GraspRectangle.iou`: 0 when the angles differ by more than the
/// threshold, else the raster IoU.
pub fn grasp_iou(pred: &GraspRect, gt: &GraspRect) -> f64 {
    if angle_difference(pred, gt) > ANGLE_THRESHOLD {
        0.0
    } else {
        raster_iou(pred, gt)
    }
}

/// How one image's predictions fare against its ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchResult {
    /// Best angle-gated IoU over the considered predictions and all GT rectangles.
    pub best_iou: f64,
    /// Which prediction and GT rectangle gave it (see [`match_grasps`] for the choice
    /// when nothing overlaps).
    pub pred: Option<usize>,
    pub gt: Option<usize>,
    /// Angle between that prediction and that GT rectangle, degrees in [0, 90].
    pub angle_error_deg: Option<f64>,
    pub success: bool,
}

/// Evaluates the first `top_k` predictions (best first): success when any of them has
/// a gated IoU > 0.25 with any GT rectangle (the reference's loop over `no_grasps`).
///
/// The reported pair is the one of the best gated IoU; when every gated IoU is 0,
/// the top prediction with the GT of largest plain overlap, else the GT whose centre
/// is nearest, so a failure still says how far off the angle was.
pub fn match_grasps(preds: &[GraspRect], gts: &[GraspRect], top_k: usize) -> MatchResult {
    let preds = &preds[..preds.len().min(top_k)];
    let mut best: Option<(f64, usize, usize)> = None;
    for (pi, p) in preds.iter().enumerate() {
        for (gi, g) in gts.iter().enumerate() {
            let iou = grasp_iou(p, g);
            if best.is_none_or(|(b, _, _)| iou > b) {
                best = Some((iou, pi, gi));
            }
        }
    }
    let Some((best_iou, mut pi, mut gi)) = best else {
        return MatchResult {
            best_iou: 0.0,
            pred: preds.first().map(|_| 0),
            gt: None,
            angle_error_deg: None,
            success: false,
        };
    };
    if best_iou == 0.0 {
        pi = 0;
        let p = &preds[0];
        let overlap = |g: &GraspRect| raster_iou(p, g);
        let dist = |g: &GraspRect| {
            let ([a, b], [c, d]) = (p.center(), g.center());
            ((a - c) as f64).hypot((b - d) as f64)
        };
        let by_overlap =
            (0..gts.len())
                .map(|i| (overlap(&gts[i]), i))
                .fold(
                    (0.0, None),
                    |acc, (o, i)| if o > acc.0 { (o, Some(i)) } else { acc },
                );
        gi = by_overlap.1.unwrap_or_else(|| {
            (0..gts.len())
                .min_by(|&i, &j| dist(&gts[i]).total_cmp(&dist(&gts[j])))
                .unwrap_or(0)
        });
    }
    MatchResult {
        best_iou,
        pred: Some(pi),
        gt: Some(gi),
        angle_error_deg: Some(angle_difference(&preds[pi], &gts[gi]).to_degrees()),
        success: best_iou > IOU_THRESHOLD,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(cx: f32, cy: f32, deg: f32, l: f32, w: f32) -> GraspRect {
        GraspRect::from_center(cx, cy, deg.to_radians(), l, w)
    }

    #[test]
    fn identical_axis_aligned_rectangles() {
        // Integer corners (1,1)-(10,1)-(10,5)-(1,5): 10 x 5 = 50 pixels, IoU 1.
        let r = GraspRect::new([[1.0, 1.0], [10.0, 1.0], [10.0, 5.0], [1.0, 5.0]]);
        assert_eq!(r.polygon_pixels((100, 100)).len(), 50);
        assert_eq!(grasp_iou(&r, &r), 1.0);
        let m = match_grasps(&[r], &[r], 1);
        assert!(m.success && m.angle_error_deg == Some(0.0));
    }

    #[test]
    fn hand_computed_shifted_overlap() {
        // Columns 1..=10 vs 6..=15, rows 1..=5: intersection 5*5 = 25, union 75 -> 1/3.
        let a = GraspRect::new([[1.0, 1.0], [10.0, 1.0], [10.0, 5.0], [1.0, 5.0]]);
        let mut b = a;
        b.offset(5.0, 0.0);
        assert!((grasp_iou(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        // Columns 1..=10 vs 9..=18: 2*5 = 10 of 90 -> 1/9, a failure.
        let mut c = a;
        c.offset(8.0, 0.0);
        assert!((grasp_iou(&a, &c) - 1.0 / 9.0).abs() < 1e-12);
        assert!(!match_grasps(&[c], &[a], 1).success);
    }

    #[test]
    fn angle_gate_at_29_and_31_degrees() {
        let gt = rect(50.0, 50.0, 10.0, 40.0, 20.0);
        let p29 = rect(50.0, 50.0, 39.0, 40.0, 20.0);
        let p31 = rect(50.0, 50.0, 41.0, 40.0, 20.0);
        assert!(grasp_iou(&p29, &gt) > 0.25);
        assert!(raster_iou(&p31, &gt) > 0.25, "the overlap alone would pass");
        assert_eq!(grasp_iou(&p31, &gt), 0.0);
        let m = match_grasps(&[p31], &[gt], 1);
        assert!(!m.success);
        assert!((m.angle_error_deg.unwrap() - 31.0).abs() < 1e-3);
        assert!(match_grasps(&[p29], &[gt], 1).success);
    }

    #[test]
    fn angle_wraps_modulo_pi() {
        // 85 and -85 degrees are 10 degrees apart, not 170.
        let a = rect(50.0, 50.0, 85.0, 40.0, 20.0);
        let b = rect(50.0, 50.0, -85.0, 40.0, 20.0);
        assert!((angle_difference(&a, &b).to_degrees() - 10.0).abs() < 1e-4);
        assert!(grasp_iou(&a, &b) > 0.25);
        // The same rectangle with its corners listed from the other end.
        let mut c = a;
        c.corners.rotate_left(2);
        assert!(angle_difference(&a, &c) < 1e-6);
        assert_eq!(grasp_iou(&a, &c), 1.0);
    }

    #[test]
    fn disjoint_and_empty() {
        let a = rect(20.0, 20.0, 0.0, 10.0, 5.0);
        let b = rect(80.0, 80.0, 0.0, 10.0, 5.0);
        assert_eq!(grasp_iou(&a, &b), 0.0);
        let m = match_grasps(&[a], &[b], 1);
        assert_eq!((m.best_iou, m.gt, m.success), (0.0, Some(0), false));
        let none = match_grasps(&[], &[b], 1);
        assert_eq!(
            (none.pred, none.angle_error_deg, none.success),
            (None, None, false)
        );
        let no_gt = match_grasps(&[a], &[], 1);
        assert!(!no_gt.success);
    }

    #[test]
    fn partly_outside_the_image_is_clipped_at_zero() {
        // Rows -4..=5 clipped to 0..=5 (6 rows) against rows 0..=5: columns 0..=9 both.
        let gt = GraspRect::new([[0.0, -4.0], [9.0, -4.0], [9.0, 5.0], [0.0, 5.0]]);
        let p = GraspRect::new([[0.0, 0.0], [9.0, 0.0], [9.0, 5.0], [0.0, 5.0]]);
        assert_eq!(raster_iou(&p, &gt), 1.0);
        // Entirely at negative coordinates: no pixel, IoU 0.
        let mut out = gt;
        out.offset(0.0, -20.0);
        assert_eq!(raster_iou(&p, &out), 0.0);
    }

    #[test]
    fn top_k_takes_any_of_the_first_k() {
        let gt = rect(50.0, 50.0, 0.0, 40.0, 20.0);
        let bad = rect(150.0, 150.0, 0.0, 40.0, 20.0);
        let good = rect(52.0, 50.0, 5.0, 40.0, 20.0);
        assert!(!match_grasps(&[bad, good], &[gt], 1).success);
        let m = match_grasps(&[bad, good], &[gt], 2);
        assert!(m.success && m.pred == Some(1));
    }
}
