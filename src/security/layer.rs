//! The authentication step of both front ends: decided from the method path
//! and the `authorization` header alone, before a body byte is read, so an
//! unauthenticated upload costs the server its headers only. The decision
//! ([`Access`]) rides along as a request extension for the handlers (the rate
//! limit key, the model details behind `admin`).

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::auth::{grpc_need, http_need};
use super::Security;
use crate::service::ServiceError;

/// Tower layer for tonic's router.
#[derive(Clone)]
pub struct GrpcAuthLayer {
    security: Arc<Security>,
    record: Recorder,
}

/// Counts a refusal in `graspd_requests_total` / the latency histogram.
pub type Recorder = Arc<dyn Fn(&str, &str, &str, f64) + Send + Sync>;

impl GrpcAuthLayer {
    pub fn new(security: Arc<Security>, record: Recorder) -> Self {
        GrpcAuthLayer { security, record }
    }
}

impl<S> tower::Layer<S> for GrpcAuthLayer {
    type Service = GrpcAuth<S>;
    fn layer(&self, inner: S) -> GrpcAuth<S> {
        GrpcAuth {
            inner,
            security: self.security.clone(),
            record: self.record.clone(),
        }
    }
}

#[derive(Clone)]
pub struct GrpcAuth<S> {
    inner: S,
    security: Arc<Security>,
    record: Recorder,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> tower::Service<axum::http::Request<B>> for GrpcAuth<S>
where
    S: tower::Service<axum::http::Request<B>, Response = axum::http::Response<tonic::body::Body>>,
    S::Future: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Result<S::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: axum::http::Request<B>) -> Self::Future {
        let t0 = Instant::now();
        let path = req.uri().path();
        let method = path.rsplit('/').next().unwrap_or("").to_owned();
        let auth = req
            .headers()
            .get(header::AUTHORIZATION)
            .map(HeaderValue::as_bytes);
        match self.security.authorize(grpc_need(path), auth, &method) {
            Ok(access) => {
                req.extensions_mut().insert(access);
                Box::pin(self.inner.call(req))
            }
            Err(e) => {
                let code = format!("{:?}", e.grpc_code());
                (self.record)("grpc", &method, &code, t0.elapsed().as_secs_f64());
                let resp = tonic::Status::from(&e).into_http::<tonic::body::Body>();
                Box::pin(async move { Ok(resp) })
            }
        }
    }
}

/// axum middleware (`from_fn_with_state`) doing the same for HTTP.
pub async fn http_auth(
    State((security, record)): State<(Arc<Security>, Recorder)>,
    mut req: Request,
    next: Next,
) -> Response {
    let t0 = Instant::now();
    let path = req.uri().path().to_owned();
    let auth = req
        .headers()
        .get(header::AUTHORIZATION)
        .map(HeaderValue::as_bytes);
    match security.authorize(http_need(req.method(), &path), auth, &path) {
        Ok(access) => {
            req.extensions_mut().insert(access);
            next.run(req).await
        }
        Err(e) => {
            let route = route_label(&path);
            record(
                "http",
                route,
                &e.http_status().to_string(),
                t0.elapsed().as_secs_f64(),
            );
            refusal(&e)
        }
    }
}

/// The route template for metrics (camera ids are not label values).
fn route_label(path: &str) -> &'static str {
    match path {
        "/v1/detect" => "/v1/detect",
        "/v1/cameras" => "/v1/cameras",
        "/v1/model" => "/v1/model",
        "/metrics" => "/metrics",
        p if p.starts_with("/v1/cameras/") => "/v1/cameras/{id}",
        _ => "other",
    }
}

fn refusal(e: &ServiceError) -> Response {
    let status = axum::http::StatusCode::from_u16(e.http_status())
        .unwrap_or(axum::http::StatusCode::UNAUTHORIZED);
    let mut r = (
        status,
        [(header::CONTENT_TYPE, "application/json")],
        e.json_body(),
    )
        .into_response();
    if matches!(e, ServiceError::Unauthenticated(_)) {
        r.headers_mut().insert(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Bearer realm=\"graspd\""),
        );
    }
    r
}
