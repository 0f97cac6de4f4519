//! The fuzz harnesses (issue 9) as ordinary tests: every target of `rigidflow::fuzzing`
//! runs on its seeds (real files from ../shared/data, the built-in sample, a synth log,
//! encoded messages) and on seeded random mutations of them (bit flips, interesting
//! integers, truncations, duplications, insertions, splices), and must never panic.
//!
//! `cargo test --release --test fuzz -- --ignored --nocapture` runs the long form: each
//! target (or `RIGIDFLOW_FUZZ_TARGET`) for `RIGIDFLOW_FUZZ_SECONDS` (default 60),
//! printing executions and findings; inputs that panic are saved under
//! `target/fuzz-findings/TARGET/` and fail the run. This is mutation fuzzing without
//! coverage feedback; `fuzz/` holds the same targets for cargo-fuzz (libFuzzer).

mod common;
use common::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rigidflow::fuzzing::{run_target, TARGETS};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Seed inputs of a target.
fn seeds(target: &str, work: &Path) -> Vec<Vec<u8>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let read = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let sample = read(root.join("samples/tum_fr1_160x120.mcap"));
    match target {
        "mcap_log" => {
            let log = work.join("seed.mcap");
            synth_ok(
                &log,
                ("mid", "0", "3"),
                ("64", "48"),
                &["--compression", "none"],
            );
            vec![sample, read(log)]
        }
        "cdr_messages" => {
            // The CDR bodies of the sample's first messages (every topic).
            let reader =
                rigidflow::log::LogReader::open(&root.join("samples/tum_fr1_160x120.mcap"))
                    .expect("sample opens");
            let mut out = Vec::new();
            let mut topics = std::collections::BTreeSet::new();
            for m in reader.messages().expect("messages").flatten() {
                if topics.insert(m.channel.topic.clone()) || out.len() < 8 {
                    out.push(m.data.to_vec());
                }
            }
            out
        }
        "image_payload" => {
            let png = read(shared_data("redwood-static").join("depth/00000.png"));
            let colour = read(shared_data("sintel-market_5").join("frame_0011.png"));
            let mut raw = vec![0u8, 8, 0, 6, 0];
            raw.extend((0..8 * 6 * 3).map(|i| i as u8));
            let mut depth16 = vec![5u8, 4, 0, 4, 0];
            depth16.extend((0..4 * 4 * 2).map(|i| (i * 37) as u8));
            vec![
                [vec![1u8], png].concat(),
                [vec![0u8], colour].concat(),
                raw,
                depth16,
            ]
        }
        "wire_sample" => {
            use rigidflow::camera::Intrinsics;
            use rigidflow::frame::{Plane, RgbdFrame};
            let frame = RgbdFrame {
                stamp_ns: 7,
                seq: 3,
                color: Plane::filled(6, 4, [10u8, 20, 30]),
                depth_m: Plane::filled(6, 4, 1.5f32),
                intrinsics: Intrinsics::new(5.0, 5.0, 3.0, 2.0),
            };
            let (header, payload) = rigidflow::pipeline::wire::encode_to_vec(&frame).unwrap();
            vec![[bytemuck::bytes_of(&header), &payload[..]].concat()]
        }
        "importers" => {
            let dpt = read(shared_data("sintel-market_5").join("frame_0011.dpt"));
            let redwood = shared_data("redwood-static");
            let tum = shared_data("tum-fr1-static");
            let lists = [
                read(tum.join("rgb.txt")),
                vec![0xff],
                read(tum.join("depth.txt")),
            ]
            .concat();
            vec![
                [vec![0u8], dpt[..4096.min(dpt.len())].to_vec()].concat(),
                [vec![2u8], read(redwood.join("camera_primesense.json"))].concat(),
                [vec![3u8], read(redwood.join("trajectory.log"))].concat(),
                [vec![4u8], read(redwood.join("depth/00000.png"))].concat(),
                [
                    vec![6u8],
                    b"PIEH\x02\x00\x00\x00\x01\x00\x00\x00".to_vec(),
                    vec![0; 16],
                ]
                .concat(),
                [vec![7u8], lists].concat(),
            ]
        }
        other => panic!("no seeds for {other}"),
    }
}

/// One random mutation of `input` (possibly spliced with `other`).
fn mutate(rng: &mut ChaCha8Rng, input: &[u8], other: &[u8]) -> Vec<u8> {
    const INTERESTING: [u64; 10] = [
        0,
        1,
        0x7f,
        0x80,
        0xff,
        0xffff,
        0x7fff_ffff,
        0xffff_ffff,
        1 << 31,
        u64::MAX,
    ];
    let mut v = input.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        if v.is_empty() {
            v.push(rng.random());
            continue;
        }
        let at = rng.random_range(0..v.len());
        match rng.random_range(0..7) {
            0 => v[at] ^= 1 << rng.random_range(0..8),
            1 => v[at] = rng.random(),
            2 => {
                // An interesting integer, 1-8 bytes little-endian (sizes, counts, lengths).
                let x = INTERESTING[rng.random_range(0..INTERESTING.len())].to_le_bytes();
                let n = [1, 2, 4, 8][rng.random_range(0..4)].min(v.len() - at);
                v[at..at + n].copy_from_slice(&x[..n]);
            }
            3 => v.truncate(at),
            4 => {
                let end = (at + rng.random_range(1..64)).min(v.len());
                let chunk = v[at..end].to_vec();
                let to = rng.random_range(0..=v.len());
                v.splice(to..to, chunk);
            }
            5 => {
                let n = rng.random_range(1..16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                v.splice(at..at, bytes);
            }
            _ if !other.is_empty() => {
                let from = rng.random_range(0..other.len());
                let end = (from + rng.random_range(1..256)).min(other.len());
                v.truncate(at);
                v.extend_from_slice(&other[from..end]);
            }
            _ => v.reverse(),
        }
    }
    v
}

/// Runs `target` on `input`; the panic message if it panicked.
fn run_caught(target: &str, input: &[u8]) -> Option<String> {
    std::panic::catch_unwind(|| {
        assert!(run_target(target, input), "unknown target {target}");
    })
    .err()
    .map(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "panic".into())
    })
}

/// Seeds and mutations of `target` for `budget` (or `max_execs`); returns (executions,
/// findings as (input, panic message)).
fn fuzz(
    target: &str,
    seed: u64,
    budget: Duration,
    max_execs: u64,
) -> (u64, Vec<(Vec<u8>, String)>) {
    let work = tempfile::tempdir().unwrap();
    let corpus = seeds(target, work.path());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut findings = Vec::new();
    let mut execs = 0u64;
    for s in &corpus {
        execs += 1;
        if let Some(msg) = run_caught(target, s) {
            findings.push((s.clone(), msg));
        }
    }
    let started = Instant::now();
    while execs < max_execs && started.elapsed() < budget {
        let a = &corpus[rng.random_range(0..corpus.len())];
        let b = &corpus[rng.random_range(0..corpus.len())];
        let input = mutate(&mut rng, a, b);
        execs += 1;
        if let Some(msg) = run_caught(target, &input) {
            findings.push((input, msg));
        }
    }
    (execs, findings)
}

fn save_findings(target: &str, findings: &[(Vec<u8>, String)]) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target/fuzz-findings")
        .join(target);
    std::fs::create_dir_all(&dir).unwrap();
    for (i, (input, msg)) in findings.iter().enumerate() {
        std::fs::write(dir.join(format!("{i}.bin")), input).unwrap();
        std::fs::write(dir.join(format!("{i}.txt")), msg).unwrap();
    }
    dir
}

/// Proves every target survives its seeds and 300 seeded mutations each (a quick,
/// deterministic slice of the long run; a panic anywhere fails it and saves the input).
#[test]
fn every_target_survives_its_seeds_and_seeded_mutations() {
    std::panic::set_hook(Box::new(|_| {}));
    for target in TARGETS {
        let (execs, findings) = fuzz(target, 2018, Duration::from_secs(60), 300);
        let dir = (!findings.is_empty()).then(|| save_findings(target, &findings));
        assert!(
            findings.is_empty(),
            "{target}: {} of {execs} inputs panicked (saved in {:?}): {}",
            findings.len(),
            dir,
            findings[0].1
        );
    }
}

/// The long run: `RIGIDFLOW_FUZZ_SECONDS` per target (default 60), all targets or
/// `RIGIDFLOW_FUZZ_TARGET`, seeded by `RIGIDFLOW_FUZZ_SEED` (default: the clock).
#[test]
#[ignore = "long: run with --ignored --nocapture"]
fn fuzz_each_target_for_a_while() {
    std::panic::set_hook(Box::new(|_| {}));
    let env = |k: &str| std::env::var(k).ok();
    let seconds: u64 = env("RIGIDFLOW_FUZZ_SECONDS")
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let seed: u64 = env("RIGIDFLOW_FUZZ_SEED")
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64)
        });
    let only = env("RIGIDFLOW_FUZZ_TARGET");
    let mut failed = Vec::new();
    for target in TARGETS
        .iter()
        .filter(|t| only.as_deref().is_none_or(|o| o == **t))
    {
        let started = Instant::now();
        let (execs, findings) = fuzz(target, seed, Duration::from_secs(seconds), u64::MAX);
        let s = started.elapsed().as_secs_f64();
        eprintln!(
            "fuzz {target}: {execs} executions in {s:.0} s ({:.0}/s), seed {seed}, {} findings",
            execs as f64 / s,
            findings.len()
        );
        if !findings.is_empty() {
            let dir = save_findings(target, &findings);
            eprintln!("  first: {}; inputs in {}", findings[0].1, dir.display());
            failed.push(*target);
        }
    }
    assert!(failed.is_empty(), "findings in {failed:?}");
}
