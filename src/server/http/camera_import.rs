//! `PUT /v1/cameras/{id}` as an import of calibration files, beside the plain
//! profile PUT of the parent module. Two shapes, one service call
//! ([`DetectService::import_camera`](crate::service::DetectService)):
//! - a JSON body with an `import` object (`intrinsics`, `intrinsics_format`,
//!   `extrinsics`, `extrinsics_format`: file contents and format names) and,
//!   for a new camera, the fields no calibration file holds (`depth_scale`,
//!   `gripper`, `robot_frame_id`, `frame_id`, `description`);
//! - the calibration file itself as the body (`application/yaml`,
//!   `application/xml`, `text/plain`, ...), its format named by `?format=`
//!   (which also says whether it is the intrinsics or the extrinsics).

use axum::http::StatusCode;
use axum::response::Response;
use serde::Deserialize;

use super::{json_response, ApiError, ApiResult, AppState};
use crate::calibration::{ExtrinsicsFormat, ImportOptions, IntrinsicsFormat};
use crate::geometry::Gripper;
use crate::service::{CameraImport, ImportOutcome, ServiceError};

/// Content types a calibration file may come as.
pub(super) fn is_calibration_type(ctype: &str) -> bool {
    let base = ctype.split(';').next().unwrap_or("").trim();
    matches!(
        base,
        "application/yaml"
            | "application/x-yaml"
            | "text/yaml"
            | "text/x-yaml"
            | "application/xml"
            | "text/xml"
            | "text/plain"
    )
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportBody {
    #[serde(default)]
    id: Option<String>,
    import: ImportFiles,
    #[serde(default)]
    depth_scale: Option<f64>,
    #[serde(default)]
    gripper: Option<Gripper>,
    #[serde(default)]
    robot_frame_id: Option<String>,
    #[serde(default)]
    frame_id: Option<String>,
    #[serde(default)]
    description: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportFiles {
    #[serde(default)]
    intrinsics: Option<String>,
    #[serde(default)]
    intrinsics_format: Option<String>,
    #[serde(default)]
    extrinsics: Option<String>,
    #[serde(default)]
    extrinsics_format: Option<String>,
}

fn answer(out: ImportOutcome) -> Response {
    let status = if out.created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    json_response(
        status,
        &serde_json::json!({ "camera": out.profile, "created": out.created, "notes": out.notes }),
    )
}

/// The JSON shape; `v` is the parsed body, which has an `import` key.
pub(super) async fn from_json(
    s: &AppState,
    id: String,
    v: serde_json::Value,
) -> ApiResult<Response> {
    let b: ImportBody = serde_json::from_value(v)
        .map_err(|e| ServiceError::invalid(format!("camera import: {e}")))?;
    if let Some(body_id) = b.id.as_deref().filter(|b| *b != id) {
        return Err(ServiceError::invalid(format!(
            "body id {body_id:?} differs from the path's {id:?}"
        ))
        .into());
    }
    let req = CameraImport {
        intrinsics: b.import.intrinsics,
        intrinsics_format: b.import.intrinsics_format,
        extrinsics: b.import.extrinsics,
        extrinsics_format: b.import.extrinsics_format,
        options: ImportOptions {
            depth_scale: b.depth_scale,
            gripper: b.gripper,
            robot_frame_id: b.robot_frame_id,
            frame_id: b.frame_id,
            description: b.description,
        },
    };
    Ok(answer(s.svc.import_camera(id, req).await?))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawQuery {
    format: Option<String>,
}

/// The raw-file shape: the body is one calibration file of `?format=`.
pub(super) async fn from_file(
    s: &AppState,
    id: String,
    query: Option<&str>,
    body: &[u8],
) -> ApiResult<Response> {
    let q: RawQuery = serde_urlencoded_query(query)?;
    let format = q.format.ok_or_else(|| {
        ServiceError::invalid(
            "a calibration file as the body needs ?format= (ros, ros2, opencv-yaml, opencv-xml, \
             realsense for intrinsics; matrix, handeye, static-transform for extrinsics), or send \
             JSON with an `import` object",
        )
    })?;
    let text = std::str::from_utf8(body)
        .map_err(|_| ServiceError::invalid("the calibration file is not UTF-8 text"))?
        .to_string();
    let mut req = CameraImport::default();
    if format.parse::<IntrinsicsFormat>().is_ok() {
        req.intrinsics = Some(text);
        req.intrinsics_format = Some(format);
    } else if format.parse::<ExtrinsicsFormat>().is_ok() {
        req.extrinsics = Some(text);
        req.extrinsics_format = Some(format);
    } else {
        return Err(ServiceError::invalid(format!(
            "unknown calibration format {format:?}: ros, ros2, opencv-yaml, opencv-xml, realsense, \
             matrix, handeye or static-transform"
        ))
        .into());
    }
    Ok(answer(s.svc.import_camera(id, req).await?))
}

fn serde_urlencoded_query<T: serde::de::DeserializeOwned>(q: Option<&str>) -> ApiResult<T> {
    let uri: axum::http::Uri = format!("/?{}", q.unwrap_or(""))
        .parse()
        .map_err(|_| ApiError::from(ServiceError::invalid("malformed query string")))?;
    axum::extract::Query::<T>::try_from_uri(&uri)
        .map(|axum::extract::Query(t)| t)
        .map_err(|e| ServiceError::invalid(format!("query: {e}")).into())
}
