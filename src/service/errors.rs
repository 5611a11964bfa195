//! The transport-neutral error of the service, and its one mapping table to
//! gRPC codes and HTTP statuses. Handlers never pick a status themselves, so
//! both transports answer the same failure the same way.

use std::time::Duration;

use super::EngineError;
use crate::error::Error;

/// How long an overloaded client is told to wait when the engine gives no hint.
pub const DEFAULT_RETRY_AFTER: Duration = Duration::from_secs(1);

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    InvalidInput(String),
    #[error("{0}")]
    PayloadTooLarge(String),
    #[error("{0}")]
    NotFound(String),
    #[error("overloaded: {message}")]
    Overloaded {
        message: String,
        retry_after: Duration,
    },
    #[error("rate limited: {message}")]
    RateLimited {
        message: String,
        retry_after: Duration,
    },
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    #[error("permission denied: {0}")]
    PermissionDenied(String),
    /// The request is fine but the server's state refuses it (read-only camera
    /// profiles): retrying will not help until that state changes.
    #[error("failed precondition: {0}")]
    FailedPrecondition(String),
    #[error("deadline exceeded")]
    DeadlineExceeded,
    #[error("unavailable: {0}")]
    Unavailable(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    pub fn invalid(msg: impl Into<String>) -> Self {
        ServiceError::InvalidInput(msg.into())
    }

    pub fn not_found(msg: impl Into<String>) -> Self {
        ServiceError::NotFound(msg.into())
    }

    pub fn overloaded(msg: impl Into<String>) -> Self {
        ServiceError::Overloaded {
            message: msg.into(),
            retry_after: DEFAULT_RETRY_AFTER,
        }
    }

    /// The `kind` field of JSON error bodies (stable, snake_case).
    pub fn kind(&self) -> &'static str {
        match self {
            ServiceError::InvalidInput(_) => "invalid_input",
            ServiceError::PayloadTooLarge(_) => "payload_too_large",
            ServiceError::NotFound(_) => "not_found",
            ServiceError::Overloaded { .. } => "overloaded",
            ServiceError::RateLimited { .. } => "rate_limited",
            ServiceError::Unauthenticated(_) => "unauthenticated",
            ServiceError::PermissionDenied(_) => "permission_denied",
            ServiceError::FailedPrecondition(_) => "failed_precondition",
            ServiceError::DeadlineExceeded => "deadline_exceeded",
            ServiceError::Unavailable(_) => "unavailable",
            ServiceError::Internal(_) => "internal",
        }
    }

    pub fn http_status(&self) -> u16 {
        match self {
            ServiceError::InvalidInput(_) => 400,
            ServiceError::PayloadTooLarge(_) => 413,
            ServiceError::NotFound(_) => 404,
            ServiceError::Overloaded { .. } | ServiceError::RateLimited { .. } => 429,
            ServiceError::Unauthenticated(_) => 401,
            ServiceError::PermissionDenied(_) => 403,
            ServiceError::FailedPrecondition(_) => 409,
            ServiceError::DeadlineExceeded => 504,
            ServiceError::Unavailable(_) => 503,
            ServiceError::Internal(_) => 500,
        }
    }

    pub fn grpc_code(&self) -> tonic::Code {
        match self {
            // gRPC has no "too large" of its own; the body is still the caller's fault.
            ServiceError::InvalidInput(_) | ServiceError::PayloadTooLarge(_) => {
                tonic::Code::InvalidArgument
            }
            ServiceError::NotFound(_) => tonic::Code::NotFound,
            ServiceError::Overloaded { .. } | ServiceError::RateLimited { .. } => {
                tonic::Code::ResourceExhausted
            }
            ServiceError::Unauthenticated(_) => tonic::Code::Unauthenticated,
            ServiceError::PermissionDenied(_) => tonic::Code::PermissionDenied,
            ServiceError::FailedPrecondition(_) => tonic::Code::FailedPrecondition,
            ServiceError::DeadlineExceeded => tonic::Code::DeadlineExceeded,
            ServiceError::Unavailable(_) => tonic::Code::Unavailable,
            ServiceError::Internal(_) => tonic::Code::Internal,
        }
    }

    /// Whole seconds for an HTTP `Retry-After` header (at least 1), overload
    /// and rate limits only.
    pub fn retry_after_secs(&self) -> Option<u64> {
        match self {
            ServiceError::Overloaded { retry_after, .. }
            | ServiceError::RateLimited { retry_after, .. } => {
                Some(retry_after.as_secs_f64().ceil().max(1.0) as u64)
            }
            _ => None,
        }
    }

    /// `{"error": message, "kind": kind}`.
    pub fn json_body(&self) -> String {
        serde_json::json!({ "error": self.to_string(), "kind": self.kind() }).to_string()
    }
}

impl From<Error> for ServiceError {
    fn from(e: Error) -> Self {
        match e {
            Error::InvalidInput(_) | Error::Decode { .. } => {
                ServiceError::InvalidInput(e.to_string())
            }
            // At request time a configuration error is a camera profile sent by the
            // caller (PUT); profiles loaded at start are validated before serving.
            Error::Config(_) => ServiceError::InvalidInput(e.to_string()),
            Error::WeightsMismatch(_) | Error::UnknownModel(_) | Error::Io { .. } => {
                ServiceError::Internal(e.to_string())
            }
            Error::Tensor(_) => ServiceError::Internal(e.to_string()),
        }
    }
}

impl From<EngineError> for ServiceError {
    fn from(e: EngineError) -> Self {
        match e {
            EngineError::Overloaded(m) => ServiceError::overloaded(m),
            EngineError::DeadlineExceeded => ServiceError::DeadlineExceeded,
            // Only a caller that has gone sees this; it will not read the answer.
            EngineError::Cancelled => ServiceError::Unavailable("request cancelled".into()),
            EngineError::Unavailable(m) => ServiceError::Unavailable(m),
            EngineError::Backend(m) => ServiceError::Internal(m),
        }
    }
}

impl From<&ServiceError> for tonic::Status {
    fn from(e: &ServiceError) -> Self {
        let mut status = tonic::Status::new(e.grpc_code(), e.to_string());
        if let Some(secs) = e.retry_after_secs() {
            // Same hint as HTTP's Retry-After, for clients that read metadata.
            if let Ok(v) = secs.to_string().parse() {
                status.metadata_mut().insert("retry-after", v);
            }
        }
        status
    }
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        tonic::Status::from(&e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    #[test]
    fn one_table_for_both_transports() {
        let cases = [
            (
                ServiceError::invalid("x"),
                Code::InvalidArgument,
                400,
                "invalid_input",
            ),
            (
                ServiceError::PayloadTooLarge("x".into()),
                Code::InvalidArgument,
                413,
                "payload_too_large",
            ),
            (
                ServiceError::not_found("x"),
                Code::NotFound,
                404,
                "not_found",
            ),
            (
                ServiceError::overloaded("x"),
                Code::ResourceExhausted,
                429,
                "overloaded",
            ),
            (
                ServiceError::RateLimited {
                    message: "x".into(),
                    retry_after: Duration::from_millis(10),
                },
                Code::ResourceExhausted,
                429,
                "rate_limited",
            ),
            (
                ServiceError::Unauthenticated("x".into()),
                Code::Unauthenticated,
                401,
                "unauthenticated",
            ),
            (
                ServiceError::PermissionDenied("x".into()),
                Code::PermissionDenied,
                403,
                "permission_denied",
            ),
            (
                ServiceError::FailedPrecondition("x".into()),
                Code::FailedPrecondition,
                409,
                "failed_precondition",
            ),
            (
                ServiceError::DeadlineExceeded,
                Code::DeadlineExceeded,
                504,
                "deadline_exceeded",
            ),
            (
                ServiceError::Unavailable("x".into()),
                Code::Unavailable,
                503,
                "unavailable",
            ),
            (
                ServiceError::Internal("x".into()),
                Code::Internal,
                500,
                "internal",
            ),
        ];
        for (e, code, http, kind) in cases {
            assert_eq!(tonic::Status::from(&e).code(), code, "{e:?}");
            assert_eq!(e.http_status(), http, "{e:?}");
            assert_eq!(e.kind(), kind, "{e:?}");
            let body: serde_json::Value = serde_json::from_str(&e.json_body()).unwrap();
            assert_eq!(body["kind"], kind);
            assert_eq!(body["error"], e.to_string());
        }
    }

    #[test]
    fn domain_and_engine_errors_map() {
        let cases: [(ServiceError, &str); 9] = [
            (Error::invalid("bad roi").into(), "invalid_input"),
            (Error::decode("PNG", "truncated").into(), "invalid_input"),
            (Error::Config("camera".into()).into(), "invalid_input"),
            (Error::WeightsMismatch("w".into()).into(), "internal"),
            (EngineError::Overloaded("q".into()).into(), "overloaded"),
            (EngineError::DeadlineExceeded.into(), "deadline_exceeded"),
            (EngineError::Cancelled.into(), "unavailable"),
            (
                EngineError::Unavailable("draining".into()).into(),
                "unavailable",
            ),
            (EngineError::Backend("oom".into()).into(), "internal"),
        ];
        for (e, kind) in cases {
            assert_eq!(e.kind(), kind, "{e:?}");
        }
    }

    #[test]
    fn overload_carries_retry_after() {
        let e = ServiceError::Overloaded {
            message: "queue full".into(),
            retry_after: Duration::from_millis(1500),
        };
        assert_eq!(e.retry_after_secs(), Some(2));
        let s = tonic::Status::from(&e);
        assert_eq!(s.metadata().get("retry-after").unwrap(), "2");
        assert_eq!(ServiceError::DeadlineExceeded.retry_after_secs(), None);
    }
}
