//! `graspd load`: drive a graspd server with a bounded load and print ghz-style
//! latency statistics. Loopback only unless `--allow-remote`.

use std::path::PathBuf;

use clap::Args;

use super::Format;
use crate::error::{Error, Result};
use crate::load::{self, frames, LoadConfig, Target};

#[derive(Args, Debug)]
pub struct LoadArgs {
    /// grpc://HOST:PORT or http://HOST:PORT (loopback unless --allow-remote).
    #[arg(long, default_value = "grpc://127.0.0.1:50051")]
    target: String,
    /// Concurrent workers.
    #[arg(short = 'c', long, default_value_t = 1)]
    concurrency: usize,
    /// Total requests (at most 1e6). Either this or --duration is required.
    #[arg(short = 'n', long)]
    total: Option<u64>,
    /// Run time, e.g. 10s, 500ms, 2m (at most 1h).
    #[arg(short = 'z', long)]
    duration: Option<String>,
    /// Rate limit in requests per second across all workers.
    #[arg(long)]
    rps: Option<f64>,
    /// Connections (gRPC channels / HTTP pools) shared by the workers.
    #[arg(long, default_value_t = 1)]
    connections: usize,
    /// RGB image file (with --depth).
    #[arg(long, requires = "depth", conflicts_with = "synthetic")]
    rgb: Option<PathBuf>,
    /// Depth image file (with --rgb).
    #[arg(long, requires = "rgb")]
    depth: Option<PathBuf>,
    /// Built-in synthetic tabletop frame of size WxH (default when no files).
    #[arg(long, default_value = "640x480")]
    synthetic: String,
    /// Camera profile id (robot-frame poses).
    #[arg(long, default_value = "")]
    camera: String,
    /// Grasps per frame; 0 = server default.
    #[arg(long, default_value_t = 0)]
    top_k: u32,
    /// Per-request timeout, e.g. 20s.
    #[arg(long, default_value = "20s")]
    timeout: String,
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
    /// Allow a target that is not this host. Do not point this at machines you
    /// are not permitted to load.
    #[arg(long)]
    allow_remote: bool,
}

pub fn run(a: LoadArgs) -> Result<()> {
    let cfg = LoadConfig {
        target: Target::parse(&a.target)?,
        concurrency: a.concurrency,
        total: a.total,
        duration: a
            .duration
            .as_deref()
            .map(load::parse_duration)
            .transpose()?,
        rps: a.rps,
        connections: a.connections,
        camera_id: a.camera,
        top_k: a.top_k,
        timeout: load::parse_duration(&a.timeout)?,
        allow_remote: a.allow_remote,
    };
    // Refuse before reading files or generating frames.
    cfg.validate()?;
    let frame = match (&a.rgb, &a.depth) {
        (Some(r), Some(d)) => frames::from_files(r, d)?,
        _ => {
            let (w, h) = super::synth::parse_size("--synthetic", &a.synthetic)?;
            frames::synthetic(w, h)?
        }
    };
    let rt = tokio::runtime::Runtime::new()
        .map_err(|e| Error::invalid(format!("cannot start the async runtime: {e}")))?;
    let summary = rt.block_on(load::run(&cfg, &frame))?;
    match a.format {
        Format::Text => print!("{}", load::stats::render_text(&summary)),
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&summary)
                .map_err(|e| Error::invalid(format!("cannot serialise summary: {e}")))?
        ),
    }
    Ok(())
}
