//! The recording of a run's pairs on a thread of its own, at the lowest CPU priority
//! (`SCHED_IDLE`), so that recording costs the run as little time as possible. The sink (which writes the
//! output log) hands a pair over and goes on; the recording thread, and the threads Rerun
//! starts from it (its batcher and file writer inherit the priority), work when the
//! pipeline leaves a core idle (its stages wait on each other), rather than taking time
//! from the stage on the critical path. At most [`QUEUE`] pairs wait (about 13 MB each at
//! 640×480); a recording that falls further behind holds the sink back, so memory stays
//! bounded, and at the end of the run it finishes what is queued.

use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

use super::{PairRecord, Recorder, VizError, VizOptions};

/// Pairs that may wait for the recording thread.
pub const QUEUE: usize = 8;

/// One pair for the recording: the result, frame t (when kept), the timings.
type Job = PairRecord;

/// A [`Recorder`] fed from another thread.
pub struct BackgroundRecorder {
    jobs: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<Result<Recorder, VizError>>>,
}

/// Lowers the calling thread's CPU priority to the least: the `SCHED_IDLE` policy, which
/// runs only on a core no other thread wants (a nice-19 thread still takes about 1.5 % of
/// a busy core and delays the stages it shares a core with); nice 19 where that is
/// refused. Threads it starts inherit it. Best effort: where both are refused the
/// recording only competes as before.
fn lowest_priority() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: sched_setscheduler and setpriority on the calling thread's own id (Linux's
    // policy and nice are per thread) change only its scheduling; a refusal is reported
    // by the return value, and the parameter outlives the call.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::pid_t;
        let param = libc::sched_param { sched_priority: 0 };
        if libc::sched_setscheduler(tid, libc::SCHED_IDLE, &param) != 0 {
            libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19);
        }
    }
}

impl BackgroundRecorder {
    /// Opens the recording that `args` ask for (none: `Ok(None)`) on its own thread and
    /// returns once it is open, or with the reason it could not be opened.
    pub fn start(args: &VizOptions, app_id: &'static str) -> Result<Option<Self>, VizError> {
        if !args.wants_recording() {
            return Ok(None);
        }
        let args = args.clone();
        let (opened_tx, opened) = sync_channel::<Result<(), VizError>>(1);
        let (jobs, queue) = sync_channel::<Job>(QUEUE);
        let thread = std::thread::Builder::new()
            .name("rigidflow-rrd".into())
            .spawn(move || {
                lowest_priority();
                let mut recorder = match Recorder::open(&args, app_id) {
                    Ok(Some(r)) => r,
                    Ok(None) => return Err(stopped()),
                    Err(e) => {
                        let _ = opened_tx.send(Err(e));
                        return Err(stopped());
                    }
                };
                let _ = opened_tx.send(Ok(()));
                // While the run reads and matches its first pair: the colour table the
                // flow pictures need, built here rather than on the first pair's time.
                super::images::FlowColorTable::shared();
                for pair in queue {
                    if let Err(e) = recorder.log_pair(&pair.view()) {
                        recorder.abandon();
                        return Err(e);
                    }
                }
                Ok(recorder)
            })
            .map_err(|e| VizError::Sink {
                sink: "the recording thread".into(),
                detail: e.to_string(),
            })?;
        let mut me = Self {
            jobs: Some(jobs),
            thread: Some(thread),
        };
        match opened.recv() {
            Ok(Ok(())) => Ok(Some(me)),
            Ok(Err(e)) => {
                me.jobs = None;
                let _ = me.join();
                Err(e)
            }
            Err(_) => {
                me.jobs = None;
                Err(me.join().err().unwrap_or_else(stopped))
            }
        }
    }

    /// Hands a pair to the recording; fails with the recording's own error once it has
    /// failed.
    pub fn log_pair(&mut self, pair: PairRecord) -> Result<(), VizError> {
        let sent = self
            .jobs
            .as_ref()
            .is_some_and(|jobs| jobs.send(pair).is_ok());
        if sent {
            return Ok(());
        }
        // The thread has stopped: its error says why.
        self.jobs = None;
        match self.join() {
            Err(e) => Err(e),
            Ok(rec) => {
                rec.abandon();
                Err(stopped())
            }
        }
    }

    fn join(&mut self) -> Result<Recorder, VizError> {
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(VizError::Sink {
                sink: "the recording thread".into(),
                detail: "it panicked".into(),
            }),
            None => Err(stopped()),
        }
    }

    /// Waits for the pairs handed over and finishes the recording.
    pub fn finish(mut self) -> Result<(), VizError> {
        self.jobs = None;
        self.join()?.finish()
    }

    /// Gives up on the recording (for `--rrd`, the partial file is removed).
    pub fn abandon(mut self) {
        self.jobs = None;
        if let Ok(rec) = self.join() {
            rec.abandon();
        }
    }
}

fn stopped() -> VizError {
    VizError::Sink {
        sink: "the recording thread".into(),
        detail: "it stopped before the run ended".into(),
    }
}
