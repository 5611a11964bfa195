//! `graspd serve`: config file <- env <- these flags, bind both listeners, run
//! until SIGINT or SIGTERM, drain, exit 0.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;

use super::{DeviceArgs, ModelArgs};
use crate::config::{Config, Overrides};
use crate::error::{Error, Result};
use crate::server::{run as serve, Listeners};
use crate::telemetry::Telemetry;

#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// TOML configuration (see config/graspd.toml); defaults apply without one.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub http_addr: Option<SocketAddr>,
    #[arg(long)]
    pub grpc_addr: Option<SocketAddr>,
    /// The same model flags as every other subcommand; an absent flag leaves
    /// the configured value (model.* in the config file or GRASPD_MODEL_*) alone.
    #[command(flatten)]
    pub model: ModelArgs,
    /// Overrides model.device.
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Camera profile directory (*.toml).
    #[arg(long)]
    pub cameras: Option<PathBuf>,
    /// Log filter: trace, debug, info, warn, error or e.g. graspd=debug,tower=warn.
    #[arg(long)]
    pub log_level: Option<String>,
    /// Log line format: text or json.
    #[arg(long)]
    pub log_format: Option<String>,
    /// Allow binding a non-loopback address without TLS or tokens
    /// (security.insecure): only where the network itself is trusted.
    #[arg(long)]
    pub insecure: bool,
}

impl ServeArgs {
    pub fn overrides(&self) -> Result<Overrides> {
        let m = &self.model;
        Ok(Overrides {
            http_addr: self.http_addr,
            grpc_addr: self.grpc_addr,
            arch: m.model.as_deref().map(str::parse).transpose()?,
            variant: m.variant.as_deref().map(str::parse).transpose()?,
            modality: m.modality.as_deref().map(str::parse).transpose()?,
            input_size: m.input_size,
            channel_size: m.channel_size,
            width_scale: m.width_scale,
            weights: m.weights.clone(),
            device: self.device.spec()?,
            cameras_dir: self.cameras.clone(),
            log_level: self.log_level.clone(),
            log_format: self.log_format.as_deref().map(str::parse).transpose()?,
            insecure: self.insecure,
        })
    }
}

async fn signalled() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("SIGINT"),
        _ = term => tracing::info!("SIGTERM"),
    }
}

pub fn run(a: ServeArgs) -> Result<()> {
    let config = Config::load(a.config.as_deref(), &a.overrides()?)?;
    let rt = tokio::runtime::Runtime::new()
        .map_err(|e| Error::Config(format!("starting the runtime: {e}")))?;
    let telemetry = rt.block_on(async { Telemetry::start(&config.tracing) })?;
    let (telemetry, tracer) = telemetry.unzip();
    super::init_logging(&config.logging.level, config.logging.format, tracer);
    let served = rt.block_on(async move {
        let bind = |addr: SocketAddr| async move {
            tokio::net::TcpListener::bind(addr)
                .await
                .map_err(|e| Error::Config(format!("binding {addr}: {e}")))
        };
        let http = bind(config.server.http_addr).await?;
        let grpc = bind(config.server.grpc_addr).await?;
        let (h, g) = (http.local_addr().ok(), grpc.local_addr().ok());
        tracing::info!(http = ?h, grpc = ?g, "listening");
        eprintln!(
            "graspd serve: http on {}, grpc on {}",
            h.map(|a| a.to_string()).unwrap_or_default(),
            g.map(|a| a.to_string()).unwrap_or_default()
        );
        serve(config, Listeners { http, grpc }, signalled()).await
    });
    // While the runtime still runs: the exporter's client lives on it.
    if let Some(t) = telemetry {
        t.shutdown();
    }
    served
}
