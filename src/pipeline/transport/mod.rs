//! The transport between pipeline stages (ARCHITECTURE.md "Transports", issue 7): typed
//! publish-subscribe channels of [`Wire`] messages, either on iceoryx2 shared memory
//! ([`shm`], the default: zero-copy between threads and processes) or in process
//! ([`local`], crossbeam channels: tests and single-process use). Both carry the same
//! header and planes, so a stage's output is bit-identical whichever transport it took.
//!
//! Semantics shared by both:
//! - A topic has one publisher (a restarted stage may briefly make two) and any number
//!   of subscribers; every subscriber gets every message, in order.
//! - A subscriber receives what is published *after* it was created and connected
//!   ([`Subscriber::connect`]): the runner creates and connects every subscriber before
//!   it starts any publisher (in the multi-process layout a
//!   publisher waits for its subscribers with [`Publisher::wait_for_subscribers`]).
//! - [`Mode::Offline`]: a publisher blocks while any subscriber's buffer is full, so
//!   nothing is dropped. [`Mode::Live`]: the oldest queued sample is overwritten; each
//!   subscriber counts the gaps it sees ([`Subscriber::dropped`]).
//! - [`Publisher::finish`] sends an end-of-stream marker ([`Received::End`]);
//!   [`Publisher::close_after_failure`] one that says the stage failed
//!   ([`TransportError::PublisherFailed`] after the messages before it). A publisher
//!   that goes away without either (a stage that panicked, a process that died) makes its
//!   subscribers' `recv` fail with [`TransportError::PublisherLost`] once the queue is
//!   drained, so a dead stage is reported, never waited for forever. A subscriber knows
//!   its publisher from [`Subscriber::connect`] on, so a publisher that went away before
//!   the subscriber's first wait is reported too.
//! - [`Transport::abort`] ends every wait of the hub's ports: a blocked `send` or `recv`
//!   returns [`TransportError::Aborted`] within a poll interval (a run that must end
//!   now: a signal's grace expired, a stalled stage, a failure that did not drain).

pub mod local;
pub mod shm;

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::pipeline::wire::{Wire, WireError, WireLimits, DEFAULT_MAX_PAYLOAD_BYTES};

/// What a channel does when a subscriber falls behind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The publisher blocks while a subscriber's buffer is full: nothing is dropped.
    Offline,
    /// The oldest queued samples are overwritten and counted: latency stays bounded.
    Live,
}

/// Settings of one channel. Every side of a topic (all processes) must use the same
/// `depth` and `mode`: with iceoryx2 they are properties of the shared service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChannelConfig {
    /// Samples a subscriber can hold before the publisher blocks (offline) or the oldest
    /// is overwritten (live); at least 1.
    pub depth: usize,
    /// Offline or live.
    pub mode: Mode,
    /// Largest payload sent or accepted, bytes (also the decoders' allocation limit).
    pub max_payload_bytes: usize,
}

impl ChannelConfig {
    /// An offline channel of `depth` samples.
    pub fn offline(depth: usize) -> Self {
        Self {
            depth,
            mode: Mode::Offline,
            max_payload_bytes: DEFAULT_MAX_PAYLOAD_BYTES,
        }
    }

    /// A live channel of `depth` samples.
    pub fn live(depth: usize) -> Self {
        Self {
            mode: Mode::Live,
            ..Self::offline(depth)
        }
    }

    /// The decoders' limits for this channel.
    pub fn limits(&self) -> WireLimits {
        WireLimits {
            max_payload_bytes: self.max_payload_bytes,
        }
    }

    fn check(&self, topic: &str) -> Result<(), TransportError> {
        if self.depth == 0 {
            return Err(TransportError::Config {
                topic: topic.to_string(),
                reason: "depth must be at least 1".into(),
            });
        }
        Ok(())
    }
}

impl Default for ChannelConfig {
    fn default() -> Self {
        Self::offline(4)
    }
}

/// The outcome of [`Subscriber::recv`].
#[derive(Debug)]
pub enum Received<M> {
    /// The next message.
    Item(M),
    /// The publisher finished; nothing more will come.
    End,
    /// Nothing arrived within the timeout (the publisher is alive or not yet there).
    Timeout,
}

/// Why a transport operation failed.
#[derive(Debug, Error)]
pub enum TransportError {
    /// A sample failed to encode or decode.
    #[error("topic {topic}: {source}")]
    Wire {
        /// Topic.
        topic: String,
        /// The wire error.
        #[source]
        source: WireError,
    },
    /// A message larger than the channel's `max_payload_bytes`.
    #[error("topic {topic}: message of {len} bytes exceeds the channel limit of {max} bytes")]
    TooLarge {
        /// Topic.
        topic: String,
        /// Payload length.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// Invalid channel settings or topic name.
    #[error("topic {topic}: {reason}")]
    Config {
        /// Topic.
        topic: String,
        /// What is wrong.
        reason: String,
    },
    /// `send` or `finish` after `finish`.
    #[error("topic {topic}: the publisher already finished")]
    Finished {
        /// Topic.
        topic: String,
    },
    /// The publisher went away (dropped, failed or its process died) without finishing.
    #[error("topic {topic}: the publisher went away without finishing the stream (dead or failed stage)")]
    PublisherLost {
        /// Topic.
        topic: String,
    },
    /// A subscriber's process died while this publisher waited for it; its resources
    /// were cleaned up and the sample went to the others.
    #[error("topic {topic}: {dead} subscriber node(s) died (dead stage); stale resources removed")]
    SubscriberDead {
        /// Topic.
        topic: String,
        /// Dead nodes cleaned up.
        dead: usize,
    },
    /// The publisher closed the stream because it failed (its own error is reported by
    /// its stage); everything it sent before was delivered.
    #[error("topic {topic}: the publishing stage failed")]
    PublisherFailed {
        /// Topic.
        topic: String,
    },
    /// The hub was aborted ([`Transport::abort`]) while this port waited or sent.
    #[error("topic {topic}: the run was aborted")]
    Aborted {
        /// Topic.
        topic: String,
    },
    /// Waiting for subscribers timed out.
    #[error("topic {topic}: {found} of {wanted} subscribers connected after {waited:?}")]
    NoSubscribers {
        /// Topic.
        topic: String,
        /// Subscribers wanted.
        wanted: usize,
        /// Subscribers present.
        found: usize,
        /// Time waited.
        waited: Duration,
    },
    /// iceoryx2 failed.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx2 {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
}

/// The sending end of a topic.
pub trait Publisher<M: Wire>: Send {
    /// Publishes `msg` to every subscriber (blocking in offline mode while one is full).
    fn send(&mut self, msg: &M) -> Result<(), TransportError>;
    /// Sends the end-of-stream marker; later sends fail.
    fn finish(&mut self) -> Result<(), TransportError>;
    /// Ends the stream because this publisher's stage failed: subscribers get what was
    /// sent, then [`TransportError::PublisherFailed`]. Later sends fail.
    fn close_after_failure(&mut self) -> Result<(), TransportError>;
    /// Samples this publisher discarded itself (local live mode evicting the oldest).
    /// iceoryx2 overwrites inside the subscriber's queue, so there the count is 0 and the
    /// authoritative figure is each subscriber's [`Subscriber::dropped`].
    fn dropped(&self) -> u64;
    /// Subscribers connected now.
    fn subscriber_count(&self) -> Result<usize, TransportError>;

    /// Waits until at least `wanted` subscribers are connected (multi-process start-up:
    /// a publisher that sends earlier loses those samples for late subscribers).
    fn wait_for_subscribers(&self, wanted: usize, timeout: Duration) -> Result<(), TransportError> {
        let start = Instant::now();
        loop {
            let found = self.subscriber_count()?;
            if found >= wanted {
                return Ok(());
            }
            if start.elapsed() >= timeout {
                return Err(TransportError::NoSubscribers {
                    topic: self.topic().to_string(),
                    wanted,
                    found,
                    waited: start.elapsed(),
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// The topic name.
    fn topic(&self) -> &str;
}

/// The receiving end of a topic.
pub trait Subscriber<M: Wire>: Send {
    /// The next message, [`Received::End`], or [`Received::Timeout`] after `timeout`.
    /// Fails with [`TransportError::PublisherLost`] when the publisher it had went away
    /// without finishing, and with [`TransportError::Wire`] on a corrupt sample.
    fn recv(&mut self, timeout: Duration) -> Result<Received<M>, TransportError>;
    /// Samples this subscriber missed (gaps in the publishers' counters; live mode).
    fn dropped(&self) -> u64;
    /// Connects to the topic's publishers now. iceoryx2 connects a subscriber lazily
    /// when it polls, and an offline publisher blocks only on connected subscribers, so a
    /// stage that reads a topic late (the pose stage's frames) must connect early or its
    /// samples are lost while it is not looking. A publisher present at `connect` is
    /// remembered: if it goes away unfinished, even before the first `recv`, `recv`
    /// reports [`TransportError::PublisherLost`].
    fn connect(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
    /// Publishers on the topic now (in process: always 1, the runner made it).
    fn publisher_count(&self) -> usize {
        1
    }
}

/// The transport of a pipeline run: cheap to clone and usable from any thread
/// (publishers and subscribers are moved into the stage threads).
#[derive(Clone, Debug)]
pub enum Transport {
    /// In-process crossbeam channels.
    Local(local::LocalHub),
    /// iceoryx2 shared memory, services namespaced by run id.
    Iceoryx2(shm::ShmHub),
}

impl Transport {
    /// A fresh in-process transport.
    pub fn local() -> Self {
        Transport::Local(local::LocalHub::new())
    }

    /// An iceoryx2 transport whose services are `rigidflow/<run_id>/<topic>/<name>`.
    pub fn iceoryx2(run_id: &str) -> Result<Self, TransportError> {
        shm::ShmHub::new(run_id).map(Transport::Iceoryx2)
    }

    /// Ends every wait of this hub's ports, now and later: each blocked or later `send`
    /// and `recv` returns [`TransportError::Aborted`] within a poll interval. Ports of
    /// other processes are not affected (they see this side's publishers go).
    pub fn abort(&self) {
        self.abort_flag()
            .store(true, std::sync::atomic::Ordering::SeqCst);
    }

    /// True once [`Transport::abort`] was called.
    pub fn is_aborted(&self) -> bool {
        self.abort_flag().load(std::sync::atomic::Ordering::SeqCst)
    }

    fn abort_flag(&self) -> &std::sync::atomic::AtomicBool {
        match self {
            Transport::Local(hub) => hub.abort_flag(),
            Transport::Iceoryx2(hub) => hub.abort_flag(),
        }
    }

    /// A publisher of `M` on `topic`.
    pub fn publisher<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<Box<dyn Publisher<M>>, TransportError> {
        cfg.check(topic)?;
        Ok(match self {
            Transport::Local(hub) => Box::new(hub.publisher::<M>(topic, cfg)?),
            Transport::Iceoryx2(hub) => Box::new(hub.publisher::<M>(topic, cfg)?),
        })
    }

    /// A subscriber of `M` on `topic`; it gets everything published from now on.
    pub fn subscriber<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<Box<dyn Subscriber<M>>, TransportError> {
        cfg.check(topic)?;
        Ok(match self {
            Transport::Local(hub) => Box::new(hub.subscriber::<M>(topic, cfg)?),
            Transport::Iceoryx2(hub) => Box::new(hub.subscriber::<M>(topic, cfg)?),
        })
    }
}

/// Tracks a subscriber's position in its publisher's counter and counts the gaps.
#[derive(Clone, Copy, Debug, Default)]
struct GapCounter {
    /// `(publisher identity, next publish_count expected)`.
    next: Option<(u128, u64)>,
    dropped: u64,
    /// The subscriber joined a stream already published: its first sample is where it
    /// starts, not a gap.
    joined_late: bool,
}

impl GapCounter {
    /// A counter for a subscriber created while `publishing` (a publisher was there).
    fn joining(publishing: bool) -> Self {
        Self {
            joined_late: publishing,
            ..Self::default()
        }
    }

    /// Counts from 0 for every new publisher: subscribers exist before their publishers
    /// start (the runner's order), so a first sample numbered n means n were missed;
    /// except the first publisher of a subscriber that joined late (a viewer).
    fn observe(&mut self, publisher: u128, publish_count: u64) {
        let expected = match self.next {
            Some((id, expected)) if id == publisher => expected,
            None if self.joined_late => publish_count,
            _ => 0,
        };
        self.dropped += publish_count.saturating_sub(expected);
        self.next = Some((publisher, publish_count.wrapping_add(1)));
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::frame::{Plane, RgbdFrame};
    use std::sync::Mutex;

    /// Serialises the tests that use iceoryx2, so that the `/dev/shm` listing of one is
    /// not disturbed by another test's services.
    pub(crate) static SHM_LOCK: Mutex<()> = Mutex::new(());

    pub(crate) fn shm_guard() -> std::sync::MutexGuard<'static, ()> {
        SHM_LOCK.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(crate) fn tiny_frame(seq: u64) -> RgbdFrame {
        let (w, h) = (4, 3);
        RgbdFrame {
            stamp_ns: 1000 + seq * 33,
            seq,
            color: Plane::filled(w, h, [seq as u8, 1, 2]),
            depth_m: Plane {
                width: w,
                height: h,
                data: (0..w * h).map(|i| i as f32 + seq as f32 * 0.5).collect(),
            },
            intrinsics: Intrinsics::new(500.0, 500.0, 1.5, 1.0),
        }
    }

    fn transports() -> Vec<(&'static str, Transport)> {
        vec![
            ("local", Transport::local()),
            (
                "iceoryx2",
                Transport::iceoryx2(&shm::new_run_id()).expect("iceoryx2 hub"),
            ),
        ]
    }

    /// Receives until End (or error), sleeping `pause` after each message.
    fn drain(
        sub: &mut dyn Subscriber<RgbdFrame>,
        pause: Duration,
    ) -> Result<Vec<RgbdFrame>, TransportError> {
        let mut got = Vec::new();
        loop {
            match sub.recv(Duration::from_secs(10))? {
                Received::Item(f) => {
                    got.push(f);
                    std::thread::sleep(pause);
                }
                Received::End => return Ok(got),
                Received::Timeout => panic!("timed out after {} messages", got.len()),
            }
        }
    }

    #[test]
    fn offline_fan_out_keeps_order_and_drops_nothing() {
        // 200 frames to two subscribers of depth 2, one of them slow: both get every
        // frame, bit-identical and in order, then End; nothing is counted as dropped.
        let _g = shm_guard();
        for (name, t) in transports() {
            let cfg = ChannelConfig::offline(2);
            let mut fast = t.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut slow = t.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut publisher = t.publisher::<RgbdFrame>("frame", &cfg).unwrap();
            assert_eq!(publisher.subscriber_count().unwrap(), 2, "{name}");
            // The runner's protocol: connect every subscriber before the first send
            // (iceoryx2 blocks only on connected subscribers; see Subscriber::connect).
            fast.connect().unwrap();
            slow.connect().unwrap();
            let sender = std::thread::spawn(move || {
                for seq in 0..200 {
                    publisher.send(&tiny_frame(seq)).unwrap();
                }
                publisher.finish().unwrap();
                assert!(matches!(
                    publisher.send(&tiny_frame(0)),
                    Err(TransportError::Finished { .. })
                ));
                publisher.dropped()
            });
            let slow_thread = std::thread::spawn(move || {
                let got = drain(slow.as_mut(), Duration::from_micros(200)).unwrap();
                (got, slow.dropped())
            });
            let got_fast = drain(fast.as_mut(), Duration::ZERO).unwrap();
            let (got_slow, slow_dropped) = slow_thread.join().unwrap();
            assert_eq!(sender.join().unwrap(), 0, "{name}");
            for got in [&got_fast, &got_slow] {
                assert_eq!(got.len(), 200, "{name}");
                for (seq, f) in got.iter().enumerate() {
                    assert_eq!(f, &tiny_frame(seq as u64), "{name}");
                }
            }
            assert_eq!((fast.dropped(), slow_dropped), (0, 0), "{name}");
            // After End, End again (a finished stream stays finished).
            assert!(matches!(fast.recv(Duration::ZERO).unwrap(), Received::End));
        }
    }

    #[test]
    fn live_mode_drops_oldest_and_counts() {
        // A slow live subscriber of depth 2 misses samples, but every one of the 200 is
        // either received (in increasing order) or counted as dropped, and End arrives.
        let _g = shm_guard();
        for (name, t) in transports() {
            let cfg = ChannelConfig::live(2);
            let mut sub = t.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut publisher = t.publisher::<RgbdFrame>("frame", &cfg).unwrap();
            let sender = std::thread::spawn(move || {
                for seq in 0..200 {
                    publisher.send(&tiny_frame(seq)).unwrap();
                }
                publisher.finish().unwrap();
                publisher
            });
            let got = drain(sub.as_mut(), Duration::from_millis(1)).unwrap();
            let publisher = sender.join().unwrap();
            assert!(got.windows(2).all(|w| w[0].seq < w[1].seq), "{name}");
            assert!(
                sub.dropped() > 0,
                "{name}: nothing dropped, {} received, publisher dropped {}",
                got.len(),
                publisher.dropped()
            );
            assert_eq!(got.len() as u64 + sub.dropped(), 200, "{name}");
            if name == "local" {
                assert_eq!(publisher.dropped(), sub.dropped());
            }
        }
    }

    #[test]
    fn lost_publisher_is_reported_after_its_samples() {
        // A publisher that goes away without finishing: its samples still arrive, then
        // recv fails with PublisherLost instead of waiting for ever.
        let _g = shm_guard();
        for (name, t) in transports() {
            let cfg = ChannelConfig::offline(4);
            let mut sub = t.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut publisher = t.publisher::<RgbdFrame>("frame", &cfg).unwrap();
            // The subscriber has taken a sample while the publisher existed (as a running
            // stage has); iceoryx2 keeps such a connection's queued samples after the
            // publisher went away.
            publisher.send(&tiny_frame(0)).unwrap();
            assert!(
                matches!(sub.recv(Duration::from_secs(2)).unwrap(), Received::Item(f) if f.seq == 0)
            );
            for seq in 1..3 {
                publisher.send(&tiny_frame(seq)).unwrap();
            }
            drop(publisher);
            for seq in 1..3 {
                match sub.recv(Duration::from_secs(2)).unwrap() {
                    Received::Item(f) => assert_eq!(f.seq, seq, "{name}"),
                    other => panic!("{name}: {other:?}"),
                }
            }
            let start = Instant::now();
            let e = sub.recv(Duration::from_secs(5)).unwrap_err();
            assert!(
                matches!(e, TransportError::PublisherLost { .. }),
                "{name}: {e}"
            );
            assert!(start.elapsed() < Duration::from_secs(1), "{name}");
        }
    }

    #[test]
    fn timeout_without_publisher_and_isolation_of_hubs() {
        // A subscriber with no publisher times out; two hubs (two runs) with the same
        // topic never see each other's messages.
        let _g = shm_guard();
        let pairs = [
            ("local", Transport::local(), Transport::local()),
            (
                "iceoryx2",
                Transport::iceoryx2(&shm::new_run_id()).unwrap(),
                Transport::iceoryx2(&shm::new_run_id()).unwrap(),
            ),
        ];
        for (name, a, b) in pairs {
            let cfg = ChannelConfig::offline(2);
            let mut sub_a = a.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut sub_b = b.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut publisher = a.publisher::<RgbdFrame>("frame", &cfg).unwrap();
            assert_eq!(publisher.subscriber_count().unwrap(), 1, "{name}");
            publisher.send(&tiny_frame(7)).unwrap();
            assert!(
                matches!(sub_a.recv(Duration::from_secs(2)).unwrap(), Received::Item(f) if f.seq == 7)
            );
            assert!(
                matches!(
                    sub_b.recv(Duration::from_millis(30)).unwrap(),
                    Received::Timeout
                ),
                "{name}"
            );
        }
    }

    #[test]
    fn mismatched_settings_and_zero_depth_are_errors() {
        // Two sides of a topic must agree on depth and mode; depth 0 is refused.
        let _g = shm_guard();
        for (name, t) in transports() {
            let _sub = t
                .subscriber::<RgbdFrame>("frame", &ChannelConfig::offline(2))
                .unwrap();
            assert!(
                t.publisher::<RgbdFrame>("frame", &ChannelConfig::live(2))
                    .is_err(),
                "{name}"
            );
            assert!(matches!(
                t.subscriber::<RgbdFrame>("other", &ChannelConfig::offline(0)),
                Err(TransportError::Config { .. })
            ));
        }
    }

    #[test]
    fn oversized_message_is_refused() {
        // A message above the channel's max_payload_bytes is an error, not a send.
        let _g = shm_guard();
        for (name, t) in transports() {
            let cfg = ChannelConfig {
                max_payload_bytes: 16,
                ..ChannelConfig::offline(2)
            };
            let mut publisher = t.publisher::<RgbdFrame>("frame", &cfg).unwrap();
            let e = publisher.send(&tiny_frame(0)).unwrap_err();
            assert!(matches!(e, TransportError::TooLarge { .. }), "{name}: {e}");
        }
    }

    #[test]
    fn gap_counter_counts_missing_samples_per_publisher() {
        // Gaps within one publisher's counter are drops; a new publisher is not.
        let mut g = GapCounter::default();
        for c in [0, 1, 4, 5] {
            g.observe(1, c);
        }
        g.observe(2, 0);
        g.observe(2, 2);
        assert_eq!(g.dropped, 3);
        // A subscriber that joined a running stream at sample 140 missed nothing before
        // it; a restarted publisher after that counts from 0 again.
        let mut late = GapCounter::joining(true);
        late.observe(1, 140);
        late.observe(1, 141);
        late.observe(2, 1);
        assert_eq!(late.dropped, 1);
    }
}
