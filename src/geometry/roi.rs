//! Where in the image a camera's grasps are searched for: a profile may name
//! an image rectangle (`roi = [x, y, width, height]`) or `roi = "workspace"`,
//! the bounding rectangle of its robot-frame workspace box projected into the
//! image. Deployment then crops there instead of at the image centre (the
//! network sees that region resized to its input size). `roi = "full"` has
//! the network search the whole frame at native scale instead.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::profile::CameraProfile;
use crate::error::{Error, Result};

/// Smallest region side accepted: below it the network input would be mostly
/// interpolation.
pub const MIN_ROI_SIDE_PX: u32 = 16;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ProfileRoi {
    /// `[x, y, width, height]` in image pixels.
    Rect([u32; 4]),
    /// Derived from another part of the profile.
    Derived(RoiSource),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RoiSource {
    /// The workspace box's eight corners projected (with the lens model) into
    /// the image; their bounding rectangle, clamped to the image.
    Workspace,
    /// The whole frame at native scale (`--geometry full`): no rectangle.
    Full,
}

/// Where a profile has its grasps searched for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraView {
    /// `[x, y, width, height]` in image pixels, resized to the network size.
    Rect([u32; 4]),
    /// The whole frame at native scale.
    FullFrame,
}

impl CameraView {
    /// The network view it stands for, for a network of `spec`.
    pub fn input_geometry(
        self,
        spec: &crate::model::ModelSpec,
    ) -> crate::preprocess::InputGeometry {
        use crate::preprocess::InputGeometry;
        match self {
            CameraView::FullFrame => InputGeometry::full_for(spec),
            CameraView::Rect([x, y, w, h]) => InputGeometry::Roi {
                x: x as usize,
                y: y as usize,
                width: w as usize,
                height: h as usize,
            },
        }
    }
}

/// What a profile's `roi` stands for, validated; `None` without a `roi`.
pub fn detection_region(p: &CameraProfile) -> Result<Option<CameraView>> {
    let r = match p.roi {
        None => return Ok(None),
        Some(ProfileRoi::Derived(RoiSource::Full)) => return Ok(Some(CameraView::FullFrame)),
        Some(ProfileRoi::Rect(r)) => r,
        Some(ProfileRoi::Derived(RoiSource::Workspace)) => workspace_region(p)?,
    };
    let [x, y, w, h] = r;
    let fits = u64::from(x) + u64::from(w) <= u64::from(p.width)
        && u64::from(y) + u64::from(h) <= u64::from(p.height);
    if !fits || w < MIN_ROI_SIDE_PX || h < MIN_ROI_SIDE_PX {
        return Err(Error::Config(format!(
            "roi {w}x{h} at ({x}, {y}) must lie inside the {}x{} image with sides of at least \
             {MIN_ROI_SIDE_PX} px",
            p.width, p.height
        )));
    }
    Ok(Some(CameraView::Rect(r)))
}

fn workspace_region(p: &CameraProfile) -> Result<[u32; 4]> {
    let ws = p
        .workspace
        .ok_or_else(|| Error::Config("roi = \"workspace\" needs a [workspace] box".into()))?;
    let camera_from_robot = p.t_robot_camera()?.inverse();
    let cam = p.camera();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for corner in 0..8 {
        let pick = |axis: usize| {
            if corner >> axis & 1 == 0 {
                ws.min[axis]
            } else {
                ws.max[axis]
            }
        };
        let robot = Point3::new(pick(0), pick(1), pick(2));
        let px = cam.project(&(camera_from_robot * robot)).ok_or_else(|| {
            Error::Config(format!(
                "roi = \"workspace\": the workspace corner {:?} is behind the camera; \
                     give the region as roi = [x, y, width, height]",
                [robot.x, robot.y, robot.z]
            ))
        })?;
        for i in 0..2 {
            lo[i] = lo[i].min(px[i]);
            hi[i] = hi[i].max(px[i]);
        }
    }
    let (w, h) = (f64::from(p.width), f64::from(p.height));
    let x0 = lo[0].floor().clamp(0.0, w);
    let y0 = lo[1].floor().clamp(0.0, h);
    let x1 = hi[0].ceil().clamp(0.0, w);
    let y1 = hi[1].ceil().clamp(0.0, h);
    if x1 - x0 < f64::from(MIN_ROI_SIDE_PX) || y1 - y0 < f64::from(MIN_ROI_SIDE_PX) {
        return Err(Error::Config(format!(
            "roi = \"workspace\": the workspace projects to pixels x {:.0}..{:.0}, y {:.0}..{:.0}, \
             which leaves less than {MIN_ROI_SIDE_PX} px of the {}x{} image",
            lo[0], hi[0], lo[1], hi[1], p.width, p.height
        )));
    }
    Ok([x0 as u32, y0 as u32, (x1 - x0) as u32, (y1 - y0) as u32])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1 m above the robot origin, looking straight down (optical z = -robot z,
    /// optical y = -robot y), fx = fy = 500 on 640x480.
    fn top_down() -> CameraProfile {
        CameraProfile::from_toml_str(
            r#"
id = "top"
frame_id = "cam_optical"
robot_frame_id = "base_link"
width = 640
height = 480
depth_scale = 0.001
[intrinsics]
fx = 500.0
fy = 500.0
cx = 320.0
cy = 240.0
[extrinsics]
translation = [0.0, 0.0, 1.0]
rotation_xyzw = [1.0, 0.0, 0.0, 0.0]
[gripper]
max_opening_m = 0.085
jaw_length_m = 0.02
[workspace]
min = [-0.2, -0.1, 0.0]
max = [0.2, 0.1, 0.5]
"#,
        )
        .unwrap()
    }

    #[test]
    fn a_workspace_box_projects_to_the_bounding_rectangle_of_its_corners() {
        let mut p = top_down();
        p.roi = Some(ProfileRoi::Derived(RoiSource::Workspace));
        // The box top (z = 0.5) is 0.5 m away: +-0.2 m -> +-200 px, +-0.1 m -> +-100 px;
        // its bottom, 1 m away, projects inside that.
        assert_eq!(
            detection_region(&p).unwrap(),
            Some(CameraView::Rect([120, 140, 400, 200]))
        );
        // A box reaching past the image edge is clamped to it.
        p.workspace.as_mut().unwrap().max[0] = 0.4;
        assert_eq!(
            detection_region(&p).unwrap(),
            Some(CameraView::Rect([120, 140, 520, 200]))
        );
        // A corner above the camera cannot be projected.
        p.workspace.as_mut().unwrap().max[2] = 1.5;
        let e = detection_region(&p).unwrap_err().to_string();
        assert!(e.contains("behind the camera"), "{e}");
        p.workspace = None;
        assert!(detection_region(&p)
            .unwrap_err()
            .to_string()
            .contains("needs a [workspace]"));
    }

    #[test]
    fn rectangles_must_fit_and_both_forms_read_from_toml() {
        let mut p = top_down();
        assert_eq!(detection_region(&p).unwrap(), None);
        p.roi = Some(ProfileRoi::Rect([100, 80, 400, 300]));
        assert_eq!(
            detection_region(&p).unwrap(),
            Some(CameraView::Rect([100, 80, 400, 300]))
        );
        let text = p.to_toml_string().unwrap();
        assert!(text.contains("roi = [100, 80, 400, 300]"), "{text}");
        assert_eq!(CameraProfile::from_toml_str(&text).unwrap(), p);
        for bad in [[300, 80, 400, 300], [0, 0, 8, 300]] {
            p.roi = Some(ProfileRoi::Rect(bad));
            assert!(p
                .validate()
                .unwrap_err()
                .to_string()
                .contains("must lie inside"));
        }
        p.roi = Some(ProfileRoi::Derived(RoiSource::Workspace));
        let text = p.to_toml_string().unwrap();
        assert!(text.contains("roi = \"workspace\""), "{text}");
        assert_eq!(CameraProfile::from_toml_str(&text).unwrap(), p);
        assert!(CameraProfile::from_toml_str(&text.replace("\"workspace\"", "\"table\"")).is_err());
        // roi = "full": the whole frame, no rectangle to check.
        let text = text.replace("\"workspace\"", "\"full\"");
        let full = CameraProfile::from_toml_str(&text).unwrap();
        assert_eq!(full.roi, Some(ProfileRoi::Derived(RoiSource::Full)));
        assert_eq!(
            detection_region(&full).unwrap(),
            Some(CameraView::FullFrame)
        );
        assert!(full.to_toml_string().unwrap().contains("roi = \"full\""));
    }
}
