//! `[security]`: TLS on both listeners, bearer tokens with scopes, per-client
//! rate limits, and the rule that a non-loopback bind needs one of TLS or
//! tokens unless `insecure` says the operator has thought about it.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SecurityConfig {
    /// Server certificate chain (PEM, leaf first). With `tls_key`, both
    /// listeners speak TLS only. Reloaded on SIGHUP and when the file changes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM: PKCS#8, PKCS#1 or SEC1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_key: Option<PathBuf>,
    /// CA bundle (PEM): set, every client must present a certificate it signed (mTLS).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub client_ca: Option<PathBuf>,
    /// Bearer tokens, one `NAME SCOPES SHA256HEX` per line (`graspd token` makes
    /// them). Set, every call but health and readiness needs a token.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tokens_file: Option<PathBuf>,
    /// Token lines given inline (e.g. `GRASPD_SECURITY_TOKENS`), `;`-separated,
    /// in the file's format; added to `tokens_file`'s.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub tokens: String,
    /// Sustained detect requests per second per client (the token's name when
    /// tokens are on, else the fairness key); 0 = no limit.
    pub rate_limit_per_s: f64,
    /// Requests a client may send at once above the sustained rate (0: one
    /// second's worth, at least 1).
    pub rate_limit_burst: u32,
    /// Allow a non-loopback address without TLS and without tokens.
    pub insecure: bool,
    /// How often certificate and token files are checked for changes (ms; 0 = only on SIGHUP).
    pub reload_poll_ms: u64,
}

impl Default for SecurityConfig {
    fn default() -> Self {
        SecurityConfig {
            tls_cert: None,
            tls_key: None,
            client_ca: None,
            tokens_file: None,
            tokens: String::new(),
            rate_limit_per_s: 0.0,
            rate_limit_burst: 0,
            insecure: false,
            reload_poll_ms: 2000,
        }
    }
}

impl SecurityConfig {
    pub fn tls_enabled(&self) -> bool {
        self.tls_cert.is_some() || self.tls_key.is_some()
    }

    pub fn tokens_enabled(&self) -> bool {
        self.tokens_file.is_some() || !self.tokens.trim().is_empty()
    }

    /// Problems with this section, each naming its key.
    pub(super) fn problems(&self, addrs: [SocketAddr; 2]) -> Vec<String> {
        let mut bad = Vec::new();
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => bad.push("security.tls_cert is set without security.tls_key".into()),
            (None, Some(_)) => bad.push("security.tls_key is set without security.tls_cert".into()),
            _ => {}
        }
        if self.client_ca.is_some() && !self.tls_enabled() {
            bad.push("security.client_ca (mTLS) needs security.tls_cert and tls_key".into());
        }
        for (key, p) in [
            ("security.tls_cert", &self.tls_cert),
            ("security.tls_key", &self.tls_key),
            ("security.client_ca", &self.client_ca),
            ("security.tokens_file", &self.tokens_file),
        ] {
            if let Some(p) = p {
                if !p.is_file() {
                    bad.push(format!("{key}: {} is not a readable file", p.display()));
                }
            }
        }
        let r = self.rate_limit_per_s;
        if !(r.is_finite() && (0.0..=1e6).contains(&r)) {
            bad.push(format!(
                "security.rate_limit_per_s must be 0..=1000000, got {r}"
            ));
        }
        if self.rate_limit_burst > 0 && r == 0.0 {
            bad.push(
                "security.rate_limit_burst is set but rate_limit_per_s is 0 (no limit)".into(),
            );
        }
        if self.reload_poll_ms > 0 && self.reload_poll_ms < 100 {
            bad.push(format!(
                "security.reload_poll_ms must be 0 or at least 100, got {}",
                self.reload_poll_ms
            ));
        }
        let open: Vec<String> = addrs
            .iter()
            .filter(|a| !a.ip().is_loopback())
            .map(|a| a.to_string())
            .collect();
        if !open.is_empty() && !self.tls_enabled() && !self.tokens_enabled() && !self.insecure {
            bad.push(format!(
                "{} is not a loopback address, and neither TLS (security.tls_cert/tls_key) nor \
                 tokens (security.tokens_file) is set: anyone who can reach the port could run \
                 inference and rewrite camera calibrations. Set one, or security.insecure = true \
                 (--insecure) where the network itself is trusted (see docs/security.md)",
                open.join(" and ")
            ));
        }
        bad
    }
}
