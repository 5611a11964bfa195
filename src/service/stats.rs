//! Lock-free counters and gauges the batching engine keeps for the metrics layer.
//! Written by the engine; read at scrape time with [`EngineStats::snapshot`].

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

#[derive(Debug)]
pub struct EngineStats {
    queue_depth: AtomicU64,
    in_flight: AtomicU64,
    /// `batches_by_size[n - 1]`: batches that ran with `n` frames.
    batches_by_size: Box<[AtomicU64]>,
    /// `batch_ns_by_size[n - 1]`: their total wall time on the engine thread.
    batch_ns_by_size: Box<[AtomicU64]>,
    frames: AtomicU64,
    dropped_deadline: AtomicU64,
    dropped_cancelled: AtomicU64,
    rejected_overloaded: AtomicU64,
    rejected_unavailable: AtomicU64,
    backend_errors: AtomicU64,
}

/// A consistent-enough copy of [`EngineStats`] (each field read atomically).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StatsSnapshot {
    /// Entries waiting for a batch (gauge).
    pub queue_depth: u64,
    /// Admitted and not yet answered, queued or running (gauge).
    pub in_flight: u64,
    /// Index `n - 1` counts batches of `n` frames.
    pub batches_by_size: Vec<u64>,
    /// Index `n - 1`: nanoseconds those batches took, dispatch to answer.
    pub batch_ns_by_size: Vec<u64>,
    /// Frames that went through the backend (excluding warm-up).
    pub frames: u64,
    /// Dropped before compute because their deadline had passed.
    pub dropped_deadline: u64,
    /// Dropped before compute because the caller had gone.
    pub dropped_cancelled: u64,
    /// Refused at admission: queue full or too many in flight.
    pub rejected_overloaded: u64,
    /// Refused because the engine was starting, draining or stopped.
    pub rejected_unavailable: u64,
    /// Frames the backend answered with an error (or panicked on).
    pub backend_errors: u64,
}

impl StatsSnapshot {
    pub fn batches(&self) -> u64 {
        self.batches_by_size.iter().sum()
    }
}

impl EngineStats {
    pub(crate) fn new(max_batch_size: usize) -> Self {
        EngineStats {
            queue_depth: AtomicU64::new(0),
            in_flight: AtomicU64::new(0),
            batches_by_size: (0..max_batch_size).map(|_| AtomicU64::new(0)).collect(),
            batch_ns_by_size: (0..max_batch_size).map(|_| AtomicU64::new(0)).collect(),
            frames: AtomicU64::new(0),
            dropped_deadline: AtomicU64::new(0),
            dropped_cancelled: AtomicU64::new(0),
            rejected_overloaded: AtomicU64::new(0),
            rejected_unavailable: AtomicU64::new(0),
            backend_errors: AtomicU64::new(0),
        }
    }

    pub fn snapshot(&self) -> StatsSnapshot {
        StatsSnapshot {
            queue_depth: self.queue_depth.load(Relaxed),
            in_flight: self.in_flight.load(Relaxed),
            batches_by_size: self
                .batches_by_size
                .iter()
                .map(|c| c.load(Relaxed))
                .collect(),
            batch_ns_by_size: self
                .batch_ns_by_size
                .iter()
                .map(|c| c.load(Relaxed))
                .collect(),
            frames: self.frames.load(Relaxed),
            dropped_deadline: self.dropped_deadline.load(Relaxed),
            dropped_cancelled: self.dropped_cancelled.load(Relaxed),
            rejected_overloaded: self.rejected_overloaded.load(Relaxed),
            rejected_unavailable: self.rejected_unavailable.load(Relaxed),
            backend_errors: self.backend_errors.load(Relaxed),
        }
    }

    pub fn queue_depth(&self) -> u64 {
        self.queue_depth.load(Relaxed)
    }

    pub fn in_flight(&self) -> u64 {
        self.in_flight.load(Relaxed)
    }

    pub(crate) fn set_queue_depth(&self, n: usize) {
        self.queue_depth.store(n as u64, Relaxed);
    }
    pub(crate) fn in_flight_add(&self) {
        self.in_flight.fetch_add(1, Relaxed);
    }
    pub(crate) fn in_flight_sub(&self) {
        self.in_flight.fetch_sub(1, Relaxed);
    }
    pub(crate) fn batch(&self, size: usize) {
        if let Some(c) = size
            .checked_sub(1)
            .and_then(|i| self.batches_by_size.get(i))
        {
            c.fetch_add(1, Relaxed);
        }
        self.frames.fetch_add(size as u64, Relaxed);
    }
    pub(crate) fn batch_time(&self, size: usize, ns: u64) {
        if let Some(c) = size
            .checked_sub(1)
            .and_then(|i| self.batch_ns_by_size.get(i))
        {
            c.fetch_add(ns, Relaxed);
        }
    }
    pub(crate) fn deadline_dropped(&self) {
        self.dropped_deadline.fetch_add(1, Relaxed);
    }
    pub(crate) fn cancelled_dropped(&self) {
        self.dropped_cancelled.fetch_add(1, Relaxed);
    }
    pub(crate) fn overloaded(&self) {
        self.rejected_overloaded.fetch_add(1, Relaxed);
    }
    pub(crate) fn unavailable(&self) {
        self.rejected_unavailable.fetch_add(1, Relaxed);
    }
    pub(crate) fn backend_error(&self) {
        self.backend_errors.fetch_add(1, Relaxed);
    }
}
