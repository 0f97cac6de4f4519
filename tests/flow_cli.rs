//! `rigidflow flow` on a real image moved by a known amount: the .flo it writes is read
//! back with rigidflow's reader and must hold that motion.

mod common;
use common::*;

/// A real photo (Redwood colour frame) shifted by (+3, -2) pixels: DIS medium recovers the
/// shift to well under half a pixel inside the image; `--bench` prints `median_ms=`.
#[test]
fn flow_of_a_shifted_photo() {
    let dir = tempfile::tempdir().unwrap();
    let src = image::open(shared_data("redwood-static/color/00000.jpg"))
        .unwrap()
        .into_rgb8();
    let (w, h) = (src.width(), src.height());
    let shifted = image::RgbImage::from_fn(w, h, |x, y| {
        // Pixel (x, y) of frame 0 appears at (x + 3, y - 2) in frame 1.
        let (sx, sy) = (
            (x as i64 - 3).clamp(0, w as i64 - 1),
            (y as i64 + 2).clamp(0, h as i64 - 1),
        );
        *src.get_pixel(sx as u32, sy as u32)
    });
    let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
    src.save(&a).unwrap();
    shifted.save(&b).unwrap();
    let (flo, bwd, png) = (
        dir.path().join("f.flo"),
        dir.path().join("b.flo"),
        dir.path().join("f.png"),
    );
    let run = rigidflow(&[
        "flow",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "-o",
        flo.to_str().unwrap(),
        "--backward",
        bwd.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
        "--bench",
        "2",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let ms: f64 = run
        .stdout
        .lines()
        .find_map(|l| l.strip_prefix("median_ms="))
        .unwrap()
        .parse()
        .unwrap();
    assert!(ms > 0.0);
    let fwd = rigidflow::flow::read_flo(std::fs::File::open(&flo).unwrap()).unwrap();
    let back = rigidflow::flow::read_flo(std::fs::File::open(&bwd).unwrap()).unwrap();
    let mut errs = Vec::new();
    for y in 20..h as usize - 20 {
        for x in 20..w as usize - 20 {
            let [du, dv] = *fwd.at(x, y);
            errs.push(((du - 3.0).powi(2) + (dv + 2.0).powi(2)).sqrt());
            let [bu, bv] = *back.at(x, y);
            errs.push(((bu + 3.0).powi(2) + (bv - 2.0).powi(2)).sqrt());
        }
    }
    let mean = errs.iter().sum::<f32>() / errs.len() as f32;
    assert!(mean < 0.3, "mean end-point error {mean} px");
    assert_eq!(image::open(&png).unwrap().width(), w);
}

/// Images of different sizes are one clear error.
#[test]
fn images_of_different_sizes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
    image::RgbImage::new(32, 24).save(&a).unwrap();
    image::RgbImage::new(30, 24).save(&b).unwrap();
    let out = dir.path().join("f.flo");
    let run = rigidflow(&[
        "flow",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1);
    assert!(run.stderr.contains("is 32×24 but"), "{}", run.stderr);
}
