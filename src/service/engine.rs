//! The dynamic batching engine.
//!
//! One dedicated OS thread owns the backend (the network and its device) so no
//! inference ever runs on the async runtime. Callers reach it through a cloneable
//! [`EngineHandle`]. All timing (max wait, deadlines) lives on the async side in
//! tokio time, which keeps the policy deterministic under a paused test clock; the
//! thread only runs what it is handed.
//!
//! Admission never waits: a full queue or too many requests in flight is
//! `Overloaded` at once, so clients can back off instead of piling up. Every
//! admitted request is answered exactly once (result, error, or its own deadline).
//!
//! Testing note: under `#[tokio::test(start_paused = true)]` an idle runtime jumps
//! virtual time to its next timer, and a runtime waiting on the engine thread is
//! idle, so any pending deadline or drain timeout fires while a batch runs. Keep
//! the runtime busy (`yield_now` until done) where that matters; see
//! tests/integration/service_engine.rs.

use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::{oneshot, watch, Notify, OwnedSemaphorePermit, Semaphore};
use tokio::time::{Duration, Instant};

use super::queue::{Decision, FairQueue};
use super::stats::EngineStats;
use super::worker::{self, Batch, Job, Reply};
use crate::error::Error;

pub use super::types::*;

/// Holds one in-flight slot; released when the request is answered or dropped.
pub(crate) struct Ticket {
    _permit: OwnedSemaphorePermit,
    stats: Arc<EngineStats>,
}

impl Drop for Ticket {
    fn drop(&mut self) {
        self.stats.in_flight_sub();
    }
}

struct Entry<I, O> {
    input: I,
    reply: Reply<O>,
    deadline: Option<Instant>,
    ticket: Ticket,
}

struct Inner<I, O> {
    queue: FairQueue<Entry<I, O>>,
    accepting: bool,
    /// Set once by shutdown or failure; never cleared.
    closed: bool,
}

struct Shared<I, O> {
    inner: Mutex<Inner<I, O>>,
    notify: Notify,
    state: watch::Sender<EngineState>,
    stats: Arc<EngineStats>,
    in_flight: Arc<Semaphore>,
    config: EngineConfig,
    key: fn(&I) -> u64,
}

enum Step<I, O> {
    Run(Vec<Job<I, O>>),
    Wait(Instant),
    Idle,
    Exit,
}

impl<I: Send + 'static, O: Send + 'static> Shared<I, O> {
    fn lock(&self) -> MutexGuard<'_, Inner<I, O>> {
        // A panic while holding the lock cannot leave the queue half-updated in a
        // way that matters more than refusing all further work would.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Drops entries whose caller left or whose deadline passed, before compute.
    fn prune(&self, inner: &mut Inner<I, O>, now: Instant) {
        let dead = inner
            .queue
            .remove_where(|e| !e.reply.is_closed() && e.deadline.is_none_or(|d| d > now));
        for Entry {
            reply,
            deadline,
            ticket,
            ..
        } in dead
        {
            drop(ticket);
            if deadline.is_some_and(|d| d <= now) {
                self.stats.deadline_dropped();
                let _ = reply.send(Err(EngineError::DeadlineExceeded));
            } else {
                self.stats.cancelled_dropped();
            }
        }
    }

    fn next_step(&self) -> Step<I, O> {
        let now = Instant::now();
        let mut inner = self.lock();
        self.prune(&mut inner, now);
        let c = &self.config;
        let step = match inner
            .queue
            .decide(now, c.max_batch_size, c.max_wait, inner.closed)
        {
            Decision::Run(key) => {
                let jobs = inner.queue.take_batch(key, c.max_batch_size);
                Step::Run(
                    jobs.into_iter()
                        .map(|(e, at)| Job {
                            input: e.input,
                            reply: e.reply,
                            queue_time: now.saturating_duration_since(at),
                            ticket: e.ticket,
                        })
                        .collect(),
                )
            }
            Decision::WaitUntil(at) => Step::Wait(at),
            Decision::Empty if inner.closed => Step::Exit,
            Decision::Empty => Step::Idle,
        };
        self.stats.set_queue_depth(inner.queue.len());
        step
    }

    /// Answers everything still queued and refuses all further work.
    fn close_with(&self, err: EngineError) -> usize {
        let mut inner = self.lock();
        inner.accepting = false;
        inner.closed = true;
        let left = inner.queue.take_all();
        self.stats.set_queue_depth(0);
        drop(inner);
        let n = left.len();
        for Entry { reply, ticket, .. } in left {
            drop(ticket);
            let _ = reply.send(Err(err.clone()));
        }
        n
    }

    fn fail(&self, why: String) {
        self.close_with(EngineError::Unavailable(why.clone()));
        self.state.send_replace(EngineState::Failed(why));
    }
}

pub struct EngineHandle<B: BatchBackend> {
    shared: Arc<Shared<B::Input, B::Output>>,
}

impl<B: BatchBackend> Clone for EngineHandle<B> {
    fn clone(&self) -> Self {
        EngineHandle {
            shared: Arc::clone(&self.shared),
        }
    }
}

impl<B: BatchBackend> EngineHandle<B> {
    /// Starts the engine thread (which warms up first) and its scheduler task.
    /// Must be called inside a tokio runtime. Returns at once: see [`Self::wait_ready`].
    pub fn start(backend: B, config: EngineConfig) -> Result<Self, Error> {
        for (name, v) in [
            ("max_batch_size", config.max_batch_size),
            ("queue_capacity", config.queue_capacity),
            ("max_in_flight", config.max_in_flight),
        ] {
            if v == 0 {
                return Err(Error::Config(format!("engine {name} must be at least 1")));
            }
        }
        let runtime = tokio::runtime::Handle::try_current().map_err(|_| {
            Error::Config("the engine must be started inside a tokio runtime".into())
        })?;
        let stats = Arc::new(EngineStats::new(config.max_batch_size));
        let shared = Arc::new(Shared {
            inner: Mutex::new(Inner {
                queue: FairQueue::default(),
                accepting: false,
                closed: false,
            }),
            notify: Notify::new(),
            state: watch::Sender::new(EngineState::Starting),
            stats: Arc::clone(&stats),
            in_flight: Arc::new(Semaphore::new(config.max_in_flight)),
            key: B::batch_key,
            config,
        });
        let threads = worker::spawn(
            backend,
            shared.config.max_batch_size,
            shared.config.compute_nice,
            stats,
        )?;
        runtime.spawn(schedule(Arc::clone(&shared), threads));
        Ok(EngineHandle { shared })
    }

    /// Queues `input` and waits for its result. Never waits for admission.
    pub async fn submit(
        &self,
        input: B::Input,
        opts: SubmitOptions,
    ) -> Result<Done<B::Output>, EngineError> {
        let s = &*self.shared;
        let now = Instant::now();
        let refused = |s: &Shared<_, _>| {
            s.stats.unavailable();
            Err(s.state.borrow().unavailable())
        };
        if *s.state.borrow() != EngineState::Ready {
            return refused(s);
        }
        if opts.deadline.is_some_and(|d| d <= now) {
            s.stats.deadline_dropped();
            return Err(EngineError::DeadlineExceeded);
        }
        let Ok(permit) = Arc::clone(&s.in_flight).try_acquire_owned() else {
            s.stats.overloaded();
            let max = s.config.max_in_flight;
            return Err(EngineError::Overloaded(format!(
                "{max} requests already in flight"
            )));
        };
        s.stats.in_flight_add();
        let ticket = Ticket {
            _permit: permit,
            stats: Arc::clone(&s.stats),
        };
        let key = (s.key)(&input);
        let (reply, rx) = oneshot::channel();
        {
            let mut inner = s.lock();
            if !inner.accepting {
                drop(inner);
                return refused(s);
            }
            let cap = s.config.queue_capacity;
            if inner.queue.len() >= cap {
                // Departed callers should not keep live ones out.
                s.prune(&mut inner, now);
                if inner.queue.len() >= cap {
                    s.stats.overloaded();
                    return Err(EngineError::Overloaded(format!(
                        "queue full ({cap} waiting)"
                    )));
                }
            }
            let entry = Entry {
                input,
                reply,
                deadline: opts.deadline,
                ticket,
            };
            inner.queue.push(key, &opts.client_id, entry, now);
            s.stats.set_queue_depth(inner.queue.len());
        }
        s.notify.notify_one();
        let answer = match opts.deadline {
            // Dropping `rx` here marks the entry dead, so it is skipped if still queued.
            Some(d) => tokio::time::timeout_at(d, rx)
                .await
                .map_err(|_| EngineError::DeadlineExceeded)?,
            None => rx.await,
        };
        answer.unwrap_or_else(|_| Err(EngineError::Unavailable("engine stopped".into())))
    }

    /// Warm-up done and accepting work.
    pub fn ready(&self) -> bool {
        *self.shared.state.borrow() == EngineState::Ready
    }

    pub fn state(&self) -> EngineState {
        self.shared.state.borrow().clone()
    }

    /// Resolves when warm-up has finished: `Ok` if the engine is ready.
    pub async fn wait_ready(&self) -> Result<(), EngineError> {
        let mut rx = self.shared.state.subscribe();
        let state = match rx.wait_for(|s| *s != EngineState::Starting).await {
            Ok(s) => s.clone(),
            Err(_) => EngineState::Stopped,
        };
        match state {
            EngineState::Ready => Ok(()),
            other => Err(other.unavailable()),
        }
    }

    pub fn stats(&self) -> &Arc<EngineStats> {
        &self.shared.stats
    }

    pub fn config(&self) -> &EngineConfig {
        &self.shared.config
    }

    /// Stops admitting (new work gets `Unavailable`), finishes queued and running
    /// work, then stops the engine thread. After `drain_timeout`, whatever is still
    /// queued is answered `Unavailable`; a batch already running is left to finish.
    pub async fn shutdown(&self, drain_timeout: Duration) -> DrainReport {
        let s = &*self.shared;
        {
            let mut inner = s.lock();
            inner.accepting = false;
            inner.closed = true;
        }
        s.state.send_if_modified(|st| {
            let draining = matches!(st, EngineState::Starting | EngineState::Ready);
            if draining {
                *st = EngineState::Draining;
            }
            draining
        });
        s.notify.notify_one();
        let mut rx = s.state.subscribe();
        let finished =
            |st: &EngineState| matches!(st, EngineState::Stopped | EngineState::Failed(_));
        if tokio::time::timeout(drain_timeout, rx.wait_for(finished))
            .await
            .is_ok()
        {
            return DrainReport {
                timed_out: false,
                abandoned: 0,
            };
        }
        let abandoned = s.close_with(EngineError::Unavailable("drain timed out".into()));
        s.notify.notify_one();
        DrainReport {
            timed_out: true,
            abandoned,
        }
    }
}

/// The scheduler: forms batches while the engine thread is busy and hands it
/// the next one as soon as it is free.
async fn schedule<I: Send + 'static, O: Send + 'static>(
    shared: Arc<Shared<I, O>>,
    threads: worker::Channels<I, O>,
) {
    let warm = threads.warm.await.unwrap_or_else(|_| {
        Err(EngineError::Backend(
            "engine thread died during warm-up".into(),
        ))
    });
    if let Err(e) = warm {
        shared.fail(format!("warm-up failed: {e}"));
        return;
    }
    {
        let mut inner = shared.lock();
        inner.accepting = !inner.closed;
        if inner.accepting {
            shared.state.send_replace(EngineState::Ready);
        }
    }
    loop {
        let notified = shared.notify.notified();
        match shared.next_step() {
            Step::Run(jobs) => {
                let (size, started) = (jobs.len(), tokio::time::Instant::now());
                shared.stats.batch(size);
                let (done, finished) = oneshot::channel();
                let sent = threads.batches.send(Batch { jobs, done }).is_ok();
                if !sent || finished.await.is_err() {
                    shared.fail("engine thread died".into());
                    return;
                }
                shared
                    .stats
                    .batch_time(size, started.elapsed().as_nanos() as u64);
            }
            Step::Wait(at) => {
                tokio::select! {
                    _ = notified => {}
                    _ = tokio::time::sleep_until(at) => {}
                }
            }
            Step::Idle => notified.await,
            Step::Exit => break,
        }
    }
    drop(threads.batches);
    let _ = threads.exited.await;
    shared.state.send_replace(EngineState::Stopped);
}
