//! `rigidflow process` on the real Sintel pair (`../shared/data/sintel-market_5`, frames
//! 11 → 12) against evidence that does not come from rigidflow: the image motion of the far
//! static background, found by brute-force block matching of the two PNGs, and Sintel's
//! own camera data one frame earlier.

mod common;
use common::*;
use rigidflow::camera::Se3;
use rigidflow::eval::relative_pose_error;
use rigidflow::import::se3_from_rows;
use std::path::Path;

const W: usize = 1024;
const H: usize = 436;
const FX: f64 = 1120.0;
const CX: f64 = 511.5;
const CY: f64 = 217.5;

/// The two-view transform the reference implementation printed for this pair (the data
/// folder's README), frame-11 camera coordinates → frame-12, row-major 3 × 4.
const REFERENCE_CAM1_FROM_CAM0: [[f64; 4]; 3] = [
    [0.99974869, 0.01963792, -0.01081263, -0.04639582],
    [-0.01937608, 0.9995287, 0.02381045, -0.05028503],
    [0.01127512, -0.02359496, 0.99965802, 0.44513745],
];

/// Sintel's camera extrinsics (world → camera, row-major 3 × 4) of market_5 frames 10 and
/// 11, from the `camdata_left/frame_0010.cam` and `frame_0011.cam` that the authors'
/// repository (NVlabs/learningrigidity, `data/market_5/`) ships beside this pair's images:
/// the nearest ground-truth camera motion there is for it (frame 12's is not shipped).
const SINTEL_WORLD_TO_CAMERA_10: [[f64; 4]; 3] = [
    [
        -0.9547271635972746,
        0.29735313873353003,
        -0.008778188502784135,
        7.489124323820145,
    ],
    [
        -0.0012813777013689174,
        -0.03361857003121402,
        -0.9994339934228811,
        0.7882128504799435,
    ],
    [
        -0.29747998586253194,
        -0.9541755010274834,
        0.03247758464946544,
        -26.658490307551965,
    ],
];
const SINTEL_WORLD_TO_CAMERA_11: [[f64; 4]; 3] = [
    [
        -0.9540602497539686,
        0.2994849623973105,
        -0.008829830744389772,
        7.51143949895767,
    ],
    [
        -0.002563017695698768,
        -0.037627344477593035,
        -0.9992885705137163,
        0.6694220719290149,
    ],
    [
        -0.29960417255478866,
        -0.9533586828792422,
        0.036666338151808524,
        -26.48788207293372,
    ],
];

/// A row-major 3 × 4 `[R | t]` as a rigid transform.
fn se3(m: &[[f64; 4]; 3]) -> Se3 {
    se3_from_rows(&[m[0], m[1], m[2], [0.0, 0.0, 0.0, 1.0]]).expect("a rigid transform")
}

fn luma(path: &Path) -> Vec<f64> {
    let rgb = image::open(path).unwrap().into_rgb8();
    assert_eq!((rgb.width() as usize, rgb.height() as usize), (W, H));
    rgb.pixels()
        .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
        .collect()
}

fn dpt(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap();
    bytes[12..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The integer displacement of the 21 × 21 patch of `a` at (x, y) that best matches `b`
/// (zero-mean SSD, ±40 px), when the match is good (SSD under a tenth of the patch
/// variance) and the patch has texture.
fn block_match(a: &[f64], b: &[f64], x: usize, y: usize) -> Option<(f64, f64)> {
    const R: isize = 10;
    const SEARCH: isize = 40;
    let patch = |img: &[f64], cx: isize, cy: isize| -> Option<Vec<f64>> {
        if cx < R || cy < R || cx + R >= W as isize || cy + R >= H as isize {
            return None;
        }
        let mut v = Vec::with_capacity(441);
        for yy in cy - R..=cy + R {
            for xx in cx - R..=cx + R {
                v.push(img[yy as usize * W + xx as usize]);
            }
        }
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        v.iter_mut().for_each(|p| *p -= mean);
        Some(v)
    };
    let p = patch(a, x as isize, y as isize)?;
    let variance = p.iter().map(|v| v * v).sum::<f64>() / p.len() as f64;
    if variance < 16.0 {
        return None;
    }
    let mut best = (f64::INFINITY, 0, 0);
    for dy in -SEARCH..=SEARCH {
        for dx in -SEARCH..=SEARCH {
            let Some(q) = patch(b, x as isize + dx, y as isize + dy) else {
                continue;
            };
            let ssd = p
                .iter()
                .zip(&q)
                .map(|(u, v)| (u - v) * (u - v))
                .sum::<f64>()
                / 441.0;
            if ssd < best.0 {
                best = (ssd, dx, dy);
            }
        }
    }
    (best.0 < 0.1 * variance).then_some((best.1 as f64, best.2 as f64))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// On the far static background (every pixel of the patch deeper than 8 m; the dragon and
/// the person are nearer), the ego-motion flow of the camera motion `process` estimates
/// agrees with the block-matched image motion to about half a pixel (median), while the
/// reference implementation's printed transform predicts a motion 20-37 px away from it
/// at every matched point: its 1.9° rotation alone would move distant points by ~35 px,
/// and they move 6-10 px. So the "within 1° and 2 cm of the reference" cannot be
/// met by a pose that explains these frames with these intrinsics; this test holds the
/// pose to the images instead.
///
/// The camera's own motion one frame earlier, from Sintel's camera data (frames 10 → 11),
/// is 0.16 m forward and 0.27°. Its ego-motion flow on the same background points is within
/// 3 px of the block match (1.6 px median when written): the camera moves smoothly, so it
/// stands in for the missing frame-12 data. The pose `process` estimates for 11 → 12 is
/// within 1 cm and 0.2° of it (2.5 mm and 0.08° when written), the reference's 29 cm and
/// 1.7° away.
#[test]
fn sintel_camera_motion_explains_the_far_background_and_the_reference_pose_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let si = shared_data("sintel-market_5");
    let log = dir.path().join("sintel.mcap");
    let k = [
        "--fx", "1120", "--fy", "1120", "--cx", "511.5", "--cy", "217.5",
    ];
    import_ok("sintel", "sintel-market_5", &log, &k);
    let out = dir.path().join("out.mcap");
    process_ok(&log, &out, &["--outputs", "all"]);
    let py = dir.path().join("py");
    let summary = read_with_python(&out, &py);
    let ego_msg = &py_messages(&summary, "/rigidflow/ego_flow")[0];
    let ego: Vec<f32> = std::fs::read(py.join(ego_msg["data_file"].as_str().unwrap()))
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(ego.len(), W * H * 2);

    let (a, b) = (
        luma(&si.join("frame_0011.png")),
        luma(&si.join("frame_0012.png")),
    );
    let depth = dpt(&si.join("frame_0011.dpt"));
    // The ego-motion flow at (x, y) of a camera motion.
    let ego_of = |c1: &Se3, x: usize, y: usize| {
        let z = depth[y * W + x] as f64;
        let p = c1 * nalgebra::Point3::new((x as f64 - CX) / FX * z, (y as f64 - CY) / FX * z, z);
        (
            p.x / p.z * FX + CX - x as f64,
            p.y / p.z * FX + CY - y as f64,
        )
    };
    let reference_c1 = se3(&REFERENCE_CAM1_FROM_CAM0);
    let sintel = se3(&SINTEL_WORLD_TO_CAMERA_11) * se3(&SINTEL_WORLD_TO_CAMERA_10).inverse();
    let mut earlier = Vec::new();
    let (mut ours, mut reference) = (Vec::new(), Vec::new());
    for y in (20..200).step_by(16) {
        for x in (20..560).step_by(16) {
            let far =
                (y - 10..=y + 10).all(|yy| (x - 10..=x + 10).all(|xx| depth[yy * W + xx] >= 8.0));
            if !far {
                continue;
            }
            let Some((mx, my)) = block_match(&a, &b, x, y) else {
                continue;
            };
            let i = (y * W + x) * 2;
            let (ex, ey) = (ego[i] as f64, ego[i + 1] as f64);
            ours.push((ex - mx).hypot(ey - my));
            let (rx, ry) = ego_of(&reference_c1, x, y);
            reference.push((rx - mx).hypot(ry - my));
            let (sx, sy) = ego_of(&sintel, x, y);
            earlier.push((sx - mx).hypot(sy - my));
        }
    }
    assert!(ours.len() >= 40, "{} matched background points", ours.len());
    let closest_reference = reference.iter().copied().fold(f64::INFINITY, f64::min);
    let (ours, reference, earlier) = (median(ours), median(reference), median(earlier));
    assert!(ours < 1.5, "median |ego flow − block match| {ours:.2} px");
    assert!(
        reference > 15.0 && closest_reference > 10.0,
        "the reference pose's ego flow is {reference:.1} px from the block match (median), {closest_reference:.1} at best"
    );
    assert!(
        earlier < 3.0,
        "Sintel's motion of frames 10 → 11 is {earlier:.2} px from this pair's background motion"
    );

    let c1 = &py_messages(&summary, "/rigidflow/camera_motion")[0]["fields"]["transform"];
    let value = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    let (tr, q) = (&c1["translation"], &c1["rotation"]);
    let estimated = Se3::from_parts(
        nalgebra::Vector3::new(value(tr, "x"), value(tr, "y"), value(tr, "z")).into(),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            value(q, "w"),
            value(q, "x"),
            value(q, "y"),
            value(q, "z"),
        )),
    );
    let our_error = relative_pose_error(&estimated, &sintel);
    let (dt_m, dr_deg) = (our_error.translation_m, our_error.rotation_deg);
    assert!(
        dt_m < 0.01 && dr_deg < 0.2,
        "{dt_m:.4} m, {dr_deg:.3}° from Sintel's camera motion of frames 10 → 11"
    );
    let reference_error = relative_pose_error(&reference_c1, &sintel);
    let (ref_dt_m, ref_dr_deg) = (reference_error.translation_m, reference_error.rotation_deg);
    assert!(
        ref_dt_m > 0.2 && ref_dr_deg > 1.0,
        "{ref_dt_m:.3} m, {ref_dr_deg:.2}°"
    );
}
