//! Transport security and authentication of `graspd serve`: TLS (and mTLS) on
//! both listeners, bearer tokens with scopes, and their hot reload. Rate
//! limits live on the request path (`service::rate_limit`), since their key is
//! the request's client.

pub mod auth;
pub mod layer;
pub mod tls;

use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::{Duration, SystemTime};

pub use auth::{Access, Need, Scope, Scopes, TokenTable};
pub use tls::{TlsAcceptors, TlsFiles};

use crate::config::SecurityConfig;
use crate::error::Result;
use crate::service::ServiceError;

/// What both front ends consult; one per server.
pub struct Security {
    tokens: RwLock<Option<Arc<TokenTable>>>,
    tokens_file: Option<PathBuf>,
    tokens_inline: String,
    pub tls: Option<Arc<TlsAcceptors>>,
}

impl Security {
    pub fn from_config(c: &SecurityConfig) -> Result<Security> {
        let tokens = if c.tokens_enabled() {
            let t = TokenTable::load(c.tokens_file.as_deref(), &c.tokens)?;
            if t.is_empty() {
                return Err(crate::error::Error::Config(
                    "security.tokens_file holds no token line: no client could call".into(),
                ));
            }
            Some(Arc::new(t))
        } else {
            None
        };
        let tls = match (&c.tls_cert, &c.tls_key) {
            (Some(cert), Some(key)) => Some(Arc::new(TlsAcceptors::load(TlsFiles {
                cert: cert.clone(),
                key: key.clone(),
                client_ca: c.client_ca.clone(),
            })?)),
            _ => None,
        };
        Ok(Security {
            tokens: RwLock::new(tokens),
            tokens_file: c.tokens_file.clone(),
            tokens_inline: c.tokens.clone(),
            tls,
        })
    }

    /// No TLS, no tokens: what the tests and a loopback default use.
    pub fn off() -> Security {
        Security {
            tokens: RwLock::new(None),
            tokens_file: None,
            tokens_inline: String::new(),
            tls: None,
        }
    }

    fn tokens(&self) -> Option<Arc<TokenTable>> {
        self.tokens
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    pub fn authorize(
        &self,
        need: Need,
        authorization: Option<&[u8]>,
        what: &str,
    ) -> std::result::Result<Access, ServiceError> {
        auth::authorize(self.tokens().as_deref(), need, authorization, what)
    }

    /// Re-reads certificates and tokens. Each part that fails keeps its old
    /// value (a half-written file must not lock every client out).
    pub fn reload(&self) -> Vec<String> {
        let mut errors = Vec::new();
        if let Some(tls) = &self.tls {
            match tls.reload() {
                Ok(()) => tracing::info!("TLS certificates reloaded"),
                Err(e) => errors.push(format!("TLS: {e}")),
            }
        }
        if self.tokens().is_some() {
            match TokenTable::load(self.tokens_file.as_deref(), &self.tokens_inline) {
                Ok(t) if !t.is_empty() => {
                    tracing::info!(tokens = t.len(), "tokens reloaded");
                    *self.tokens.write().unwrap_or_else(|p| p.into_inner()) = Some(Arc::new(t));
                }
                Ok(_) => errors.push("tokens: the file now holds no token line".into()),
                Err(e) => errors.push(format!("tokens: {e}")),
            }
        }
        for e in &errors {
            tracing::error!(error = %e, "reload failed; the previous value stays in use");
        }
        errors
    }

    fn watched(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = self.tls.iter().flat_map(|t| t.files().paths()).collect();
        if self.tokens().is_some() {
            v.extend(self.tokens_file.clone());
        }
        v
    }
}

fn stamps(paths: &[PathBuf]) -> Vec<Option<(SystemTime, u64)>> {
    paths
        .iter()
        .map(|p| {
            let m = std::fs::metadata(p).ok()?;
            Some((m.modified().ok()?, m.len()))
        })
        .collect()
}

/// Reloads on SIGHUP, and when a watched file's mtime or size changes (checked
/// every `poll`; zero: SIGHUP only). Runs until the runtime stops.
pub fn spawn_reloader(sec: Arc<Security>, poll: Duration) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let paths = sec.watched();
        if paths.is_empty() {
            return;
        }
        #[cfg(unix)]
        let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
        let mut seen = stamps(&paths);
        let mut tick = tokio::time::interval(if poll.is_zero() {
            Duration::from_secs(3600)
        } else {
            poll
        });
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            #[cfg(unix)]
            let hup_fut = async {
                match hup.as_mut() {
                    Some(h) => {
                        h.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            #[cfg(not(unix))]
            let hup_fut = std::future::pending::<()>();
            tokio::select! {
                _ = hup_fut => {
                    tracing::info!("SIGHUP: reloading certificates and tokens");
                    sec.reload();
                    seen = stamps(&paths);
                }
                _ = tick.tick(), if !poll.is_zero() => {
                    let now = stamps(&paths);
                    if now != seen {
                        tracing::info!("a certificate or token file changed: reloading");
                        sec.reload();
                        seen = now;
                    }
                }
            }
        }
    })
}
