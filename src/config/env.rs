//! `GRASPD_<SECTION>_<KEY>` environment overrides: one typed setter per key,
//! generated from a single list so the parser and [`KEYS`] cannot disagree.

use std::net::SocketAddr;
use std::path::PathBuf;

use super::{Config, LogFormat, ENV_PREFIX};
use crate::error::{Error, Result};
use crate::model::spec::{Arch, McfgVariant, Modality};

pub(super) fn apply(
    cfg: &mut Config,
    env: impl IntoIterator<Item = (String, String)>,
) -> Result<()> {
    for (name, value) in env {
        let Some(rest) = name.strip_prefix(ENV_PREFIX) else {
            continue;
        };
        let rest = rest.to_ascii_lowercase();
        let Some((section, key)) = rest.split_once('_') else {
            continue;
        };
        if !SECTIONS.contains(&section) {
            continue;
        }
        match set_key(cfg, section, key, value.trim()) {
            Ok(true) => {}
            Ok(false) => {
                let known: Vec<&str> = KEYS
                    .iter()
                    .filter(|(s, _)| *s == section)
                    .map(|(_, k)| *k)
                    .collect();
                return Err(Error::Config(format!(
                    "environment variable {name}: no config key {section}.{key} \
                     (keys in [{section}]: {})",
                    known.join(", ")
                )));
            }
            Err(why) => {
                return Err(Error::Config(format!(
                    "environment variable {name}: invalid value '{value}' \
                     for {section}.{key}: {why}"
                )));
            }
        }
    }
    Ok(())
}

/// Parses one environment value into a config field's type.
trait EnvValue: Sized {
    fn parse_env(s: &str) -> std::result::Result<Self, String>;
}

macro_rules! env_from_str {
    ($($t:ty),*) => {$(
        impl EnvValue for $t {
            fn parse_env(s: &str) -> std::result::Result<Self, String> {
                s.parse::<$t>().map_err(|e| e.to_string())
            }
        }
    )*};
}
env_from_str!(
    i32,
    u32,
    u64,
    usize,
    f32,
    f64,
    String,
    PathBuf,
    bool,
    Arch,
    McfgVariant,
    Modality,
    LogFormat
);

impl EnvValue for SocketAddr {
    fn parse_env(s: &str) -> std::result::Result<Self, String> {
        s.parse()
            .map_err(|e| format!("{e} (expected IP:PORT, e.g. 0.0.0.0:8080)"))
    }
}

/// An empty value clears an optional key (back to the preset or embedded default).
impl<T: EnvValue> EnvValue for Option<T> {
    fn parse_env(s: &str) -> std::result::Result<Self, String> {
        if s.is_empty() {
            Ok(None)
        } else {
            T::parse_env(s).map(Some)
        }
    }
}

const SECTIONS: [&str; 8] = [
    "server", "model", "batching", "limits", "cameras", "logging", "security", "tracing",
];

macro_rules! config_keys {
    ($($section:ident . $key:ident),* $(,)?) => {
        /// Every `(section, key)`: what `GRASPD_<SECTION>_<KEY>` can set.
        pub const KEYS: &[(&str, &str)] = &[$((stringify!($section), stringify!($key))),*];

        fn set_key(
            cfg: &mut Config,
            section: &str,
            key: &str,
            value: &str,
        ) -> std::result::Result<bool, String> {
            $(
                if section == stringify!($section) && key == stringify!($key) {
                    cfg.$section.$key = EnvValue::parse_env(value)?;
                    return Ok(true);
                }
            )*
            Ok(false)
        }
    };
}

config_keys!(
    server.http_addr,
    server.grpc_addr,
    server.drain_timeout_ms,
    server.max_body_bytes,
    server.threads,
    server.inference_nice,
    model.arch,
    model.variant,
    model.modality,
    model.weights,
    model.input_size,
    model.channel_size,
    model.width_scale,
    batching.max_batch_size,
    batching.max_wait_ms,
    batching.queue_capacity,
    batching.max_in_flight,
    limits.max_image_pixels,
    limits.default_top_k,
    limits.max_top_k,
    limits.default_deadline_ms,
    limits.max_deadline_ms,
    cameras.dir,
    cameras.read_only,
    cameras.watch_poll_ms,
    logging.level,
    logging.format,
    security.tls_cert,
    security.tls_key,
    security.client_ca,
    security.tokens_file,
    security.tokens,
    security.rate_limit_per_s,
    security.rate_limit_burst,
    security.insecure,
    tracing.otlp_endpoint,
    tracing.service_name,
    security.reload_poll_ms,
);
