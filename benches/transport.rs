//! Hop latency of the stage transport (issue 7: "iceoryx2 hop latency for a 640×480
//! RGB-D sample: goal ≤ 20 µs, flat from 320×240 to 1280×720; compare with the local
//! transport").
//!
//! One publisher thread (this one) and one subscriber thread; one sample in flight at a
//! time (the subscriber acknowledges each), so nothing queues. One-way time is measured
//! with a shared `Instant` epoch stamped into the sample:
//! - `full`: from just before `send` (loan, encode the planes into the sample, send) to
//!   the subscriber holding the decoded `RgbdFrame` (one copy of each plane) — iceoryx2
//!   and local;
//! - `in_place` (iceoryx2): from just after the planes were written into the loaned
//!   sample to the subscriber having validated the header and borrowed both planes in
//!   shared memory without copying (`ShmSubscriber::recv_view`). The subscriber sat idle
//!   (blocked on the topic's event) while the publisher filled the sample, so on a VM
//!   the time its core needs to wake grows with the fill time, hence with the size;
//! - `in_place_steady` (iceoryx2): the same hop in a pipeline's steady state. The
//!   subscriber works for [`WORK`] after each sample (longer than the largest fill), the
//!   publisher fills the next sample meanwhile and sends it as soon as the subscriber is
//!   done, so the subscriber waits only for the hop itself — the transport's own cost.
//!
//! Run: `cargo bench --bench transport`. Prints p50/p99 over 300 hops per case, then the
//! criterion estimates (mean one-way time per hop).

use std::sync::mpsc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use rigidflow::camera::Intrinsics;
use rigidflow::frame::{Plane, RgbdFrame};
use rigidflow::pipeline::transport::shm::{new_run_id, ShmHub};
use rigidflow::pipeline::transport::{ChannelConfig, Received, Subscriber, Transport};

const SIZES: [(usize, usize); 3] = [(320, 240), (640, 480), (1280, 720)];
const TIMEOUT: Duration = Duration::from_secs(10);
/// The simulated work of the `in_place_steady` subscriber after each sample.
const WORK: Duration = Duration::from_millis(5);

fn frame(w: usize, h: usize) -> RgbdFrame {
    RgbdFrame {
        stamp_ns: 0,
        seq: 0,
        color: Plane {
            width: w,
            height: h,
            data: (0..w * h).map(|i| [i as u8, (i >> 8) as u8, 7]).collect(),
        },
        depth_m: Plane {
            width: w,
            height: h,
            data: (0..w * h).map(|i| 0.5 + (i % 1000) as f32 * 1e-3).collect(),
        },
        intrinsics: Intrinsics::new(525.0, 525.0, w as f64 / 2.0, h as f64 / 2.0),
    }
}

/// What a hop case does on each side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Case {
    LocalFull,
    ShmFull,
    ShmInPlace,
    ShmInPlaceSteady,
}

impl Case {
    fn name(self) -> &'static str {
        match self {
            Case::LocalFull => "local/full",
            Case::ShmFull => "iceoryx2/full",
            Case::ShmInPlace => "iceoryx2/in_place",
            Case::ShmInPlaceSteady => "iceoryx2/in_place_steady",
        }
    }
}

/// One publish of a hop: the one-way time when the publisher collected it itself
/// (`in_place_steady`: the previous hop's), else `None` and the caller waits for the ack.
type PublishFn = dyn FnMut(&mut RgbdFrame) -> Option<Duration>;

/// A publisher and a subscriber thread for `case`; `hop()` runs one hop and returns
/// its one-way time.
struct Link {
    send: Box<dyn FnMut(&mut RgbdFrame) -> Duration>,
    _hub: Option<ShmHub>,
}

fn link(case: Case, w: usize, h: usize) -> Link {
    let cfg = ChannelConfig::offline(2);
    let epoch = Instant::now();
    let (ack_tx, ack_rx) = mpsc::channel::<Duration>();
    let ack_rx = std::rc::Rc::new(ack_rx);
    let nanos = move || epoch.elapsed().as_nanos() as u64;
    let hub = match case {
        Case::LocalFull => None,
        _ => Some(ShmHub::new(&new_run_id()).expect("iceoryx2 hub")),
    };
    let local = Transport::local();
    let mut publish: Box<PublishFn> = match (case, &hub) {
        (Case::LocalFull, _) => {
            let mut sub = local
                .subscriber::<RgbdFrame>("frame", &cfg)
                .expect("subscriber");
            std::thread::spawn(move || {
                while let Ok(Received::Item(f)) = sub.recv(TIMEOUT) {
                    let now = nanos();
                    if ack_tx.send(Duration::from_nanos(now - f.stamp_ns)).is_err() {
                        break;
                    }
                }
            });
            let mut publisher = local
                .publisher::<RgbdFrame>("frame", &cfg)
                .expect("publisher");
            Box::new(move |f: &mut RgbdFrame| {
                f.stamp_ns = nanos();
                publisher.send(f).expect("send");
                None
            })
        }
        (case, Some(hub)) => {
            let mut sub = hub
                .subscriber::<RgbdFrame>("frame", &cfg)
                .expect("subscriber");
            std::thread::spawn(move || {
                // The steady publisher waits for the previous hop's ack before each
                // send; this one lets the first go.
                if case == Case::ShmInPlaceSteady && ack_tx.send(Duration::ZERO).is_err() {
                    return;
                }
                loop {
                    let lat = if case == Case::ShmFull {
                        match sub.recv(TIMEOUT) {
                            Ok(Received::Item(f)) => nanos() - f.stamp_ns,
                            _ => break,
                        }
                    } else {
                        let r = sub.recv_view(TIMEOUT, |v| {
                            let color = v.plane_ref::<[u8; 3]>(0, "color").ok().flatten();
                            let depth = v.plane_ref::<f32>(1, "depth_m").ok().flatten();
                            // Touch both planes (a pixel each) as a consumer would.
                            let touched = color.map_or(0, |c| c.data[c.data.len() / 2][0] as u64)
                                + depth.map_or(0, |d| d.data[d.data.len() / 2].to_bits() as u64);
                            std::hint::black_box(touched);
                            nanos() - v.header().stamp_next_ns
                        });
                        match r {
                            Ok(Received::Item(lat)) => lat,
                            _ => break,
                        }
                    };
                    if case == Case::ShmInPlaceSteady {
                        let start = Instant::now();
                        while start.elapsed() < WORK {
                            std::hint::spin_loop();
                        }
                    }
                    if ack_tx.send(Duration::from_nanos(lat)).is_err() {
                        break;
                    }
                }
            });
            let mut publisher = hub
                .publisher::<RgbdFrame>("frame", &cfg)
                .expect("publisher");
            let steady = case == Case::ShmInPlaceSteady;
            let ack_rx = ack_rx.clone();
            Box::new(move |f: &mut RgbdFrame| {
                f.stamp_ns = nanos();
                let mut previous = None;
                publisher
                    .send_probed(f, |h| {
                        if steady {
                            // The sample is filled: wait (spinning, so this core stays
                            // awake) until the subscriber has finished its work.
                            previous = loop {
                                match ack_rx.try_recv() {
                                    Ok(lat) => break Some(lat),
                                    Err(mpsc::TryRecvError::Empty) => std::hint::spin_loop(),
                                    Err(e) => panic!("subscriber gone: {e}"),
                                }
                            };
                        }
                        h.stamp_next_ns = nanos()
                    })
                    .expect("send");
                previous
            })
        }
        (_, None) => unreachable!("iceoryx2 cases have a hub"),
    };
    let mut f = frame(w, h);
    // Warm up: connections, the data segment's growth to the frame size, page faults.
    let mut hop = move |f: &mut RgbdFrame| {
        publish(f).unwrap_or_else(|| ack_rx.recv_timeout(TIMEOUT).expect("ack"))
    };
    for _ in 0..20 {
        hop(&mut f);
    }
    Link {
        send: Box::new(hop),
        _hub: hub,
    }
}

fn percentiles(case: Case, w: usize, h: usize) {
    let mut link = link(case, w, h);
    let mut f = frame(w, h);
    let mut lat: Vec<Duration> = (0..300).map(|_| (link.send)(&mut f)).collect();
    lat.sort();
    println!(
        "hop {:<18} {w:>4}x{h:<4} p50 {:>8.1} µs  p99 {:>8.1} µs",
        case.name(),
        lat[lat.len() / 2].as_secs_f64() * 1e6,
        lat[lat.len() * 99 / 100].as_secs_f64() * 1e6
    );
}

fn bench(c: &mut Criterion) {
    rigidflow::allocator::keep_freed_memory();
    let cases = [
        Case::ShmInPlaceSteady,
        Case::ShmInPlace,
        Case::ShmFull,
        Case::LocalFull,
    ];
    for case in cases {
        for (w, h) in SIZES {
            percentiles(case, w, h);
        }
    }
    let mut group = c.benchmark_group("transport_hop");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(2));
    for case in cases {
        for (w, h) in SIZES {
            let mut link = link(case, w, h);
            let mut f = frame(w, h);
            group.bench_function(BenchmarkId::new(case.name(), format!("{w}x{h}")), |b| {
                b.iter_custom(|iters| (0..iters).map(|_| (link.send)(&mut f)).sum())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
