//! RTN inference and model files (paper section 4.1; run as the authors'
//! `run_inference.py` does): the network runs on (t, t+1) and on (t+1, t), the forward
//! pass giving the camera motion `cam1_from_cam0` (the refinement's initial pose) and
//! frame t's rigidity, the backward pass frame t+1's rigidity. The full-resolution logits
//! are bilinearly resampled to the input image size. Frame t's mask holds the rigid
//! class's probability (softmax of the two logits) in 0-255, at least 128 exactly where
//! the rigid logit is larger, so that [`crate::refine::is_rigid`] reads the network's own
//! decision and the output stage can apply a calibrated one
//! (`PoseConfig::output_rigid_from`); frame t+1's, which only the pose stage reads, holds
//! the decision (255 rigid, 0 moving).
//!
//! Model files are safetensors holding every parameter under the released model's names
//! plus `rtn.config` = `[width_multiplier, input_width, input_height]`.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};

use super::encode::{encode_frame, stack_pairs, EncodedFrame};
use super::engine::InferenceEngine;
use super::euler::pose_from_vector;
use super::network::Rtn;
use super::{RtnConfig, RtnError, RIGID_CLASS};
use crate::camera::Se3;
use crate::frame::{Mask, Plane, RgbdFrame};

/// Largest side of the output pass's network input, pixels (far above any useful size;
/// it keeps a typo from allocating gigabytes).
pub const MAX_OUTPUT_SIDE: usize = 2048;

/// Name of the configuration tensor in a model file.
const CONFIG_TENSOR: &str = "rtn.config";

/// What the RTN predicts for a pair of frames.
#[derive(Clone, Debug, PartialEq)]
pub struct RtnOutput {
    /// Camera motion from frame t to t+1 (`p1 = cam1_from_cam0 * p0`).
    pub cam1_from_cam0: Se3,
    /// Rigidity of frame t's pixels at its resolution: the rigid probability × 255
    /// (255 surely static, 0 surely moving; ≥ 128 where the network calls it rigid).
    pub rigidity0: Mask,
    /// Rigidity of frame t+1's pixels (from the backward pass): 255 rigid, 0 moving. Only
    /// the pose stage reads it, at the network's decision, so it is not graded.
    pub rigidity1: Mask,
    /// Frame t's rigidity from one more forward pass at a larger network input
    /// ([`RtnModel::with_output_size`]), graded the same way; `None` without that pass.
    /// Sharper at object boundaries, it is meant for the output mask only: the pose stage
    /// keeps `rigidity0`, the input size the network was trained at.
    pub output_rigidity0: Option<Mask>,
}

/// A trained RTN ready for inference.
pub struct RtnModel {
    net: Rtn,
    /// The CPU inference form of `net` (its parameters rearranged once); `None` when the
    /// network lives on a GPU, where candle runs it.
    engine: Option<InferenceEngine>,
    /// Network input (width, height) of the extra forward pass for the output mask.
    output_size: Option<(usize, usize)>,
    /// The grading of frame t's masks, tabulated once.
    grade: GradeTable,
}

impl RtnModel {
    /// Wraps a network (a snapshot of its parameters for CPU inference: a network
    /// trained further afterwards needs a new model).
    pub fn new(net: Rtn) -> Result<Self, RtnError> {
        let engine = if net.device().is_cpu() {
            Some(InferenceEngine::new(net.config(), &net.tensors()?)?)
        } else {
            None
        };
        Ok(Self {
            net,
            engine,
            output_size: None,
            grade: GradeTable::new(),
        })
    }

    /// Also runs the forward direction at a network input of `width × height` and
    /// returns frame t's mask from it as [`RtnOutput::output_rigidity0`] (`None`: no
    /// extra pass). The network is fully convolutional, so it runs at any size; at a
    /// larger one than it was trained at its masks follow object boundaries more closely
    /// (models/EXPERIMENTS.md), its pose less well, which is why the pose keeps the
    /// trained size.
    pub fn with_output_size(mut self, size: Option<(usize, usize)>) -> Result<Self, RtnError> {
        if let Some((w, h)) = size {
            if !(1..=MAX_OUTPUT_SIDE).contains(&w) || !(1..=MAX_OUTPUT_SIDE).contains(&h) {
                return Err(RtnError::InvalidInput(format!(
                    "output pass size {w}×{h}: each side must be 1-{MAX_OUTPUT_SIDE} pixels"
                )));
            }
        }
        self.output_size = size;
        Ok(self)
    }

    /// The input size of the extra forward pass for the output mask, if any.
    pub fn output_size(&self) -> Option<(usize, usize)> {
        self.output_size
    }

    /// The network.
    pub fn network(&self) -> &Rtn {
        &self.net
    }

    /// The network's shape.
    pub fn config(&self) -> &RtnConfig {
        self.net.config()
    }

    /// The model with its network on `device` (inference there; CPU by default).
    pub fn to_device(self, device: &Device) -> Result<Self, RtnError> {
        Self::new(self.net.to_device(device)?)
    }

    /// Reads a model file written by [`RtnModel::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self, RtnError> {
        let tensors = candle_core::safetensors::load(path.as_ref(), &Device::Cpu)?;
        Self::from_named(tensors)
    }

    /// A model from the tensors of a model file (already read into memory).
    pub fn from_named(mut tensors: HashMap<String, Tensor>) -> Result<Self, RtnError> {
        let cfg = tensors
            .remove(CONFIG_TENSOR)
            .ok_or_else(|| RtnError::InvalidModel(format!("missing {CONFIG_TENSOR}")))?;
        let v: Vec<f32> = cfg.flatten_all()?.to_vec1()?;
        let [m, w, h] = v.as_slice() else {
            return Err(RtnError::InvalidModel(format!(
                "{CONFIG_TENSOR} is not 3 values"
            )));
        };
        if !(w.fract() == 0.0 && h.fract() == 0.0 && *w > 0.0 && *h > 0.0) {
            return Err(RtnError::InvalidModel("non-integer input size".into()));
        }
        let config = RtnConfig {
            width_multiplier: *m,
            input_width: *w as usize,
            input_height: *h as usize,
        };
        let named: BTreeMap<String, Tensor> = tensors.into_iter().collect();
        Self::new(Rtn::from_tensors(config, named)?)
    }

    /// Writes the model as safetensors (parameters, running statistics, shape).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), RtnError> {
        let mut tensors = BTreeMap::new();
        for (name, t) in self.net.tensors()? {
            tensors.insert(name, t.to_device(&Device::Cpu)?);
        }
        let c = self.net.config();
        tensors.insert(
            CONFIG_TENSOR.to_string(),
            Tensor::new(
                &[
                    c.width_multiplier,
                    c.input_width as f32,
                    c.input_height as f32,
                ],
                &Device::Cpu,
            )?,
        );
        let tensors: HashMap<String, Tensor> = tensors.into_iter().collect();
        candle_core::safetensors::save(&tensors, path.as_ref())?;
        Ok(())
    }

    /// Camera motion and both frames' rigidity for a pair (frames of equal size, any
    /// size; the network runs at its configured input size).
    pub fn infer(&self, frame0: &RgbdFrame, frame1: &RgbdFrame) -> Result<RtnOutput, RtnError> {
        let (w, h) = (frame0.color.width, frame0.color.height);
        if (frame1.color.width, frame1.color.height) != (w, h) {
            return Err(RtnError::InvalidInput(
                "the two frames differ in size".into(),
            ));
        }
        let c = self.net.config();
        let (nw, nh) = (c.input_width, c.input_height);
        let e0 = encode_frame(&frame0.color, &frame0.depth_m, &frame0.intrinsics, nw, nh)?;
        let e1 = encode_frame(&frame1.color, &frame1.depth_m, &frame1.intrinsics, nw, nh)?;
        let (pose, margin) = match &self.engine {
            Some(engine) => {
                // Both directions at once on the CPU: t → t+1 and t+1 → t.
                let forward = [e0.data.as_slice(), &e1.data].concat();
                let backward = [e1.data.as_slice(), &e0.data].concat();
                let (f, b) = rayon::join(
                    || engine.run(&forward, nw, nh),
                    || engine.run(&backward, nw, nh),
                );
                let (f, b) = (f?, b?);
                (f.pose, [f.margin, b.margin].concat())
            }
            None => self.infer_candle(&e0, &e1)?,
        };
        let cam1_from_cam0 = pose_from_vector(&pose.map(|v| v as f64));
        let plane = nw * nh;
        let grade = |v| self.grade.of(v);
        let output_rigidity0 = match self.output_size {
            Some((ow, oh)) => {
                let margin = self.forward_margin(frame0, frame1, ow, oh)?;
                Some(resample_mask(&margin, ow, oh, w, h, grade))
            }
            None => None,
        };
        Ok(RtnOutput {
            cam1_from_cam0,
            rigidity0: resample_mask(&margin[..plane], nw, nh, w, h, grade),
            rigidity1: resample_mask(&margin[plane..2 * plane], nw, nh, w, h, decided),
            output_rigidity0,
        })
    }

    /// The rigidity margin of the forward direction (t → t+1) at a network input of
    /// `nw × nh`.
    fn forward_margin(
        &self,
        frame0: &RgbdFrame,
        frame1: &RgbdFrame,
        nw: usize,
        nh: usize,
    ) -> Result<Vec<f32>, RtnError> {
        let e0 = encode_frame(&frame0.color, &frame0.depth_m, &frame0.intrinsics, nw, nh)?;
        let e1 = encode_frame(&frame1.color, &frame1.depth_m, &frame1.intrinsics, nw, nh)?;
        match &self.engine {
            Some(engine) => Ok(engine
                .run(&[e0.data.as_slice(), &e1.data].concat(), nw, nh)?
                .margin),
            None => {
                let input = stack_pairs(&[(&e0, &e1)])?.to_device(&self.net.device())?;
                let (_, logits) = self.net.forward(&input, false)?;
                rigid_margin(logits.first())
            }
        }
    }
}

impl RtnModel {
    /// Both directions as one candle batch of two (row 0 is t → t+1, row 1 is t+1 → t):
    /// the forward pose and the two margins, concatenated.
    fn infer_candle(
        &self,
        e0: &EncodedFrame,
        e1: &EncodedFrame,
    ) -> Result<([f32; 6], Vec<f32>), RtnError> {
        let input = stack_pairs(&[(e0, e1), (e1, e0)])?.to_device(&self.net.device())?;
        let (pose, logits) = self.net.forward(&input, false)?;
        let pose: Vec<Vec<f32>> = pose.to_vec2()?;
        let Some(&[tx, ty, tz, a, b, g]) = pose.first().and_then(|v| v.get(..6)) else {
            return Err(RtnError::InvalidModel("pose output is not 6 values".into()));
        };
        Ok(([tx, ty, tz, a, b, g], rigid_margin(logits.first())?))
    }
}

/// The rigid-minus-moving margin of the full-resolution logits `[B, 2, h, w]`, flattened.
fn rigid_margin(full: Option<&Tensor>) -> Result<Vec<f32>, RtnError> {
    let full = full.ok_or_else(|| RtnError::InvalidModel("no rigidity output".into()))?;
    let margin = (full.narrow(1, RIGID_CLASS, 1)? - full.narrow(1, 1 - RIGID_CLASS, 1)?)?;
    Ok(margin.flatten_all()?.to_vec1()?)
}

/// A `nw × nh` logit margin (rigid minus moving) bilinearly resampled to `w × h`
/// (pixel-centre convention), each value made a mask value by `to_mask` (graded, or
/// [`decided`]).
fn resample_mask(
    margin: &[f32],
    nw: usize,
    nh: usize,
    w: usize,
    h: usize,
    to_mask: impl Fn(f32) -> u8,
) -> Mask {
    // Source coordinate of an output pixel centre: (lower index, upper index, weight).
    let taps = |n_out: usize, n_in: usize| -> Vec<(usize, usize, f32)> {
        let s = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|i| {
                let f = ((i as f64 + 0.5) * s - 0.5).clamp(0.0, (n_in - 1) as f64);
                let i0 = f.floor() as usize;
                (i0, (i0 + 1).min(n_in - 1), (f - i0 as f64) as f32)
            })
            .collect()
    };
    let cols = taps(w, nw);
    let mut out = Plane::filled(w, h, 0u8);
    for (y, (y0, y1, ay)) in taps(h, nh).into_iter().enumerate() {
        let (r0, r1) = (
            &margin[y0 * nw..(y0 + 1) * nw],
            &margin[y1 * nw..(y1 + 1) * nw],
        );
        for (o, &(x0, x1, ax)) in out.data[y * w..(y + 1) * w].iter_mut().zip(&cols) {
            let v = (1.0 - ay) * ((1.0 - ax) * r0[x0] + ax * r0[x1])
                + ay * ((1.0 - ax) * r1[x0] + ax * r1[x1]);
            *o = to_mask(v);
        }
    }
    out
}

/// The network's decision alone: 255 where the rigid logit is larger, else 0.
fn decided(margin: f32) -> u8 {
    if margin > 0.0 {
        255
    } else {
        0
    }
}

/// Margins beyond ±this grade as 0 or 255 (σ(8) × 255 = 254.9).
const GRADE_RANGE: f32 = 8.0;
/// Table steps per unit of margin: half a step moves σ × 255 by at most 0.5.
const GRADE_STEPS: f32 = 64.0;

/// [`graded_rigidity`] tabulated over `[-GRADE_RANGE, GRADE_RANGE]`: a full-resolution
/// mask is hundreds of thousands of pixels: at 640 × 480 an `exp` for each took 10-19 ms
/// a pair on the 2-core box, the table 4 ms.
struct GradeTable(Vec<u8>);

impl GradeTable {
    fn new() -> Self {
        let n = (2.0 * GRADE_RANGE * GRADE_STEPS) as usize + 1;
        Self(
            (0..n)
                .map(|i| graded_rigidity(i as f32 / GRADE_STEPS - GRADE_RANGE))
                .collect(),
        )
    }

    /// [`graded_rigidity`] of the nearest tabulated margin, on the decision's side of
    /// 128 (a NaN margin is moving, as there).
    fn of(&self, margin: f32) -> u8 {
        // Rounded by + 0.5 (the index is never negative; `round` is a library call). NaN
        // casts to 0, the most certain "moving".
        let i = (margin.clamp(-GRADE_RANGE, GRADE_RANGE) + GRADE_RANGE) * GRADE_STEPS + 0.5;
        on_decided_side(margin, self.0[(i as usize).min(self.0.len() - 1)])
    }
}

/// The rigid probability `σ(margin)` of a two-class logit margin in 0-255, kept on the
/// side of 128 that the margin's sign decides (the rounding must not flip a decision).
fn graded_rigidity(margin: f32) -> u8 {
    let p = 1.0 / (1.0 + (-margin).exp());
    on_decided_side(margin, (p * 255.0).round().clamp(0.0, 255.0) as u8)
}

/// `grade` moved, if need be, to the side of 128 that the margin's sign decides.
fn on_decided_side(margin: f32, grade: u8) -> u8 {
    if margin > 0.0 {
        grade.max(crate::refine::RIGID_FROM)
    } else {
        grade.min(crate::refine::RIGID_FROM - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;

    /// A tiny untrained network (× 0.125 at 64 × 64, seed 9): fast, and deterministic.
    fn tiny_model() -> RtnModel {
        let cfg = RtnConfig {
            width_multiplier: 0.125,
            input_width: 64,
            input_height: 64,
        };
        RtnModel::new(Rtn::new(cfg, 9).unwrap()).unwrap()
    }

    fn frame(w: usize, h: usize, shade: u8) -> RgbdFrame {
        let mut color = Plane::filled(w, h, [shade, 100, 50]);
        let mut depth = Plane::filled(w, h, 2.0f32);
        for y in 0..h {
            for x in 0..w {
                *color.at_mut(x, y) = [(x * 7 % 255) as u8, (y * 5 % 255) as u8, shade];
                *depth.at_mut(x, y) = 1.0 + (x + y) as f32 * 0.01;
            }
        }
        RgbdFrame {
            stamp_ns: 0,
            seq: 0,
            color,
            depth_m: depth,
            intrinsics: Intrinsics::new(60.0, 60.0, w as f64 / 2.0, h as f64 / 2.0),
        }
    }

    #[test]
    fn save_then_load_gives_identical_outputs_at_input_resolution() {
        // Proves the file keeps every parameter and the shape (bit-identical outputs),
        // and that masks come back at the input's own (non-multiple-of-32) size.
        let model = tiny_model();
        let dir = std::env::temp_dir().join(format!("rtn-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.safetensors");
        model.save(&path).unwrap();
        let loaded = RtnModel::load(&path).unwrap();
        std::fs::remove_file(&path).ok();
        assert_eq!(loaded.config(), model.config());
        let (f0, f1) = (frame(50, 37, 10), frame(50, 37, 200));
        let a = model.infer(&f0, &f1).unwrap();
        let b = loaded.infer(&f0, &f1).unwrap();
        assert_eq!(a, b);
        assert_eq!((a.rigidity0.width, a.rigidity0.height), (50, 37));
        assert_eq!((a.rigidity1.width, a.rigidity1.height), (50, 37));
        assert!(a
            .cam1_from_cam0
            .translation
            .vector
            .iter()
            .all(|v| v.is_finite()));
        // Mismatched frames are an error, not a panic.
        assert!(model.infer(&f0, &frame(20, 20, 0)).is_err());
    }

    #[test]
    fn the_output_pass_is_the_forward_pass_at_another_size() {
        // Proves what the extra pass is: at the network's own input size it gives frame
        // t's mask exactly (same encoding, same network), at another size a mask at the
        // input's resolution; the pose and the pose stage's masks never change with it.
        let plain = tiny_model();
        let (f0, f1) = (frame(50, 37, 10), frame(50, 37, 200));
        let base = plain.infer(&f0, &f1).unwrap();
        assert_eq!(base.output_rigidity0, None);
        let same = tiny_model()
            .with_output_size(Some((64, 64)))
            .unwrap()
            .infer(&f0, &f1)
            .unwrap();
        assert_eq!(same.output_rigidity0.as_ref(), Some(&base.rigidity0));
        let larger = tiny_model().with_output_size(Some((96, 80))).unwrap();
        assert_eq!(larger.output_size(), Some((96, 80)));
        let out = larger.infer(&f0, &f1).unwrap();
        assert_eq!(
            (out.cam1_from_cam0, &out.rigidity0, &out.rigidity1),
            (base.cam1_from_cam0, &base.rigidity0, &base.rigidity1)
        );
        let mask = out.output_rigidity0.unwrap();
        assert_eq!((mask.width, mask.height), (50, 37));
        for bad in [(0, 64), (64, 0), (MAX_OUTPUT_SIDE + 1, 64)] {
            let model = tiny_model();
            assert!(model.with_output_size(Some(bad)).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn resampled_mask_follows_the_margin_sign() {
        // Proves the map back to input resolution: a left-negative / right-positive
        // margin gives a mask that is moving on the left half and rigid on the right,
        // graded by the probability: σ(∓8) × 255 rounds to 0 and 255 far from the edge,
        // and the two pixels beside it, where the resampled margin is ∓4, get σ(∓4).
        let margin: Vec<f32> = (0..4 * 2)
            .map(|i| if i % 4 < 2 { -8.0 } else { 8.0 })
            .collect();
        let grade = GradeTable::new();
        let m = resample_mask(&margin, 4, 2, 8, 4, |v| grade.of(v));
        for y in 0..4 {
            assert_eq!(m.row(y), &[0, 0, 0, 5, 250, 255, 255, 255]);
        }
        let m = resample_mask(&margin, 4, 2, 8, 4, decided);
        for y in 0..4 {
            assert_eq!(m.row(y), &[0, 0, 0, 0, 255, 255, 255, 255]);
        }
    }

    #[test]
    fn graded_rigidity_is_the_probability_and_keeps_the_decision() {
        // Proves the grading: σ(0.5) = 0.622 → 159, σ(−2) = 0.119 → 30, and a margin
        // just either side of 0 stays on its side of the rigid threshold (128) although
        // σ × 255 rounds to 128 for both.
        assert_eq!(graded_rigidity(0.5), 159);
        assert_eq!(graded_rigidity(-2.0), 30);
        assert_eq!(graded_rigidity(1e-4), crate::refine::RIGID_FROM);
        assert_eq!(graded_rigidity(-1e-4), crate::refine::RIGID_FROM - 1);
        assert_eq!(graded_rigidity(0.0), crate::refine::RIGID_FROM - 1);
        assert_eq!((graded_rigidity(30.0), graded_rigidity(-30.0)), (255, 0));
        // The table the masks use: within one level of the exact grade everywhere, on the
        // same side of 128, and 0 for a NaN margin.
        let table = GradeTable::new();
        for i in -12_000..=12_000 {
            let m = i as f32 / 1000.0;
            let (exact, tabulated) = (graded_rigidity(m), table.of(m));
            assert!(
                exact.abs_diff(tabulated) <= 1,
                "{m}: {exact} vs {tabulated}"
            );
            assert_eq!(exact >= 128, tabulated >= 128, "{m}");
        }
        assert_eq!((table.of(f32::NAN), graded_rigidity(f32::NAN)), (0, 0));
    }
}
