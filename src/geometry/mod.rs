//! Camera models and robot-frame grasp poses (pure functions on nalgebra types).
//!
//! [`CameraProfile`] is the configuration (TOML on disk, JSON over the API);
//! [`CameraRig`] is a validated profile ready for [`CameraRig::grasp_pose`].

pub mod camera;
pub mod depth;
pub mod distortion;
pub mod pose;
pub mod profile;
pub mod roi;

pub use camera::{Intrinsics, PinholeCamera};
pub use depth::{depth_from_u16, window_median};
pub use distortion::Distortion;
pub use pose::{
    canonical_xyzw, grasp_pose, normalize_yaw, top_down_orientation, CameraRig, FilterReason,
    GraspPose, GraspPoseResult,
};
pub use profile::{CameraProfile, Extrinsics, Gripper, Workspace};
pub use roi::{detection_region, CameraView, ProfileRoi, RoiSource};
