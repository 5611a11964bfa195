//! Bearer-token authentication with two scopes, shared by both transports.
//!
//! Tokens are stored as SHA-256 hashes (a token is 32 random bytes, so an
//! unsalted hash is enough: there is nothing to brute-force). A presented token
//! is hashed and compared with every stored hash in constant time, so neither
//! the match nor its position in the file shows in the answer's timing.
//!
//! What each call needs is decided from the method path alone, before any body
//! is read: health and readiness are open; detection needs `detect`; camera
//! writes need `admin`; everything else (camera reads, model id, metrics,
//! reflection) needs a valid token of either scope, and the model's details
//! beyond its id need `admin`.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::error::{Error, Result};
use crate::service::ServiceError;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scope {
    /// Detect, DetectStream (and inference-protocol infer calls).
    Detect,
    /// Camera writes and the model's details.
    Admin,
}

impl Scope {
    pub fn name(self) -> &'static str {
        match self {
            Scope::Detect => "detect",
            Scope::Admin => "admin",
        }
    }
}

/// The scopes one token holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Scopes {
    pub detect: bool,
    pub admin: bool,
}

impl Scopes {
    pub fn has(self, s: Scope) -> bool {
        match s {
            Scope::Detect => self.detect,
            Scope::Admin => self.admin,
        }
    }

    /// `detect`, `admin`, or both joined by `+` (or `,`).
    pub fn parse(s: &str) -> std::result::Result<Scopes, String> {
        let mut out = Scopes::default();
        for part in s.split(['+', ',']) {
            match part.trim() {
                "detect" => out.detect = true,
                "admin" => out.admin = true,
                other => {
                    return Err(format!(
                        "unknown scope '{other}' (known: detect, admin, detect+admin)"
                    ))
                }
            }
        }
        Ok(out)
    }
}

impl fmt::Display for Scopes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.detect, self.admin) {
            (true, true) => f.write_str("detect+admin"),
            (true, false) => f.write_str("detect"),
            (false, true) => f.write_str("admin"),
            (false, false) => f.write_str("none"),
        }
    }
}

#[derive(Clone, Debug)]
struct TokenEntry {
    name: Arc<str>,
    scopes: Scopes,
    hash: [u8; 32],
}

/// The accepted tokens: `NAME SCOPES SHA256HEX` per line, `#` comments.
#[derive(Clone, Debug, Default)]
pub struct TokenTable {
    entries: Vec<TokenEntry>,
}

/// Hex SHA-256 of a token, as stored in the token file.
pub fn token_hash_hex(token: &str) -> String {
    Sha256::digest(token.trim().as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn parse_hex32(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 || !s.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, b) in out.iter_mut().enumerate() {
        *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

impl TokenTable {
    /// Parses token lines; `origin` names the source in errors (a path, or the
    /// config key). Lines are separated by newlines or `;`.
    pub fn parse(text: &str, origin: &str) -> Result<TokenTable> {
        let mut t = TokenTable::default();
        t.add(text, origin)?;
        Ok(t)
    }

    pub fn load(file: Option<&Path>, inline: &str) -> Result<TokenTable> {
        let mut t = TokenTable::default();
        if let Some(p) = file {
            let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
            t.add(&text, &p.display().to_string())?;
        }
        t.add(inline, "security.tokens")?;
        Ok(t)
    }

    fn add(&mut self, text: &str, origin: &str) -> Result<()> {
        for (n, line) in text.split(['\n', ';']).enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let bad = |why: String| Error::Config(format!("{origin}: token line {}: {why}", n + 1));
            let f: Vec<&str> = line.split_whitespace().collect();
            let [name, scopes, hash] = f[..] else {
                return Err(bad(format!(
                    "expected 'NAME SCOPES SHA256HEX', got {} fields",
                    f.len()
                )));
            };
            let scopes = Scopes::parse(scopes).map_err(bad)?;
            let hash = parse_hex32(&hash.to_ascii_lowercase()).ok_or_else(|| {
                bad("the hash is not 64 hex digits (the SHA-256 of the token; `graspd token` prints the line)".into())
            })?;
            if self.entries.iter().any(|e| *e.name == *name) {
                return Err(bad(format!("token name '{name}' appears twice")));
            }
            self.entries.push(TokenEntry {
                name: name.into(),
                scopes,
                hash,
            });
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The entry whose hash is the token's, comparing against every entry.
    fn find(&self, token: &str) -> Option<&TokenEntry> {
        let h: [u8; 32] = Sha256::digest(token.as_bytes()).into();
        let mut found = None;
        for e in &self.entries {
            // No early exit: the loop's time does not depend on where (or whether) it matches.
            if bool::from(e.hash.ct_eq(&h)) {
                found = Some(e);
            }
        }
        found
    }
}

/// What a call needs before its body is read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// Health and readiness: probes carry no credentials.
    Nothing,
    /// Any valid token.
    Token,
    Scope(Scope),
}

/// Who is calling, as the handlers see it (a request extension).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Access {
    /// Tokens are off: everything is allowed.
    Open,
    /// Tokens are on, and the call needed none and sent none.
    Anonymous,
    Token {
        name: Arc<str>,
        scopes: Scopes,
    },
}

impl Access {
    pub fn allows(&self, s: Scope) -> bool {
        match self {
            Access::Open => true,
            Access::Anonymous => false,
            Access::Token { scopes, .. } => scopes.has(s),
        }
    }

    /// The token's name: the rate-limit key of an authenticated client.
    pub fn principal(&self) -> Option<&str> {
        match self {
            Access::Token { name, .. } => Some(name),
            _ => None,
        }
    }
}

/// gRPC method path -> what it needs.
pub fn grpc_need(path: &str) -> Need {
    if path.starts_with("/grpc.health.v1.Health/") {
        return Need::Nothing;
    }
    match path.rsplit('/').next().unwrap_or("") {
        "Detect" | "DetectStream" | "ModelInfer" | "ModelStreamInfer" => Need::Scope(Scope::Detect),
        "PutCamera" | "ImportCamera" | "DeleteCamera" => Need::Scope(Scope::Admin),
        _ => Need::Token,
    }
}

/// HTTP method and path -> what it needs.
pub fn http_need(method: &axum::http::Method, path: &str) -> Need {
    match path {
        "/healthz" | "/readyz" | "/v2/health/live" | "/v2/health/ready" => Need::Nothing,
        // The viewer's page, script, style and synthetic example frames hold no
        // data of the service; every call the page makes is checked as usual.
        "/" => Need::Nothing,
        p if p.starts_with("/ui/") && *method == axum::http::Method::GET => Need::Nothing,
        "/v1/detect" => Need::Scope(Scope::Detect),
        p if p.starts_with("/v2/models/") && p.ends_with("/infer") => Need::Scope(Scope::Detect),
        p if p.starts_with("/v1/cameras/")
            && matches!(
                *method,
                axum::http::Method::PUT | axum::http::Method::DELETE
            ) =>
        {
            Need::Scope(Scope::Admin)
        }
        _ => Need::Token,
    }
}

/// The token value of an `Authorization: Bearer <token>` header.
fn bearer(header: Option<&[u8]>) -> std::result::Result<&str, &'static str> {
    let h =
        header.ok_or("missing bearer token: send the header 'authorization: Bearer <token>'")?;
    let s = std::str::from_utf8(h).map_err(|_| "the authorization header is not text")?;
    let (scheme, token) = s
        .trim()
        .split_once(' ')
        .ok_or("the authorization header is not 'Bearer <token>'")?;
    if !scheme.eq_ignore_ascii_case("bearer") || token.trim().is_empty() {
        return Err("the authorization header is not 'Bearer <token>'");
    }
    Ok(token.trim())
}

/// Decides one call from its need and its `authorization` header.
pub fn authorize(
    tokens: Option<&TokenTable>,
    need: Need,
    authorization: Option<&[u8]>,
    what: &str,
) -> std::result::Result<Access, ServiceError> {
    let Some(tokens) = tokens else {
        return Ok(Access::Open);
    };
    if need == Need::Nothing {
        return Ok(Access::Anonymous);
    }
    let token = bearer(authorization).map_err(|m| ServiceError::Unauthenticated(m.into()))?;
    let entry = tokens
        .find(token)
        .ok_or_else(|| ServiceError::Unauthenticated("unknown bearer token".into()))?;
    if let Need::Scope(s) = need {
        if !entry.scopes.has(s) {
            return Err(ServiceError::PermissionDenied(format!(
                "token '{}' (scopes: {}) lacks the '{}' scope that {what} needs",
                entry.name,
                entry.scopes,
                s.name()
            )));
        }
    }
    Ok(Access::Token {
        name: entry.name.clone(),
        scopes: entry.scopes,
    })
}

/// A new random token: `gd_` and 43 base64url characters (32 bytes).
pub fn new_token() -> Result<String> {
    use base64::Engine as _;
    let mut b = [0u8; 32];
    getrandom::fill(&mut b).map_err(|e| Error::Config(format!("system random source: {e}")))?;
    Ok(format!(
        "gd_{}",
        base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(b)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> TokenTable {
        let text = format!(
            "# robots\nrobot-1 detect {}\nops admin {} # people\nboth detect+admin {}\n",
            token_hash_hex("t1"),
            token_hash_hex("t2"),
            token_hash_hex("t3").to_uppercase()
        );
        TokenTable::parse(&text, "tokens").unwrap()
    }

    fn check(need: Need, header: Option<&str>) -> std::result::Result<Access, ServiceError> {
        authorize(Some(&table()), need, header.map(str::as_bytes), "Detect")
    }

    #[test]
    fn scopes_decide() {
        let detect = Need::Scope(Scope::Detect);
        let admin = Need::Scope(Scope::Admin);
        let a = check(detect, Some("Bearer t1")).unwrap();
        assert_eq!(a.principal(), Some("robot-1"));
        assert!(a.allows(Scope::Detect) && !a.allows(Scope::Admin));
        assert!(
            matches!(check(admin, Some("Bearer t1")), Err(ServiceError::PermissionDenied(m)) if m.contains("robot-1") && m.contains("admin"))
        );
        assert!(matches!(
            check(detect, Some("Bearer t2")),
            Err(ServiceError::PermissionDenied(_))
        ));
        assert!(check(admin, Some("bearer  t3 "))
            .unwrap()
            .allows(Scope::Detect));
        assert!(check(Need::Token, Some("Bearer t2")).is_ok());
        for bad in [
            None,
            Some("Bearer"),
            Some("Basic dDE="),
            Some("Bearer nope"),
            Some("t1"),
        ] {
            assert!(
                matches!(check(detect, bad), Err(ServiceError::Unauthenticated(_))),
                "{bad:?}"
            );
        }
        assert_eq!(check(Need::Nothing, None).unwrap(), Access::Anonymous);
        assert_eq!(authorize(None, detect, None, "x").unwrap(), Access::Open);
        assert!(Access::Open.allows(Scope::Admin));
    }

    #[test]
    fn bad_token_files_name_the_line() {
        for (text, needle) in [
            ("a detect", "got 2 fields"),
            ("a root 00", "unknown scope 'root'"),
            ("a detect abc", "64 hex"),
            (
                &format!("a detect {0}\na admin {0}", token_hash_hex("x")),
                "twice",
            ),
        ] {
            let e = TokenTable::parse(text, "f").unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("f: token line"), "{e}");
        }
        let inline = format!(
            "a detect {};b admin {}",
            token_hash_hex("x"),
            token_hash_hex("y")
        );
        assert_eq!(TokenTable::parse(&inline, "k").unwrap().len(), 2);
    }

    #[test]
    fn routes_need_what_the_docs_say() {
        use axum::http::Method;
        assert_eq!(grpc_need("/grpc.health.v1.Health/Check"), Need::Nothing);
        assert_eq!(
            grpc_need("/graspd.v1.GraspDetector/Detect"),
            Need::Scope(Scope::Detect)
        );
        assert_eq!(
            grpc_need("/graspd.v1.GraspDetector/DetectStream"),
            Need::Scope(Scope::Detect)
        );
        assert_eq!(
            grpc_need("/graspd.v1.GraspDetector/PutCamera"),
            Need::Scope(Scope::Admin)
        );
        assert_eq!(
            grpc_need("/graspd.v1.GraspDetector/ImportCamera"),
            Need::Scope(Scope::Admin)
        );
        assert_eq!(grpc_need("/graspd.v1.GraspDetector/GetModel"), Need::Token);
        assert_eq!(
            grpc_need("/grpc.reflection.v1.ServerReflection/ServerReflectionInfo"),
            Need::Token
        );
        assert_eq!(http_need(&Method::GET, "/readyz"), Need::Nothing);
        assert_eq!(
            http_need(&Method::POST, "/v1/detect"),
            Need::Scope(Scope::Detect)
        );
        assert_eq!(
            http_need(&Method::PUT, "/v1/cameras/x"),
            Need::Scope(Scope::Admin)
        );
        assert_eq!(
            http_need(&Method::DELETE, "/v1/cameras/x"),
            Need::Scope(Scope::Admin)
        );
        assert_eq!(http_need(&Method::GET, "/v1/cameras/x"), Need::Token);
        assert_eq!(http_need(&Method::GET, "/metrics"), Need::Token);
        assert_eq!(http_need(&Method::GET, "/"), Need::Nothing);
        assert_eq!(http_need(&Method::GET, "/ui/app.js"), Need::Nothing);
        assert_eq!(http_need(&Method::POST, "/ui/app.js"), Need::Token);
    }

    #[test]
    fn new_tokens_are_random_and_hash_as_stored() {
        let (a, b) = (new_token().unwrap(), new_token().unwrap());
        assert_ne!(a, b);
        assert_eq!(a.len(), 3 + 43);
        let t = TokenTable::parse(&format!("n detect {}", token_hash_hex(&a)), "x").unwrap();
        assert!(t.find(&a).is_some() && t.find(&b).is_none());
    }
}
