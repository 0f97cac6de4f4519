//! The in-process transport (issue 7): crossbeam channels carrying the same header and
//! planes as the iceoryx2 transport, for tests and single-process runs. A sample is
//! encoded once into a shared buffer and every subscriber decodes its own copy, so the
//! wire format is exercised exactly as on shared memory.
//!
//! Offline: a bounded `send` per subscriber, blocking while that subscriber is full.
//! Live: when a subscriber is full the publisher evicts its oldest sample and counts it.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crossbeam_channel::{
    Receiver, RecvTimeoutError, SendTimeoutError, Sender, TryRecvError, TrySendError,
};

use super::{ChannelConfig, GapCounter, Mode, Publisher, Received, Subscriber, TransportError};
use crate::pipeline::wire::{self, SampleHeader, Wire, WireLimits};

/// Longest single wait inside `recv`, so a lost publisher is noticed promptly.
const LIVENESS_SLICE: Duration = Duration::from_millis(20);

/// One encoded message, shared by every subscriber's queue.
#[derive(Debug)]
struct Sample {
    header: SampleHeader,
    payload: Vec<u8>,
}

/// A subscriber's queue as the topic knows it.
#[derive(Debug)]
struct Slot {
    id: u64,
    tx: Sender<Arc<Sample>>,
    /// Live mode only: the publisher pops the oldest sample through it. Offline slots
    /// hold none, so a dropped subscriber disconnects its channel and a blocked publisher
    /// is released.
    evict: Option<Receiver<Arc<Sample>>>,
}

impl Clone for Slot {
    fn clone(&self) -> Self {
        Self {
            id: self.id,
            tx: self.tx.clone(),
            evict: self.evict.clone(),
        }
    }
}

#[derive(Debug)]
struct Topic {
    name: String,
    cfg: ChannelConfig,
    slots: Mutex<Vec<Slot>>,
    /// Bumped whenever `slots` changes, so publishers refresh their snapshot.
    version: AtomicU64,
    publishers_alive: AtomicUsize,
    next_id: AtomicU64,
}

impl Topic {
    fn slots(&self) -> MutexGuard<'_, Vec<Slot>> {
        // A poisoned lock only means a thread panicked while holding it; the Vec is
        // still consistent (every operation on it is a single push or retain).
        self.slots.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The in-process hub: topics by name. Clone it freely; clones share the topics.
#[derive(Clone, Debug, Default)]
pub struct LocalHub {
    topics: Arc<Mutex<HashMap<String, Arc<Topic>>>>,
    /// Set to abort every wait of this hub's ports ([`super::Transport::abort`]).
    abort: Arc<AtomicBool>,
}

impl LocalHub {
    /// A hub with no topics.
    pub fn new() -> Self {
        Self::default()
    }

    /// The flag that aborts every wait of this hub's ports ([`super::Transport::abort`]).
    pub fn abort_flag(&self) -> &AtomicBool {
        &self.abort
    }

    fn topic<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<Arc<Topic>, TransportError> {
        let key = format!("{topic}/{}", M::NAME);
        let mut topics = self.topics.lock().unwrap_or_else(|e| e.into_inner());
        let t = topics
            .entry(key.clone())
            .or_insert_with(|| {
                Arc::new(Topic {
                    name: key,
                    cfg: *cfg,
                    slots: Mutex::new(Vec::new()),
                    version: AtomicU64::new(0),
                    publishers_alive: AtomicUsize::new(0),
                    next_id: AtomicU64::new(0),
                })
            })
            .clone();
        if t.cfg.depth != cfg.depth || t.cfg.mode != cfg.mode {
            return Err(TransportError::Config {
                topic: t.name.clone(),
                reason: format!(
                    "opened with depth {} {:?}, but the topic exists with depth {} {:?}",
                    cfg.depth, cfg.mode, t.cfg.depth, t.cfg.mode
                ),
            });
        }
        Ok(t)
    }

    /// A publisher of `M` on `topic`.
    pub fn publisher<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<LocalPublisher<M>, TransportError> {
        cfg.check(topic)?;
        let topic = self.topic::<M>(topic, cfg)?;
        topic.publishers_alive.fetch_add(1, Ordering::SeqCst);
        Ok(LocalPublisher {
            topic,
            cfg: *cfg,
            snapshot: Vec::new(),
            snapshot_version: u64::MAX,
            publish_count: 0,
            dropped: 0,
            finished: false,
            abort: self.abort.clone(),
            _message: std::marker::PhantomData,
        })
    }

    /// A subscriber of `M` on `topic`, receiving everything published from now on.
    pub fn subscriber<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<LocalSubscriber<M>, TransportError> {
        cfg.check(topic)?;
        let topic = self.topic::<M>(topic, cfg)?;
        let (tx, rx) = crossbeam_channel::bounded(cfg.depth);
        let id = topic.next_id.fetch_add(1, Ordering::SeqCst);
        let evict = (cfg.mode == Mode::Live).then(|| rx.clone());
        topic.slots().push(Slot { id, tx, evict });
        topic.version.fetch_add(1, Ordering::SeqCst);
        let gaps = GapCounter::joining(topic.publishers_alive.load(Ordering::SeqCst) > 0);
        Ok(LocalSubscriber {
            topic,
            id,
            rx,
            limits: cfg.limits(),
            gaps,
            saw_publisher: false,
            ended: false,
            abort: self.abort.clone(),
            _message: std::marker::PhantomData,
        })
    }
}

/// Publisher of the local transport.
#[derive(Debug)]
pub struct LocalPublisher<M> {
    topic: Arc<Topic>,
    cfg: ChannelConfig,
    snapshot: Vec<Slot>,
    snapshot_version: u64,
    publish_count: u64,
    dropped: u64,
    finished: bool,
    abort: Arc<AtomicBool>,
    _message: std::marker::PhantomData<fn(M)>,
}

impl<M> LocalPublisher<M> {
    fn end_stream(&mut self, marker: SampleHeader) -> Result<(), TransportError> {
        if self.finished {
            return Err(TransportError::Finished {
                topic: self.topic.name.clone(),
            });
        }
        self.finished = true;
        self.deliver(marker, Vec::new())
    }

    fn aborted(&self) -> TransportError {
        TransportError::Aborted {
            topic: self.topic.name.clone(),
        }
    }

    fn deliver(
        &mut self,
        mut header: SampleHeader,
        payload: Vec<u8>,
    ) -> Result<(), TransportError> {
        if self.abort.load(Ordering::SeqCst) {
            return Err(self.aborted());
        }
        header.publish_count = self.publish_count;
        self.publish_count += 1;
        let sample = Arc::new(Sample { header, payload });
        let version = self.topic.version.load(Ordering::SeqCst);
        if version != self.snapshot_version {
            // Copied out so that no lock is held while a send blocks.
            self.snapshot = self.topic.slots().clone();
            self.snapshot_version = version;
        }
        for slot in &self.snapshot {
            match (&slot.evict, self.cfg.mode) {
                (Some(evict), Mode::Live) => {
                    let mut pending = sample.clone();
                    loop {
                        match slot.tx.try_send(pending) {
                            Ok(()) | Err(TrySendError::Disconnected(_)) => break,
                            Err(TrySendError::Full(back)) => {
                                pending = back;
                                if evict.try_recv().is_ok() {
                                    self.dropped += 1;
                                }
                            }
                        }
                    }
                }
                // Offline: block while full (looking at the abort flag); a subscriber
                // that went away is skipped.
                _ => {
                    let mut pending = sample.clone();
                    loop {
                        match slot.tx.send_timeout(pending, LIVENESS_SLICE) {
                            Ok(()) | Err(SendTimeoutError::Disconnected(_)) => break,
                            Err(SendTimeoutError::Timeout(back)) => {
                                if self.abort.load(Ordering::SeqCst) {
                                    return Err(self.aborted());
                                }
                                pending = back;
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

impl<M: Wire> Publisher<M> for LocalPublisher<M> {
    fn send(&mut self, msg: &M) -> Result<(), TransportError> {
        if self.finished {
            return Err(TransportError::Finished {
                topic: self.topic.name.clone(),
            });
        }
        let len = msg.payload_len();
        if len > self.cfg.max_payload_bytes {
            return Err(TransportError::TooLarge {
                topic: self.topic.name.clone(),
                len,
                max: self.cfg.max_payload_bytes,
            });
        }
        let (header, payload) =
            wire::encode_to_vec(msg).map_err(|source| TransportError::Wire {
                topic: self.topic.name.clone(),
                source,
            })?;
        self.deliver(header, payload)
    }

    fn finish(&mut self) -> Result<(), TransportError> {
        self.end_stream(SampleHeader::end_of_stream(M::KIND))
    }

    fn close_after_failure(&mut self) -> Result<(), TransportError> {
        self.end_stream(SampleHeader::end_after_failure(M::KIND))
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }

    fn subscriber_count(&self) -> Result<usize, TransportError> {
        Ok(self.topic.slots().len())
    }

    fn topic(&self) -> &str {
        &self.topic.name
    }
}

impl<M> Drop for LocalPublisher<M> {
    fn drop(&mut self) {
        self.topic.publishers_alive.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Subscriber of the local transport.
#[derive(Debug)]
pub struct LocalSubscriber<M> {
    topic: Arc<Topic>,
    id: u64,
    rx: Receiver<Arc<Sample>>,
    limits: WireLimits,
    gaps: GapCounter,
    saw_publisher: bool,
    ended: bool,
    abort: Arc<AtomicBool>,
    _message: std::marker::PhantomData<fn() -> M>,
}

impl<M: Wire> LocalSubscriber<M> {
    fn take(&mut self, sample: Arc<Sample>) -> Result<Received<M>, TransportError> {
        self.saw_publisher = true;
        // One publisher identity per local topic is enough for gap counting: a restarted
        // publisher starts again at 0, which is never counted as a gap.
        self.gaps.observe(0, sample.header.publish_count);
        if sample.header.is_end_of_stream() {
            self.ended = true;
            if sample.header.is_end_after_failure() {
                return Err(TransportError::PublisherFailed {
                    topic: self.topic.name.clone(),
                });
            }
            return Ok(Received::End);
        }
        M::decode(&sample.header, &sample.payload, &self.limits)
            .map(Received::Item)
            .map_err(|source| TransportError::Wire {
                topic: self.topic.name.clone(),
                source,
            })
    }
}

impl<M: Wire> Subscriber<M> for LocalSubscriber<M> {
    fn recv(&mut self, timeout: Duration) -> Result<Received<M>, TransportError> {
        if self.ended {
            return Ok(Received::End);
        }
        let deadline = Instant::now() + timeout;
        loop {
            if self.abort.load(Ordering::SeqCst) {
                return Err(TransportError::Aborted {
                    topic: self.topic.name.clone(),
                });
            }
            let slice = deadline
                .saturating_duration_since(Instant::now())
                .min(LIVENESS_SLICE);
            match self.rx.recv_timeout(slice) {
                Ok(sample) => return self.take(sample),
                Err(RecvTimeoutError::Disconnected) => {
                    // The topic holds our sender while we exist; unreachable in practice.
                    return Err(TransportError::PublisherLost {
                        topic: self.topic.name.clone(),
                    });
                }
                Err(RecvTimeoutError::Timeout) => {
                    if self.topic.publishers_alive.load(Ordering::SeqCst) > 0 {
                        self.saw_publisher = true;
                    } else if self.saw_publisher {
                        // The publisher's last sends completed before it went away.
                        return match self.rx.try_recv() {
                            Ok(sample) => self.take(sample),
                            Err(TryRecvError::Empty | TryRecvError::Disconnected) => {
                                Err(TransportError::PublisherLost {
                                    topic: self.topic.name.clone(),
                                })
                            }
                        };
                    }
                    if Instant::now() >= deadline {
                        return Ok(Received::Timeout);
                    }
                }
            }
        }
    }

    fn dropped(&self) -> u64 {
        self.gaps.dropped
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        // A publisher present now is this subscriber's: its loss is reported however
        // early it happens.
        self.saw_publisher |= self.topic.publishers_alive.load(Ordering::SeqCst) > 0;
        Ok(())
    }

    fn publisher_count(&self) -> usize {
        self.topic.publishers_alive.load(Ordering::SeqCst)
    }
}

impl<M> Drop for LocalSubscriber<M> {
    fn drop(&mut self) {
        self.topic.slots().retain(|s| s.id != self.id);
        self.topic.version.fetch_add(1, Ordering::SeqCst);
    }
}
