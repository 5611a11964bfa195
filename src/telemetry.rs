//! OpenTelemetry traces, exported over OTLP/gRPC when `[tracing] otlp_endpoint`
//! is set. Off (the default) nothing is set up: extracting a caller's
//! `traceparent` and recording spans are skipped at a single flag check.
//!
//! A detect request is one span (`detect`, or `oip_infer` over its rows) under
//! the caller's W3C trace context, with children `decode`, `queue`,
//! `inference` and `postprocess`. The forward pass is shared by several
//! requests, so it is a span of its own (`batch`, with `batch.size`), and each
//! request's `inference` span links to the batch it ran in.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::SystemTime;

use axum::http::HeaderMap;
use opentelemetry::propagation::{Extractor, TextMapPropagator};
use opentelemetry::trace::{
    Link, Span as _, SpanContext, TraceContextExt, Tracer as _, TracerProvider as _,
};
use opentelemetry::{global, Context, KeyValue};
use opentelemetry_otlp::WithExportConfig;
use opentelemetry_sdk::propagation::TraceContextPropagator;
use opentelemetry_sdk::trace::{SdkTracer, SdkTracerProvider};
use opentelemetry_sdk::Resource;

use crate::config::TracingConfig;
use crate::error::{Error, Result};

static ENABLED: AtomicBool = AtomicBool::new(false);
const TRACER: &str = "graspd";

/// Tracing is exporting (set once at start).
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// The installed exporter; [`Telemetry::shutdown`] flushes what is buffered.
pub struct Telemetry {
    provider: SdkTracerProvider,
}

impl Telemetry {
    /// The exporter and the tracer for the `tracing` layer, or `None` when no
    /// endpoint is configured. Call inside a tokio runtime (the gRPC client
    /// runs on it).
    pub fn start(cfg: &TracingConfig) -> Result<Option<(Telemetry, SdkTracer)>> {
        if cfg.otlp_endpoint.is_empty() {
            return Ok(None);
        }
        let exporter = opentelemetry_otlp::SpanExporter::builder()
            .with_tonic()
            .with_endpoint(cfg.otlp_endpoint.clone())
            .build()
            .map_err(|e| {
                Error::Config(format!("tracing.otlp_endpoint {}: {e}", cfg.otlp_endpoint))
            })?;
        let resource = Resource::builder_empty()
            .with_service_name(cfg.service_name.clone())
            .build();
        let provider = SdkTracerProvider::builder()
            .with_batch_exporter(exporter)
            .with_resource(resource)
            .build();
        global::set_tracer_provider(provider.clone());
        ENABLED.store(true, Ordering::Relaxed);
        let tracer = provider.tracer(TRACER);
        Ok(Some((Telemetry { provider }, tracer)))
    }

    pub fn shutdown(self) {
        if let Err(e) = self.provider.force_flush() {
            tracing::warn!(error = %e, "flushing traces");
        }
        let _ = self.provider.shutdown();
    }
}

/// A caller's trace context, carried in request extensions from the front
/// door to the handlers.
#[derive(Clone, Debug)]
pub struct TraceParent(pub Context);

struct Headers<'a>(&'a HeaderMap);

impl Extractor for Headers<'_> {
    fn get(&self, key: &str) -> Option<&str> {
        self.0.get(key).and_then(|v| v.to_str().ok())
    }
    fn keys(&self) -> Vec<&str> {
        self.0.keys().map(|k| k.as_str()).collect()
    }
}

/// The W3C `traceparent` (and `tracestate`) of an HTTP request or gRPC call
/// (metadata are headers); `None` when tracing is off or there is none.
pub fn extract(headers: &HeaderMap) -> Option<TraceParent> {
    if !enabled() || !headers.contains_key("traceparent") {
        return None;
    }
    let cx = TraceContextPropagator::new().extract(&Headers(headers));
    cx.span()
        .span_context()
        .is_valid()
        .then_some(TraceParent(cx))
}

/// Records a span that already happened (the engine measured its times), as a
/// child of `parent`.
pub fn record_span(
    parent: &Context,
    name: &'static str,
    (start, end): (SystemTime, SystemTime),
    attributes: Vec<KeyValue>,
    links: Vec<SpanContext>,
) {
    if !enabled() {
        return;
    }
    let tracer = global::tracer(TRACER);
    let mut span = tracer
        .span_builder(name)
        .with_start_time(start)
        .with_attributes(attributes)
        .with_links(links.into_iter().map(Link::with_context).collect())
        .start_with_context(&tracer, parent);
    span.end_with_timestamp(end);
}

/// One forward pass as a root span of its own; its frames link to it.
pub fn batch_span(size: usize, start: SystemTime, end: SystemTime) -> Option<SpanContext> {
    if !enabled() {
        return None;
    }
    let tracer = global::tracer(TRACER);
    let mut span = tracer
        .span_builder("batch")
        .with_start_time(start)
        .with_attributes([KeyValue::new("batch.size", size as i64)])
        .start_with_context(&tracer, &Context::new());
    let cx = span.span_context().clone();
    span.end_with_timestamp(end);
    Some(cx)
}
