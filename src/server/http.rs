//! HTTP front end (axum). Bodies are read here with the configured limit so an
//! oversize body is a JSON 413 like every other error, not a bare rejection.

use axum::body::{to_bytes, Body};
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Extension;
use axum::Router;
use tokio::time::Instant;

mod camera_import;
mod detect;
mod viewer;

pub use detect::{from_json, from_multipart_body};

use super::AppState;
use crate::geometry::CameraProfile;
use crate::security::{Access, Scope};
use crate::service::ServiceError;

pub(crate) fn router(state: AppState) -> Router {
    let limit = state.max_body_bytes;
    Router::new()
        .route("/v1/detect", axum::routing::post(detect::detect))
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
        .merge(viewer::routes())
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
