//! Reading what others and rigidflow itself wrote: the Python-written fixture, and a
//! write → read round trip through every colour and depth encoding.

mod common;
use common::*;
use std::borrow::Cow;
use std::path::Path;

use rigidflow::camera::Intrinsics;
use rigidflow::frame::Plane;
use rigidflow::log::discovery::scan_input;
use rigidflow::log::reader::ReadMode;
use rigidflow::log::rgbd::RgbdReader;
use rigidflow::log::ros::{Header, Image, Time};
use rigidflow::log::scan::scan;
use rigidflow::log::{schema, LogReader, LogWriter, OutputCompression, RgbdOptions};

fn frames(path: &Path, options: &RgbdOptions) -> Vec<rigidflow::frame::RgbdFrame> {
    let reader = LogReader::open(path).unwrap();
    let s = scan(&reader, |_| {}).unwrap();
    assert!(s.damage.is_none());
    let streams = s.rgbd_streams(path, options).unwrap();
    RgbdReader::new(&reader, &streams)
        .unwrap()
        .map(|f| f.unwrap())
        .collect()
}

/// The built-in sample was written by Foxglove's Python writer (scripts/make_sample.py):
/// rigidflow decodes the same pixels and depths that Foxglove's Python reader does.
#[test]
fn the_python_written_fixture_reads_the_same_in_rust_and_python() {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/tum_fr1_160x120.mcap");
    let got = frames(&sample, &RgbdOptions::default());
    assert_eq!(got.len(), 5);
    let dir = tempfile::tempdir().unwrap();
    let summary = read_with_python(&sample, dir.path());
    let colors = py_messages(&summary, "/camera/color/image_raw");
    let depths = py_messages(&summary, "/camera/aligned_depth_to_color/image_raw");
    for (i, f) in got.iter().enumerate() {
        assert_eq!((f.color.width, f.color.height), (160, 120));
        let c = std::fs::read(dir.path().join(colors[i]["data_file"].as_str().unwrap())).unwrap();
        let mine: Vec<u8> = f.color.data.iter().flatten().copied().collect();
        assert!(mine == c, "frame {i} colour differs");
        let d = std::fs::read(dir.path().join(depths[i]["data_file"].as_str().unwrap())).unwrap();
        for (px, b) in f.depth_m.data.iter().zip(d.chunks_exact(2)) {
            let mm = u16::from_le_bytes([b[0], b[1]]);
            assert_eq!(*px, f32::from(mm) / 1000.0);
        }
        let stamp = &colors[i]["fields"]["header"]["stamp"];
        let ns =
            stamp["sec"].as_u64().unwrap() * 1_000_000_000 + stamp["nanosec"].as_u64().unwrap();
        assert_eq!(f.stamp_ns, ns);
        // scripts/make_sample.py scales freiburg1's intrinsics by 1/4.
        assert!((f.intrinsics.fx - 517.3 / 4.0).abs() < 1e-9);
    }
}

fn raw_image(
    stamp_ns: u64,
    encoding: &str,
    w: u32,
    h: u32,
    step: u32,
    data: Vec<u8>,
    big: bool,
) -> Image<'static> {
    Image {
        header: Header {
            stamp: Time::from_ns(stamp_ns),
            frame_id: "cam".into(),
        },
        height: h,
        width: w,
        encoding: encoding.to_string().into(),
        is_bigendian: u8::from(big),
        step,
        data: Cow::Owned(data),
    }
}

/// Every colour encoding (with row padding) and both depth encodings in both byte
/// orders survive writing and reading back; compression choices do not change content.
#[test]
fn every_encoding_round_trips() {
    let (w, h) = (5usize, 3usize);
    let rgb: Vec<[u8; 3]> = (0..w * h)
        .map(|i| [i as u8, (i * 7) as u8, (i * 13) as u8])
        .collect();
    let depth_mm: Vec<u16> = (0..w * h)
        .map(|i| if i % 4 == 0 { 0 } else { 500 + i as u16 * 37 })
        .collect();
    let k = Intrinsics::new(100.0, 101.0, 2.0, 1.0);
    for compression in [
        OutputCompression::None,
        OutputCompression::Zstd,
        OutputCompression::Lz4,
    ] {
        for (enc, bpp) in [
            ("rgb8", 3),
            ("bgr8", 3),
            ("rgba8", 4),
            ("bgra8", 4),
            ("mono8", 1),
        ] {
            for (denc, big) in [
                ("16UC1", false),
                ("16UC1", true),
                ("32FC1", false),
                ("32FC1", true),
            ] {
                let dir = tempfile::tempdir().unwrap();
                let path = dir.path().join("rt.mcap");
                let mut writer = LogWriter::create(&path, compression).unwrap();
                let step = (w * bpp + 3) as u32; // 3 padding bytes per row
                let mut cdata = Vec::new();
                for y in 0..h {
                    for x in 0..w {
                        let [r, g, b] = rgb[y * w + x];
                        match enc {
                            "rgb8" => cdata.extend([r, g, b]),
                            "bgr8" => cdata.extend([b, g, r]),
                            "rgba8" => cdata.extend([r, g, b, 255]),
                            "bgra8" => cdata.extend([b, g, r, 255]),
                            _ => cdata.push(r),
                        }
                    }
                    cdata.extend([0xAA; 3]);
                }
                let mut ddata = Vec::new();
                for &mm in &depth_mm {
                    if denc == "16UC1" {
                        ddata.extend(if big {
                            mm.to_be_bytes()
                        } else {
                            mm.to_le_bytes()
                        });
                    } else {
                        let m = if mm == 0 {
                            f32::NAN
                        } else {
                            f32::from(mm) / 1000.0
                        };
                        ddata.extend(if big {
                            m.to_be_bytes()
                        } else {
                            m.to_le_bytes()
                        });
                    }
                }
                let dbpp = if denc == "16UC1" { 2 } else { 4 };
                for t in 0..3u64 {
                    let stamp = 1_000_000_000 + t * 33_000_000;
                    let c = raw_image(stamp, enc, w as u32, h as u32, step, cdata.clone(), false);
                    writer
                        .write("/cam/color", schema::IMAGE, stamp, &c)
                        .unwrap();
                    let d = raw_image(
                        stamp + 1_000_000,
                        denc,
                        w as u32,
                        h as u32,
                        (w * dbpp) as u32,
                        ddata.clone(),
                        big,
                    );
                    writer
                        .write("/cam/depth", schema::IMAGE, stamp + 1_000_000, &d)
                        .unwrap();
                    writer
                        .write_camera_info("/cam/camera_info", stamp, "cam", (w, h), &k)
                        .unwrap();
                }
                writer.finish().unwrap();
                let got = frames(&path, &RgbdOptions::default());
                assert_eq!(got.len(), 3, "{enc} {denc}");
                for f in &got {
                    let want: Vec<[u8; 3]> = if enc == "mono8" {
                        rgb.iter().map(|p| [p[0]; 3]).collect()
                    } else {
                        rgb.clone()
                    };
                    assert_eq!(f.color, Plane::from_vec(w, h, want).unwrap(), "{enc}");
                    for (got_m, &mm) in f.depth_m.data.iter().zip(&depth_mm) {
                        assert!(
                            (got_m - f32::from(mm) / 1000.0).abs() < 1e-6,
                            "{denc} big={big}"
                        );
                    }
                    assert_eq!(f.intrinsics, k);
                }
            }
        }
    }
}

/// The same messages give byte-identical files.
#[test]
fn writing_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = Vec::new();
    for name in ["a.mcap", "b.mcap"] {
        let path = dir.path().join(name);
        let mut w = LogWriter::create(&path, OutputCompression::Zstd).unwrap();
        let img = Plane::filled(8, 4, [1u8, 2, 3]);
        for t in 0..10 {
            w.write_rgb8("/c", t * 1000, "cam", &img).unwrap();
            w.write_tf(
                "/tf",
                t * 1000,
                "world",
                "cam",
                &rigidflow::camera::Se3::identity(),
            )
            .unwrap();
        }
        w.finish().unwrap();
        bytes.push(std::fs::read(&path).unwrap());
    }
    assert!(bytes[0] == bytes[1]);
}

/// What an iterator over a log yields: each message as (topic, log time, payload
/// length), each damage as its message.
fn listing(iter: rigidflow::log::reader::MessageIter) -> Vec<Result<(String, u64, usize), String>> {
    iter.map(|m| {
        m.map(|m| (m.channel.topic.clone(), m.log_time, m.data.len()))
            .map_err(|e| e.to_string())
    })
    .collect()
}

/// Reading ahead (the scan's several chunks at a time on the pool) yields exactly what
/// reading one chunk at a time does, in the same order, on an intact log and on one with
/// a damaged chunk in the middle (the damage at the same place, the chunks after it
/// still read), with three worker threads so that batches really are parallel.
#[test]
fn reading_ahead_yields_the_same_messages_and_damage_as_reading_one_chunk_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("high.mcap");
    // 320×240: large enough for several chunks.
    synth_ok(&log, ("high", "3", "9"), ("320", "240"), &[]);
    let damaged = dir.path().join("damaged.mcap");
    let mut bytes = std::fs::read(&log).unwrap();
    let at = bytes.len() * 2 / 5;
    for b in &mut bytes[at..at + 64] {
        *b ^= 0x5a;
    }
    std::fs::write(&damaged, &bytes).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    for (path, expect_damage) in [(&log, false), (&damaged, true)] {
        let reader = LogReader::open(path).unwrap();
        let one_by_one = listing(reader.messages().unwrap());
        let ahead = pool.install(|| listing(reader.messages_read_ahead().unwrap()));
        assert_eq!(one_by_one, ahead, "{}", path.display());
        let errors = ahead.iter().filter(|m| m.is_err()).count();
        assert_eq!(
            errors > 0,
            expect_damage,
            "{}: {errors} errors",
            path.display()
        );
        // Messages after the damage were read too.
        let last_ok = ahead.iter().rposition(|m| m.is_ok()).unwrap();
        let first_err = ahead.iter().position(|m| m.is_err());
        assert!(first_err.is_none_or(|e| e < last_ok), "{}", path.display());
    }
}

/// `messages_of` yields the messages of the chosen topics in the same order, with the
/// same times and data byte for byte; the other topics' messages, where they come at
/// all, come without data.
#[test]
fn messages_of_yields_the_chosen_topics_whole_and_no_other_payload() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("mid.mcap");
    synth_ok(&log, ("mid", "4", "3"), ("64", "48"), &[]);
    // The same log without its summary (cut before the footer) is read linearly.
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 9 / 10]).unwrap();
    let chosen = ["/camera/color/image_raw", "/gt/rigidity"];
    let is_chosen = |m: &mcap::Message| chosen.contains(&m.channel.topic.as_str());
    for (path, mode) in [(&log, ReadMode::Indexed), (&cut, ReadMode::Linear)] {
        let reader = LogReader::open(path).unwrap();
        assert_eq!(reader.mode(), mode);
        let all: Vec<_> = reader.messages().unwrap().map_while(Result::ok).collect();
        let some: Vec<_> = reader
            .messages_of(&chosen)
            .unwrap()
            .map_while(Result::ok)
            .collect();
        let want: Vec<_> = all.iter().filter(|m| is_chosen(m)).collect();
        let got: Vec<_> = some.iter().filter(|m| is_chosen(m)).collect();
        assert_eq!(want.len(), got.len());
        for (a, s) in want.iter().zip(&got) {
            assert_eq!(
                (&a.channel.topic, a.log_time, a.sequence, &a.data),
                (&s.channel.topic, s.log_time, s.sequence, &s.data)
            );
        }
        assert!(some
            .iter()
            .filter(|m| !is_chosen(m))
            .all(|m| m.data.is_empty()));
        // Three frames: colour and rigidity on each (the cut log loses some at its end).
        match mode {
            ReadMode::Indexed => assert_eq!(got.len(), 6),
            ReadMode::Linear => assert!(got.len() >= 2, "{}", got.len()),
        }
    }
}

/// synth writes its ground truth in chunks of their own, and reading the RGB-D stream
/// through the index never reads them: with every ground-truth-only chunk damaged, a
/// full read reports the damage while `messages_of` the colour and depth topics reads
/// all their messages without an error, and the frames decode the same.
#[test]
fn reading_the_rgbd_stream_skips_the_ground_truth_chunks_unread() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("high.mcap");
    synth_ok(&log, ("high", "3", "4"), ("64", "48"), &[]);
    let reader = LogReader::open(&log).unwrap();
    let summary = reader.summary().unwrap();
    let topic_of = |id: &u16| summary.channels[id].topic.clone();
    let mut bytes = std::fs::read(&log).unwrap();
    let mut damaged = 0;
    for chunk in &summary.chunk_indexes {
        let topics: Vec<String> = chunk.message_index_offsets.keys().map(topic_of).collect();
        assert!(!topics.is_empty());
        let gt = topics.iter().filter(|t| t.starts_with("/gt/")).count();
        // No chunk mixes the ground truth with the input contract.
        assert!(gt == 0 || gt == topics.len(), "{topics:?}");
        if gt > 0 {
            let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
            bytes[at] ^= 0x5a;
            damaged += 1;
        }
    }
    assert!(damaged >= 3, "{damaged} ground-truth chunks");
    let bad = dir.path().join("bad_gt.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let reader = LogReader::open(&bad).unwrap();
    let full = listing(reader.messages().unwrap());
    assert_eq!(full.iter().filter(|m| m.is_err()).count(), damaged);
    let rgbd = [
        "/camera/color/image_raw",
        "/camera/aligned_depth_to_color/image_raw",
    ];
    let read = listing(reader.messages_of(&rgbd).unwrap());
    assert!(read.iter().all(|m| m.is_ok()), "{read:?}");
    let kept = read
        .iter()
        .flatten()
        .filter(|(topic, _, len)| rgbd.contains(&topic.as_str()) && *len > 0)
        .count();
    assert_eq!(kept, 8, "four frames of colour and depth");
    // The frames decode as from the intact log (the scan reads every chunk, so it
    // reports the damage).
    let intact = frames(&log, &RgbdOptions::default());
    let s = scan(&reader, |_| {}).unwrap();
    assert!(s.damage.is_some());
    let streams = s.rgbd_streams(&bad, &RgbdOptions::default()).unwrap();
    let from_bad: Vec<_> = RgbdReader::new(&reader, &streams)
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(intact.len(), 4);
    assert!(intact == from_bad);
}

/// The scan before a run counts the ground truth from the message index instead of
/// decompressing it: with every ground-truth-only chunk damaged, `scan_input` sees no
/// damage, finds every topic with the counts and log-time ranges of a full scan of the
/// intact log, and pairs the same frames. A chunk whose message index disagrees with its
/// chunk index (one record's channel changed) is read whole instead, so its damage is
/// reported: the index is trusted only where it is consistent.
#[test]
fn the_input_scan_counts_the_ground_truth_from_the_message_index() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("high.mcap");
    synth_ok(&log, ("high", "3", "4"), ("64", "48"), &[]);
    let reader = LogReader::open(&log).unwrap();
    let summary = reader.summary().unwrap();
    let gt_channel = |id: &u16| summary.channels[id].topic.starts_with("/gt/");
    let mut bytes = std::fs::read(&log).unwrap();
    let mut gt_chunks = Vec::new();
    for chunk in &summary.chunk_indexes {
        if chunk.message_index_offsets.keys().all(gt_channel) {
            let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
            bytes[at] ^= 0x5a;
            gt_chunks.push(chunk.clone());
        }
    }
    assert!(
        gt_chunks.len() >= 3,
        "{} ground-truth chunks",
        gt_chunks.len()
    );
    let bad = dir.path().join("bad_gt.mcap");
    std::fs::write(&bad, &bytes).unwrap();

    let options = RgbdOptions::default();
    let full = scan(&reader, |_| {}).unwrap();
    let bad_reader = LogReader::open(&bad).unwrap();
    let counted = scan_input(&bad_reader, &options, |_| {}).unwrap();
    assert!(counted.damage.is_none(), "{:?}", counted.damage);
    assert_eq!(counted.messages_read, full.messages_read);
    // Per topic: name, count, log-time range.
    let shape = |s: &rigidflow::log::scan::LogScan| {
        s.topics
            .iter()
            .map(|t| (t.topic.clone(), t.message_count, t.log_time_range_ns))
            .collect::<Vec<_>>()
    };
    assert_eq!(shape(&counted), shape(&full));
    assert!(full.topics.iter().any(|t| t.topic == "/gt/rigidity"));
    let want = full.rgbd_streams(&log, &options).unwrap();
    let got = counted.rgbd_streams(&bad, &options).unwrap();
    assert_eq!(want.pairs, got.pairs);

    // One ground-truth chunk's first message index record now names another channel.
    let chunk = &gt_chunks[1];
    let (&id, &at) = chunk.message_index_offsets.iter().next().unwrap();
    let other = *chunk
        .message_index_offsets
        .keys()
        .find(|&&c| c != id)
        .expect("a ground-truth chunk with two topics");
    let at = at as usize + 9;
    assert_eq!(u16::from_le_bytes([bytes[at], bytes[at + 1]]), id);
    bytes[at..at + 2].copy_from_slice(&other.to_le_bytes());
    let inconsistent = dir.path().join("inconsistent.mcap");
    std::fs::write(&inconsistent, &bytes).unwrap();
    let s = scan_input(&LogReader::open(&inconsistent).unwrap(), &options, |_| {}).unwrap();
    let damage = s
        .damage
        .expect("the chunk read whole is damaged")
        .to_string();
    assert!(
        damage.contains(&format!("chunk at byte {}", chunk.chunk_start_offset)),
        "{damage}"
    );
}
