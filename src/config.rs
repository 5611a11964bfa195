//! `graspd serve` configuration: one typed struct, filled in this order, each
//! layer overriding the one before (figment merges the first three, `env.rs`):
//! built-in defaults, the TOML file
//! (`config/graspd.toml`), environment variables `GRASPD_<SECTION>_<KEY>` (e.g.
//! `GRASPD_BATCHING_MAX_BATCH_SIZE=4`), then the command line's [`Overrides`].
//! [`Config::validate`] runs last, so a bad value from any layer is caught with
//! the key's full name in the message.
//!
//! Relative paths (weights, camera dir) are relative to the working directory.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::device::DeviceSpec;
use crate::error::{Error, Result};
use crate::model::spec::{Arch, McfgVariant, Modality, ModelSpec};
use crate::service::EngineConfig;

mod env;
mod faults;
mod security;
pub use faults::FaultsConfig;
pub use security::SecurityConfig;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub server: ServerConfig,
    pub model: ModelConfig,
    pub batching: BatchingConfig,
    pub limits: LimitsConfig,
    pub cameras: CamerasConfig,
    pub logging: LoggingConfig,
    pub security: SecurityConfig,
    pub tracing: TracingConfig,
    pub faults: FaultsConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    pub http_addr: SocketAddr,
    pub grpc_addr: SocketAddr,
    /// How long SIGTERM waits for queued and running work.
    pub drain_timeout_ms: u64,
    /// Largest HTTP request body (and gRPC message) accepted.
    pub max_body_bytes: u64,
    /// Network worker threads (rayon pool and candle); 0 = every core.
    /// `--threads` / `GRASPD_THREADS` take precedence.
    pub threads: usize,
    /// Nice value of the inference threads (0..=19; 0 = same as the runtime).
    pub inference_nice: i32,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            http_addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            grpc_addr: SocketAddr::from(([127, 0, 0, 1], 50051)),
            drain_timeout_ms: 10_000,
            max_body_bytes: 32 << 20,
            threads: 0,
            inference_nice: 10,
        }
    }
}

/// Which network to serve. Unset fields take the architecture's preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub arch: Arch,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub variant: Option<McfgVariant>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modality: Option<Modality>,
    /// Unset: the weights embedded in the binary.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input_size: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub channel_size: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width_scale: Option<f32>,
    /// Where the network runs: cpu, cuda or cuda:N (a CUDA build only, see
    /// docs/gpu.md). `--device` takes precedence.
    pub device: DeviceSpec,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            arch: Arch::McfgNet,
            variant: None,
            modality: None,
            weights: None,
            input_size: None,
            channel_size: None,
            width_scale: None,
            device: DeviceSpec::Cpu,
        }
    }
}

impl ModelConfig {
    /// The architecture's preset with this section's overrides applied.
    pub fn spec(&self) -> Result<ModelSpec> {
        let mut spec = ModelSpec::preset(self.arch);
        if let Some(v) = self.variant {
            if self.arch != Arch::McfgNet && v != McfgVariant::Full {
                return Err(Error::Config(format!(
                    "model.variant applies to mcfg-net only, not {}",
                    self.arch
                )));
            }
            spec.variant = v;
        }
        spec.modality = self.modality.unwrap_or(spec.modality);
        spec.input_size = self.input_size.unwrap_or(spec.input_size);
        spec.channel_size = self.channel_size.unwrap_or(spec.channel_size);
        spec.width_scale = self.width_scale.unwrap_or(spec.width_scale);
        spec.validate()
            .map_err(|e| Error::Config(format!("model: {}", config_reason(e))))?;
        Ok(spec)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatchingConfig {
    pub max_batch_size: usize,
    /// How long the oldest queued frame may wait for others (fractions allowed).
    pub max_wait_ms: f64,
    pub queue_capacity: usize,
    /// Admitted and unanswered requests, queued plus running.
    pub max_in_flight: usize,
}

impl Default for BatchingConfig {
    fn default() -> Self {
        let e = EngineConfig::default();
        BatchingConfig {
            max_batch_size: e.max_batch_size,
            max_wait_ms: e.max_wait.as_secs_f64() * 1e3,
            queue_capacity: e.queue_capacity,
            max_in_flight: e.max_in_flight,
        }
    }
}

impl BatchingConfig {
    pub fn engine_config(&self) -> EngineConfig {
        EngineConfig {
            max_batch_size: self.max_batch_size,
            max_wait: std::time::Duration::from_secs_f64(self.max_wait_ms.max(0.0) / 1e3),
            queue_capacity: self.queue_capacity,
            max_in_flight: self.max_in_flight,
            ..EngineConfig::default()
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Per image (width * height); larger uploads are refused before decoding.
    pub max_image_pixels: u64,
    /// Used when a request asks for top_k = 0.
    pub default_top_k: u32,
    pub max_top_k: u32,
    /// Applied when the client sends no deadline.
    pub default_deadline_ms: u64,
    /// Caps client deadlines (gRPC timeout, HTTP `x-deadline-ms`).
    pub max_deadline_ms: u64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            max_image_pixels: 4096 * 4096,
            default_top_k: 5,
            max_top_k: 100,
            default_deadline_ms: 5_000,
            max_deadline_ms: 30_000,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CamerasConfig {
    /// Camera profiles (`*.toml`), loaded at start and written by the API.
    pub dir: PathBuf,
    /// Refuse camera writes (409 / FAILED_PRECONDITION): for replicas that
    /// share profiles from a ConfigMap, where a write would reach one pod only.
    pub read_only: bool,
    /// How often the directory is re-read, so that files changed outside the
    /// server (a ConfigMap update) are served without a restart; 0 turns the
    /// watch off. A file that fails to parse is refused and logged, and the
    /// profile it held stays as it was.
    pub watch_poll_ms: u64,
}

impl Default for CamerasConfig {
    fn default() -> Self {
        CamerasConfig {
            dir: PathBuf::from("config/cameras"),
            read_only: false,
            watch_poll_ms: 2000,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    #[default]
    Text,
    Json,
}

crate::model::spec::deserialize_via_from_str!(LogFormat);

impl FromStr for LogFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "text" => Ok(LogFormat::Text),
            "json" => Ok(LogFormat::Json),
            other => Err(Error::Config(format!(
                "log format '{other}' (known: text, json)"
            ))),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggingConfig {
    /// A tracing `EnvFilter` directive, e.g. `info` or `graspd=debug,tower=warn`.
    pub level: String,
    pub format: LogFormat,
}

impl Default for LoggingConfig {
    fn default() -> Self {
        LoggingConfig {
            level: "info".into(),
            format: LogFormat::Text,
        }
    }
}

/// OpenTelemetry traces (src/telemetry.rs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TracingConfig {
    /// OTLP/gRPC collector, e.g. `http://127.0.0.1:4317`; empty = no traces.
    pub otlp_endpoint: String,
    /// The `service.name` resource attribute.
    pub service_name: String,
}

impl Default for TracingConfig {
    fn default() -> Self {
        TracingConfig {
            otlp_endpoint: String::new(),
            service_name: "graspd".into(),
        }
    }
}

/// What `graspd serve` flags can set; `None` leaves the value alone.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides {
    pub http_addr: Option<SocketAddr>,
    pub grpc_addr: Option<SocketAddr>,
    pub arch: Option<Arch>,
    pub variant: Option<McfgVariant>,
    pub modality: Option<Modality>,
    pub input_size: Option<usize>,
    pub channel_size: Option<usize>,
    pub width_scale: Option<f32>,
    pub weights: Option<PathBuf>,
    pub device: Option<DeviceSpec>,
    pub cameras_dir: Option<PathBuf>,
    pub log_level: Option<String>,
    pub log_format: Option<LogFormat>,
    /// `--insecure`: allow a non-loopback bind without TLS or tokens.
    pub insecure: bool,
}

pub const ENV_PREFIX: &str = "GRASPD_";

impl Config {
    /// Defaults, then `file` (if any), then the process environment, then
    /// `overrides`; validated.
    pub fn load(file: Option<&Path>, overrides: &Overrides) -> Result<Config> {
        let mut env = Vec::new();
        for (k, v) in std::env::vars_os() {
            let Some(k) = k.to_str().filter(|k| k.starts_with(ENV_PREFIX)) else {
                continue;
            };
            let v = v.into_string().map_err(|_| {
                Error::Config(format!("environment variable {k} is not valid UTF-8"))
            })?;
            env.push((k.to_string(), v));
        }
        Config::load_from(file, env, overrides)
    }

    /// [`Config::load`] with an explicit environment (tests, embedding).
    pub fn load_from(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
        overrides: &Overrides,
    ) -> Result<Config> {
        let mut cfg = env::extract(file, env)?;
        cfg.apply_overrides(overrides);
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn read_file(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Config::from_toml_str(&text)
            .map_err(|e| Error::Config(format!("{}: {}", path.display(), config_reason(e))))
    }

    /// Parses TOML; keys absent from it keep their defaults, unknown keys are errors.
    pub fn from_toml_str(text: &str) -> Result<Config> {
        toml::from_str(text).map_err(|e| Error::Config(e.to_string()))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }

    pub fn apply_overrides(&mut self, o: &Overrides) {
        fn set<T: Clone>(dst: &mut T, src: &Option<T>) {
            if let Some(v) = src {
                dst.clone_from(v);
            }
        }
        set(&mut self.server.http_addr, &o.http_addr);
        set(&mut self.server.grpc_addr, &o.grpc_addr);
        set(&mut self.model.arch, &o.arch);
        set(&mut self.model.device, &o.device);
        set(&mut self.cameras.dir, &o.cameras_dir);
        set(&mut self.logging.level, &o.log_level);
        set(&mut self.logging.format, &o.log_format);
        self.security.insecure |= o.insecure;
        let m = &mut self.model;
        for (dst, src) in [
            (&mut m.input_size, o.input_size),
            (&mut m.channel_size, o.channel_size),
        ] {
            if src.is_some() {
                *dst = src;
            }
        }
        if o.variant.is_some() {
            m.variant = o.variant;
        }
        if o.modality.is_some() {
            m.modality = o.modality;
        }
        if o.width_scale.is_some() {
            m.width_scale = o.width_scale;
        }
        if o.weights.is_some() {
            self.model.weights.clone_from(&o.weights);
        }
    }

    /// Every problem found, one per line, each naming its key.
    pub fn validate(&self) -> Result<()> {
        let mut bad = Vec::new();
        let (s, b, l) = (&self.server, &self.batching, &self.limits);
        // Integers pass through f64 exactly at these magnitudes, and print as integers.
        let ranges = [
            (
                "server.drain_timeout_ms",
                s.drain_timeout_ms as f64,
                0.0,
                600e3,
            ),
            (
                "server.max_body_bytes",
                s.max_body_bytes as f64,
                1024.0,
                (1u64 << 30) as f64,
            ),
            ("server.threads", s.threads as f64, 0.0, 1024.0),
            ("server.inference_nice", s.inference_nice as f64, 0.0, 19.0),
            (
                "batching.max_batch_size",
                b.max_batch_size as f64,
                1.0,
                64.0,
            ),
            ("batching.max_wait_ms", b.max_wait_ms, 0.0, 1000.0),
            (
                "batching.queue_capacity",
                b.queue_capacity as f64,
                1.0,
                100e3,
            ),
            ("batching.max_in_flight", b.max_in_flight as f64, 1.0, 100e3),
            (
                "faults.backend_panic_every",
                self.faults.backend_panic_every as f64,
                0.0,
                1e9,
            ),
            (
                "faults.backend_error_every",
                self.faults.backend_error_every as f64,
                0.0,
                1e9,
            ),
            (
                "limits.max_image_pixels",
                l.max_image_pixels as f64,
                1.0,
                (1u64 << 28) as f64,
            ),
            ("limits.max_top_k", l.max_top_k as f64, 1.0, 10e3),
            (
                "limits.default_top_k",
                l.default_top_k as f64,
                1.0,
                l.max_top_k as f64,
            ),
            (
                "limits.max_deadline_ms",
                l.max_deadline_ms as f64,
                1.0,
                3600e3,
            ),
            (
                "limits.default_deadline_ms",
                l.default_deadline_ms as f64,
                1.0,
                l.max_deadline_ms as f64,
            ),
        ];
        for (key, v, lo, hi) in ranges {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                bad.push(format!("{key} must be {lo}..={hi}, got {v}"));
            }
        }
        if b.max_in_flight < b.max_batch_size {
            bad.push(format!(
                "batching.max_in_flight ({}) must be at least batching.max_batch_size ({}), \
                 or batches can never fill",
                b.max_in_flight, b.max_batch_size
            ));
        }
        if s.http_addr == s.grpc_addr && s.http_addr.port() != 0 {
            bad.push(format!(
                "server.http_addr and server.grpc_addr are both {}",
                s.http_addr
            ));
        }
        bad.extend(self.security.problems([s.http_addr, s.grpc_addr]));
        if let Err(e) = self.model.spec() {
            bad.push(config_reason(e));
        }
        if self
            .model
            .weights
            .as_ref()
            .is_some_and(|w| w.as_os_str().is_empty())
        {
            bad.push("model.weights is empty (leave it out for the embedded weights)".into());
        }
        if self.cameras.dir.as_os_str().is_empty() {
            bad.push("cameras.dir is empty".into());
        }
        let poll = self.cameras.watch_poll_ms;
        if poll > 0 && !(100..=3_600_000).contains(&poll) {
            bad.push(format!(
                "cameras.watch_poll_ms must be 0 (off) or 100..=3600000, got {poll}"
            ));
        }
        const LEVELS: [&str; 6] = ["trace", "debug", "info", "warn", "error", "off"];
        let level = self.logging.level.trim().to_ascii_lowercase();
        // A lone word would pass as a target name: `inf` is a typo, not a target.
        let lone = !level.contains(['=', ',', '[']);
        if lone && !LEVELS.contains(&level.as_str()) {
            bad.push(format!(
                "logging.level '{}' is not one of {} (or a filter such as graspd=debug,tower=warn)",
                self.logging.level,
                LEVELS.join(", ")
            ));
        } else if let Err(e) = tracing_subscriber::EnvFilter::try_new(&self.logging.level) {
            bad.push(format!(
                "logging.level '{}' is not a valid filter: {e}",
                self.logging.level
            ));
        }
        let ep = &self.tracing.otlp_endpoint;
        if !(ep.is_empty() || ep.starts_with("http://") || ep.starts_with("https://")) {
            bad.push(format!(
                "tracing.otlp_endpoint '{ep}' must be an http:// or https:// URL (an OTLP/gRPC collector)"
            ));
        }
        if self.tracing.service_name.trim().is_empty() {
            bad.push("tracing.service_name must not be empty".into());
        }
        if bad.is_empty() {
            Ok(())
        } else {
            Err(Error::Config(bad.join("\n")))
        }
    }
}

fn config_reason(e: Error) -> String {
    match e {
        Error::Config(m) => m,
        other => other.to_string(),
    }
}
