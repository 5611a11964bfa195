//! The camera directory watch (`cameras.watch_poll_ms`): re-reads the profile
//! directory on a timer so that a ConfigMap update (or any edit outside the
//! server) reaches a running replica. Changes are logged at info; a refused
//! file is logged at warn once per distinct problem, not on every poll.

use std::time::Duration;

use crate::service::DetectService;

pub(super) fn spawn(svc: DetectService, poll: Duration) -> Option<tokio::task::JoinHandle<()>> {
    if poll.is_zero() {
        return None;
    }
    Some(tokio::spawn(async move {
        let mut tick = tokio::time::interval(poll);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        tick.tick().await; // the first tick is immediate; the start just loaded it
        let mut last_refused: Vec<String> = Vec::new();
        loop {
            tick.tick().await;
            let s = svc.clone();
            let Ok(report) = tokio::task::spawn_blocking(move || s.cameras().reload()).await else {
                continue;
            };
            if report.changed_anything() {
                tracing::info!(
                    added = ?report.added,
                    changed = ?report.changed,
                    removed = ?report.removed,
                    "camera profiles reloaded"
                );
            }
            if report.refused != last_refused {
                for r in &report.refused {
                    tracing::warn!(problem = %r, "camera profile refused; the previous one (if any) is kept");
                }
                last_refused = report.refused;
            }
        }
    }))
}
