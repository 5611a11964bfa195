//! Network maps -> ranked pixel grasps: gaussian filtering, peak finding, rectangles, NMS.
//!
//! Mirrors the reference `post_process_output` + `detect_grasps` of
//! dougsm/ggcnn and skumra/robotic-grasping (scipy/skimage), value for value:
//! q = gaussian(pos, 2), angle = gaussian(atan2(sin, cos) / 2, 2),
//! width = gaussian(width * 150, 1), then `peak_local_max(q, 20, 0.2)`.

pub mod config;
pub mod gaussian;
pub mod grasp;
pub mod nms;
pub mod peaks;
#[cfg(test)]
mod test_support;

pub use config::{AngleSmoothing, PostConfig};
pub use gaussian::gaussian_filter;
pub use grasp::{normalize_angle, PixelGrasp};
pub use peaks::peak_local_max;

use crate::error::{Error, Result};
use crate::map::Map2;

/// Filtered maps, all in network pixels: grasp quality, angle (radians), opening (px).
#[derive(Clone, Debug, PartialEq)]
pub struct PostMaps {
    pub q: Map2,
    pub angle: Map2,
    pub width: Map2,
}

/// Map2's fields are public, so a hand-built map may lie about its size: check
/// here rather than index out of bounds further down.
fn same_shape(what: &str, a: &Map2, b: &Map2) -> Result<()> {
    for m in [a, b] {
        if m.data.len() != m.height * m.width {
            return Err(Error::invalid(format!(
                "{what}: map of {}x{} holds {} values",
                m.height,
                m.width,
                m.data.len()
            )));
        }
    }
    if (a.height, a.width) != (b.height, b.width) {
        return Err(Error::invalid(format!(
            "{what}: map shapes differ ({}x{} vs {}x{})",
            a.height, a.width, b.height, b.width
        )));
    }
    Ok(())
}

/// Unfiltered angle map `atan2(sin, cos) / 2`, in (-pi/2, pi/2], as f32.
///
/// The references' float32 `atan2` implementations (torch's vectorised one for
/// grconvnet3, numpy's for ggcnn) each differ from libm's `atan2f` by an ulp here
/// and there; the f64 atan2 rounded to f32 is the nearly exact value and stays
/// within one f32 ulp of both.
pub fn angle_map(cos: &Map2, sin: &Map2) -> Result<Map2> {
    same_shape("angle map", cos, sin)?;
    let half_atan2 = |s: f32, c: f32| ((s as f64).atan2(c as f64) as f32) / 2.0;
    let data = sin
        .data
        .iter()
        .zip(&cos.data)
        .map(|(&s, &c)| half_atan2(s, c))
        .collect();
    Ok(Map2::new(cos.height, cos.width, data))
}

/// Unfiltered opening map in pixels: raw width output times `scale` (f32 product).
pub fn scaled_width_map(width: &Map2, scale: f32) -> Map2 {
    width.map(|v| v * scale)
}

/// The reference post-processing of the four raw network maps.
pub fn post_process_maps(
    pos: &Map2,
    cos: &Map2,
    sin: &Map2,
    width: &Map2,
    cfg: &PostConfig,
) -> Result<PostMaps> {
    cfg.validate()?;
    same_shape("post-processing (pos, cos)", pos, cos)?;
    same_shape("post-processing (pos, width)", pos, width)?;
    let (sigma, truncate) = (cfg.angle_sigma, cfg.truncate);
    let angle = match cfg.angle_smoothing {
        AngleSmoothing::Angle => gaussian_filter(&angle_map(cos, sin)?, sigma, truncate)?,
        AngleSmoothing::Vector => angle_map(
            &gaussian_filter(cos, sigma, truncate)?,
            &gaussian_filter(sin, sigma, truncate)?,
        )?,
    };
    let width_px = scaled_width_map(width, cfg.width_scale);
    Ok(PostMaps {
        q: gaussian_filter(pos, cfg.q_sigma, cfg.truncate)?,
        angle,
        width: gaussian_filter(&width_px, cfg.width_sigma, cfg.truncate)?,
    })
}

/// Ranked grasps in network pixels, best first: one per quality peak, read off
/// the maps at the peak pixel; then `min_quality`, rectangle NMS and `top_k`.
///
/// With NMS off this is exactly the reference `detect_grasps(q, angle, width,
/// no_grasps=top_k)`: the spacing rule is greedy in quality order, so the first
/// `top_k` of all peaks are the reference's `num_peaks=top_k` peaks. With NMS on,
/// suppressed grasps make room for the next peaks.
pub fn detect_grasps(maps: &PostMaps, cfg: &PostConfig) -> Result<Vec<PixelGrasp>> {
    cfg.validate()?;
    same_shape("detect_grasps (q, angle)", &maps.q, &maps.angle)?;
    same_shape("detect_grasps (q, width)", &maps.q, &maps.width)?;
    let limit = if cfg.nms_iou.is_some() {
        None
    } else {
        Some(cfg.top_k)
    };
    let peaks = peak_local_max(
        &maps.q,
        cfg.min_distance,
        cfg.threshold_abs,
        cfg.exclude_border,
        limit,
    );
    let mut grasps: Vec<PixelGrasp> = peaks
        .into_iter()
        .map(|(row, col)| {
            let opening = maps.width.get(row, col);
            PixelGrasp {
                center_x: col as f32,
                center_y: row as f32,
                angle_rad: normalize_angle(maps.angle.get(row, col) as f64) as f32,
                opening_px: opening,
                jaw_px: opening * cfg.jaw_ratio,
                quality: maps.q.get(row, col),
            }
        })
        .collect();
    if let Some(min_q) = cfg.min_quality {
        grasps.retain(|g| g.quality >= min_q);
    }
    if let Some(iou) = cfg.nms_iou {
        grasps = nms::nms(grasps, iou);
    }
    grasps.truncate(cfg.top_k);
    Ok(grasps)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(h: usize, w: usize, peaks: &[(usize, usize, f32)]) -> Map2 {
        let mut m = Map2::filled(h, w, 0.0);
        for &(r, c, v) in peaks {
            m.set(r, c, v);
        }
        m
    }

    /// A 32 x 32 field of one grasp angle per pixel, as cos 2θ and sin 2θ.
    fn angle_field(angle_at: impl Fn(usize, usize) -> f32) -> (Map2, Map2) {
        let n = 32;
        let a: Vec<f32> = (0..n * n).map(|i| angle_at(i / n, i % n)).collect();
        (
            Map2::new(n, n, a.iter().map(|t| (2.0 * t).cos()).collect()),
            Map2::new(n, n, a.iter().map(|t| (2.0 * t).sin()).collect()),
        )
    }

    fn smoothed_angle(cos: &Map2, sin: &Map2, s: AngleSmoothing) -> f32 {
        let q = Map2::filled(32, 32, 0.5);
        let cfg = PostConfig {
            angle_smoothing: s,
            ..PostConfig::default()
        };
        let maps = post_process_maps(&q, cos, sin, &q, &cfg).unwrap();
        maps.angle.get(16, 16)
    }

    #[test]
    fn vector_smoothing_keeps_a_vertical_grasp_vertical_where_the_reference_turns_it() {
        // A vertical grasp whose angle wobbles by 3 degrees either side of 90:
        // the angle map alternates between about +87 and -87 degrees.
        let wobble = 3f32.to_radians();
        let (cos, sin) = angle_field(|r, c| {
            std::f32::consts::FRAC_PI_2 + if (r + c) % 2 == 0 { wobble } else { -wobble }
        });
        let reference = smoothed_angle(&cos, &sin, AngleSmoothing::Angle);
        let vector = smoothed_angle(&cos, &sin, AngleSmoothing::Vector);
        assert!(
            reference.abs().to_degrees() < 10.0,
            "{}",
            reference.to_degrees()
        );
        assert!(vector.abs().to_degrees() > 89.0, "{}", vector.to_degrees());
        // Away from the wrap both give the field's angle.
        let (cos, sin) = angle_field(|_, c| (20.0 + c as f32 * 0.1).to_radians());
        for s in [AngleSmoothing::Angle, AngleSmoothing::Vector] {
            let a = smoothed_angle(&cos, &sin, s).to_degrees();
            assert!((a - 21.6).abs() < 0.05, "{s:?}: {a}");
        }
        assert_eq!(
            PostConfig::default().angle_smoothing,
            AngleSmoothing::Vector
        );
        assert_eq!(
            PostConfig::reference().angle_smoothing,
            AngleSmoothing::Angle
        );
    }

    #[test]
    fn grasps_read_maps_at_peaks_with_limits() {
        let q = blob(
            100,
            100,
            &[(30, 30, 0.9), (30, 36, 0.8), (70, 70, 0.6), (60, 30, 0.3)],
        );
        let angle = Map2::filled(100, 100, std::f32::consts::FRAC_PI_2);
        let width = Map2::filled(100, 100, 30.0);
        let maps = PostMaps { q, angle, width };
        let cfg = PostConfig {
            min_distance: 5,
            exclude_border: Some(0),
            ..PostConfig::default()
        };
        let gs = detect_grasps(&maps, &cfg).unwrap();
        let qs: Vec<f32> = gs.iter().map(|g| g.quality).collect();
        assert_eq!(qs, vec![0.9, 0.8, 0.6, 0.3]);
        assert_eq!((gs[0].center_x, gs[0].center_y), (30.0, 30.0));
        assert!(
            (gs[0].angle_rad + std::f32::consts::FRAC_PI_2).abs() < 1e-6,
            "pi/2 folds to -pi/2"
        );
        assert_eq!((gs[0].opening_px, gs[0].jaw_px), (30.0, 15.0));

        let cfg2 = PostConfig {
            min_quality: Some(0.5),
            top_k: 2,
            ..cfg.clone()
        };
        assert_eq!(detect_grasps(&maps, &cfg2).unwrap().len(), 2);
        // The two grasps 6 px apart, 30 px long, overlap heavily: NMS keeps the better.
        let cfg3 = PostConfig {
            nms_iou: Some(0.3),
            ..cfg.clone()
        };
        let qs: Vec<f32> = detect_grasps(&maps, &cfg3)
            .unwrap()
            .iter()
            .map(|g| g.quality)
            .collect();
        assert_eq!(qs, vec![0.9, 0.6, 0.3]);
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let a = Map2::filled(4, 4, 0.0);
        let b = Map2::filled(4, 5, 0.0);
        assert!(post_process_maps(&a, &a, &b, &a, &PostConfig::default()).is_err());
        let maps = PostMaps {
            q: a.clone(),
            angle: a.clone(),
            width: b,
        };
        assert!(detect_grasps(&maps, &PostConfig::default()).is_err());
    }
}
