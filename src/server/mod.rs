//! `graspd serve`: one process, one [`DetectService`], two front ends (gRPC with
//! health and reflection, HTTP via axum) on their own listeners.
//!
//! Shutdown order matters for clients: health and readiness flip first (load
//! balancers stop sending), the engine drains what it already admitted, and only
//! then do the transports stop, so no admitted request loses its answer.

mod camera_watch;
mod convert;
mod grpc;
mod http;
mod oip;

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use tokio::net::TcpListener;
use tokio::time::Duration;
use tokio_stream::StreamExt;

use crate::config::Config;
use crate::error::{Error, Result};
use crate::model::weights::WeightsSource;
use crate::model::{embedded, ModelCard};
use crate::pipeline::Detector;
use crate::proto::inference::grpc_inference_service_server::GrpcInferenceServiceServer;
use crate::proto::v1::grasp_detector_server::GraspDetectorServer;
use crate::security::layer::{http_front_door, FrontDoor, GrpcFrontDoorLayer};
use crate::security::tls::{self, Front, TlsListener};
use crate::security::{spawn_reloader, Security};
use crate::service::{CameraRegistry, DetectService, DetectorBackend, ServiceLimits};

pub use convert::{camera_from_proto, camera_to_proto, detect_input, detect_response};
pub(crate) use http::error_response;
pub use http::{
    from_json as detect_input_from_json, from_multipart_body as detect_input_from_multipart,
};
pub use oip::{oip_frames_from_grpc, oip_frames_from_rest, OipFrame};

/// Where the two front ends accept connections (bind port 0 in tests).
pub struct Listeners {
    pub http: TcpListener,
    pub grpc: TcpListener,
}

/// What both front ends share.
#[derive(Clone)]
pub(crate) struct AppState {
    pub svc: DetectService,
    /// Set at the start of shutdown, before the engine drains.
    pub draining: Arc<AtomicBool>,
    /// "embedded" or the weights path, for `GetModel`.
    pub weights: String,
    /// Trainable parameters of the served network.
    pub parameters: u64,
    /// Hex SHA-256 of the weights as loaded (file or embedded bytes).
    pub weights_sha256: String,
    pub max_batch_size: usize,
    pub max_body_bytes: usize,
    /// The network runs on a GPU (OIP's instance kind).
    pub gpu: bool,
}

impl AppState {
    pub fn ready(&self) -> bool {
        self.svc.ready() && !self.draining.load(Ordering::SeqCst)
    }
}

/// Where `config.model` takes its weights from: the configured file, else the
/// embedded default model when the configured architecture is the one it holds.
pub fn weights_source(config: &Config) -> Result<WeightsSource> {
    let m = &config.model;
    match &m.weights {
        Some(w) => {
            if !w.is_file() {
                return Err(Error::io(
                    w,
                    std::io::Error::new(std::io::ErrorKind::NotFound, "weights file not found"),
                ));
            }
            Ok(WeightsSource::File(w.clone()))
        }
        None if embedded::serves(m.arch, m.variant, m.modality) => Ok(WeightsSource::Embedded),
        None => Err(Error::Config(format!(
            "model.weights (--weights) is required for {}: the embedded default model is MCFG-Net (full, RGB-D)",
            m.arch
        ))),
    }
}

/// The model named by `config.model`, with its card (from beside the weights,
/// or the embedded model's own).
pub fn load_detector(config: &Config) -> Result<Detector> {
    let m = &config.model;
    let source = weights_source(config)?;
    let mut card = match &source {
        WeightsSource::File(w) => ModelCard::for_weights(m.arch, w)?,
        WeightsSource::Embedded => embedded::card()?,
    };
    // Keys set in the config win over the card beside the weights.
    if let Some(v) = m.variant {
        card.variant = v;
    }
    if let Some(md) = m.modality {
        card.modality = md;
        card.channels = md.channels();
    }
    if let Some(s) = m.input_size {
        card.input_size = s;
    }
    if let Some(c) = m.channel_size {
        card.channel_size = c;
    }
    if let Some(w) = m.width_scale {
        card.width_scale = w;
    }
    let spec = card.spec();
    spec.validate()?;
    let device = m.device.open()?;
    Detector::load_source(spec, card, &source, device)
}

/// Serves until `shutdown` resolves, then drains and returns `Ok`.
pub async fn run(
    config: Config,
    listeners: Listeners,
    shutdown: impl Future<Output = ()>,
) -> Result<()> {
    config.validate()?;
    // Before the model loads: a bad certificate or token file fails at once.
    let security = Arc::new(Security::from_config(&config.security)?);
    let detector = load_detector(&config)?;
    let parameters = crate::model::weights::param_count(detector.spec())? as u64;
    let gpu = detector.device().is_cuda();
    tracing::info!(device = %config.model.device, "model loaded");
    let source = weights_source(&config)?;
    let weights_sha256 = source.sha256()?;
    let cameras = CameraRegistry::load_with(&config.cameras.dir, config.cameras.read_only)?;
    let engine = crate::service::EngineConfig {
        compute_nice: config.server.inference_nice,
        ..config.batching.engine_config()
    };
    if config.faults.enabled() {
        tracing::warn!(
            backend_panic_every = config.faults.backend_panic_every,
            backend_error_every = config.faults.backend_error_every,
            "[faults] is set: batches will fail on purpose"
        );
    }
    let svc = DetectService::start(
        DetectorBackend::new(detector).with_faults(config.faults.clone()),
        engine,
        cameras,
        ServiceLimits::from_config(&config),
    )?;
    let state = AppState {
        svc: svc.clone(),
        draining: Arc::new(AtomicBool::new(false)),
        weights: source.describe(),
        parameters,
        weights_sha256,
        max_batch_size: config.batching.max_batch_size,
        max_body_bytes: config.server.max_body_bytes as usize,
        gpu,
    };

    let (health_reporter, health) = tonic_health::server::health_reporter();
    set_not_serving(&health_reporter).await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::proto::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| Error::Config(format!("reflection descriptor: {e}")))?;

    let reloader = spawn_reloader(
        security.clone(),
        Duration::from_millis(config.security.reload_poll_ms),
    );
    let door = FrontDoor {
        security: security.clone(),
        svc: svc.clone(),
    };
    tracing::info!(
        tls = security.tls.is_some(),
        client_certificates = config.security.client_ca.is_some(),
        tokens = config.security.tokens_enabled(),
        rate_limit_per_s = config.security.rate_limit_per_s,
        "security"
    );
    if config.security.insecure
        && !config.security.tls_enabled()
        && !config.security.tokens_enabled()
    {
        tracing::warn!(
            http = %config.server.http_addr,
            grpc = %config.server.grpc_addr,
            "security.insecure: no TLS and no tokens; anyone who reaches these ports can \
             run inference and rewrite camera calibrations"
        );
    }

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    // Twice the body limit, so that a message somewhat over it still reaches the
    // service and gets the table's INVALID_ARGUMENT (with the limit named)
    // rather than tonic's own OUT_OF_RANGE.
    let msg = state.max_body_bytes.saturating_mul(2);
    let routes = tonic::service::Routes::new(health)
        .add_service(reflection)
        .add_service(
            GraspDetectorServer::new(grpc::Grpc::new(state.clone()))
                .max_decoding_message_size(msg)
                .max_encoding_message_size(msg),
        )
        .add_service(
            GrpcInferenceServiceServer::new(oip::OipGrpc::new(state.clone()))
                .max_decoding_message_size(msg)
                .max_encoding_message_size(msg),
        );
    let mut grpc_builder =
        tonic::transport::Server::builder().layer(GrpcFrontDoorLayer(door.clone()));
    let grpc_stop = stopped(stop_rx.clone());
    let grpc_task = match &security.tls {
        None => tokio::spawn(
            grpc_builder
                .add_routes(routes)
                .serve_with_incoming_shutdown(
                    tokio_stream::wrappers::TcpListenerStream::new(listeners.grpc),
                    grpc_stop,
                ),
        ),
        Some(tls) => {
            let conns = tls::incoming(listeners.grpc, tls.clone(), Front::Grpc);
            let conns = tokio_stream::wrappers::ReceiverStream::new(conns)
                .map(|(s, _)| Ok::<_, std::io::Error>(s));
            tokio::spawn(
                grpc_builder
                    .add_routes(routes)
                    .serve_with_incoming_shutdown(conns, grpc_stop),
            )
        }
    };
    let router = http::router(state.clone())
        .layer(axum::middleware::from_fn_with_state(door, http_front_door));
    let http_stop = stopped(stop_rx);
    let http_task = match &security.tls {
        None => {
            let server = axum::serve(listeners.http, router).with_graceful_shutdown(http_stop);
            tokio::spawn(async move { server.await })
        }
        Some(tls) => {
            let local = listeners
                .http
                .local_addr()
                .map_err(|e| Error::Config(format!("http listener: {e}")))?;
            let rx = tls::incoming(listeners.http, tls.clone(), Front::Http);
            let server =
                axum::serve(TlsListener { rx, local }, router).with_graceful_shutdown(http_stop);
            tokio::spawn(async move { server.await })
        }
    };

    // Readiness follows warm-up; health turns SERVING with it.
    let warm = {
        let (svc, hr) = (svc.clone(), health_reporter.clone());
        tokio::spawn(async move {
            if svc.wait_ready().await.is_ok() {
                hr.set_serving::<GraspDetectorServer<grpc::Grpc>>().await;
                hr.set_serving::<GrpcInferenceServiceServer<oip::OipGrpc>>()
                    .await;
                hr.set_service_status("", tonic_health::ServingStatus::Serving)
                    .await;
                tracing::info!("model warm, serving");
            }
        })
    };

    let camera_watch = camera_watch::spawn(
        svc.clone(),
        Duration::from_millis(config.cameras.watch_poll_ms),
    );

    shutdown.await;
    reloader.abort();
    if let Some(w) = camera_watch {
        w.abort();
    }
    tracing::info!("shutting down: draining");
    warm.abort();
    state.draining.store(true, Ordering::SeqCst);
    set_not_serving(&health_reporter).await;
    let drain = Duration::from_millis(config.server.drain_timeout_ms);
    let report = svc.shutdown(drain).await;
    tracing::info!(?report, "engine drained");
    let _ = stop_tx.send(true);
    // Handlers past the engine only post-process; give them the drain budget too.
    let join = async {
        let g = grpc_task.await;
        let h = http_task.await;
        (g, h)
    };
    match tokio::time::timeout(drain, join).await {
        Ok((g, h)) => {
            g.map_err(|e| Error::Config(format!("grpc task: {e}")))?
                .map_err(|e| Error::Config(format!("grpc server: {e}")))?;
            h.map_err(|e| Error::Config(format!("http task: {e}")))?
                .map_err(|e| Error::Config(format!("http server: {e}")))?;
        }
        Err(_) => tracing::warn!("connections still open after the drain timeout"),
    }
    Ok(())
}

/// gRPC health NOT_SERVING for both the server as a whole ("") and GraspDetector.
async fn set_not_serving(reporter: &tonic_health::server::HealthReporter) {
    reporter
        .set_not_serving::<GraspDetectorServer<grpc::Grpc>>()
        .await;
    reporter
        .set_not_serving::<GrpcInferenceServiceServer<oip::OipGrpc>>()
        .await;
    reporter
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
}
