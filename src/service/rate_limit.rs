//! Per-client rate limits: one token bucket (GCRA, from `governor`) per client
//! key, checked on the request path before any image is decoded.

use std::num::NonZeroU32;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use governor::clock::Clock;
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};

use crate::service::ServiceError;

/// Keys seen before idle ones are purged (a purge keeps every key whose bucket
/// is not yet full again, so no client gains from it).
const PURGE_EVERY: u64 = 4096;

pub struct ClientRateLimit {
    limiter: DefaultKeyedRateLimiter<String>,
    per_s: f64,
    checks: AtomicU64,
}

impl ClientRateLimit {
    /// `None` when `per_s` is 0 (no limit). `burst` 0 means one second's worth.
    pub fn new(per_s: f64, burst: u32) -> Option<ClientRateLimit> {
        if per_s <= 0.0 {
            return None;
        }
        let burst = if burst == 0 {
            per_s.ceil().max(1.0) as u32
        } else {
            burst
        };
        let period = Duration::from_secs_f64(1.0 / per_s).max(Duration::from_nanos(1));
        let quota = Quota::with_period(period)?.allow_burst(NonZeroU32::new(burst.max(1))?);
        Some(ClientRateLimit {
            limiter: RateLimiter::keyed(quota),
            per_s,
            checks: AtomicU64::new(0),
        })
    }

    /// Takes one request from `key`'s bucket, or says how long to wait.
    pub fn check(&self, key: &str) -> Result<(), ServiceError> {
        if self.checks.fetch_add(1, Ordering::Relaxed) % PURGE_EVERY == PURGE_EVERY - 1 {
            self.limiter.retain_recent();
        }
        self.limiter
            .check_key(&key.to_owned())
            .map_err(|not_until| {
                let wait = not_until.wait_time_from(self.limiter.clock().now());
                ServiceError::RateLimited {
                    message: format!(
                        "client '{key}' is over its rate limit of {} requests/s; retry in {} ms",
                        self.per_s,
                        wait.as_millis().max(1)
                    ),
                    retry_after: wait,
                }
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn burst_then_refusal_per_key() {
        let r = ClientRateLimit::new(0.5, 3).unwrap();
        for _ in 0..3 {
            r.check("a").unwrap();
        }
        let e = r.check("a").unwrap_err();
        assert_eq!(e.kind(), "rate_limited");
        assert_eq!(e.http_status(), 429);
        // 0.5/s: the next request is about 2 s away.
        let secs = e.retry_after_secs().unwrap();
        assert!((1..=2).contains(&secs), "{secs}");
        r.check("b").unwrap();
        assert!(ClientRateLimit::new(0.0, 0).is_none());
    }
}
