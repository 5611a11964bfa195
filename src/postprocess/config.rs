//! Post-processing settings. The defaults are the reference code's constants
//! (ggcnn / robotic-grasping `post_process_output` + `detect_grasps`) except
//! for what the angle Gaussian smooths (`AngleSmoothing`): the reference's
//! choice turns vertical grasps horizontal, so the service does not copy it;
//! [`PostConfig::reference`] is the reference exactly, for parity checks.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PostConfig {
    /// Gaussian sigma (px) for the quality map. f64 like the Python floats it mirrors.
    pub q_sigma: f64,
    /// Gaussian sigma (px) for the angle map.
    pub angle_sigma: f64,
    /// Gaussian sigma (px) for the width map.
    pub width_sigma: f64,
    /// Kernel radius in sigmas (scipy `truncate`).
    pub truncate: f64,
    /// Raw width output -> pixels. Applied in f32, as numpy does to a float32 map.
    pub width_scale: f32,
    /// Peak spacing (Chebyshev px) and half-size of the local-maximum window.
    pub min_distance: usize,
    /// Peaks must be strictly above this (compared in f32, as numpy does).
    pub threshold_abs: f32,
    /// Border band (px) without peaks; `None` = skimage's default (`min_distance`).
    pub exclude_border: Option<usize>,
    /// How many grasps to return at most.
    pub top_k: usize,
    /// Rotated-rectangle NMS: drop a grasp whose IoU with a better kept one exceeds this.
    pub nms_iou: Option<f32>,
    /// Jaw size as a fraction of the opening (the reference uses length / 2).
    pub jaw_ratio: f32,
    /// Drop grasps whose quality is below this.
    pub min_quality: Option<f32>,
    /// What the angle Gaussian (`angle_sigma`) smooths.
    pub angle_smoothing: AngleSmoothing,
}

/// What the angle map's Gaussian smooths.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum AngleSmoothing {
    /// The reference's: the angle map `atan2(sin 2θ, cos 2θ) / 2` itself.
    /// Across the ±90° wrap (a vertical grasp, where sin 2θ changes sign from
    /// pixel to pixel) it averages +89° and -89° to about 0°, a horizontal
    /// grasp across the object.
    Angle,
    /// The `cos 2θ` and `sin 2θ` maps, the angle taken after: the same blur
    /// away from the wrap, and a vertical grasp stays vertical. The default.
    Vector,
}

impl Default for PostConfig {
    fn default() -> Self {
        PostConfig {
            q_sigma: 2.0,
            angle_sigma: 2.0,
            width_sigma: 1.0,
            truncate: 4.0,
            width_scale: 150.0,
            min_distance: 20,
            threshold_abs: 0.2,
            exclude_border: None,
            top_k: 5,
            nms_iou: None,
            jaw_ratio: 0.5,
            min_quality: None,
            angle_smoothing: AngleSmoothing::Vector,
        }
    }
}

impl PostConfig {
    /// The reference code's post-processing exactly (parity with its grasps).
    pub fn reference() -> Self {
        PostConfig {
            angle_smoothing: AngleSmoothing::Angle,
            ..PostConfig::default()
        }
    }
}

impl PostConfig {
    /// Rejects values the reference would reject or that make no sense.
    pub fn validate(&self) -> Result<()> {
        let sigmas = [
            ("q_sigma", self.q_sigma),
            ("angle_sigma", self.angle_sigma),
            ("width_sigma", self.width_sigma),
            ("truncate", self.truncate),
        ];
        for (name, v) in sigmas {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Config(format!(
                    "postprocess.{name} must be >= 0, got {v}"
                )));
            }
        }
        if !self.width_scale.is_finite() {
            return Err(Error::Config(
                "postprocess.width_scale must be finite".into(),
            ));
        }
        if !self.threshold_abs.is_finite() {
            return Err(Error::Config(
                "postprocess.threshold_abs must be finite".into(),
            ));
        }
        if !(self.jaw_ratio.is_finite() && self.jaw_ratio >= 0.0) {
            return Err(Error::Config("postprocess.jaw_ratio must be >= 0".into()));
        }
        if let Some(t) = self.nms_iou {
            if !(0.0..=1.0).contains(&t) {
                return Err(Error::Config(format!(
                    "postprocess.nms_iou must be in [0, 1], got {t}"
                )));
            }
        }
        if let Some(q) = self.min_quality {
            if q.is_nan() {
                return Err(Error::Config("postprocess.min_quality is NaN".into()));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_keeps_defaults_and_validates() {
        let c: PostConfig = toml::from_str("top_k = 3\nnms_iou = 0.25\n").unwrap();
        assert_eq!(c.top_k, 3);
        assert_eq!(c.nms_iou, Some(0.25));
        assert_eq!(c.min_distance, 20);
        assert!(c.validate().is_ok());
        let bad = PostConfig {
            q_sigma: -1.0,
            ..PostConfig::default()
        };
        assert!(bad.validate().is_err());
        let bad = PostConfig {
            nms_iou: Some(1.5),
            ..PostConfig::default()
        };
        assert!(bad.validate().is_err());
        assert!(toml::from_str::<PostConfig>("topk = 3").is_err());
    }
}
