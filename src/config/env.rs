//! The configuration's layers, merged by `figment`: the TOML file, then
//! `GRASPD_<SECTION>_<KEY>` environment variables, deserialised once into
//! [`Config`] (whose `#[serde(default)]` supplies the built-in defaults).
//! figment's errors name the key and the layer it came from (the file's path,
//! or the variable's name).
//!
//! The environment layer is a small provider over explicit `(name, value)`
//! pairs rather than figment's `Env`, for two reasons: `Config::load_from`
//! takes the environment as an argument (tests, embedding), and keys hold
//! underscores (`server.http_addr`), so only the first `_` after the section
//! separates section and key.

use std::path::Path;

use figment::providers::{Format, Toml};
use figment::value::{Dict, Empty, Map, Value};
use figment::{Figment, Metadata, Profile, Provider};

use super::{Config, ENV_PREFIX};
use crate::error::{Error, Result};

/// `file` (if any) and then `env`, deserialised into a `Config` (not yet
/// validated).
pub(super) fn extract(
    file: Option<&Path>,
    env: impl IntoIterator<Item = (String, String)>,
) -> Result<Config> {
    let mut fig = Figment::new();
    if let Some(path) = file {
        // figment treats a missing file as empty; a named file must exist.
        std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        fig = fig.merge(Toml::file_exact(path));
    }
    fig.merge(EnvLayer::new(env))
        .extract()
        .map_err(|e| Error::Config(describe(e)))
}

/// Every error figment found, one per line, each naming its key and layer.
fn describe(e: figment::Error) -> String {
    e.into_iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>()
        .join("\n")
}

/// `GRASPD_<SECTION>_<KEY>` variables whose section is a config section. Other
/// `GRASPD_` variables (`GRASPD_SHARED`, `GRASPD_THREADS`) are not config and
/// are left out; a config section with an unknown key reaches the
/// deserialiser, which refuses it (almost surely a typo) and lists the keys.
struct EnvLayer {
    /// (section, key, value) in the order given.
    vars: Vec<(String, String, String)>,
    /// The built-in defaults as a table: which sections exist, and which keys
    /// hold strings (their values are taken verbatim, never as numbers).
    defaults: toml::Table,
}

impl EnvLayer {
    fn new(env: impl IntoIterator<Item = (String, String)>) -> EnvLayer {
        let defaults = toml::Table::try_from(Config::default()).expect("config serialises");
        let vars = env
            .into_iter()
            .filter_map(|(name, value)| {
                let rest = name.strip_prefix(ENV_PREFIX)?.to_ascii_lowercase();
                let (section, key) = rest.split_once('_')?;
                defaults.get(section)?.as_table()?;
                Some((section.to_string(), key.to_string(), value))
            })
            .collect();
        EnvLayer { vars, defaults }
    }

    /// An environment value as figment data: verbatim for string keys; empty
    /// clears an optional key (back to its preset or embedded default);
    /// otherwise parsed (numbers, booleans, else a string).
    fn value(&self, section: &str, key: &str, raw: &str) -> Value {
        let default = self.defaults[section].as_table().and_then(|t| t.get(key));
        let raw = raw.trim();
        match default {
            Some(toml::Value::String(_)) => Value::from(raw.to_string()),
            _ if raw.is_empty() => Value::from(Empty::None),
            _ => raw.parse().expect("figment's value parser is infallible"),
        }
    }
}

impl Provider for EnvLayer {
    fn metadata(&self) -> Metadata {
        Metadata::named("environment variable").interpolater(|_, path: &[&str]| {
            let (section, key) = match path {
                [.., section, key] => (*section, *key),
                [only] => (*only, ""),
                [] => ("", ""),
            };
            let var = format!("{ENV_PREFIX}{section}_{key}").to_ascii_uppercase();
            format!("{var} ({section}.{key})")
        })
    }

    fn data(&self) -> std::result::Result<Map<Profile, Dict>, figment::Error> {
        let mut root = Dict::new();
        for (section, key, raw) in &self.vars {
            let value = self.value(section, key, raw);
            let Value::Dict(_, table) = root
                .entry(section.clone())
                .or_insert_with(|| Value::from(Dict::new()))
            else {
                unreachable!("sections are dictionaries");
            };
            table.insert(key.clone(), value);
        }
        Ok(Profile::Default.collect(root))
    }
}
