//! The run's watchdog (issue 24): every part of the graph that does work (the source, the
//! stages, the sink) keeps a [`WorkClock`]: started when it takes up a pair (or a frame),
//! stopped when it hands the result on. A watcher thread looks at the clocks and the
//! run's flags a few times a second and makes sure that no run outlives a fault:
//!
//! - a part busy on one item for longer than the stall timeout is reported (which part,
//!   which pair) and the run is aborted ([`Transport::abort`]);
//! - after a signal, the run gets [`Deadlines::stop_grace`] to finish the pairs in flight,
//!   then it is aborted;
//! - after a failure, the run gets the same grace to drain what was finished, then it is
//!   aborted (a wait the failure did not end, whatever it was);
//! - a run that still has not ended [`Deadlines::exit_grace`] after its abort (a thread
//!   stuck where no flag is looked at) is ended by exiting the process, leaving its
//!   output as the incomplete `.partial` file.
//!
//! Waiting for input is not work: a stage blocked on `recv` or on a full output is idle
//! on its clock, so only the part that actually holds things up is named.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::transport::Transport;

/// How often the watcher looks.
const WATCH_PERIOD: Duration = Duration::from_millis(25);

/// The default `--stall-timeout-s`: far above a pair's work on two cores at 640×480
/// (about 1-3 s for the slowest stage), far below "nobody noticed for an hour".
pub const DEFAULT_STALL_TIMEOUT: Duration = Duration::from_secs(60);

/// How long each kind of ending may take.
#[derive(Clone, Copy, Debug)]
pub struct Deadlines {
    /// A part busy on one item longer than this is stalled (`--stall-timeout-s`).
    pub stall_timeout: Duration,
    /// After a signal or a failure, time to finish or drain before the abort.
    pub stop_grace: Duration,
    /// After the abort, time to end before the process exits on its own.
    pub exit_grace: Duration,
}

impl Deadlines {
    /// The deadlines with `stall_timeout`: a signal ends the run within
    /// `stop_grace + exit_grace` = 2 s whatever state it is in.
    pub fn with_stall_timeout(stall_timeout: Duration) -> Self {
        Self {
            stall_timeout,
            stop_grace: Duration::from_millis(1200),
            exit_grace: Duration::from_millis(700),
        }
    }
}

impl Default for Deadlines {
    fn default() -> Self {
        Self::with_stall_timeout(DEFAULT_STALL_TIMEOUT)
    }
}

/// The work clock of one part of the graph.
#[derive(Debug)]
pub struct WorkClock {
    name: &'static str,
    /// Milliseconds since the monitor's start at which the current item was taken up,
    /// plus one (0: idle).
    busy_since_ms: AtomicU64,
    /// Frame number of the item (frame t of a pair).
    seq: AtomicU64,
    /// Its stamp.
    stamp_ns: AtomicU64,
}

/// A part that stalled: what and where.
#[derive(Clone, Debug, PartialEq)]
pub struct Stall {
    /// The part ("flow stage", "log reader", "output writer", ...).
    pub part: &'static str,
    /// Frame number of the item it was busy with.
    pub seq: u64,
    /// Stamp of that item.
    pub stamp_ns: u64,
    /// How long it had been busy, seconds.
    pub busy_s: f64,
}

impl std::fmt::Display for Stall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the {} made no progress for {:.2} s on the pair of frame {} (stamp {}); raise --stall-timeout-s if a pair can take that long",
            self.part, self.busy_s, self.seq, self.stamp_ns
        )
    }
}

/// The clocks and flags of one run, shared by its threads.
#[derive(Debug)]
pub struct RunMonitor {
    started: Instant,
    clocks: Vec<Arc<WorkClock>>,
    stall: Mutex<Option<Stall>>,
}

impl RunMonitor {
    /// A monitor with one clock per name.
    pub fn new(parts: &[&'static str]) -> Arc<Self> {
        Arc::new(Self {
            started: Instant::now(),
            clocks: parts
                .iter()
                .map(|&name| {
                    Arc::new(WorkClock {
                        name,
                        busy_since_ms: AtomicU64::new(0),
                        seq: AtomicU64::new(0),
                        stamp_ns: AtomicU64::new(0),
                    })
                })
                .collect(),
            stall: Mutex::new(None),
        })
    }

    /// The clock of `part` (a name given to [`RunMonitor::new`]).
    pub fn clock(self: &Arc<Self>, part: &str) -> Option<Timer> {
        let clock = self.clocks.iter().find(|c| c.name == part)?.clone();
        Some(Timer {
            monitor: self.clone(),
            clock,
        })
    }

    fn now_ms(&self) -> u64 {
        self.started.elapsed().as_millis() as u64
    }

    /// The stall the watcher found, if any.
    pub fn stall(&self) -> Option<Stall> {
        self.stall.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// The first part busy on one item for longer than `timeout`.
    fn find_stall(&self, timeout: Duration) -> Option<Stall> {
        let now = self.now_ms();
        self.clocks.iter().find_map(|c| {
            let since = c.busy_since_ms.load(Ordering::SeqCst);
            let busy_ms = now.saturating_sub(since.checked_sub(1)?);
            (since > 0 && busy_ms as u128 > timeout.as_millis()).then(|| Stall {
                part: c.name,
                seq: c.seq.load(Ordering::SeqCst),
                stamp_ns: c.stamp_ns.load(Ordering::SeqCst),
                busy_s: busy_ms as f64 / 1e3,
            })
        })
    }
}

/// A handle on one part's [`WorkClock`].
#[derive(Clone, Debug)]
pub struct Timer {
    monitor: Arc<RunMonitor>,
    clock: Arc<WorkClock>,
}

impl Timer {
    /// The part took up the item of frame `seq` stamped `stamp_ns`.
    pub fn begin(&self, seq: u64, stamp_ns: u64) {
        self.clock.seq.store(seq, Ordering::SeqCst);
        self.clock.stamp_ns.store(stamp_ns, Ordering::SeqCst);
        self.clock
            .busy_since_ms
            .store(self.monitor.now_ms() + 1, Ordering::SeqCst);
    }

    /// The part handed its result on (or gave up the item).
    pub fn end(&self) {
        self.clock.busy_since_ms.store(0, Ordering::SeqCst);
    }
}

/// The flags the watcher reads: set by the signal handler, by the first failure, and by
/// the runner once the run has ended.
pub struct RunFlags<'a> {
    /// SIGINT/SIGTERM.
    pub stop: &'a AtomicBool,
    /// A part failed.
    pub failed: &'a AtomicBool,
    /// The run ended (the watcher goes).
    pub done: &'a AtomicBool,
}

/// Watches a run until `flags.done`; see the module comment for what it does. Returns
/// when the run has ended; exits the process if the run does not end after its abort.
pub fn watch(monitor: &RunMonitor, transport: &Transport, deadlines: &Deadlines, flags: &RunFlags) {
    let mut ending_since: Option<Instant> = None;
    let mut aborted_at: Option<Instant> = None;
    while !flags.done.load(Ordering::SeqCst) {
        std::thread::sleep(WATCH_PERIOD);
        if aborted_at.is_none() {
            if let Some(stall) = monitor.find_stall(deadlines.stall_timeout) {
                *monitor.stall.lock().unwrap_or_else(|e| e.into_inner()) = Some(stall);
                transport.abort();
                aborted_at = Some(Instant::now());
                continue;
            }
            if flags.stop.load(Ordering::SeqCst) || flags.failed.load(Ordering::SeqCst) {
                let since = *ending_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= deadlines.stop_grace {
                    transport.abort();
                    aborted_at = Some(Instant::now());
                }
            }
        } else if aborted_at.is_some_and(|t| t.elapsed() >= deadlines.exit_grace) {
            eprintln!(
                "rigidflow: error: the run did not end within {:.1} s of its abort (a thread is stuck); exiting without closing the output, whose .partial file is incomplete",
                deadlines.exit_grace.as_secs_f64()
            );
            std::process::exit(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_clock_is_a_stall_only_past_the_timeout_and_idle_never() {
        // The clock of the part that holds the item names it and its pair; a part that
        // is idle (waiting for input or for room downstream) is never stalled.
        let m = RunMonitor::new(&["flow", "pose"]);
        let flow = m.clock("flow").unwrap();
        assert!(m.clock("nope").is_none());
        flow.begin(7, 1234);
        assert_eq!(m.find_stall(Duration::from_secs(5)), None);
        std::thread::sleep(Duration::from_millis(30));
        let stall = m.find_stall(Duration::from_millis(10)).expect("stalled");
        assert_eq!((stall.part, stall.seq, stall.stamp_ns), ("flow", 7, 1234));
        assert!(stall.busy_s >= 0.02, "{stall:?}");
        flow.end();
        assert_eq!(m.find_stall(Duration::from_millis(10)), None);
    }

    #[test]
    fn a_stop_aborts_the_transport_after_the_grace() {
        // A signal gives the run stop_grace to finish, then every wait is aborted.
        let m = RunMonitor::new(&["flow"]);
        let t = Transport::local();
        let (stop, failed, done) = (
            AtomicBool::new(true),
            AtomicBool::new(false),
            AtomicBool::new(false),
        );
        let deadlines = Deadlines {
            stall_timeout: Duration::from_secs(60),
            stop_grace: Duration::from_millis(100),
            exit_grace: Duration::from_secs(60),
        };
        let started = Instant::now();
        std::thread::scope(|s| {
            s.spawn(|| {
                watch(
                    &m,
                    &t,
                    &deadlines,
                    &RunFlags {
                        stop: &stop,
                        failed: &failed,
                        done: &done,
                    },
                )
            });
            while !t.is_aborted() {
                assert!(started.elapsed() < Duration::from_secs(5), "never aborted");
                std::thread::sleep(Duration::from_millis(5));
            }
            done.store(true, Ordering::SeqCst);
        });
        assert!(started.elapsed() >= Duration::from_millis(100));
        assert_eq!(m.stall(), None);
    }
}
