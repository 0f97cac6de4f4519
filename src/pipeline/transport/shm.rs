//! The iceoryx2 shared-memory transport (issue 7; iceoryx2 0.10 publish-subscribe with a
//! `[u8]` slice payload and [`SampleHeader`] as the user header).
//!
//! - A publisher loans an uninitialised sample of exactly [`Wire::payload_len`] bytes,
//!   [`wire::encode`] writes the planes straight into it and the header beside it, and
//!   the sample is sent: no intermediate buffer. A subscriber validates the header
//!   against the payload in shared memory and copies each plane once into the stage's
//!   own `Vec`s ([`Wire::decode`]), or borrows the planes in place
//!   ([`ShmSubscriber::recv_view`]).
//! - Services are named `rigidflow/<run_id>/<topic>/<message>`, so two runs on one
//!   machine never see each other. Both sides open-or-create a service with the same
//!   settings (derived from [`ChannelConfig`] alone), so a subscriber in one process and
//!   its publisher in another (`rigidflow stage NAME`) may start in either order.
//! - Beside each topic's publish-subscribe service is an event service
//!   (`…/<message>/ready`): the publisher notifies it after each sample and a waiting
//!   subscriber blocks on it, so it wakes as soon as a sample is there instead of polling
//!   with sleeps (which took up to a sleep's length per hop, and the CPU of the yields).
//! - Offline: no safe overflow and [`BackpressureStrategy::RetryUntilDelivered`]: the
//!   publisher waits for a full subscriber. While it waits it checks every
//!   [`LIVENESS_PERIOD`] whether a node of the service died; if so the dead node's
//!   resources are removed, the sample goes to the others and `send` reports
//!   [`TransportError::SubscriberDead`]. Live: safe overflow (the oldest queued sample is
//!   overwritten); subscribers count the gaps in [`SampleHeader::publish_count`].
//! - A subscriber whose publisher disappears without an end-of-stream marker (dropped,
//!   or its process killed: detected through iceoryx2's dead-node monitoring within
//!   [`LIVENESS_PERIOD`] of an empty queue) gets [`TransportError::PublisherLost`].
//! - [`ShmHub::new`] first removes the stale resources of dead nodes (a crashed run);
//!   [`ShmHub::cleanup_dead_nodes`] does it on demand. Dropping every port and hub of a
//!   run removes its shared memory (checked in the tests by listing `/dev/shm`).
//!
//! The node is created with signal handling disabled, so SIGINT/SIGTERM stay with the
//! application's own handler.

use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener as IoxListener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier as IoxNotifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::BackpressureAction;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample as IoxSample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;

use super::{ChannelConfig, GapCounter, Mode, Publisher, Received, Subscriber, TransportError};
use crate::pipeline::wire::{self, SampleHeader, Wire, WireLimits, WireView, PLANE_ALIGN};

/// The iceoryx2 service flavour: inter-process, ports usable from any thread.
type Ipc = ipc_threadsafe::Service;
type Service = PubSubService<Ipc, [u8], SampleHeader>;
type Sample = IoxSample<Ipc, [u8], SampleHeader>;
type ReadyService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// Most subscribers of one topic (frame has two readers; room for viewers and restarts).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Most publishers of one topic: one, plus a restarted stage while its dead
/// predecessor is cleaned up.
pub const MAX_PUBLISHERS: usize = 2;
/// Most nodes (processes × hubs) attached to one service.
pub const MAX_NODES: usize = 16;
/// How often a waiting publisher or subscriber checks for dead peers.
pub const LIVENESS_PERIOD: Duration = Duration::from_millis(100);
/// A publisher waiting for room retries without sleeping for this long.
const SPIN: Duration = Duration::from_micros(50);
/// A waiting subscriber polls for this long before it blocks on the topic's event: a
/// sample sent within it is taken without waking a blocked thread (12-22 µs on a KVM
/// guest), which is how a pipeline in steady state waits for its next input.
const SPIN_BEFORE_BLOCK: Duration = Duration::from_micros(40);
/// Longest sleep of a waiting publisher.
const MAX_SLEEP: Duration = Duration::from_millis(1);
/// Sleep of a publisher that has waited `elapsed` for room: an eighth of the wait so far
/// (so it oversleeps by at most about 12 %), between 10 µs and [`MAX_SLEEP`].
fn publisher_backoff(elapsed: Duration) -> Duration {
    (elapsed / 8).clamp(Duration::from_micros(10), MAX_SLEEP)
}

/// Longest a hub waits at drop for the subscribers of its finished publishers.
pub const LINGER: Duration = Duration::from_secs(2);
/// Payload bytes reserved before the first loan; the data segment then grows in powers
/// of two to the largest message ([`AllocationStrategy::PowerOfTwo`]).
const INITIAL_SLICE_LEN: usize = 64 * 1024;

// SAFETY: `SampleHeader` is `#[repr(C)]`, `Pod` (no pointers, no padding, every bit
// pattern valid) and self-contained, so it can be read by another process from shared
// memory. The type name carries the layout version: a process built with another
// layout cannot open the service.
unsafe impl ZeroCopySend for SampleHeader {
    unsafe fn type_name() -> &'static str {
        "rigidflow::pipeline::wire::SampleHeader/v1"
    }
}

fn iox_err(what: impl Into<String>, detail: impl fmt::Debug) -> TransportError {
    TransportError::Iceoryx2 {
        what: what.into(),
        detail: format!("{detail:?}"),
    }
}

/// A run id unique on this machine: process id, a per-process counter and the clock.
/// Only service names use it; it never reaches the output.
pub fn new_run_id() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("{:x}-{n}-{nanos:x}", std::process::id())
}

struct HubInner {
    node: Mutex<Node<Ipc>>,
    run_id: String,
    stale_cleaned: usize,
    /// Set by [`ShmHub::abort_flag`]'s owner: every port of this hub stops waiting.
    abort: Arc<AtomicBool>,
    /// Finished publishers kept alive until their subscribers have gone (see
    /// [`ShmPublisher`]'s `Drop`).
    lingering: Mutex<Vec<Lingering>>,
}

/// A finished publisher port and its service.
struct Lingering {
    port: IoxPublisher<Ipc, [u8], SampleHeader>,
    service: Arc<Service>,
}

impl HubInner {
    fn linger(&self, port: IoxPublisher<Ipc, [u8], SampleHeader>, service: Arc<Service>) {
        let mut lingering = self.lingering.lock().unwrap_or_else(|e| e.into_inner());
        lingering.retain(|l| l.service.dynamic_config().number_of_subscribers() > 0);
        lingering.push(Lingering { port, service });
    }
}

impl Drop for HubInner {
    /// Gives the live subscribers of finished publishers up to [`LINGER`] to take their
    /// last samples and go (a subscriber that had not yet connected would lose them).
    fn drop(&mut self) {
        let lingering = std::mem::take(self.lingering.get_mut().unwrap_or_else(|e| e.into_inner()));
        let start = Instant::now();
        for l in lingering {
            let mut polls = 0u32;
            while l.service.dynamic_config().number_of_subscribers() > 0 && start.elapsed() < LINGER
            {
                // A subscriber in a killed process stays registered until its node is
                // cleaned up: wait for live subscribers only.
                if polls.is_multiple_of(10) && has_dead_node(&l.service) {
                    cleanup_service(&l.service);
                }
                polls += 1;
                std::thread::sleep(Duration::from_millis(1));
            }
            drop(l.port);
        }
    }
}

/// The iceoryx2 side of a run: one node, services namespaced by the run id. Cheap to
/// clone; clones share the node.
#[derive(Clone)]
pub struct ShmHub {
    inner: Arc<HubInner>,
}

impl fmt::Debug for ShmHub {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ShmHub")
            .field("run_id", &self.inner.run_id)
            .finish()
    }
}

impl ShmHub {
    /// Removes what dead nodes left behind, then creates this run's node.
    pub fn new(run_id: &str) -> Result<Self, TransportError> {
        if run_id.is_empty() || run_id.contains('/') {
            return Err(TransportError::Config {
                topic: String::new(),
                reason: format!("run id {run_id:?} must be non-empty and contain no '/'"),
            });
        }
        let stale_cleaned = Self::cleanup_dead_nodes()?;
        let name = NodeName::new(&format!("rigidflow-{run_id}"))
            .map_err(|e| iox_err(format!("node name for run {run_id:?}"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| iox_err("create node", e))?;
        Ok(Self {
            inner: Arc::new(HubInner {
                node: Mutex::new(node),
                run_id: run_id.to_string(),
                stale_cleaned,
                abort: Arc::new(AtomicBool::new(false)),
                lingering: Mutex::new(Vec::new()),
            }),
        })
    }

    /// The run id of this hub.
    pub fn run_id(&self) -> &str {
        &self.inner.run_id
    }

    /// The flag that aborts every wait of this hub's ports ([`super::Transport::abort`]).
    pub fn abort_flag(&self) -> &AtomicBool {
        &self.inner.abort
    }

    /// Dead nodes whose resources [`ShmHub::new`] removed.
    pub fn stale_cleaned(&self) -> usize {
        self.inner.stale_cleaned
    }

    /// Removes the shared memory and registrations of every dead iceoryx2 node on this
    /// machine (a crashed or killed run); returns how many nodes were cleaned.
    pub fn cleanup_dead_nodes() -> Result<usize, TransportError> {
        let mut cleaned = 0;
        Node::<Ipc>::list(Config::global_config(), |state| {
            if let NodeState::Dead(view) = state {
                if view.try_remove_stale_resources().is_ok() {
                    cleaned += 1;
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| iox_err("list nodes", e))?;
        Ok(cleaned)
    }

    /// The service name of `topic` carrying `M` in this run.
    pub fn service_name<M: Wire>(&self, topic: &str) -> String {
        format!("rigidflow/{}/{topic}/{}", self.inner.run_id, M::NAME)
    }

    fn service<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<Arc<Service>, TransportError> {
        cfg.check(topic)?;
        let name = self.service_name::<M>(topic);
        let service_name =
            ServiceName::new(&name).map_err(|e| iox_err(format!("service name {name}"), e))?;
        let alignment =
            Alignment::new(PLANE_ALIGN).ok_or_else(|| iox_err("alignment", PLANE_ALIGN))?;
        let node = self.inner.node.lock().unwrap_or_else(|e| e.into_inner());
        node.service_builder(&service_name)
            .publish_subscribe::<[u8]>()
            .user_header::<SampleHeader>()
            .payload_alignment(alignment)
            .enable_safe_overflow(cfg.mode == Mode::Live)
            .subscriber_max_buffer_size(cfg.depth)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map(Arc::new)
            .map_err(|e| {
                iox_err(
                    format!("open or create service {name} (depth {}, {:?}): another side may use other settings", cfg.depth, cfg.mode),
                    e,
                )
            })
    }

    /// The event service beside `topic`'s publish-subscribe service: a publisher notifies
    /// it after each sample, so a waiting subscriber wakes at once instead of polling.
    fn ready_service<M: Wire>(&self, topic: &str) -> Result<ReadyService, TransportError> {
        let name = format!("{}/ready", self.service_name::<M>(topic));
        let service_name =
            ServiceName::new(&name).map_err(|e| iox_err(format!("service name {name}"), e))?;
        let node = self.inner.node.lock().unwrap_or_else(|e| e.into_inner());
        node.service_builder(&service_name)
            .event()
            .max_notifiers(MAX_PUBLISHERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| iox_err(format!("open or create event service {name}"), e))
    }

    /// Publishers of `M` on `topic` now, without opening a port (start-up of the
    /// multi-process layout: a stage creates its publisher once its inputs are connected).
    pub fn publisher_count<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<usize, TransportError> {
        Ok(self
            .service::<M>(topic, cfg)?
            .dynamic_config()
            .number_of_publishers())
    }

    /// A publisher of `M` on `topic`.
    pub fn publisher<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<ShmPublisher<M>, TransportError> {
        let service = self.service::<M>(topic, cfg)?;
        let dead_seen = Arc::new(AtomicBool::new(false));
        let aborted_seen = Arc::new(AtomicBool::new(false));
        let mut builder = service
            .publisher_builder()
            .initial_max_slice_len(INITIAL_SLICE_LEN.min(cfg.max_payload_bytes))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1);
        if cfg.mode == Mode::Offline {
            let watched = service.clone();
            let flag = dead_seen.clone();
            let abort = self.inner.abort.clone();
            let aborted = aborted_seen.clone();
            let last_check_ns = AtomicU64::new(0);
            builder = builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                    // Called in a loop while a subscriber is full. Between calls
                    // iceoryx2 yields, and sleeps only after 10 000 of them, which on a
                    // 2-core machine takes CPU from the stage that would make room;
                    // after SPIN this sleeps instead, with a backoff.
                    if abort.load(Ordering::SeqCst) {
                        aborted.store(true, Ordering::SeqCst);
                        return BackpressureAction::DiscardData;
                    }
                    if info.elapsed_time >= SPIN {
                        std::thread::sleep(publisher_backoff(info.elapsed_time));
                    }
                    // Look for dead nodes once per period of this wait (elapsed
                    // restarts at each new wait).
                    let elapsed = info.elapsed_time.as_nanos() as u64;
                    let mut last = last_check_ns.load(Ordering::Relaxed);
                    if elapsed < last {
                        last = 0;
                        last_check_ns.store(0, Ordering::Relaxed);
                    }
                    if elapsed - last < LIVENESS_PERIOD.as_nanos() as u64 {
                        return BackpressureAction::Retry;
                    }
                    last_check_ns.store(elapsed, Ordering::Relaxed);
                    if has_dead_node(&watched) {
                        flag.store(true, Ordering::SeqCst);
                        BackpressureAction::DiscardData
                    } else {
                        BackpressureAction::Retry
                    }
                });
        }
        let port = builder.create().map_err(|e| {
            iox_err(
                format!("create publisher on {}", self.service_name::<M>(topic)),
                e,
            )
        })?;
        let ready = self
            .ready_service::<M>(topic)?
            .notifier_builder()
            .create()
            .map_err(|e| {
                iox_err(
                    format!("create notifier on {}/ready", self.service_name::<M>(topic)),
                    e,
                )
            })?;
        Ok(ShmPublisher {
            port: Some(port),
            ready,
            hub: self.inner.clone(),
            service,
            topic: self.service_name::<M>(topic),
            cfg: *cfg,
            publish_count: 0,
            finished: false,
            end_sent: false,
            dead_seen,
            aborted_seen,
            _message: std::marker::PhantomData,
        })
    }

    /// A subscriber of `M` on `topic`, receiving everything published from now on.
    pub fn subscriber<M: Wire>(
        &self,
        topic: &str,
        cfg: &ChannelConfig,
    ) -> Result<ShmSubscriber<M>, TransportError> {
        let service = self.service::<M>(topic, cfg)?;
        let port = service
            .subscriber_builder()
            .buffer_size(cfg.depth)
            .create()
            .map_err(|e| {
                iox_err(
                    format!("create subscriber on {}", self.service_name::<M>(topic)),
                    e,
                )
            })?;
        let ready = self
            .ready_service::<M>(topic)?
            .listener_builder()
            .create()
            .map_err(|e| {
                iox_err(
                    format!("create listener on {}/ready", self.service_name::<M>(topic)),
                    e,
                )
            })?;
        let gaps = GapCounter::joining(service.dynamic_config().number_of_publishers() > 0);
        Ok(ShmSubscriber {
            port,
            ready,
            service,
            topic: self.service_name::<M>(topic),
            limits: cfg.limits(),
            gaps,
            saw_publisher: false,
            ended: false,
            abort: self.inner.abort.clone(),
            _message: std::marker::PhantomData,
        })
    }
}

/// True when a node attached to `service` is dead (its process is gone).
fn has_dead_node(service: &Service) -> bool {
    let mut dead = false;
    // A failure to list is treated as "nothing found": the next period retries.
    let _ = service.nodes(|state| {
        if matches!(state, NodeState::Dead(_)) {
            dead = true;
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    dead
}

/// Removes dead nodes from `service`; returns how many.
fn cleanup_service(service: &Service) -> usize {
    service.try_cleanup_dead_nodes().cleanups as usize
}

/// Publisher of the iceoryx2 transport.
///
/// iceoryx2 discards the queued samples of a dropped publisher for every subscriber that
/// had not yet connected to it (connections are made when a subscriber polls). So that
/// a short stream's end is never lost, a publisher dropped after [`Publisher::finish`]
/// hands its port to the hub, which keeps it until its subscribers have gone (at the
/// latest until the hub is dropped, which waits up to [`LINGER`] for them). A publisher
/// dropped without finishing goes at once: its subscribers report
/// [`TransportError::PublisherLost`].
pub struct ShmPublisher<M> {
    /// `None` only during `Drop`.
    port: Option<IoxPublisher<Ipc, [u8], SampleHeader>>,
    /// Wakes this topic's waiting subscribers after each sample.
    ready: IoxNotifier<Ipc>,
    hub: Arc<HubInner>,
    service: Arc<Service>,
    topic: String,
    cfg: ChannelConfig,
    publish_count: u64,
    finished: bool,
    /// The end marker went out: the port lingers at drop so it is not lost. A port whose
    /// marker could not be sent (an aborted run) goes at once, so its subscribers see it
    /// go instead of waiting for a marker that never comes.
    end_sent: bool,
    dead_seen: Arc<AtomicBool>,
    /// Set by the backpressure handler when it gave up a wait because of an abort.
    aborted_seen: Arc<AtomicBool>,
    _message: std::marker::PhantomData<fn(M)>,
}

impl<M> fmt::Debug for ShmPublisher<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ShmPublisher")
            .field("topic", &self.topic)
            .field("publish_count", &self.publish_count)
            .finish()
    }
}

impl<M: Wire> ShmPublisher<M> {
    fn publish(
        &mut self,
        len: usize,
        write: impl FnOnce(
            &mut SampleHeader,
            &mut [core::mem::MaybeUninit<u8>],
        ) -> Result<(), wire::WireError>,
    ) -> Result<(), TransportError> {
        if self.hub.abort.load(Ordering::SeqCst) {
            return Err(TransportError::Aborted {
                topic: self.topic.clone(),
            });
        }
        let port = self
            .port
            .as_ref()
            .ok_or_else(|| iox_err("publish", "port gone"))?;
        let mut sample = port
            .loan_slice_uninit(len)
            .map_err(|e| iox_err(format!("loan {len} bytes on {}", self.topic), e))?;
        let mut header = SampleHeader::new(M::KIND);
        write(&mut header, sample.payload_mut()).map_err(|source| TransportError::Wire {
            topic: self.topic.clone(),
            source,
        })?;
        header.publish_count = self.publish_count;
        *sample.user_header_mut() = header;
        // SAFETY: `write` returned Ok; both writers used here ([`wire::encode`], and the
        // empty end-of-stream payload) initialise every byte of the payload.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| iox_err(format!("send on {}", self.topic), e))?;
        self.publish_count += 1;
        // The sample is delivered; a missed wake-up only costs latency (a subscriber
        // also wakes every LIVENESS_PERIOD), so a failed notification is not an error.
        let _ = self.ready.notify();
        if self.aborted_seen.swap(false, Ordering::SeqCst) {
            return Err(TransportError::Aborted {
                topic: self.topic.clone(),
            });
        }
        if self.dead_seen.swap(false, Ordering::SeqCst) {
            let dead = cleanup_service(&self.service);
            return Err(TransportError::SubscriberDead {
                topic: self.topic.clone(),
                dead,
            });
        }
        Ok(())
    }
}

impl<M: Wire> Publisher<M> for ShmPublisher<M> {
    fn send(&mut self, msg: &M) -> Result<(), TransportError> {
        if self.finished {
            return Err(TransportError::Finished {
                topic: self.topic.clone(),
            });
        }
        let len = msg.payload_len();
        if len > self.cfg.max_payload_bytes {
            return Err(TransportError::TooLarge {
                topic: self.topic.clone(),
                len,
                max: self.cfg.max_payload_bytes,
            });
        }
        self.publish(len, |header, payload| wire::encode(msg, header, payload))
    }

    fn finish(&mut self) -> Result<(), TransportError> {
        self.end_stream(SampleHeader::end_of_stream(M::KIND))
    }

    fn close_after_failure(&mut self) -> Result<(), TransportError> {
        self.end_stream(SampleHeader::end_after_failure(M::KIND))
    }

    fn dropped(&self) -> u64 {
        0
    }

    fn subscriber_count(&self) -> Result<usize, TransportError> {
        Ok(self.service.dynamic_config().number_of_subscribers())
    }

    fn topic(&self) -> &str {
        &self.topic
    }
}

impl<M: Wire> ShmPublisher<M> {
    /// Sends the end marker `marker` (the port then lingers, so it is not lost).
    fn end_stream(&mut self, marker: SampleHeader) -> Result<(), TransportError> {
        if self.finished {
            return Err(TransportError::Finished {
                topic: self.topic.clone(),
            });
        }
        self.finished = true;
        let sent = self.publish(0, |header, _empty| {
            *header = marker;
            Ok(())
        });
        self.end_sent = sent.is_ok();
        sent
    }

    /// Like [`Publisher::send`], and calls `probe` on the header after the payload has been
    /// written, just before the sample goes out: latency probes (the transport benchmark
    /// stamps the send time into `stamp_next_ns`) without touching the message.
    pub fn send_probed(
        &mut self,
        msg: &M,
        probe: impl FnOnce(&mut SampleHeader),
    ) -> Result<(), TransportError> {
        let len = msg.payload_len();
        if self.finished || len > self.cfg.max_payload_bytes {
            return Publisher::send(self, msg);
        }
        self.publish(len, |header, payload| {
            wire::encode(msg, header, payload)?;
            probe(header);
            Ok(())
        })
    }
}

impl<M> Drop for ShmPublisher<M> {
    fn drop(&mut self) {
        if let (true, Some(port)) = (self.end_sent, self.port.take()) {
            self.hub.linger(port, self.service.clone());
        }
    }
}

/// Subscriber of the iceoryx2 transport.
pub struct ShmSubscriber<M> {
    port: IoxSubscriber<Ipc, [u8], SampleHeader>,
    /// Woken by the topic's publishers after each sample.
    ready: IoxListener<Ipc>,
    service: Arc<Service>,
    topic: String,
    limits: WireLimits,
    gaps: GapCounter,
    saw_publisher: bool,
    ended: bool,
    /// The hub's abort flag.
    abort: Arc<AtomicBool>,
    _message: std::marker::PhantomData<fn() -> M>,
}

impl<M> fmt::Debug for ShmSubscriber<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ShmSubscriber")
            .field("topic", &self.topic)
            .finish()
    }
}

/// What the wait for the next sample produced.
enum Next {
    Sample(Sample),
    End,
    Timeout,
}

impl<M: Wire> ShmSubscriber<M> {
    /// Publishers connected to this topic now (a dead one counts until it is cleaned up).
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    fn try_receive(&mut self) -> Result<Option<Next>, TransportError> {
        let Some(sample) = self
            .port
            .receive()
            .map_err(|e| iox_err(format!("receive on {}", self.topic), e))?
        else {
            return Ok(None);
        };
        self.saw_publisher = true;
        let header = sample.user_header();
        self.gaps
            .observe(sample.origin().value(), header.publish_count);
        if header.is_end_of_stream() {
            self.ended = true;
            if header.is_end_after_failure() {
                return Err(TransportError::PublisherFailed {
                    topic: self.topic.clone(),
                });
            }
            return Ok(Some(Next::End));
        }
        Ok(Some(Next::Sample(sample)))
    }

    /// Waits for the next sample, blocked on the topic's event service (a publisher
    /// notifies after each sample), checking for a lost or dead publisher every
    /// [`LIVENESS_PERIOD`].
    fn next(&mut self, timeout: Duration) -> Result<Next, TransportError> {
        if self.ended {
            return Ok(Next::End);
        }
        let start = Instant::now();
        let mut next_check = LIVENESS_PERIOD.min(timeout);
        loop {
            if self.abort.load(Ordering::SeqCst) {
                return Err(TransportError::Aborted {
                    topic: self.topic.clone(),
                });
            }
            if let Some(next) = self.try_receive()? {
                return Ok(next);
            }
            let waited = start.elapsed();
            if waited >= next_check {
                next_check = waited + LIVENESS_PERIOD;
                if self.publisher_count() > 0 {
                    // A killed publisher stays registered until its node is cleaned up.
                    if has_dead_node(&self.service) {
                        cleanup_service(&self.service);
                    }
                    self.saw_publisher |= self.publisher_count() > 0;
                }
                if self.saw_publisher && self.publisher_count() == 0 {
                    // Samples it delivered before it went away come first.
                    if let Some(next) = self.try_receive()? {
                        return Ok(next);
                    }
                    return Err(TransportError::PublisherLost {
                        topic: self.topic.clone(),
                    });
                }
            }
            if waited >= timeout {
                return Ok(Next::Timeout);
            }
            if waited < SPIN_BEFORE_BLOCK {
                std::hint::spin_loop();
                continue;
            }
            // A notification that came after the `try_receive` above is still pending,
            // so this returns at once; one for a sample already taken wakes it once for
            // nothing. Either way the loop looks again.
            let wait = timeout.min(next_check).saturating_sub(waited);
            match self.ready.timed_wait(|_| {}, wait) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(iox_err(format!("wait on {}/ready", self.topic), e)),
            }
        }
    }

    /// Receives the next sample and hands `f` a validated view of it in shared memory:
    /// the planes can be read in place ([`WireView::plane_ref`]) without any copy.
    pub fn recv_view<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&WireView<'_>) -> R,
    ) -> Result<Received<R>, TransportError> {
        match self.next(timeout)? {
            Next::End => Ok(Received::End),
            Next::Timeout => Ok(Received::Timeout),
            Next::Sample(sample) => {
                let view = WireView::new(sample.user_header(), sample.payload(), &self.limits)
                    .map_err(|source| TransportError::Wire {
                        topic: self.topic.clone(),
                        source,
                    })?;
                Ok(Received::Item(f(&view)))
            }
        }
    }
}

impl<M: Wire> Subscriber<M> for ShmSubscriber<M> {
    fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        // A publisher present now is this subscriber's: its loss is reported however
        // early it happens.
        self.saw_publisher |= self.publisher_count() > 0;
        // `has_samples` updates the subscriber's connections as a side effect.
        self.port
            .has_samples()
            .map(|_| ())
            .map_err(|e| iox_err(format!("connect on {}", self.topic), e))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Received<M>, TransportError> {
        match self.next(timeout)? {
            Next::End => Ok(Received::End),
            Next::Timeout => Ok(Received::Timeout),
            Next::Sample(sample) => M::decode(sample.user_header(), sample.payload(), &self.limits)
                .map(Received::Item)
                .map_err(|source| TransportError::Wire {
                    topic: self.topic.clone(),
                    source,
                }),
        }
    }

    fn dropped(&self) -> u64 {
        self.gaps.dropped
    }
}

#[allow(dead_code)]
fn _assert_send() {
    fn send<T: Send>() {}
    send::<ShmPublisher<crate::frame::RgbdFrame>>();
    send::<ShmSubscriber<crate::frame::RgbdFrame>>();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::RgbdFrame;
    use crate::pipeline::transport::tests::{shm_guard, tiny_frame};
    use std::collections::BTreeSet;

    const CHILD_ENV: &str = "RIGIDFLOW_SHM_TEST_CHILD_RUN_ID";

    #[test]
    fn a_waiting_publisher_sleeps_an_eighth_of_its_wait_within_bounds() {
        // Proves the backoff of a blocked publisher: at least 10 µs, an eighth of the
        // wait in between, never more than MAX_SLEEP (so it notices room within 1 ms).
        let us = Duration::from_micros;
        assert_eq!(publisher_backoff(us(50)), us(10));
        assert_eq!(publisher_backoff(us(800)), us(100));
        assert_eq!(publisher_backoff(Duration::from_secs(5)), MAX_SLEEP);
    }

    fn dev_shm() -> BTreeSet<String> {
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default()
    }

    #[test]
    fn normal_run_leaves_nothing_in_dev_shm() {
        // Services, data segments and the node of a run all disappear from /dev/shm when
        // its ports and hub are dropped, also after a finished publisher lingered.
        let _g = shm_guard();
        ShmHub::cleanup_dead_nodes().unwrap();
        let before = dev_shm();
        {
            let hub = ShmHub::new(&new_run_id()).unwrap();
            let cfg = ChannelConfig::offline(2);
            let mut sub = hub.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
            let mut publisher = hub.publisher::<RgbdFrame>("frame", &cfg).unwrap();
            publisher.send(&tiny_frame(1)).unwrap();
            assert!(matches!(
                sub.recv(Duration::from_secs(2)).unwrap(),
                Received::Item(_)
            ));
            publisher.finish().unwrap();
            drop(publisher);
            let during: BTreeSet<_> = dev_shm().difference(&before).cloned().collect();
            assert!(!during.is_empty(), "the run should have shared memory");
            assert!(matches!(
                sub.recv(Duration::from_secs(2)).unwrap(),
                Received::End
            ));
        }
        let left: Vec<_> = dev_shm().difference(&before).cloned().collect();
        assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    }

    #[test]
    fn in_place_view_reads_planes_without_copy() {
        // recv_view hands out the planes in shared memory (16-aligned, borrowable as f32).
        let _g = shm_guard();
        let hub = ShmHub::new(&new_run_id()).unwrap();
        let cfg = ChannelConfig::offline(2);
        let mut sub = hub.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
        let mut publisher = hub.publisher::<RgbdFrame>("frame", &cfg).unwrap();
        let f = tiny_frame(3);
        publisher.send(&f).unwrap();
        let got = sub
            .recv_view(Duration::from_secs(2), |v| {
                let depth = v.plane_ref::<f32>(1, "depth_m").unwrap().unwrap();
                (v.header().sequence, depth.data.to_vec())
            })
            .unwrap();
        assert!(matches!(got, Received::Item((3, d)) if d == f.depth_m.data));
    }

    #[test]
    fn two_hubs_of_one_run_talk_like_two_processes() {
        // A subscriber and a publisher on different nodes with the same run id (the
        // multi-process layout) open the same service, in either order.
        let _g = shm_guard();
        let run = new_run_id();
        let cfg = ChannelConfig::offline(2);
        let a = ShmHub::new(&run).unwrap();
        let mut publisher = a.publisher::<RgbdFrame>("frame", &cfg).unwrap();
        let b = ShmHub::new(&run).unwrap();
        let mut sub = b.subscriber::<RgbdFrame>("frame", &cfg).unwrap();
        publisher
            .wait_for_subscribers(1, Duration::from_secs(1))
            .unwrap();
        publisher.send(&tiny_frame(5)).unwrap();
        publisher.finish().unwrap();
        assert!(
            matches!(sub.recv(Duration::from_secs(2)).unwrap(), Received::Item(f) if f.seq == 5)
        );
        assert!(matches!(
            sub.recv(Duration::from_secs(2)).unwrap(),
            Received::End
        ));
    }

    /// The child half of `killed_publisher_process_is_detected`: does nothing unless the
    /// parent started this test binary with CHILD_ENV set.
    #[test]
    fn child_publisher() {
        let Ok(run) = std::env::var(CHILD_ENV) else {
            return;
        };
        let hub = ShmHub::new(&run).unwrap();
        let mut publisher = hub
            .publisher::<RgbdFrame>("frame", &ChannelConfig::offline(4))
            .unwrap();
        publisher
            .wait_for_subscribers(1, Duration::from_secs(5))
            .unwrap();
        for seq in 0..2 {
            publisher.send(&tiny_frame(seq)).unwrap();
        }
        std::thread::sleep(Duration::from_millis(300));
        // Dies without running any destructor, like a killed stage.
        std::process::abort();
    }

    #[test]
    fn killed_publisher_process_is_detected() {
        // A publisher process that dies mid-stream: its subscriber gets the samples it
        // sent, then PublisherLost within a second of the death, and the dead node's
        // shared memory is gone afterwards.
        let _g = shm_guard();
        ShmHub::cleanup_dead_nodes().unwrap();
        let before = dev_shm();
        let run = new_run_id();
        {
            let hub = ShmHub::new(&run).unwrap();
            let mut sub = hub
                .subscriber::<RgbdFrame>("frame", &ChannelConfig::offline(4))
                .unwrap();
            let mut child = std::process::Command::new(std::env::current_exe().unwrap())
                .args([
                    "--exact",
                    "pipeline::transport::shm::tests::child_publisher",
                    "--test-threads=1",
                ])
                .env(CHILD_ENV, &run)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()
                .unwrap();
            for seq in 0..2 {
                match sub.recv(Duration::from_secs(10)).unwrap() {
                    Received::Item(f) => assert_eq!(f.seq, seq),
                    other => panic!("{other:?}"),
                }
            }
            let status = child.wait().unwrap();
            assert!(!status.success());
            let died = Instant::now();
            let e = sub.recv(Duration::from_secs(5)).unwrap_err();
            assert!(matches!(e, TransportError::PublisherLost { .. }), "{e}");
            assert!(
                died.elapsed() < Duration::from_secs(1),
                "{:?}",
                died.elapsed()
            );
        }
        ShmHub::cleanup_dead_nodes().unwrap();
        let left: Vec<_> = dev_shm().difference(&before).cloned().collect();
        assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    }
}
