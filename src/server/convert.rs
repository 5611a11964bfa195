//! Proto <-> service types. Pure functions: no I/O, no status picking beyond
//! "this field is malformed" (INVALID_ARGUMENT via `ServiceError::invalid`).

use crate::geometry::pose::GraspPose as CorePose;
use crate::geometry::profile::{Extrinsics, Gripper, Workspace};
use crate::geometry::{camera::Intrinsics, distortion::Distortion, CameraProfile};
use crate::geometry::{ProfileRoi, RoiSource};
use crate::pipeline::Detection;
use crate::proto::v1 as pb;
use crate::service::{
    DetectInput, DetectOutcome, ImageEncoding, ImageInput, RequestView, Roi, ServiceError,
};

fn encoding(img: &pb::Image) -> Result<ImageEncoding, ServiceError> {
    // Zero sizes are refused by the service, the same way for both transports.
    let (width, height) = (img.width as usize, img.height as usize);
    use pb::ImageEncoding as E;
    match E::try_from(img.encoding) {
        Ok(E::Unspecified) => Ok(ImageEncoding::Auto),
        Ok(E::Png) => Ok(ImageEncoding::Png),
        Ok(E::Jpeg) => Ok(ImageEncoding::Jpeg),
        Ok(E::Png16) => Ok(ImageEncoding::Png16),
        Ok(E::TiffF32) => Ok(ImageEncoding::TiffF32),
        Ok(E::RawU16) => Ok(ImageEncoding::RawU16 { width, height }),
        Ok(E::RawF32) => Ok(ImageEncoding::RawF32 { width, height }),
        Ok(E::RawRgb8) => Ok(ImageEncoding::RawRgb8 { width, height }),
        Err(_) => Err(ServiceError::invalid(format!(
            "unknown image encoding {}",
            img.encoding
        ))),
    }
}

fn image(img: Option<pb::Image>) -> Result<Option<ImageInput>, ServiceError> {
    let Some(img) = img else { return Ok(None) };
    if img.data.is_empty() {
        return Ok(None);
    }
    let encoding = encoding(&img)?;
    let (w, h) = (img.width as usize, img.height as usize);
    Ok(Some(ImageInput::with_declared(img.data, encoding, w, h)))
}

fn opt(s: String) -> Option<String> {
    (!s.is_empty()).then_some(s)
}

/// `deadline` comes from the transport (gRPC timeout), not the message.
pub fn detect_input(
    r: pb::DetectRequest,
    deadline: Option<tokio::time::Instant>,
) -> Result<DetectInput, ServiceError> {
    Ok(DetectInput {
        camera_id: opt(r.camera_id),
        rgb: image(r.rgb)?,
        depth: image(r.depth)?,
        depth_scale: r.depth_scale,
        top_k: r.top_k,
        min_quality: r.min_quality,
        roi: r.roi.map(|r| Roi {
            x: r.x,
            y: r.y,
            width: r.width,
            height: r.height,
        }),
        view: match pb::Geometry::try_from(r.geometry) {
            Ok(pb::Geometry::Unspecified) => None,
            Ok(pb::Geometry::Crop) => Some(RequestView::Crop),
            Ok(pb::Geometry::Resize) => Some(RequestView::Resize),
            Ok(pb::Geometry::Full) => Some(RequestView::Full),
            Err(_) => {
                return Err(ServiceError::invalid(format!(
                    "geometry {} is not a Geometry value",
                    r.geometry
                )))
            }
        },
        request_id: opt(r.request_id),
        client_id: opt(r.client_id),
        principal: None,
        deadline,
        protocol: "grpc",
        want_maps: false,
        trace_parent: None,
    })
}

fn pose(p: &CorePose) -> pb::GraspPose {
    let [x, y, z] = p.position_m;
    let [qx, qy, qz, qw] = p.orientation_xyzw;
    pb::GraspPose {
        frame_id: p.frame_id.clone(),
        position: Some(pb::Vec3 { x, y, z }),
        orientation: Some(pb::Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
        yaw_rad: p.yaw_rad,
        opening_m: p.opening_m,
        depth_m: p.depth_m,
    }
}

/// The snake_case name of a filter reason (its serde tag).
fn reason_name(r: &crate::geometry::pose::FilterReason) -> String {
    serde_json::to_value(r)
        .ok()
        .and_then(|v| v["reason"].as_str().map(str::to_owned))
        .unwrap_or_default()
}

pub fn grasp(d: &Detection) -> pb::Grasp {
    let g = &d.image;
    pb::Grasp {
        quality: g.quality,
        center_x: g.center_x,
        center_y: g.center_y,
        angle_rad: g.angle_rad,
        opening_px: g.opening_px,
        jaw_px: g.jaw_px,
        corners: g
            .corners()
            .iter()
            .map(|&[x, y]| pb::Point2 { x, y })
            .collect(),
        pose: d.pose.as_ref().and_then(|p| p.pose.as_ref()).map(pose),
        filtered_reason: d
            .pose
            .as_ref()
            .and_then(|p| p.filtered_reason.as_ref())
            .map(reason_name)
            .unwrap_or_default(),
    }
}

pub fn detect_response(o: &DetectOutcome) -> pb::DetectResponse {
    let t = &o.timings;
    pb::DetectResponse {
        grasps: o.detections.iter().map(grasp).collect(),
        camera_id: o.camera_id.clone().unwrap_or_default(),
        model_id: o.model_id.clone(),
        timings: Some(pb::Timings {
            decode_us: t.decode_us,
            queue_us: t.queue_us,
            inference_us: t.inference_us,
            postprocess_us: t.postprocess_us,
            total_us: t.total_us,
        }),
        batch_size: o.batch_size as u32,
        request_id: o.request_id.clone().unwrap_or_default(),
        stale_frames_dropped: 0,
    }
}

fn vec3(v: [f64; 3]) -> pb::Vec3 {
    pb::Vec3 {
        x: v[0],
        y: v[1],
        z: v[2],
    }
}

fn arr3(v: Option<pb::Vec3>) -> [f64; 3] {
    v.map(|v| [v.x, v.y, v.z]).unwrap_or_default()
}

/// The proto has no `matrix` form: a matrix profile is sent as translation +
/// quaternion of the same (validated) transform.
pub fn camera_to_proto(c: &CameraProfile) -> pb::CameraProfile {
    let (t, q) = match c.extrinsics.isometry() {
        Ok(iso) => {
            let t = iso.translation.vector;
            let q = iso.rotation.quaternion().coords; // (i, j, k, w)
            ([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
        }
        Err(_) => (
            c.extrinsics.translation.unwrap_or_default(),
            c.extrinsics.rotation_xyzw.unwrap_or_default(),
        ),
    };
    pb::CameraProfile {
        id: c.id.clone(),
        frame_id: c.frame_id.clone(),
        robot_frame_id: c.robot_frame_id.clone(),
        width: c.width,
        height: c.height,
        fx: c.intrinsics.fx,
        fy: c.intrinsics.fy,
        cx: c.intrinsics.cx,
        cy: c.intrinsics.cy,
        distortion: c.distortion.map(|d| pb::Distortion {
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
        }),
        depth_scale: c.depth_scale,
        translation: Some(vec3(t)),
        rotation_xyzw: Some(pb::Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
        gripper: Some(pb::Gripper {
            max_opening_m: c.gripper.max_opening_m,
            jaw_length_m: c.gripper.jaw_length_m,
            min_opening_m: c.gripper.min_opening_m,
        }),
        workspace: c.workspace.map(|w| pb::Workspace {
            min: Some(vec3(w.min)),
            max: Some(vec3(w.max)),
        }),
        roi: match c.roi {
            Some(ProfileRoi::Rect(r)) => r.to_vec(),
            _ => Vec::new(),
        },
        roi_from_workspace: matches!(c.roi, Some(ProfileRoi::Derived(RoiSource::Workspace))),
        roi_full_frame: matches!(c.roi, Some(ProfileRoi::Derived(RoiSource::Full))),
        depth_window_px: c.depth_window_px,
        description: c.description.clone().unwrap_or_default(),
    }
}

/// Validation (focal lengths, rotation, ids) is the registry's job on put.
pub fn camera_from_proto(c: pb::CameraProfile) -> Result<CameraProfile, ServiceError> {
    let q = c
        .rotation_xyzw
        .ok_or_else(|| ServiceError::invalid("camera.rotation_xyzw is required"))?;
    let g = c
        .gripper
        .ok_or_else(|| ServiceError::invalid("camera.gripper is required"))?;
    Ok(CameraProfile {
        id: c.id,
        frame_id: c.frame_id,
        robot_frame_id: c.robot_frame_id,
        width: c.width,
        height: c.height,
        depth_scale: c.depth_scale,
        depth_window_px: if c.depth_window_px == 0 {
            5
        } else {
            c.depth_window_px
        },
        description: opt(c.description),
        intrinsics: Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        },
        distortion: c.distortion.map(|d| Distortion {
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
        }),
        extrinsics: Extrinsics {
            translation: Some(arr3(c.translation)),
            rotation_xyzw: Some([q.x, q.y, q.z, q.w]),
            matrix: None,
        },
        gripper: Gripper {
            max_opening_m: g.max_opening_m,
            jaw_length_m: g.jaw_length_m,
            min_opening_m: g.min_opening_m,
        },
        workspace: c.workspace.map(|w| Workspace {
            min: arr3(w.min),
            max: arr3(w.max),
        }),
        roi: match (c.roi.as_slice(), c.roi_from_workspace, c.roi_full_frame) {
            ([], false, false) => None,
            ([], true, false) => Some(ProfileRoi::Derived(RoiSource::Workspace)),
            ([], false, true) => Some(ProfileRoi::Derived(RoiSource::Full)),
            (&[x, y, w, h], false, false) => Some(ProfileRoi::Rect([x, y, w, h])),
            (r, false, false) => {
                return Err(ServiceError::invalid(format!(
                    "camera.roi has {} values, expected 4 (x, y, width, height)",
                    r.len()
                )))
            }
            _ => {
                return Err(ServiceError::invalid(
                    "camera.roi, camera.roi_from_workspace and camera.roi_full_frame are exclusive",
                ))
            }
        },
    })
}
