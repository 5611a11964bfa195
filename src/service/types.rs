//! The engine's public vocabulary: the backend trait, its configuration, request
//! options, results and errors. The machinery lives in `engine.rs`.

use tokio::time::{Duration, Instant};

/// What the engine runs: a model on a device, or a fake in tests.
pub trait BatchBackend: Send + 'static {
    type Input: Send + 'static;
    type Output: Send + 'static;
    /// Inputs batch together only when their keys are equal (same tensor shape).
    fn batch_key(input: &Self::Input) -> u64;
    /// One result per input, in input order. A shorter vector fails the rest.
    fn run_batch(&mut self, inputs: Vec<Self::Input>) -> Vec<Result<Self::Output, EngineError>>;
    /// Called once per batch size `1..=max_batch_size` before the engine is ready,
    /// so first requests do not pay for allocation or kernel selection.
    fn warm_up(&mut self, batch_size: usize) -> Result<(), EngineError>;
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EngineError {
    /// Queue full or too many requests in flight: retry later.
    #[error("overloaded: {0}")]
    Overloaded(String),
    #[error("deadline exceeded")]
    DeadlineExceeded,
    /// The request was withdrawn before it ran.
    #[error("cancelled")]
    Cancelled,
    /// Starting, draining, stopped or failed.
    #[error("unavailable: {0}")]
    Unavailable(String),
    #[error("backend error: {0}")]
    Backend(String),
}

#[derive(Clone, Debug, PartialEq)]
pub struct EngineConfig {
    pub max_batch_size: usize,
    /// How long the oldest queued entry may wait for company.
    pub max_wait: Duration,
    /// Entries waiting for a batch.
    pub queue_capacity: usize,
    /// Admitted and unanswered (queued plus running).
    pub max_in_flight: usize,
    /// Nice value of the engine thread and the compute (rayon) pool, 0 = leave
    /// them be. Positive values let the runtime threads (admission, health,
    /// refusals) preempt inference when cores are few; alone on the machine the
    /// network runs as fast as before.
    pub compute_nice: i32,
}

impl Default for EngineConfig {
    fn default() -> Self {
        EngineConfig {
            max_batch_size: 8,
            max_wait: Duration::from_millis(2),
            queue_capacity: 64,
            max_in_flight: 128,
            compute_nice: 0,
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct SubmitOptions {
    /// Fairness key: batches are filled round-robin across clients.
    pub client_id: String,
    /// Past it the request is answered `DeadlineExceeded`, never run if still queued.
    pub deadline: Option<Instant>,
}

/// A result and how it was obtained.
#[derive(Debug)]
pub struct Done<T> {
    pub output: T,
    /// Frames in the forward pass this one shared.
    pub batch_size: usize,
    pub queue_time: Duration,
    /// Wall time of the whole batch on the engine thread.
    pub run_time: Duration,
    /// The batch's trace span, when traces are exported.
    pub batch_span: Option<opentelemetry::trace::SpanContext>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EngineState {
    /// Warming up.
    Starting,
    Ready,
    Draining,
    Stopped,
    Failed(String),
}

impl EngineState {
    pub(crate) fn unavailable(&self) -> EngineError {
        EngineError::Unavailable(match self {
            EngineState::Starting => "warming up".into(),
            EngineState::Ready => "not accepting work".into(),
            EngineState::Draining => "draining".into(),
            EngineState::Stopped => "stopped".into(),
            EngineState::Failed(why) => format!("engine failed: {why}"),
        })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DrainReport {
    /// The drain timeout passed before all work finished.
    pub timed_out: bool,
    /// Queued entries answered `Unavailable` because of the timeout.
    pub abandoned: usize,
}
