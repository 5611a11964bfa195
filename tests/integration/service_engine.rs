//! The batching engine against a fake backend, under a paused tokio clock.
//!
//! The fake records every batch it runs and can be held closed by a gate, so
//! queues fill deterministically while it is "busy". With the clock paused,
//! tokio jumps virtual time to the next timer whenever the runtime is idle (for
//! example while the engine thread runs), so max-wait and deadline timings below
//! are exact virtual times, not wall-clock measurements.

use std::sync::{mpsc, Arc, Mutex};

use graspd::service::{
    BatchBackend, EngineConfig, EngineError, EngineHandle, EngineState, SubmitOptions,
};
use tokio::sync::mpsc as tmpsc;
use tokio::task::JoinHandle;
use tokio::time::{Duration, Instant};

#[derive(Clone, Copy, Debug)]
struct Req {
    id: u32,
    key: u64,
}

/// Ids 900.. make the fake panic (the whole batch fails).
const PANIC_ID: u32 = 900;

struct Fake {
    batches: Arc<Mutex<Vec<Vec<u32>>>>,
    warmed: Arc<Mutex<Vec<usize>>>,
    started: tmpsc::UnboundedSender<Vec<u32>>,
    /// Each batch waits for a token (or for the sender to be dropped).
    gate: Option<mpsc::Receiver<()>>,
    warm_gate: Option<mpsc::Receiver<()>>,
    fail_warm_up_at: Option<usize>,
}

impl BatchBackend for Fake {
    type Input = Req;
    type Output = u32;

    fn batch_key(input: &Req) -> u64 {
        input.key
    }

    fn run_batch(&mut self, inputs: Vec<Req>) -> Vec<Result<u32, EngineError>> {
        let ids: Vec<u32> = inputs.iter().map(|r| r.id).collect();
        self.batches.lock().unwrap().push(ids.clone());
        let _ = self.started.send(ids.clone());
        if let Some(g) = &self.gate {
            let _ = g.recv();
        }
        assert!(ids.iter().all(|&i| i < PANIC_ID), "poisoned input");
        ids.iter().map(|&i| Ok(i * 10)).collect()
    }

    fn warm_up(&mut self, batch_size: usize) -> Result<(), EngineError> {
        if let Some(g) = self.warm_gate.take() {
            let _ = g.recv();
        }
        if self.fail_warm_up_at == Some(batch_size) {
            return Err(EngineError::Backend("out of memory".into()));
        }
        self.warmed.lock().unwrap().push(batch_size);
        Ok(())
    }
}

struct Rig {
    engine: EngineHandle<Fake>,
    batches: Arc<Mutex<Vec<Vec<u32>>>>,
    warmed: Arc<Mutex<Vec<usize>>>,
    started: tmpsc::UnboundedReceiver<Vec<u32>>,
    gate: Option<mpsc::Sender<()>>,
    warm_gate: Option<mpsc::Sender<()>>,
}

#[derive(Default)]
struct RigOptions {
    gated: bool,
    warm_gated: bool,
    fail_warm_up_at: Option<usize>,
}

fn config(max_batch_size: usize) -> EngineConfig {
    EngineConfig {
        max_batch_size,
        max_wait: Duration::from_millis(2),
        queue_capacity: 100,
        max_in_flight: 200,
        ..EngineConfig::default()
    }
}

fn rig(config: EngineConfig, o: RigOptions) -> Rig {
    let (gate_tx, gate_rx) = mpsc::channel();
    let (warm_tx, warm_rx) = mpsc::channel();
    let (started_tx, started) = tmpsc::unbounded_channel();
    let batches = Arc::new(Mutex::new(Vec::new()));
    let warmed = Arc::new(Mutex::new(Vec::new()));
    let fake = Fake {
        batches: Arc::clone(&batches),
        warmed: Arc::clone(&warmed),
        started: started_tx,
        gate: o.gated.then_some(gate_rx),
        warm_gate: o.warm_gated.then_some(warm_rx),
        fail_warm_up_at: o.fail_warm_up_at,
    };
    let engine = EngineHandle::start(fake, config).expect("engine starts");
    Rig {
        engine,
        batches,
        warmed,
        started,
        gate: o.gated.then_some(gate_tx),
        warm_gate: o.warm_gated.then_some(warm_tx),
    }
}

impl Rig {
    async fn ready(config: EngineConfig, gated: bool) -> Rig {
        let rig = rig(
            config,
            RigOptions {
                gated,
                ..Default::default()
            },
        );
        rig.engine.wait_ready().await.expect("warm-up succeeds");
        rig
    }

    fn spawn(&self, id: u32, key: u64, client: &str) -> JoinHandle<Result<u32, EngineError>> {
        let engine = self.engine.clone();
        let opts = SubmitOptions {
            client_id: client.to_string(),
            deadline: None,
        };
        tokio::spawn(async move { engine.submit(Req { id, key }, opts).await.map(|d| d.output) })
    }

    /// Submits a request that the gated backend will hold, and waits until it runs.
    async fn occupy(&mut self) -> JoinHandle<Result<u32, EngineError>> {
        let h = self.spawn(0, 0, "warm");
        assert_eq!(self.started.recv().await.unwrap(), [0]);
        h
    }

    fn open_gate(&mut self) {
        self.gate = None;
    }

    fn batches(&self) -> Vec<Vec<u32>> {
        self.batches.lock().unwrap().clone()
    }

    async fn wait_queued(&self, n: u64) {
        for _ in 0..100_000 {
            if self.engine.stats().queue_depth() == n {
                return;
            }
            tokio::task::yield_now().await;
        }
        panic!(
            "queue never reached {n}: {:?}",
            self.engine.stats().snapshot()
        );
    }
}

async fn join_all(hs: Vec<JoinHandle<Result<u32, EngineError>>>) -> Vec<Result<u32, EngineError>> {
    let mut out = Vec::new();
    for h in hs {
        out.push(h.await.expect("submit task completes"));
    }
    out
}

#[tokio::test(start_paused = true)]
async fn full_batches_form_under_concurrency_and_results_map_back() {
    let mut rig = Rig::ready(config(4), true).await;
    let first = rig.occupy().await;
    let engine = rig.engine.clone();
    let hs: Vec<_> = (1..=8)
        .map(|id| {
            let e = engine.clone();
            tokio::spawn(
                async move { e.submit(Req { id, key: 0 }, SubmitOptions::default()).await },
            )
        })
        .collect();
    rig.wait_queued(8).await;
    rig.open_gate();
    assert_eq!(first.await.unwrap(), Ok(0));
    for (id, h) in (1..=8).zip(hs) {
        let done = h.await.unwrap().expect("served");
        assert_eq!(done.output, id * 10);
        assert_eq!(done.batch_size, 4);
    }
    assert_eq!(
        rig.batches(),
        vec![vec![0], vec![1, 2, 3, 4], vec![5, 6, 7, 8]]
    );
    let s = rig.engine.stats().snapshot();
    assert_eq!(s.batches_by_size, [1, 0, 0, 2]);
    assert_eq!((s.frames, s.queue_depth, s.in_flight), (9, 0, 0));
}

#[tokio::test(start_paused = true)]
async fn lone_request_runs_after_max_wait_and_not_before() {
    let mut cfg = config(8);
    cfg.max_wait = Duration::from_millis(5);
    let rig = Rig::ready(cfg, false).await;
    let t0 = Instant::now();
    let h = tokio::spawn({
        let e = rig.engine.clone();
        async move {
            e.submit(Req { id: 1, key: 0 }, SubmitOptions::default())
                .await
        }
    });
    tokio::time::sleep(Duration::from_millis(4)).await;
    let s = rig.engine.stats().snapshot();
    assert_eq!(
        (s.batches(), s.queue_depth),
        (0, 1),
        "dispatched before max_wait"
    );
    let done = h.await.unwrap().expect("served");
    assert_eq!(done.batch_size, 1);
    // Timer granularity is 1 ms; virtual time, so exact up to that rounding.
    assert!(
        done.queue_time >= Duration::from_millis(5),
        "{:?}",
        done.queue_time
    );
    assert!(
        done.queue_time < Duration::from_millis(7),
        "{:?}",
        done.queue_time
    );
    assert!(t0.elapsed() >= Duration::from_millis(5));
    assert_eq!(rig.batches(), vec![vec![1]]);
}

#[tokio::test(start_paused = true)]
async fn only_same_key_inputs_share_a_batch() {
    let mut rig = Rig::ready(config(8), true).await;
    let first = rig.occupy().await;
    let hs: Vec<_> = (1..=12)
        .map(|id| rig.spawn(id, 1 + u64::from(id % 2), "c"))
        .collect();
    rig.wait_queued(12).await;
    rig.open_gate();
    first.await.unwrap().unwrap();
    assert!(join_all(hs).await.iter().all(Result::is_ok));
    let batches = rig.batches();
    assert_eq!(batches.len(), 3, "{batches:?}");
    for b in &batches[1..] {
        assert_eq!(b.len(), 6, "{batches:?}");
        assert!(b.iter().all(|id| id % 2 == b[0] % 2), "mixed keys in {b:?}");
    }
}

#[tokio::test(start_paused = true)]
async fn full_queue_is_refused_at_once_and_everyone_is_answered() {
    let mut cfg = config(2);
    cfg.queue_capacity = 4;
    let mut rig = Rig::ready(cfg, true).await;
    let first = rig.occupy().await;
    let t = Instant::now();
    let hs: Vec<_> = (1..=20).map(|id| rig.spawn(id, 0, "flood")).collect();
    // Refusals arrive while the backend is still blocked and no time has passed.
    for _ in 0..100_000 {
        if rig.engine.stats().snapshot().rejected_overloaded == 16 {
            break;
        }
        tokio::task::yield_now().await;
    }
    assert_eq!(rig.engine.stats().snapshot().rejected_overloaded, 16);
    assert_eq!(Instant::now(), t);
    rig.open_gate();
    first.await.unwrap().unwrap();
    let results = join_all(hs).await;
    let ok = results.iter().filter(|r| r.is_ok()).count();
    let overloaded = results
        .iter()
        .filter(|r| matches!(r, Err(EngineError::Overloaded(m)) if m.contains("queue full")))
        .count();
    assert_eq!((ok, overloaded), (4, 16), "{results:?}");
    assert_eq!(rig.engine.stats().in_flight(), 0);
}

#[tokio::test(start_paused = true)]
async fn in_flight_limit_is_refused_at_once() {
    let mut cfg = config(2);
    cfg.max_in_flight = 3;
    let mut rig = Rig::ready(cfg, true).await;
    let first = rig.occupy().await;
    let hs: Vec<_> = (1..=2).map(|id| rig.spawn(id, 0, "c")).collect();
    rig.wait_queued(2).await;
    let refused = rig
        .engine
        .submit(Req { id: 3, key: 0 }, SubmitOptions::default())
        .await;
    assert!(
        matches!(&refused, Err(EngineError::Overloaded(m)) if m.contains("in flight")),
        "{refused:?}"
    );
    rig.open_gate();
    first.await.unwrap().unwrap();
    assert_eq!(join_all(hs).await, [Ok(10), Ok(20)]);
}

#[tokio::test(start_paused = true)]
async fn expired_deadline_is_answered_without_running() {
    let mut rig = Rig::ready(config(4), true).await;
    let past = SubmitOptions {
        deadline: Some(Instant::now()),
        ..Default::default()
    };
    let r = rig.engine.submit(Req { id: 7, key: 0 }, past).await;
    assert_eq!(r.unwrap_err(), EngineError::DeadlineExceeded);

    let first = rig.occupy().await;
    let t = Instant::now();
    let soon = SubmitOptions {
        deadline: Some(t + Duration::from_millis(5)),
        ..Default::default()
    };
    let r = rig.engine.submit(Req { id: 8, key: 0 }, soon).await;
    assert_eq!(r.unwrap_err(), EngineError::DeadlineExceeded);
    assert!(t.elapsed() >= Duration::from_millis(5));
    rig.open_gate();
    first.await.unwrap().unwrap();
    assert_eq!(rig.spawn(9, 0, "c").await.unwrap(), Ok(90));
    assert_eq!(rig.batches(), vec![vec![0], vec![9]]);
    let s = rig.engine.stats().snapshot();
    assert_eq!(
        (s.dropped_deadline, s.dropped_cancelled, s.in_flight),
        (2, 0, 0)
    );
}

#[tokio::test(start_paused = true)]
async fn departed_caller_is_skipped() {
    let mut rig = Rig::ready(config(4), true).await;
    let first = rig.occupy().await;
    let gone = rig.spawn(1, 0, "c");
    rig.wait_queued(1).await;
    gone.abort();
    assert!(gone.await.unwrap_err().is_cancelled());
    rig.open_gate();
    first.await.unwrap().unwrap();
    assert_eq!(rig.spawn(2, 0, "c").await.unwrap(), Ok(20));
    assert_eq!(rig.batches(), vec![vec![0], vec![2]]);
    let s = rig.engine.stats().snapshot();
    assert_eq!((s.dropped_cancelled, s.in_flight, s.queue_depth), (1, 0, 0));
}

#[tokio::test(start_paused = true)]
async fn flooding_client_does_not_starve_another() {
    let mut rig = Rig::ready(config(8), true).await;
    let first = rig.occupy().await;
    let a: Vec<_> = (100..150).map(|id| rig.spawn(id, 0, "a")).collect();
    rig.wait_queued(50).await;
    let b: Vec<_> = (200..205).map(|id| rig.spawn(id, 0, "b")).collect();
    rig.wait_queued(55).await;
    rig.open_gate();
    first.await.unwrap().unwrap();
    assert!(join_all(a).await.iter().all(Result::is_ok));
    assert!(join_all(b).await.iter().all(Result::is_ok));
    let batches = rig.batches();
    // After the occupying batch, 55 entries make 7 batches; a FIFO queue would
    // serve B in the 7th.
    assert_eq!(batches.len(), 8);
    let last_b = batches
        .iter()
        .rposition(|b| b.iter().any(|&id| id >= 200))
        .unwrap();
    assert!(
        last_b <= 2,
        "B's last frame ran in batch {last_b}: {batches:?}"
    );
}

#[tokio::test(start_paused = true)]
async fn drain_finishes_queued_work_then_refuses() {
    let mut rig = Rig::ready(config(4), true).await;
    let first = rig.occupy().await;
    let hs: Vec<_> = (1..=10).map(|id| rig.spawn(id, 0, "c")).collect();
    rig.wait_queued(10).await;
    let drain = tokio::spawn({
        let e = rig.engine.clone();
        async move { e.shutdown(Duration::from_secs(10)).await }
    });
    while rig.engine.state() == EngineState::Ready {
        tokio::task::yield_now().await;
    }
    assert!(!rig.engine.ready());
    let late = rig
        .engine
        .submit(Req { id: 99, key: 0 }, SubmitOptions::default())
        .await;
    assert!(matches!(late, Err(EngineError::Unavailable(_))), "{late:?}");
    rig.open_gate();
    // Stay busy while the engine thread works: an idle runtime would let the
    // paused clock jump straight to the drain timeout.
    while !drain.is_finished() {
        tokio::task::yield_now().await;
    }
    let report = drain.await.unwrap();
    assert!(!report.timed_out);
    first.await.unwrap().unwrap();
    let results = join_all(hs).await;
    assert_eq!(results, (1..=10).map(|i| Ok(i * 10)).collect::<Vec<_>>());
    assert_eq!(rig.engine.state(), EngineState::Stopped);
    let after = rig
        .engine
        .submit(Req { id: 98, key: 0 }, SubmitOptions::default())
        .await;
    assert!(
        matches!(after, Err(EngineError::Unavailable(_))),
        "{after:?}"
    );
    assert_eq!(rig.engine.stats().snapshot().rejected_unavailable, 2);
}

#[tokio::test(start_paused = true)]
async fn drain_timeout_answers_what_is_left() {
    let mut rig = Rig::ready(config(4), true).await;
    let first = rig.occupy().await;
    let hs: Vec<_> = (1..=3).map(|id| rig.spawn(id, 0, "c")).collect();
    rig.wait_queued(3).await;
    let report = rig.engine.shutdown(Duration::from_millis(50)).await;
    assert!(report.timed_out);
    assert_eq!(report.abandoned, 3);
    for r in join_all(hs).await {
        assert!(
            matches!(&r, Err(EngineError::Unavailable(m)) if m.contains("drain")),
            "{r:?}"
        );
    }
    rig.open_gate();
    assert_eq!(first.await.unwrap(), Ok(0));
}

#[tokio::test(start_paused = true)]
async fn warm_up_covers_every_batch_size_before_ready() {
    let mut rig = rig(
        config(4),
        RigOptions {
            warm_gated: true,
            ..Default::default()
        },
    );
    assert_eq!(rig.engine.state(), EngineState::Starting);
    let early = rig
        .engine
        .submit(Req { id: 1, key: 0 }, SubmitOptions::default())
        .await;
    assert!(matches!(&early, Err(EngineError::Unavailable(m)) if m.contains("warming")));
    rig.warm_gate = None;
    rig.engine.wait_ready().await.unwrap();
    assert_eq!(*rig.warmed.lock().unwrap(), [1, 2, 3, 4]);
    assert!(rig.engine.ready());
    assert_eq!(rig.spawn(2, 0, "c").await.unwrap(), Ok(20));
    assert!(rig.batches().iter().all(|b| !b.is_empty()));
}

#[tokio::test(start_paused = true)]
async fn failed_warm_up_leaves_engine_unavailable() {
    let rig = rig(
        config(4),
        RigOptions {
            fail_warm_up_at: Some(3),
            ..Default::default()
        },
    );
    let err = rig.engine.wait_ready().await.unwrap_err();
    assert!(err.to_string().contains("batch size 3"), "{err}");
    assert!(matches!(rig.engine.state(), EngineState::Failed(_)));
    let r = rig
        .engine
        .submit(Req { id: 1, key: 0 }, SubmitOptions::default())
        .await;
    assert!(matches!(r, Err(EngineError::Unavailable(_))));
    assert!(rig.batches().is_empty());
}

#[tokio::test(start_paused = true)]
async fn backend_panic_fails_its_batch_only() {
    let mut rig = Rig::ready(config(2), true).await;
    let first = rig.occupy().await;
    let hs = vec![rig.spawn(PANIC_ID, 0, "c"), rig.spawn(5, 0, "c")];
    rig.wait_queued(2).await;
    rig.open_gate();
    first.await.unwrap().unwrap();
    for r in join_all(hs).await {
        assert!(
            matches!(&r, Err(EngineError::Backend(m)) if m.contains("poisoned")),
            "{r:?}"
        );
    }
    assert_eq!(rig.spawn(6, 0, "c").await.unwrap(), Ok(60));
    let s = rig.engine.stats().snapshot();
    assert_eq!((s.backend_errors, s.in_flight), (2, 0));
}

/// Nice value of each of this process's threads named `name` (Linux /proc).
#[cfg(target_os = "linux")]
fn thread_nices(name: &str) -> Vec<i64> {
    let mut out = Vec::new();
    for t in std::fs::read_dir("/proc/self/task").unwrap() {
        let dir = t.unwrap().path();
        let comm = std::fs::read_to_string(dir.join("comm")).unwrap_or_default();
        if comm.trim() != name {
            continue;
        }
        let stat = std::fs::read_to_string(dir.join("stat")).unwrap();
        // Fields after the parenthesised command: state is field 3, nice field 19.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        out.push(rest.split(' ').nth(16).unwrap().parse().unwrap());
    }
    out
}

#[cfg(target_os = "linux")]
#[tokio::test]
async fn compute_nice_lowers_the_engine_thread_and_the_compute_pool() {
    // Other tests' engines (nice 0) may be alive in this process too, and
    // threads the engine starts inherit its name: count the threads at 7,
    // which only this test's engine (and what it starts) can be.
    let at_7 = || {
        thread_nices("graspd-engine")
            .iter()
            .filter(|&&n| n == 7)
            .count()
    };
    let before = at_7();
    let mut c = config(2);
    c.compute_nice = 7;
    let rig = Rig::ready(c, false).await;
    assert!(at_7() > before, "{:?}", thread_nices("graspd-engine"));
    // rayon's pool threads carry the network's kernels.
    let pool = rayon::current_num_threads();
    let niced: Vec<i64> = rayon::broadcast(|_| {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        rest.split(' ').nth(16).unwrap().parse::<i64>().unwrap()
    });
    assert_eq!(niced, vec![7; pool]);
    drop(rig);
}
