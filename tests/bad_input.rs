//! Damaged and hostile logs: never a panic, a truncated log is read up to the damage
//! (exit 3, saying how much was read), garbage is one clear error line (exit 1).

mod common;
use common::*;
use std::path::Path;

fn imported_tum(dir: &Path, compression: &str) -> std::path::PathBuf {
    let out = dir.join(format!("tum-{compression}.mcap"));
    import_ok(
        "tum",
        "tum-fr1-static",
        &out,
        &["--compression", compression],
    );
    out
}

/// Truncation at many offsets (inside the magic, the header, chunks and the summary), for
/// compressed and uncompressed chunks: exit 1 when nothing could be read, else exit 3
/// with the count of what was read; the file name is in every error.
#[test]
fn truncated_logs_are_read_up_to_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    for compression in ["none", "zstd"] {
        let log = imported_tum(dir.path(), compression);
        let bytes = std::fs::read(&log).unwrap();
        let cut_path = dir.path().join("cut.mcap");
        let n = bytes.len();
        let mut saw_loss = false;
        for cut in [
            0,
            3,
            8,
            20,
            60,
            200,
            5000,
            n / 4,
            n / 3,
            n / 2,
            2 * n / 3,
            n - 500,
            n - 60,
            n - 9,
            n - 1,
        ] {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            let run = rigidflow(&["inspect", cut_path.to_str().unwrap()]);
            assert!(
                run.code == 1 || run.code == 3,
                "cut {cut}: exit {}\n{}",
                run.code,
                run.stderr
            );
            assert!(run.stderr.contains("cut.mcap"), "cut {cut}: {}", run.stderr);
            if run.code == 3 {
                saw_loss = true;
                assert!(run.stderr.contains("data loss"), "{}", run.stderr);
                assert!(
                    run.stderr.contains("messages ("),
                    "says how much it read: {}",
                    run.stderr
                );
            } else {
                assert_eq!(
                    run.stderr.lines().count(),
                    1,
                    "one clear line: {}",
                    run.stderr
                );
            }
        }
        assert!(saw_loss, "some cut must leave readable messages");
    }
}

/// Garbage, empty files, and flipped bytes inside chunks never panic.
#[test]
fn garbage_and_flipped_bytes_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("garbage.mcap");
    std::fs::write(&g, b"this is not an mcap file at all, just text\n").unwrap();
    let run = rigidflow(&["inspect", g.to_str().unwrap()]);
    assert_eq!(run.code, 1);
    assert!(
        run.stderr.contains("garbage.mcap: not an MCAP file"),
        "{}",
        run.stderr
    );
    std::fs::write(&g, b"").unwrap();
    assert_eq!(rigidflow(&["inspect", g.to_str().unwrap()]).code, 1);

    let log = imported_tum(dir.path(), "none");
    let bytes = std::fs::read(&log).unwrap();
    let bad = dir.path().join("flipped.mcap");
    // Deterministic spread of offsets over the whole file.
    for k in 1..40 {
        let mut b = bytes.clone();
        let at = (k * 7919 * 131) % b.len();
        b[at] ^= 0xFF;
        std::fs::write(&bad, &b).unwrap();
        let run = rigidflow(&["inspect", bad.to_str().unwrap()]);
        assert!(
            [0, 1, 3].contains(&run.code),
            "flip at {at}: exit {}",
            run.code
        );
    }
}

/// A colour topic in an encoding rigidflow does not read: every frame is reported with
/// the file, topic, message index and encoding; process finishes with exit 3 and no
/// pair, never a silently wrong result.
#[test]
fn unknown_encoding_names_topic_message_and_encoding() {
    use rigidflow::camera::Intrinsics;
    use rigidflow::frame::Plane;
    use rigidflow::log::ros::{Header, Image, Time};
    use rigidflow::log::{schema, LogWriter, OutputCompression};
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("yuv.mcap");
    let mut w = LogWriter::create(&log, OutputCompression::None).unwrap();
    let k = Intrinsics::new(50.0, 50.0, 3.5, 2.5);
    for t in 0..3u64 {
        let stamp = 1_000_000_000 + t * 33_000_000;
        let img = Image {
            header: Header {
                stamp: Time::from_ns(stamp),
                frame_id: "cam".into(),
            },
            height: 6,
            width: 8,
            encoding: "yuv422".into(),
            is_bigendian: 0,
            step: 16,
            data: vec![128u8; 96].into(),
        };
        w.write("/cam/color", schema::IMAGE, stamp, &img).unwrap();
        w.write_depth_16uc1("/cam/depth", stamp, "cam", &Plane::filled(8, 6, 1.0))
            .unwrap();
        w.write_camera_info("/cam/camera_info", stamp, "cam", (8, 6), &k)
            .unwrap();
    }
    w.finish().unwrap();
    let out = dir.path().join("out.mcap");
    let run = process_run(&log, &out, &["--color-topic", "/cam/color"]);
    assert_eq!(run.code, 3, "{}", run.stderr);
    assert!(
        run.stderr.contains(
            "yuv.mcap: topic /cam/color, message 0: unsupported colour encoding `yuv422`"
        ),
        "{}",
        run.stderr
    );
    assert!(run.stdout.contains(": 0 pairs"), "{}", run.stdout);
}
