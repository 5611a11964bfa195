//! HTTP front end (axum). Bodies are read here with the configured limit so an
//! oversize body is a JSON 413 like every other error, not a bare rejection.

use axum::body::{to_bytes, Body};
use axum::extract::{DefaultBodyLimit, FromRequest, Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Extension;
use axum::Router;
use base64::Engine as _;
use serde::Deserialize;
use tokio::time::{Duration, Instant};

mod camera_import;

use super::AppState;
use crate::geometry::CameraProfile;
use crate::render;
use crate::security::{Access, Scope};
use crate::service::{DetectInput, ImageEncoding, ImageInput, Roi, ServiceError};

pub(crate) fn router(state: AppState) -> Router {
    let limit = state.max_body_bytes;
    Router::new()
        .route("/v1/detect", axum::routing::post(detect))
        .route("/v1/cameras", get(list_cameras))
        .route(
            "/v1/cameras/{id}",
            get(get_camera).put(put_camera).delete(delete_camera),
        )
        .route("/v1/model", get(model))
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .merge(super::oip::routes())
        // Multipart re-reads the already bounded body; keep axum's own cap above it.
        .layer(DefaultBodyLimit::max(limit.saturating_add(1)))
        .with_state(state)
}

/// An error answer: `{"error", "kind"}` with the table's status.
pub(crate) struct ApiError {
    status: StatusCode,
    kind: &'static str,
    message: String,
    retry_after: Option<u64>,
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        ApiError {
            status: StatusCode::from_u16(e.http_status())
                .unwrap_or(StatusCode::INTERNAL_SERVER_ERROR),
            kind: e.kind(),
            message: e.to_string(),
            retry_after: e.retry_after_secs(),
        }
    }
}

impl ApiError {
    fn unsupported(msg: impl Into<String>) -> ApiError {
        ApiError {
            status: StatusCode::UNSUPPORTED_MEDIA_TYPE,
            kind: "unsupported_media_type",
            message: msg.into(),
            retry_after: None,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({ "error": self.message, "kind": self.kind }).to_string();
        let mut r = (
            self.status,
            [(header::CONTENT_TYPE, "application/json")],
            body,
        )
            .into_response();
        if let Some(s) = self.retry_after {
            r.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        r
    }
}

pub(crate) type ApiResult<T> = Result<T, ApiError>;

/// A service error as the HTTP front end answers it (status, JSON body,
/// Retry-After), for the layers in front of the handlers too.
pub(crate) fn error_response(e: ServiceError) -> Response {
    ApiError::from(e).into_response()
}

pub(crate) fn json_response(status: StatusCode, v: &impl serde::Serialize) -> Response {
    match serde_json::to_string(v) {
        Ok(s) => (status, [(header::CONTENT_TYPE, "application/json")], s).into_response(),
        Err(e) => {
            ApiError::from(ServiceError::Internal(format!("serialising: {e}"))).into_response()
        }
    }
}

/// Counts the request under its route template and answers.
pub(crate) fn finish(s: &AppState, route: &str, t0: Instant, r: ApiResult<Response>) -> Response {
    let resp = r.unwrap_or_else(IntoResponse::into_response);
    s.svc.metrics().record_request(
        "http",
        route,
        resp.status().as_str(),
        t0.elapsed().as_secs_f64(),
    );
    resp
}

/// What the front door found out about the caller: the token's name (the
/// rate-limit key) and the W3C trace context.
pub(crate) fn caller_of(req: &Request) -> (Option<String>, Option<opentelemetry::Context>) {
    let principal = req
        .extensions()
        .get::<Access>()
        .and_then(|a| a.principal().map(str::to_owned));
    let parent = req
        .extensions()
        .get::<crate::telemetry::TraceParent>()
        .map(|p| p.0.clone());
    (principal, parent)
}

pub(crate) async fn read_body(body: Body, limit: usize) -> ApiResult<axum::body::Bytes> {
    to_bytes(body, limit).await.map_err(|e| {
        // to_bytes reports the limit as a LengthLimitError somewhere in the chain.
        let over = std::error::Error::source(&e)
            .map(|s| s.to_string().contains("length limit"))
            .unwrap_or(false)
            || e.to_string().contains("length limit");
        if over {
            ServiceError::PayloadTooLarge(format!("body over the {limit} byte limit")).into()
        } else {
            ServiceError::invalid(format!("reading the body: {e}")).into()
        }
    })
}

fn deadline(h: &HeaderMap, t0: Instant) -> ApiResult<Option<Instant>> {
    let Some(v) = h.get("x-deadline-ms") else {
        return Ok(None);
    };
    let ms: u64 = v
        .to_str()
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .ok_or_else(|| ServiceError::invalid("x-deadline-ms must be whole milliseconds"))?;
    Ok(Some(t0 + Duration::from_millis(ms)))
}

#[derive(Deserialize)]
#[serde(untagged)]
enum JsonImage {
    Base64(String),
    Full {
        data: String,
        #[serde(default)]
        encoding: Option<String>,
        #[serde(default)]
        width: usize,
        #[serde(default)]
        height: usize,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonDetect {
    camera_id: Option<String>,
    rgb: Option<JsonImage>,
    depth: Option<JsonImage>,
    depth_scale: Option<f64>,
    #[serde(default)]
    top_k: u32,
    min_quality: Option<f32>,
    roi: Option<[u32; 4]>,
    /// "crop", "resize" or "full".
    geometry: Option<String>,
    request_id: Option<String>,
    client_id: Option<String>,
}

fn parse_encoding(name: Option<&str>, w: usize, h: usize) -> Result<ImageEncoding, ServiceError> {
    let (width, height) = (w, h);
    Ok(match name.unwrap_or("auto") {
        "auto" | "" => ImageEncoding::Auto,
        "png" => ImageEncoding::Png,
        "jpeg" | "jpg" => ImageEncoding::Jpeg,
        "png16" => ImageEncoding::Png16,
        "tiff_f32" | "tiff" => ImageEncoding::TiffF32,
        "raw_u16" => ImageEncoding::RawU16 { width, height },
        "raw_f32" => ImageEncoding::RawF32 { width, height },
        "raw_rgb8" => ImageEncoding::RawRgb8 { width, height },
        other => {
            return Err(ServiceError::invalid(format!(
                "unknown image encoding {other:?}"
            )))
        }
    })
}

fn json_image(what: &str, img: Option<JsonImage>) -> Result<Option<ImageInput>, ServiceError> {
    let (data, encoding, (w, h)) = match img {
        None => return Ok(None),
        Some(JsonImage::Base64(d)) => (d, ImageEncoding::Auto, (0, 0)),
        Some(JsonImage::Full {
            data,
            encoding,
            width,
            height,
        }) => (
            data,
            parse_encoding(encoding.as_deref(), width, height)?,
            (width, height),
        ),
    };
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(data.as_bytes())
        .map_err(|e| ServiceError::invalid(format!("{what}: not base64: {e}")))?;
    Ok(Some(ImageInput::with_declared(bytes, encoding, w, h)))
}

/// The JSON body of `POST /v1/detect` as a request (public for the fuzz targets).
pub fn from_json(bytes: &[u8]) -> Result<DetectInput, ServiceError> {
    let j: JsonDetect = serde_json::from_slice(bytes)
        .map_err(|e| ServiceError::invalid(format!("malformed JSON: {e}")))?;
    Ok(DetectInput {
        camera_id: j.camera_id,
        rgb: json_image("rgb", j.rgb)?,
        depth: json_image("depth", j.depth)?,
        depth_scale: j.depth_scale,
        top_k: j.top_k,
        min_quality: j.min_quality,
        roi: j.roi.map(|[x, y, width, height]| Roi {
            x,
            y,
            width,
            height,
        }),
        view: j.geometry.as_deref().map(str::parse).transpose()?,
        request_id: j.request_id,
        client_id: j.client_id,
        principal: None,
        deadline: None,
        want_maps: false,
        trace_parent: None,
        protocol: "http",
    })
}

/// A multipart `POST /v1/detect` body as a request, given its content type
/// (public for the fuzz targets).
pub async fn from_multipart_body(
    content_type: &str,
    body: axum::body::Bytes,
) -> Result<DetectInput, ServiceError> {
    let req = axum::http::Request::builder()
        .method("POST")
        .uri("/v1/detect")
        .header(header::CONTENT_TYPE, content_type)
        .body(Body::from(body))
        .map_err(|e| ServiceError::invalid(format!("multipart: {e}")))?;
    from_multipart(req).await
}

async fn from_multipart(req: Request) -> Result<DetectInput, ServiceError> {
    let mut mp = axum::extract::Multipart::from_request(req, &())
        .await
        .map_err(|e| ServiceError::invalid(format!("multipart: {e}")))?;
    let mut input = DetectInput {
        protocol: "http",
        ..DetectInput::default()
    };
    let bad = |e: axum::extract::multipart::MultipartError| {
        ServiceError::invalid(format!("multipart: {e}"))
    };
    while let Some(field) = mp.next_field().await.map_err(bad)? {
        let name = field.name().unwrap_or_default().to_owned();
        let data = field.bytes().await.map_err(bad)?;
        let text = || {
            std::str::from_utf8(&data)
                .map(|s| s.trim().to_owned())
                .map_err(|_| ServiceError::invalid(format!("field {name:?} is not UTF-8")))
        };
        let num_err = |_: std::num::ParseIntError| {
            ServiceError::invalid(format!("field {name:?} is not a number"))
        };
        let float_err = |_: std::num::ParseFloatError| {
            ServiceError::invalid(format!("field {name:?} is not a number"))
        };
        match name.as_str() {
            "rgb" | "depth" => {
                let img = ImageInput::new(data.to_vec(), ImageEncoding::Auto);
                if name == "rgb" {
                    input.rgb = Some(img);
                } else {
                    input.depth = Some(img);
                }
            }
            "camera_id" => input.camera_id = Some(text()?),
            "request_id" => input.request_id = Some(text()?),
            "client_id" => input.client_id = Some(text()?),
            "top_k" => input.top_k = text()?.parse().map_err(num_err)?,
            "min_quality" => input.min_quality = Some(text()?.parse().map_err(float_err)?),
            "depth_scale" => input.depth_scale = Some(text()?.parse().map_err(float_err)?),
            "geometry" => input.view = Some(text()?.parse()?),
            other => return Err(ServiceError::invalid(format!("unknown field {other:?}"))),
        }
    }
    Ok(input)
}

async fn detect(State(s): State<AppState>, req: Request) -> Response {
    let t0 = Instant::now();
    let r = detect_inner(&s, req, t0).await;
    finish(&s, "/v1/detect", t0, r)
}

async fn detect_inner(s: &AppState, req: Request, t0: Instant) -> ApiResult<Response> {
    let ctype = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase();
    let deadline = deadline(req.headers(), t0)?;
    let (principal, parent) = caller_of(&req);
    let wants_png = req
        .headers()
        .get_all(header::ACCEPT)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .any(|v| v.to_ascii_lowercase().contains("image/png"));
    let is_json = ctype.starts_with("application/json");
    let is_multipart = ctype.starts_with("multipart/form-data");
    if !is_json && !is_multipart {
        return Err(ApiError::unsupported(format!(
            "content type {ctype:?}: use multipart/form-data or application/json"
        )));
    }
    if s.draining.load(std::sync::atomic::Ordering::SeqCst) {
        return Err(ServiceError::Unavailable("draining".into()).into());
    }
    let (parts, body) = req.into_parts();
    let bytes = read_body(body, s.max_body_bytes).await?;
    let mut input = if is_json {
        from_json(&bytes)?
    } else {
        from_multipart(Request::from_parts(parts, Body::from(bytes))).await?
    };
    input.deadline = deadline;
    input.principal = principal;
    input.trace_parent = parent;
    let outcome = s.svc.detect(input).await?;
    if wants_png {
        return drawn_png(&outcome).await;
    }
    Ok(json_response(
        StatusCode::OK,
        &outcome.to_output(s.svc.card()),
    ))
}

/// The request's frame with its grasps drawn, as a PNG (on the blocking pool:
/// encoding a 640x480 PNG is milliseconds of CPU).
async fn drawn_png(o: &crate::service::DetectOutcome) -> ApiResult<Response> {
    let frame = o.frame.clone();
    let grasps: Vec<render::DrawnGrasp> = o.detections.iter().map(Into::into).collect();
    let png = tokio::task::spawn_blocking(move || {
        let bg = render::frame_background(&frame)?;
        render::encode_png(&render::draw_grasps(&bg, &grasps))
    })
    .await
    .map_err(|e| ServiceError::Internal(format!("drawing: {e}")))?
    .map_err(|e| ServiceError::Internal(format!("drawing: {e}")))?;
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "image/png")], png).into_response())
}

async fn list_cameras(State(s): State<AppState>) -> Response {
    let t0 = Instant::now();
    let mut cams: Vec<CameraProfile> = s
        .svc
        .cameras()
        .list()
        .iter()
        .map(|c| (**c).clone())
        .collect();
    cams.sort_by(|a, b| a.id.cmp(&b.id));
    let body = serde_json::json!({ "cameras": cams });
    finish(
        &s,
        "/v1/cameras",
        t0,
        Ok(json_response(StatusCode::OK, &body)),
    )
}

async fn get_camera(State(s): State<AppState>, Path(id): Path<String>) -> Response {
    let t0 = Instant::now();
    let r = s
        .svc
        .cameras()
        .get(&id)
        .map(|c| json_response(StatusCode::OK, &*c))
        .map_err(ApiError::from);
    finish(&s, "/v1/cameras/{id}", t0, r)
}

async fn put_camera(State(s): State<AppState>, Path(id): Path<String>, req: Request) -> Response {
    let t0 = Instant::now();
    let r = async {
        let ctype = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        let ctype = ctype.to_ascii_lowercase();
        if camera_import::is_calibration_type(&ctype) {
            let query = req.uri().query().map(str::to_string);
            let bytes = read_body(req.into_body(), s.max_body_bytes).await?;
            return camera_import::from_file(&s, id, query.as_deref(), &bytes).await;
        }
        if !ctype.starts_with("application/json") {
            return Err(ApiError::unsupported(format!(
                "content type {ctype:?}: camera profiles are application/json; calibration \
                 files are application/yaml, application/xml or text/plain with ?format="
            )));
        }
        let bytes = read_body(req.into_body(), s.max_body_bytes).await?;
        let mut v: serde_json::Value = serde_json::from_slice(&bytes)
            .map_err(|e| ServiceError::invalid(format!("malformed JSON: {e}")))?;
        if v.get("import").is_some() {
            return camera_import::from_json(&s, id, v).await;
        }
        let obj = v
            .as_object_mut()
            .ok_or_else(|| ServiceError::invalid("a camera profile is a JSON object"))?;
        match obj.get("id").and_then(|x| x.as_str()) {
            Some(body_id) if body_id != id => {
                return Err(ServiceError::invalid(format!(
                    "body id {body_id:?} differs from the path's {id:?}"
                ))
                .into())
            }
            _ => {
                obj.insert("id".into(), serde_json::Value::String(id.clone()));
            }
        }
        let profile: CameraProfile = serde_json::from_value(v)
            .map_err(|e| ServiceError::invalid(format!("camera profile: {e}")))?;
        let created = s.svc.put_camera(id.clone(), profile).await?;
        let stored = s.svc.cameras().get(&id)?;
        let status = if created {
            StatusCode::CREATED
        } else {
            StatusCode::OK
        };
        Ok(json_response(status, &*stored))
    }
    .await;
    finish(&s, "/v1/cameras/{id}", t0, r)
}

async fn delete_camera(State(s): State<AppState>, Path(id): Path<String>) -> Response {
    let t0 = Instant::now();
    let r = s
        .svc
        .delete_camera(id)
        .await
        .map(|()| StatusCode::NO_CONTENT.into_response())
        .map_err(ApiError::from);
    finish(&s, "/v1/cameras/{id}", t0, r)
}

async fn model(State(s): State<AppState>, access: Option<Extension<Access>>) -> Response {
    let i = super::grpc::model_info(&s);
    if !access.is_none_or(|Extension(a)| a.allows(Scope::Admin)) {
        let body = serde_json::json!({ "id": i.id, "ready": i.ready });
        return json_response(StatusCode::OK, &body);
    }
    let body = serde_json::json!({
        "id": i.id, "arch": i.arch, "variant": i.variant, "modality": i.modality,
        "input_size": i.input_size, "in_channels": i.in_channels, "weights": i.weights,
        "parameters": i.parameters, "weights_sha256": i.weights_sha256,
        "max_batch_size": i.max_batch_size, "ready": i.ready, "card": s.svc.card(),
    });
    json_response(StatusCode::OK, &body)
}

async fn readyz(State(s): State<AppState>) -> Response {
    if s.ready() {
        (StatusCode::OK, "ready\n").into_response()
    } else {
        let why = if s.draining.load(std::sync::atomic::Ordering::SeqCst) {
            "draining"
        } else {
            "warming up"
        };
        ApiError::from(ServiceError::Unavailable(why.into())).into_response()
    }
}

async fn metrics(State(s): State<AppState>) -> Response {
    let text = s.svc.render_metrics();
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response()
}
