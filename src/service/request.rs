//! The one request path: gRPC and HTTP handlers convert their types to
//! [`DetectInput`], call [`DetectService::detect`], and convert the outcome or
//! the [`ServiceError`] back. Nothing here knows about either transport.
//!
//! Per request: limits are checked before any work, decoding and pre-processing
//! run on tokio's blocking pool, the frame is submitted to the batching engine,
//! and post-processing plus poses run on the blocking pool again.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::time::{Duration, Instant};
use tracing::Instrument;
use tracing_opentelemetry::OpenTelemetrySpanExt as _;

use super::backend::DetectorBackend;
use super::cameras::CameraRegistry;
use super::errors::ServiceError;
use super::inference_stats::{gather, InferenceStats, OutcomeTally};
use super::input::{check_image_limits, decode, roi_geometry};
use super::metrics::Metrics;
use super::rate_limit::ClientRateLimit;
use super::{DetectInput, DetectOutcome, ImageInput, Roi, Timings};
use super::{DrainReport, EngineConfig, EngineHandle, SubmitOptions};
use crate::config::Config;
use crate::geometry::{detection_region, CameraProfile, CameraView};
use crate::model::{ModelCard, ModelSpec};
use crate::pipeline::attach_poses;
use crate::postprocess::{detect_grasps, post_process_maps, PostConfig};
use crate::preprocess::{preprocess, InputGeometry};

#[derive(Clone, Debug, PartialEq)]
pub struct ServiceLimits {
    /// Both images together.
    pub max_body_bytes: u64,
    pub max_image_pixels: u64,
    pub default_top_k: u32,
    pub max_top_k: u32,
    pub default_deadline: Duration,
    pub max_deadline: Duration,
    /// How the network input is cut when the request has no ROI.
    pub geometry: InputGeometry,
    /// Detect requests per second per client (0: no limit), and the burst.
    pub rate_limit_per_s: f64,
    pub rate_limit_burst: u32,
}

impl Default for ServiceLimits {
    fn default() -> Self {
        Self::from_config(&Config::default())
    }
}

impl ServiceLimits {
    pub fn from_config(c: &Config) -> ServiceLimits {
        ServiceLimits {
            max_body_bytes: c.server.max_body_bytes,
            max_image_pixels: c.limits.max_image_pixels,
            default_top_k: c.limits.default_top_k,
            max_top_k: c.limits.max_top_k,
            default_deadline: Duration::from_millis(c.limits.default_deadline_ms),
            max_deadline: Duration::from_millis(c.limits.max_deadline_ms),
            geometry: InputGeometry::CenterCrop,
            rate_limit_per_s: c.security.rate_limit_per_s,
            rate_limit_burst: c.security.rate_limit_burst,
        }
    }
}

struct Inner {
    engine: EngineHandle<DetectorBackend>,
    spec: ModelSpec,
    card: ModelCard,
    post: PostConfig,
    cameras: CameraRegistry,
    metrics: Metrics,
    limits: ServiceLimits,
    rate_limit: Option<ClientRateLimit>,
    /// The front door: unary detect requests from their headers to their answer.
    admission: Arc<tokio::sync::Semaphore>,
    max_admitted: usize,
    /// Deadlines found passed before the engine saw the request.
    early_deadline_drops: AtomicU64,
    outcomes: OutcomeTally,
}

/// A request's place at the front door; released when dropped.
pub struct AdmissionPermit {
    _permit: tokio::sync::OwnedSemaphorePermit,
}

/// The service core; cheap to clone, one per process.
#[derive(Clone)]
pub struct DetectService {
    inner: Arc<Inner>,
}

fn join_err(e: tokio::task::JoinError) -> ServiceError {
    ServiceError::Internal(format!("blocking task failed: {e}"))
}

fn non_empty(s: Option<String>) -> Option<String> {
    s.filter(|s| !s.is_empty())
}

impl DetectService {
    /// Starts the engine on `backend`'s network (warm-up runs in the
    /// background; see [`Self::wait_ready`]). Must be called inside a tokio
    /// runtime.
    pub fn start(
        backend: DetectorBackend,
        engine: EngineConfig,
        cameras: CameraRegistry,
        limits: ServiceLimits,
    ) -> crate::Result<DetectService> {
        let detector = backend.detector();
        let (spec, card) = (detector.spec().clone(), detector.card().clone());
        let max_admitted = engine.max_in_flight;
        let post = detector.default_post_config();
        let engine = EngineHandle::start(backend, engine)?;
        Ok(DetectService {
            inner: Arc::new(Inner {
                engine,
                spec,
                card,
                post,
                cameras,
                metrics: Metrics::new(),
                rate_limit: ClientRateLimit::new(limits.rate_limit_per_s, limits.rate_limit_burst),
                admission: Arc::new(tokio::sync::Semaphore::new(max_admitted)),
                max_admitted,
                limits,
                early_deadline_drops: AtomicU64::new(0),
                outcomes: OutcomeTally::default(),
            }),
        })
    }

    pub async fn wait_ready(&self) -> Result<(), ServiceError> {
        Ok(self.inner.engine.wait_ready().await?)
    }

    /// Warm-up done and not draining.
    pub fn ready(&self) -> bool {
        self.inner.engine.ready()
    }

    pub fn engine(&self) -> &EngineHandle<DetectorBackend> {
        &self.inner.engine
    }
    pub fn spec(&self) -> &ModelSpec {
        &self.inner.spec
    }
    pub fn card(&self) -> &ModelCard {
        &self.inner.card
    }
    pub fn model_id(&self) -> String {
        self.inner.spec.id()
    }
    pub fn cameras(&self) -> &CameraRegistry {
        &self.inner.cameras
    }
    pub fn metrics(&self) -> &Metrics {
        &self.inner.metrics
    }
    pub fn limits(&self) -> &ServiceLimits {
        &self.inner.limits
    }

    /// Admission at the front door, from a request's headers alone: the
    /// transports call it before reading a body, and hold the permit until the
    /// answer. Refusing here is what keeps rejections fast during a burst: a
    /// refused request never waits for its own (or anyone else's) upload.
    pub fn try_admit(&self) -> Result<AdmissionPermit, ServiceError> {
        let i = &self.inner;
        match Arc::clone(&i.admission).try_acquire_owned() {
            Ok(p) => Ok(AdmissionPermit { _permit: p }),
            Err(_) => Err(ServiceError::overloaded(format!(
                "{} requests already admitted (batching.max_in_flight)",
                i.max_admitted
            ))),
        }
    }

    /// Requests holding an [`AdmissionPermit`].
    pub fn admitted(&self) -> usize {
        self.inner.max_admitted - self.inner.admission.available_permits()
    }

    /// `/metrics`: the engine's counters mirrored in, then rendered.
    pub fn render_metrics(&self) -> String {
        let i = &self.inner;
        i.metrics.set_admitted(self.admitted());
        let early = i.early_deadline_drops.load(Ordering::Relaxed);
        i.metrics.sync_engine(
            &i.engine.stats().snapshot(),
            self.ready(),
            &[("deadline", early)],
        );
        i.metrics.render()
    }

    /// Counts and cumulative times per stage (OIP's `ModelStatistics`).
    pub fn inference_stats(&self) -> InferenceStats {
        let i = &self.inner;
        gather(&i.outcomes, &i.metrics, &i.engine.stats().snapshot())
    }

    pub async fn shutdown(&self, drain_timeout: Duration) -> DrainReport {
        self.inner.engine.shutdown(drain_timeout).await
    }

    pub async fn put_camera(&self, id: String, p: CameraProfile) -> Result<bool, ServiceError> {
        let s = self.clone();
        tokio::task::spawn_blocking(move || s.inner.cameras.put(&id, p))
            .await
            .map_err(join_err)?
    }

    pub async fn delete_camera(&self, id: String) -> Result<(), ServiceError> {
        let s = self.clone();
        tokio::task::spawn_blocking(move || s.inner.cameras.delete(&id))
            .await
            .map_err(join_err)?
    }

    /// One request, inside a `detect` span carrying its ids; the outcome (code,
    /// batch size, stage timings) is logged at debug, failures at info.
    pub async fn detect(&self, req: DetectInput) -> Result<DetectOutcome, ServiceError> {
        let span = tracing::info_span!(
            "detect",
            request_id = req.request_id.as_deref().unwrap_or(""),
            client_id = req.client_id.as_deref().unwrap_or(""),
            camera_id = req.camera_id.as_deref().unwrap_or(""),
            protocol = req.protocol,
            batch_size = tracing::field::Empty,
        );
        let mut req = req;
        if let Some(parent) = req.trace_parent.take() {
            let _ = span.set_parent(parent);
        }
        let t0 = Instant::now();
        let r = self.detect_inner(req).instrument(span.clone()).await;
        self.inner.outcomes.record(r.is_ok(), t0.elapsed());
        let _in = span.enter();
        match &r {
            Ok(o) => {
                span.record("batch_size", o.batch_size);
                let t = &o.timings;
                tracing::debug!(
                    grasps = o.detections.len(),
                    decode_us = t.decode_us,
                    queue_us = t.queue_us,
                    inference_us = t.inference_us,
                    postprocess_us = t.postprocess_us,
                    total_us = t.total_us,
                    "answered"
                );
            }
            Err(e) => tracing::info!(kind = e.kind(), error = %e, "refused"),
        }
        r
    }

    async fn detect_inner(&self, req: DetectInput) -> Result<DetectOutcome, ServiceError> {
        let t0 = Instant::now();
        let i = &self.inner;
        let lim = &i.limits;
        let deadline = match req.deadline {
            Some(d) => d.min(t0 + lim.max_deadline),
            None => t0 + lim.default_deadline,
        };
        if deadline <= t0 {
            i.early_deadline_drops.fetch_add(1, Ordering::Relaxed);
            return Err(ServiceError::DeadlineExceeded);
        }
        let top_k = match req.top_k {
            0 => lim.default_top_k,
            k if k <= lim.max_top_k => k,
            k => {
                return Err(ServiceError::invalid(format!(
                    "top_k {k} out of range 1..={}",
                    lim.max_top_k
                )))
            }
        };
        if let Some(q) = req.min_quality {
            if !(0.0..=1.0).contains(&q) {
                return Err(ServiceError::invalid(format!(
                    "min_quality {q} outside [0, 1]"
                )));
            }
        }
        let camera_id = non_empty(req.camera_id);
        // Before any decoding: a client over its rate costs the server nothing more.
        if let Some(rl) = &i.rate_limit {
            let key = non_empty(req.principal.clone())
                .or_else(|| non_empty(req.client_id.clone()))
                .or_else(|| camera_id.clone())
                .unwrap_or_default();
            rl.check(&key)?;
        }
        let camera = camera_id
            .as_deref()
            .map(|id| i.cameras.get(id))
            .transpose()?;
        let depth_scale = req
            .depth_scale
            .or(camera.as_ref().map(|c| c.depth_scale))
            .unwrap_or(0.001);
        if !(depth_scale.is_finite() && depth_scale > 0.0 && depth_scale <= 10.0) {
            return Err(ServiceError::invalid(format!(
                "depth_scale {depth_scale} must be in (0, 10] metres per unit"
            )));
        }
        if camera.is_some() && req.depth.is_none() {
            return Err(ServiceError::invalid(
                "robot-frame poses need a depth image",
            ));
        }
        self.check_sizes(req.rgb.as_ref(), req.depth.as_ref())?;

        let spec = i.spec.clone();
        if req.roi.is_some() && req.view.is_some() {
            return Err(ServiceError::invalid(
                "roi and geometry both say where to look: send one",
            ));
        }
        // The request's own ROI or view wins; else the camera's; else the server's.
        let camera_view = camera
            .as_deref()
            .map(detection_region)
            .transpose()?
            .flatten();
        let (roi, geometry) = match (req.roi, req.view, camera_view) {
            (Some(r), _, _) => (Some(r), lim.geometry),
            (None, Some(v), _) => (None, v.geometry(&spec)),
            (None, None, Some(CameraView::Rect([x, y, width, height]))) => (
                Some(Roi {
                    x,
                    y,
                    width,
                    height,
                }),
                lim.geometry,
            ),
            (None, None, Some(CameraView::FullFrame)) => (None, InputGeometry::full_for(&spec)),
            (None, None, None) => (None, lim.geometry),
        };
        let (rgb, depth, cam) = (req.rgb, req.depth, camera.clone());
        let (frame, pre) = tokio::task::spawn_blocking(move || {
            let frame = decode(rgb, depth, depth_scale as f32, cam.as_deref())?;
            let geometry = match roi {
                Some(r) => roi_geometry(r, frame.size())?,
                None => geometry,
            };
            let pre = preprocess(&frame, spec.modality, spec.input_size, &geometry)?;
            Ok::<_, ServiceError>((frame, pre))
        })
        .instrument(tracing::info_span!("decode"))
        .await
        .map_err(join_err)??;
        let t1 = Instant::now();

        let (transform, network_view) = (pre.transform, (pre.valid_width, pre.valid_height));
        let depth_holes = pre.hole_mask.iter().filter(|&&h| h).count();
        let client_id = non_empty(req.client_id)
            .or_else(|| camera_id.clone())
            .unwrap_or_default();
        let opts = SubmitOptions {
            client_id,
            deadline: Some(deadline),
        };
        let submitted = std::time::SystemTime::now();
        let done = i.engine.submit(pre, opts).await?;
        let t2 = Instant::now();
        if crate::telemetry::enabled() {
            record_engine_spans(submitted, &done);
        }

        let mut post = i.post.clone();
        post.top_k = top_k as usize;
        post.min_quality = req.min_quality;
        let raw = done.output;
        let (image_width, image_height) = frame.size();
        let want_maps = req.want_maps;
        let (detections, frame, maps) = tokio::task::spawn_blocking(move || {
            let maps = post_process_maps(&raw.pos, &raw.cos, &raw.sin, &raw.width, &post)?;
            let grasps = detect_grasps(&maps, &post)?
                .into_iter()
                .map(|g| (g, g.to_original(&transform)))
                .collect();
            let d = attach_poses(grasps, &frame, camera.as_deref())?;
            Ok::<_, crate::Error>((d, frame, want_maps.then(|| Arc::new(maps))))
        })
        .instrument(tracing::info_span!("postprocess"))
        .await
        .map_err(join_err)??;
        let t3 = Instant::now();

        let m = &i.metrics;
        m.record_stage("decode", (t1 - t0).as_secs_f64());
        m.record_stage("queue", done.queue_time.as_secs_f64());
        m.record_stage("inference", done.run_time.as_secs_f64());
        m.record_stage("postprocess", (t3 - t2).as_secs_f64());
        let us = |d: Duration| d.as_micros() as u64;
        Ok(DetectOutcome {
            detections,
            camera_id,
            request_id: non_empty(req.request_id),
            model_id: i.spec.id(),
            image_width,
            image_height,
            transform,
            network_view,
            depth_holes,
            timings: Timings {
                decode_us: us(t1 - t0),
                queue_us: us(done.queue_time),
                inference_us: us(done.run_time),
                postprocess_us: us(t3 - t2),
                total_us: us(t3 - t0),
            },
            batch_size: done.batch_size,
            frame: Arc::new(frame),
            maps,
        })
    }

    /// Byte and pixel limits, before anything is decoded.
    fn check_sizes(
        &self,
        rgb: Option<&ImageInput>,
        depth: Option<&ImageInput>,
    ) -> Result<(), ServiceError> {
        check_image_limits(&self.inner.limits, rgb, depth)
    }
}

/// The engine's part of a request as two spans under the current (`detect`)
/// span: `queue` until its batch started, then `inference` for the forward
/// pass it shared, linked to that batch's own span.
fn record_engine_spans<T>(submitted: std::time::SystemTime, done: &super::Done<T>) {
    use opentelemetry::KeyValue;
    let parent = tracing::Span::current().context();
    let started = submitted + done.queue_time;
    let ended = started + done.run_time;
    crate::telemetry::record_span(
        &parent,
        "queue",
        (submitted, started),
        Vec::new(),
        Vec::new(),
    );
    crate::telemetry::record_span(
        &parent,
        "inference",
        (started, ended),
        vec![KeyValue::new("batch.size", done.batch_size as i64)],
        done.batch_span.iter().cloned().collect(),
    );
}
