//! The front door of both transports: authentication, then admission of unary
//! detect calls, each decided from the method path and headers alone, before a
//! body byte is read. A refused request is answered at once instead of after
//! its own (and everyone else's) upload; an HTTP/1 upload refused for
//! overload is then read and thrown away in the background ([`drain`]), so
//! that its client hears the 429, and nothing of it is decoded or kept. An
//! unauthenticated upload costs the server its headers only. The
//! authentication decision ([`Access`]) rides along as a request extension for the handlers (the rate
//! limit key, the model details behind `admin`); the admission permit is held
//! until the handler has answered.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue};
use axum::middleware::Next;
use axum::response::Response;

use super::auth::{grpc_need, http_need};
use super::Security;
use crate::service::{DetectService, ServiceError};

/// What the front door consults: the credentials, and the service for
/// admission and for counting refusals.
#[derive(Clone)]
pub struct FrontDoor {
    pub security: Arc<Security>,
    pub svc: DetectService,
}

impl FrontDoor {
    fn record(&self, protocol: &str, method: &str, code: &str, t0: Instant) {
        self.svc
            .metrics()
            .record_request(protocol, method, code, t0.elapsed().as_secs_f64());
    }
}

/// Tower layer for tonic's router.
#[derive(Clone)]
pub struct GrpcFrontDoorLayer(pub FrontDoor);

impl<S> tower::Layer<S> for GrpcFrontDoorLayer {
    type Service = GrpcFrontDoor<S>;
    fn layer(&self, inner: S) -> GrpcFrontDoor<S> {
        GrpcFrontDoor {
            inner,
            door: self.0.clone(),
        }
    }
}

#[derive(Clone)]
pub struct GrpcFrontDoor<S> {
    inner: S,
    door: FrontDoor,
}

/// Unary detection (graspd's Detect and OIP's ModelInfer): admitted at the
/// door. Streams are long-lived and admit each frame in the engine instead.
const GRPC_DETECT: [&str; 2] = [
    "/graspd.v1.GraspDetector/Detect",
    "/inference.GRPCInferenceService/ModelInfer",
];
const HTTP_DETECT: &str = "/v1/detect";

/// `POST /v1/detect` or an OIP `POST /v2/models/.../infer`.
fn http_detect(method: &axum::http::Method, path: &str) -> bool {
    method == axum::http::Method::POST
        && (path == HTTP_DETECT || (path.starts_with("/v2/models/") && path.ends_with("/infer")))
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> tower::Service<axum::http::Request<B>> for GrpcFrontDoor<S>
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
        let detect = GRPC_DETECT.contains(&path);
        let decided = self
            .door
            .security
            .authorize(grpc_need(path), auth, &method)
            .and_then(|access| {
                let permit = detect.then(|| self.door.svc.try_admit()).transpose()?;
                Ok((access, permit))
            });
        match decided {
            Ok((access, permit)) => {
                req.extensions_mut().insert(access);
                if let Some(parent) = crate::telemetry::extract(req.headers()) {
                    req.extensions_mut().insert(parent);
                }
                let fut = self.inner.call(req);
                Box::pin(async move {
                    let r = fut.await;
                    drop(permit);
                    r
                })
            }
            Err(e) => {
                let code = format!("{:?}", e.grpc_code());
                self.door.record("grpc", &method, &code, t0);
                let resp = tonic::Status::from(&e).into_http::<tonic::body::Body>();
                Box::pin(async move { Ok(resp) })
            }
        }
    }
}

/// axum middleware (`from_fn_with_state`) doing the same for HTTP.
pub async fn http_front_door(
    State(door): State<FrontDoor>,
    mut req: Request,
    next: Next,
) -> Response {
    let t0 = Instant::now();
    let path = req.uri().path().to_owned();
    let auth = req
        .headers()
        .get(header::AUTHORIZATION)
        .map(HeaderValue::as_bytes);
    let detect = http_detect(req.method(), &path);
    let decided = door
        .security
        .authorize(http_need(req.method(), &path), auth, &path)
        .and_then(|access| {
            let permit = detect.then(|| door.svc.try_admit()).transpose()?;
            Ok((access, permit))
        });
    match decided {
        Ok((access, permit)) => {
            req.extensions_mut().insert(access);
            if let Some(parent) = crate::telemetry::extract(req.headers()) {
                req.extensions_mut().insert(parent);
            }
            let r = next.run(req).await;
            drop(permit);
            r
        }
        Err(e) => {
            door.record("http", route_label(&path), &e.http_status().to_string(), t0);
            // Only an overload refusal: the client is legitimate and will
            // retry; an unauthenticated one keeps costing headers only.
            if matches!(e, ServiceError::Overloaded { .. })
                && req.version() < axum::http::Version::HTTP_2
            {
                let limit = door.svc.limits().max_body_bytes;
                tokio::spawn(drain(req.into_body(), limit));
            }
            refusal(&e)
        }
    }
}

/// How long a refused HTTP/1 upload is read (and thrown away) at most.
const DRAIN_FOR: std::time::Duration = std::time::Duration::from_secs(10);

/// Reads a refused HTTP/1 request's body to its end and drops it, at most
/// `limit` bytes and [`DRAIN_FOR`]. The answer is not held for it: it goes
/// out at once. Closing the connection with the upload still arriving would
/// reset it (unread data in the socket makes the kernel send RST), and
/// clients still writing their body then see "broken pipe" or "connection
/// reset" instead of the 429 they were sent (k6 did, for 9 of 128
/// calls in a burst of 1.6 MB frames). HTTP/2 needs none of this: a stream is
/// reset on its own, the connection lives on.
async fn drain(body: axum::body::Body, limit: u64) {
    use http_body_util::BodyExt as _;
    let mut body = body;
    let mut read = 0u64;
    let until = tokio::time::Instant::now() + DRAIN_FOR;
    while read <= limit {
        match tokio::time::timeout_at(until, body.frame()).await {
            Ok(Some(Ok(frame))) => {
                read += frame.data_ref().map_or(0, |d| d.len() as u64);
            }
            _ => return,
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
        "/" => "/",
        p if p.starts_with("/ui/") => "/ui",
        _ => "other",
    }
}

fn refusal(e: &ServiceError) -> Response {
    let mut r = crate::server::error_response(e.clone());
    if matches!(e, ServiceError::Unauthenticated(_)) {
        r.headers_mut().insert(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Bearer realm=\"graspd\""),
        );
    }
    r
}
