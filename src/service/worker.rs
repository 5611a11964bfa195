//! The engine thread: owns the backend, warms it up, then runs the batches the
//! scheduler hands it and answers each caller directly.

use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{mpsc, Arc};

use tokio::sync::oneshot;
use tokio::time::Duration;

use super::engine::{BatchBackend, Done, EngineError, Ticket};
use super::stats::EngineStats;
use crate::error::Error;

pub(crate) type Reply<O> = oneshot::Sender<Result<Done<O>, EngineError>>;

pub(crate) struct Job<I, O> {
    pub input: I,
    pub reply: Reply<O>,
    pub queue_time: Duration,
    /// Dropped just before the reply is sent, so "in flight" covers the run.
    pub ticket: Ticket,
}

pub(crate) struct Batch<I, O> {
    pub jobs: Vec<Job<I, O>>,
    /// Signalled when every job of the batch has been answered.
    pub done: oneshot::Sender<()>,
}

/// The scheduler's ends of the thread's channels.
pub(crate) struct Channels<I, O> {
    pub batches: mpsc::Sender<Batch<I, O>>,
    pub warm: oneshot::Receiver<Result<(), EngineError>>,
    /// Resolves (with an error) when the thread has exited.
    pub exited: oneshot::Receiver<()>,
}

/// Lowers the calling thread's priority (Linux: nice is per thread) and that
/// of every thread in rayon's global pool, where the network's kernels run.
fn lower_compute_priority(nice: i32) {
    #[cfg(target_os = "linux")]
    {
        let set = || {
            // SAFETY: setpriority takes plain integers; who = 0 is the calling thread.
            let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
            if r != 0 {
                tracing::warn!(
                    nice,
                    "setpriority failed: {}",
                    std::io::Error::last_os_error()
                );
            }
        };
        set();
        rayon::broadcast(|_| set());
        tracing::info!(nice, "inference threads reniced");
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

pub(crate) fn spawn<B: BatchBackend>(
    backend: B,
    max_batch: usize,
    compute_nice: i32,
    stats: Arc<EngineStats>,
) -> Result<Channels<B::Input, B::Output>, Error> {
    let (batches, rx) = mpsc::channel();
    let (warm_tx, warm) = oneshot::channel();
    let (exit_tx, exited) = oneshot::channel::<()>();
    std::thread::Builder::new()
        .name("graspd-engine".into())
        .spawn(move || {
            let _exit = exit_tx;
            if compute_nice != 0 {
                lower_compute_priority(compute_nice);
            }
            run(backend, max_batch, rx, warm_tx, &stats);
        })
        .map_err(|e| Error::Config(format!("cannot start the engine thread: {e}")))?;
    Ok(Channels {
        batches,
        warm,
        exited,
    })
}

fn panic_message(payload: Box<dyn Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

fn run<B: BatchBackend>(
    mut backend: B,
    max_batch: usize,
    batches: mpsc::Receiver<Batch<B::Input, B::Output>>,
    warm: oneshot::Sender<Result<(), EngineError>>,
    stats: &EngineStats,
) {
    let warmed = (1..=max_batch).try_for_each(|n| {
        catch_unwind(AssertUnwindSafe(|| backend.warm_up(n)))
            .unwrap_or_else(|p| Err(EngineError::Backend(panic_message(p))))
            .map_err(|e| EngineError::Backend(format!("batch size {n}: {e}")))
    });
    let ok = warmed.is_ok();
    let _ = warm.send(warmed);
    if !ok {
        return;
    }
    // Ends when the scheduler drops its sender (drained or failed).
    while let Ok(Batch { jobs, done }) = batches.recv() {
        let n = jobs.len();
        let mut inputs = Vec::with_capacity(n);
        let mut replies = Vec::with_capacity(n);
        for j in jobs {
            inputs.push(j.input);
            replies.push((j.reply, j.queue_time, j.ticket));
        }
        let (start, wall) = (std::time::Instant::now(), std::time::SystemTime::now());
        // A panicking backend fails its batch, not the service.
        let outcome = catch_unwind(AssertUnwindSafe(|| backend.run_batch(inputs)));
        let run_time = start.elapsed();
        let batch_span = crate::telemetry::batch_span(n, wall, wall + run_time);
        let (mut results, missing) = match outcome {
            Ok(r) => {
                let why = format!("backend returned {} results for {n} inputs", r.len());
                (r.into_iter(), EngineError::Backend(why))
            }
            Err(p) => (
                Vec::new().into_iter(),
                EngineError::Backend(panic_message(p)),
            ),
        };
        for (reply, queue_time, ticket) in replies {
            let result = results.next().unwrap_or_else(|| Err(missing.clone()));
            if result.is_err() {
                stats.backend_error();
            }
            // Free the slot first: once answered, the caller may submit again.
            drop(ticket);
            let _ = reply.send(result.map(|output| Done {
                output,
                batch_size: n,
                queue_time,
                run_time,
                batch_span: batch_span.clone(),
            }));
        }
        let _ = done.send(());
    }
}
