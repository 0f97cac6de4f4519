//! `rigidflow import` on the real data-set folders, read back by Foxglove's Python reader
//! (an independent decoder of the ros2msg schemas and CDR that rigidflow writes).

mod common;
use common::*;
use std::path::Path;

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

fn png16(path: &Path) -> Vec<u16> {
    match image::open(path).expect("depth png") {
        image::DynamicImage::ImageLuma16(l) => l.into_raw(),
        other => panic!("{} is {:?}", path.display(), other.color()),
    }
}

fn u16s(bytes: &[u8]) -> Vec<u16> {
    bytes
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect()
}

/// A TUM import read back by Foxglove's reader has exactly the colour of the PNGs and
/// depth within 1 mm of PNG / 5000 (the foundation check), with TUM's own stamps.
#[test]
fn tum_import_round_trips_through_the_python_reader() {
    let dir = tmp();
    let out = dir.path().join("tum.mcap");
    let tum = shared_data("tum-fr1-static");
    import_ok("tum", "tum-fr1-static", &out, &[]);
    let py = dir.path().join("py");
    let summary = read_with_python(&out, &py);
    assert_eq!(summary["profile"], "ros2");
    let colors = py_messages(&summary, "/camera/color/image_raw");
    let depths = py_messages(&summary, "/camera/aligned_depth_to_color/image_raw");
    assert_eq!((colors.len(), depths.len()), (5, 5));
    assert_eq!(py_messages(&summary, "/camera/color/camera_info").len(), 5);

    let rgb_txt = std::fs::read_to_string(tum.join("rgb.txt")).unwrap();
    let rgb_files: Vec<&str> = rgb_txt.lines().filter(|l| !l.starts_with('#')).collect();
    for (msg, line) in colors.iter().zip(&rgb_files) {
        let (stamp, file) = line.split_once(' ').unwrap();
        let f = &msg["fields"];
        assert_eq!(f["encoding"], "rgb8");
        let (sec, frac) = stamp.split_once('.').unwrap();
        assert_eq!(
            f["header"]["stamp"]["sec"].as_u64().unwrap().to_string(),
            sec
        );
        assert_eq!(
            f["header"]["stamp"]["nanosec"].as_u64().unwrap(),
            frac.parse::<u64>().unwrap() * 1000
        );
        let bytes = std::fs::read(py.join(msg["data_file"].as_str().unwrap())).unwrap();
        let want = image::open(tum.join(file)).unwrap().into_rgb8().into_raw();
        assert!(bytes == want, "colour of {file} differs from the PNG");
    }
    let depth_txt = std::fs::read_to_string(tum.join("depth.txt")).unwrap();
    let depth_files: Vec<&str> = depth_txt.lines().filter(|l| !l.starts_with('#')).collect();
    for (msg, line) in depths.iter().zip(&depth_files) {
        let file = line.split_once(' ').unwrap().1;
        assert_eq!(msg["fields"]["encoding"], "16UC1");
        let mm = u16s(&std::fs::read(py.join(msg["data_file"].as_str().unwrap())).unwrap());
        let raw = png16(&tum.join(file));
        assert_eq!(mm.len(), raw.len());
        let worst = mm
            .iter()
            .zip(&raw)
            .map(|(&m, &r)| (f64::from(m) / 1000.0 - f64::from(r) / 5000.0).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 0.0005 + 1e-9,
            "depth of {file} off by {worst} m (> 0.5 mm rounding)"
        );
        assert!(
            raw.iter().filter(|&&r| r == 0).count() > 0,
            "real Kinect data has holes"
        );
        assert!(
            mm.iter().zip(&raw).all(|(&m, &r)| (m == 0) == (r == 0)),
            "holes stay holes"
        );
    }
}

/// Importing the same folder twice gives byte-identical logs (no clock, no host name).
#[test]
fn import_is_deterministic() {
    let dir = tmp();
    let mut files = Vec::new();
    for name in ["a.mcap", "b.mcap"] {
        let out = dir.path().join(name);
        import_ok("tum", "tum-fr1-static", &out, &[]);
        files.push(std::fs::read(out).unwrap());
    }
    assert!(files[0] == files[1], "two imports differ");
}

/// Redwood: poses from trajectory.log go to /tf as world_from_camera, intrinsics from
/// the JSON, depth millimetres exact.
#[test]
fn redwood_import_carries_the_trajectory() {
    let dir = tmp();
    let out = dir.path().join("rw.mcap");
    let rw = shared_data("redwood-static");
    let run = import_ok("redwood", "redwood-static", &out, &[]);
    assert!(run.stdout.contains("5 poses"), "{}", run.stdout);
    let py = dir.path().join("py");
    let summary = read_with_python(&out, &py);
    let info = &py_messages(&summary, "/camera/color/camera_info")[0]["fields"];
    let k: Vec<f64> = info["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(k, vec![525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]);
    let tf = py_messages(&summary, "/tf");
    assert_eq!(tf.len(), 5);
    // Frame 0 of trajectory.log, row by row: compare the quaternion's matrix.
    let t = &tf[0]["fields"]["transforms"][0]["transform"];
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        t["rotation"]["w"].as_f64().unwrap(),
        t["rotation"]["x"].as_f64().unwrap(),
        t["rotation"]["y"].as_f64().unwrap(),
        t["rotation"]["z"].as_f64().unwrap(),
    ));
    let text = std::fs::read_to_string(rw.join("trajectory.log")).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .take(3)
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    let r = q.to_rotation_matrix();
    for i in 0..3 {
        for j in 0..3 {
            assert!((r[(i, j)] - rows[i][j]).abs() < 1e-6, "R[{i}][{j}]");
        }
    }
    assert!((t["translation"]["z"].as_f64().unwrap() - rows[2][3]).abs() < 1e-12);
    let depth = py_messages(&summary, "/camera/aligned_depth_to_color/image_raw");
    let mm = u16s(&std::fs::read(py.join(depth[2]["data_file"].as_str().unwrap())).unwrap());
    assert!(
        mm == png16(&rw.join("depth/00002.png")),
        "millimetres are copied exactly"
    );
}

/// Sintel: depth goes out as 32FC1 metres, bit-exact to the .dpt; without a .cam the
/// intrinsics must be given, and the error says so.
#[test]
fn sintel_import_needs_intrinsics_and_keeps_depth_exact() {
    let dir = tmp();
    let out = dir.path().join("si.mcap");
    let si = shared_data("sintel-market_5");
    let run = rigidflow(&[
        "import",
        "sintel",
        si.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1);
    assert!(run.stderr.contains("--fx --fy --cx --cy"), "{}", run.stderr);
    assert!(!out.exists(), "no output on failure");
    let args = [
        "import",
        "sintel",
        si.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    let k = [
        "--fx", "1120", "--fy", "1120", "--cx", "511.5", "--cy", "217.5",
    ];
    let run = rigidflow(&[&args[..], &k[..]].concat());
    assert_eq!(run.code, 0, "{}", run.stderr);
    let py = dir.path().join("py");
    let summary = read_with_python(&out, &py);
    let depth = py_messages(&summary, "/camera/aligned_depth_to_color/image_raw");
    assert_eq!(depth[0]["fields"]["encoding"], "32FC1");
    let bytes = std::fs::read(py.join(depth[0]["data_file"].as_str().unwrap())).unwrap();
    let dpt = std::fs::read(si.join("frame_0011.dpt")).unwrap();
    assert_eq!(bytes.len(), dpt.len() - 12);
    assert!(bytes == dpt[12..], "depth floats copied bit for bit");
}

/// A folder of the wrong kind is one clear line naming it.
#[test]
fn wrong_folder_is_a_clear_error() {
    let dir = tmp();
    let out = dir.path().join("x.mcap");
    let rw = shared_data("redwood-static");
    let run = rigidflow(&[
        "import",
        "tum",
        rw.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1);
    assert!(
        run.stderr
            .contains("not a TUM RGB-D folder: it has no rgb.txt"),
        "{}",
        run.stderr
    );
    assert!(run.stderr.contains("redwood-static"));
}
