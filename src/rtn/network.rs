//! The RTN layers (paper section 4.1, figure 4; layer details as the authors' released
//! `models/RigidityNet.py`):
//!
//! - encoder: conv1 12→32 k7 s2, conv2 32→64 k7 s2, conv3 64→128 k5 s2,
//!   conv4 128→256 k3 s2, conv5 256→512 k3 s2, conv6 512→1024 k3 s1, padding (k−1)/2,
//!   each with bias, batch-norm and ReLU;
//! - pose: spatial average pooling of conv6 to a vector and two 1×1 convolutions to
//!   translation and Euler angles (`[B, 6]`, see [`super::euler`]); average pooling
//!   and a 1×1 convolution commute, so this equals the reference's pool-after-conv;
//! - decoder: five 4×4 stride-2 (padding 1) transposed convolutions 1024→512→256→128→
//!   64→32 with bias and ReLU (the released model has no batch-norm there), and a 1×1
//!   two-class head after each: rigidity logits at 1/16, 1/8, 1/4, 1/2 and full size;
//!   no skip connections.
//!
//! Every channel count is scaled by [`RtnConfig::width_multiplier`]. Weights use He
//! (Kaiming-uniform, fan-in) initialisation from a seeded ChaCha stream, biases 0, batch-
//! norm γ = 1, β = 0 (pose heads at 1 % of the He bound), so a seed fixes the network bit for bit. Inputs of any size are
//! zero-padded to a multiple of 32 and the outputs cropped back.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{BatchNorm, ModuleT};
use rand::RngExt;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{RtnConfig, RtnError, SCALES, STRIDE};

/// Paper channel widths of the encoder (input first).
const ENCODER_CHANNELS: [usize; 7] = [12, 32, 64, 128, 256, 512, 1024];
/// Kernel sizes of conv1…conv6.
const ENCODER_KERNELS: [usize; 6] = [7, 7, 5, 3, 3, 3];
/// Strides of conv1…conv6.
const ENCODER_STRIDES: [usize; 6] = [2, 2, 2, 2, 2, 1];
/// Batch-norm ε (PyTorch's default).
const BN_EPS: f64 = 1e-5;

/// The Rigidity-Transform Network: its shape and its parameters (trainable variables
/// and batch-norm running statistics), named as in the released model.
pub struct Rtn {
    config: RtnConfig,
    vars: BTreeMap<String, Var>,
    encoder: Vec<(Conv, BatchNorm)>,
    translation_head: Conv,
    rotation_head: Conv,
    decoder: Vec<Conv>,
    rigidity_heads: Vec<Conv>,
}

/// A convolution's weight and bias (shared with the variables).
struct Conv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    padding: usize,
}

impl Conv {
    /// `fast`: inference on the CPU through im2col + GEMM (see [`conv2d_gemm`]).
    fn forward(&self, x: &Tensor, fast: bool) -> candle_core::Result<Tensor> {
        let c = self.bias.dim(0)?;
        let y = if fast {
            conv2d_gemm(x, &self.weight, self.stride, self.padding)?
        } else {
            x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?
        };
        y.broadcast_add(&self.bias.reshape((1, c, 1, 1))?)
    }

    fn forward_transposed(&self, x: &Tensor, fast: bool) -> candle_core::Result<Tensor> {
        let c = self.bias.dim(0)?;
        let k = self.weight.dim(2)?;
        let y = if fast && (k, self.stride, self.padding) == (4, 2, 1) {
            subpixel_transposed_conv(x, &self.weight)?
        } else {
            x.conv_transpose2d(&self.weight, self.padding, 0, self.stride, 1)?
        };
        y.broadcast_add(&self.bias.reshape((1, c, 1, 1))?)
    }

    /// A 1×1 convolution applied to a `[B, C]` vector.
    fn forward_vector(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (o, i) = (self.weight.dim(0)?, self.weight.dim(1)?);
        x.matmul(&self.weight.reshape((o, i))?.t()?)?
            .broadcast_add(&self.bias)
    }
}

/// A 4×4, stride-2, padding-1 transposed convolution (the decoder's) computed as one 3×3
/// convolution with four output phases followed by a pixel shuffle: output pixel
/// (2m + a, 2n + b) only sees input rows m-1..m+1 and columns n-1..n+1, through taps
/// ky = 1, 3 (a = 0, rows m, m-1) or 2, 0 (a = 1, rows m, m+1) of the 4×4 kernel. Same
/// result as `conv_transpose2d` (to float rounding), through candle's im2col + GEMM
/// convolution instead of its direct transposed one, which is several times slower on
/// CPU; built from tensor ops, so gradients flow for training too.
fn subpixel_transposed_conv(x: &Tensor, weight: &Tensor) -> candle_core::Result<Tensor> {
    let (c_in, c_out) = (weight.dim(0)?, weight.dim(1)?);
    let (b, _, h, w) = x.dims4()?;
    // Tap of the 4×4 kernel for output phase `a` and input offset `d` (-1, 0, 1).
    let tap = |a: usize, d: i32| -> Option<usize> {
        match (a, d) {
            (0, 0) => Some(1),
            (0, -1) => Some(3),
            (1, 0) => Some(2),
            (1, 1) => Some(0),
            _ => None,
        }
    };
    let zeros = Tensor::zeros((c_in, c_out, 1, 1), weight.dtype(), weight.device())?;
    let mut phases = Vec::with_capacity(4);
    for a in 0..2 {
        for bb in 0..2 {
            let mut rows = Vec::with_capacity(3);
            for u in 0..3i32 {
                let mut cols = Vec::with_capacity(3);
                for v in 0..3i32 {
                    let t = match (tap(a, u - 1), tap(bb, v - 1)) {
                        (Some(ky), Some(kx)) => weight.narrow(2, ky, 1)?.narrow(3, kx, 1)?,
                        _ => zeros.clone(),
                    };
                    cols.push(t);
                }
                rows.push(Tensor::cat(&cols, 3)?);
            }
            // (c_in, c_out, 3, 3) → (c_out, c_in, 3, 3)
            phases.push(Tensor::cat(&rows, 2)?.transpose(0, 1)?);
        }
    }
    // Output channel o * 4 + (2a + b).
    let kernel = Tensor::stack(&phases, 1)?.reshape((c_out * 4, c_in, 3, 3))?;
    conv2d_gemm(x, &kernel, 1, 1)?
        .reshape((b, c_out, 2, 2, h, w))?
        .permute((0, 1, 4, 2, 5, 3))?
        .contiguous()?
        .reshape((b, c_out, 2 * h, 2 * w))
}

/// A convolution (dilation 1, one group) as im2col + one matrix product: candle 0.11's
/// CPU `conv2d` is a direct loop of dot products, several times slower than its GEMM at
/// the RTN's sizes. Inference only (the columns are built outside the autograd graph);
/// the same sums in another order, so results agree with `conv2d` to float rounding.
fn conv2d_gemm(
    x: &Tensor,
    weight: &Tensor,
    stride: usize,
    padding: usize,
) -> candle_core::Result<Tensor> {
    use rayon::prelude::*;
    let (b, c, h, w) = x.dims4()?;
    let (o, _, kh, kw) = weight.dims4()?;
    let ho = (h + 2 * padding - kh) / stride + 1;
    let wo = (w + 2 * padding - kw) / stride + 1;
    let input = x.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
    let row_len = c * kh * kw;
    let pixels = ho * wo;
    // Columns as [B, C·kh·kw, Ho·Wo]: one row per (channel, tap), so the product with the
    // [O, C·kh·kw] kernel is already [B, O, Ho·Wo] (no transpose afterwards).
    let mut cols = vec![0f32; b * row_len * pixels];
    cols.par_chunks_mut(pixels)
        .enumerate()
        .for_each(|(r, row)| {
            let (bi, rest) = (r / row_len, r % row_len);
            let (ci, tap) = (rest / (kh * kw), rest % (kh * kw));
            let (ky, kx) = (tap / kw, tap % kw);
            let ch = &input[(bi * c + ci) * h * w..(bi * c + ci + 1) * h * w];
            for oy in 0..ho {
                let iy = (oy * stride + ky) as isize - padding as isize;
                if iy < 0 || iy as usize >= h {
                    continue;
                }
                let src = &ch[iy as usize * w..(iy as usize + 1) * w];
                let dst = &mut row[oy * wo..(oy + 1) * wo];
                for (ox, d) in dst.iter_mut().enumerate() {
                    let ix = (ox * stride + kx) as isize - padding as isize;
                    if ix >= 0 && (ix as usize) < w {
                        *d = src[ix as usize];
                    }
                }
            }
        });
    let cols = Tensor::from_vec(cols, (b, row_len, pixels), x.device())?;
    let kernel = weight.reshape((o, row_len))?;
    kernel.broadcast_matmul(&cols)?.reshape((b, o, ho, wo))
}

/// Every parameter's name and shape for a configuration, in a fixed order, with the
/// He fan-in of weights (0 for biases and batch-norm tensors) and its constant fill.
fn parameter_specs(config: &RtnConfig) -> Vec<(String, Vec<usize>, usize, f32)> {
    let ch: Vec<usize> = ENCODER_CHANNELS
        .iter()
        .enumerate()
        .map(|(i, &c)| if i == 0 { c } else { config.channels(c) })
        .collect();
    let mut specs = Vec::new();
    for l in 0..6 {
        let (ci, co, k) = (ch[l], ch[l + 1], ENCODER_KERNELS[l]);
        let n = format!("conv{}", l + 1);
        specs.push((format!("{n}.weight"), vec![co, ci, k, k], ci * k * k, 0.0));
        specs.push((format!("{n}.bias"), vec![co], 0, 0.0));
        specs.push((format!("{n}.bn.weight"), vec![co], 0, 1.0));
        specs.push((format!("{n}.bn.bias"), vec![co], 0, 0.0));
        specs.push((format!("{n}.bn.running_mean"), vec![co], 0, 0.0));
        specs.push((format!("{n}.bn.running_var"), vec![co], 0, 1.0));
    }
    let c6 = ch[6];
    for head in ["predict_translate", "predict_rotate"] {
        specs.push((format!("{head}.weight"), vec![3, c6, 1, 1], c6, 0.0));
        specs.push((format!("{head}.bias"), vec![3], 0, 0.0));
    }
    // Decoder: transpose_conv5 (1024→512) … transpose_conv1 (64→32); PyTorch's
    // ConvTranspose2d weight is [in, out, k, k] and its fan-in is computed from dim 1.
    for (j, level) in (1..=5).rev().enumerate() {
        let (ci, co) = (ch[6 - j], ch[5 - j]);
        let n = format!("transpose_conv{level}");
        specs.push((format!("{n}.weight"), vec![ci, co, 4, 4], co * 16, 0.0));
        specs.push((format!("{n}.bias"), vec![co], 0, 0.0));
        let h = format!("predict_fg{level}");
        specs.push((format!("{h}.weight"), vec![2, co, 1, 1], co, 0.0));
        specs.push((format!("{h}.bias"), vec![2], 0, 0.0));
    }
    specs
}

/// True for the batch-norm running statistics (state, not trained).
pub(crate) fn is_running_stat(name: &str) -> bool {
    name.ends_with("running_mean") || name.ends_with("running_var")
}

impl Rtn {
    /// A freshly initialised network (He-uniform weights from `seed`).
    pub fn new(config: RtnConfig, seed: u64) -> Result<Self, RtnError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tensors = BTreeMap::new();
        for (name, shape, fan_in, fill) in parameter_specs(&config) {
            let len: usize = shape.iter().product();
            let data: Vec<f32> = if fan_in > 0 {
                // The pose heads start at 1 % of the He bound so that the first poses are
                // near identity (the Huber loss would otherwise start far in its linear
                // part with w_Θ = 100); every other layer uses the plain He bound.
                let gain = if name.starts_with("predict_t") || name.starts_with("predict_r") {
                    0.01
                } else {
                    1.0
                };
                let bound = gain * (6.0 / fan_in as f64).sqrt() as f32;
                (0..len).map(|_| rng.random_range(-bound..bound)).collect()
            } else {
                vec![fill; len]
            };
            tensors.insert(name, Tensor::from_vec(data, shape, &Device::Cpu)?);
        }
        Self::from_tensors(config, tensors)
    }

    /// A network from named tensors (as saved by [`Rtn::tensors`]); every tensor of the
    /// configuration must be present with its shape.
    pub fn from_tensors(
        config: RtnConfig,
        mut tensors: BTreeMap<String, Tensor>,
    ) -> Result<Self, RtnError> {
        config.validate()?;
        let mut vars = BTreeMap::new();
        for (name, shape, _, _) in parameter_specs(&config) {
            let t = tensors
                .remove(&name)
                .ok_or_else(|| RtnError::InvalidModel(format!("missing tensor {name}")))?;
            if t.dims() != shape.as_slice() {
                return Err(RtnError::InvalidModel(format!(
                    "tensor {name} has shape {:?}, expected {shape:?}",
                    t.dims()
                )));
            }
            vars.insert(name, Var::from_tensor(&t.to_dtype(DType::F32)?)?);
        }
        let get = |name: &str| -> Result<Tensor, RtnError> {
            vars.get(name)
                .map(|v| v.as_tensor().clone())
                .ok_or_else(|| RtnError::InvalidModel(format!("missing tensor {name}")))
        };
        let conv = |n: &str, stride: usize, padding: usize| -> Result<Conv, RtnError> {
            Ok(Conv {
                weight: get(&format!("{n}.weight"))?,
                bias: get(&format!("{n}.bias"))?,
                stride,
                padding,
            })
        };
        let mut encoder = Vec::new();
        for l in 0..6 {
            let n = format!("conv{}", l + 1);
            let c = conv(&n, ENCODER_STRIDES[l], (ENCODER_KERNELS[l] - 1) / 2)?;
            let features = c.bias.dim(0)?;
            // Shares storage with the running-stat variables (Var::from_tensor of a
            // variable tensor clones the handle), so training updates what is saved.
            let bn = BatchNorm::new(
                features,
                get(&format!("{n}.bn.running_mean"))?,
                get(&format!("{n}.bn.running_var"))?,
                get(&format!("{n}.bn.weight"))?,
                get(&format!("{n}.bn.bias"))?,
                BN_EPS,
            )?;
            encoder.push((c, bn));
        }
        let mut decoder = Vec::new();
        let mut rigidity_heads = Vec::new();
        for level in (1..=5).rev() {
            decoder.push(conv(&format!("transpose_conv{level}"), 2, 1)?);
            rigidity_heads.push(conv(&format!("predict_fg{level}"), 1, 0)?);
        }
        Ok(Self {
            config,
            translation_head: conv("predict_translate", 1, 0)?,
            rotation_head: conv("predict_rotate", 1, 0)?,
            encoder,
            decoder,
            rigidity_heads,
            vars,
        })
    }

    /// The network's shape.
    pub fn config(&self) -> &RtnConfig {
        &self.config
    }

    /// The trainable variables (weights, biases, batch-norm γ and β) in name order.
    pub fn trainable_vars(&self) -> Vec<Var> {
        self.vars
            .iter()
            .filter(|(n, _)| !is_running_stat(n))
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// The trainable variables with their names, in name order (what an optimiser's
    /// state is keyed by).
    pub fn named_trainable_vars(&self) -> Vec<(String, Var)> {
        self.vars
            .iter()
            .filter(|(n, _)| !is_running_stat(n))
            .map(|(n, v)| (n.clone(), v.clone()))
            .collect()
    }

    /// The device the parameters live on.
    pub fn device(&self) -> Device {
        self.vars
            .values()
            .next()
            .map_or(Device::Cpu, |v| v.device().clone())
    }

    /// A copy of the network with every tensor on `device` (values unchanged).
    pub fn to_device(&self, device: &Device) -> Result<Self, RtnError> {
        let mut moved = BTreeMap::new();
        for (n, v) in &self.vars {
            moved.insert(n.clone(), v.as_tensor().to_device(device)?);
        }
        Self::from_tensors(self.config, moved)
    }

    /// Copies of every tensor (parameters and running statistics) by name.
    pub fn tensors(&self) -> Result<BTreeMap<String, Tensor>, RtnError> {
        let mut out = BTreeMap::new();
        for (n, v) in &self.vars {
            out.insert(n.clone(), v.as_tensor().detach().copy()?);
        }
        Ok(out)
    }

    /// Number of scalar parameters (including running statistics).
    pub fn parameter_count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// Runs the network on `[B, 12, H, W]` (any H, W ≥ 1): the pose `[B, 6]`
    /// (`[t, α, β, γ]` of cam1_from_cam0) and rigidity logits `[B, 2, ⌈H/s⌉, ⌈W/s⌉]`
    /// for s = 1, 2, 4, 8, 16 (full resolution first; class 1 = rigid). `train`
    /// selects batch statistics (and updates the running ones) in batch-norm.
    pub fn forward(&self, input: &Tensor, train: bool) -> Result<(Tensor, Vec<Tensor>), RtnError> {
        let (_, c, h, w) = input.dims4()?;
        if c != ENCODER_CHANNELS[0] || h == 0 || w == 0 {
            return Err(RtnError::InvalidInput(format!(
                "expected [B, 12, H, W], got {:?}",
                input.dims()
            )));
        }
        let ph = h.div_ceil(STRIDE) * STRIDE;
        let pw = w.div_ceil(STRIDE) * STRIDE;
        let mut x = input
            .pad_with_zeros(2, 0, ph - h)?
            .pad_with_zeros(3, 0, pw - w)?;
        // Inference on the CPU takes the GEMM path; training keeps candle's convolutions
        // (they carry the gradients).
        let fast = !train && x.device().is_cpu() && x.dtype() == DType::F32;
        for (conv, bn) in &self.encoder {
            x = bn.forward_t(&conv.forward(&x, fast)?, train)?.relu()?;
        }
        let pooled = x.flatten_from(2)?.mean(2)?;
        let pose = Tensor::cat(
            &[
                self.translation_head.forward_vector(&pooled)?,
                self.rotation_head.forward_vector(&pooled)?,
            ],
            1,
        )?;
        let mut logits = Vec::with_capacity(SCALES);
        for (deconv, head) in self.decoder.iter().zip(&self.rigidity_heads) {
            x = deconv.forward_transposed(&x, fast)?.relu()?;
            logits.push(head.forward(&x, fast)?);
        }
        // Coarsest first so far; return full resolution first, cropped to the input.
        logits.reverse();
        let mut cropped = Vec::with_capacity(SCALES);
        for (s, l) in logits.into_iter().enumerate() {
            let f = 1usize << s;
            cropped.push(l.narrow(2, 0, h.div_ceil(f))?.narrow(3, 0, w.div_ceil(f))?);
        }
        Ok((pose, cropped))
    }
}

#[cfg(test)]
mod tests {

    /// Largest absolute element difference of two tensors of one shape.
    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// The sub-pixel form of the decoder's transposed convolution equals candle's
    /// `conv_transpose2d` (to float rounding) on random weights and inputs.
    #[test]
    fn subpixel_transposed_conv_matches_conv_transpose2d() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (2, 5, 3, 4), &dev).unwrap();
        let w = Tensor::randn(0f32, 1.0, (5, 3, 4, 4), &dev).unwrap();
        let fast = subpixel_transposed_conv(&x, &w).unwrap();
        let slow = x.conv_transpose2d(&w, 1, 0, 2, 1).unwrap();
        let direct = x
            .conv2d(
                &w.transpose(0, 1).unwrap().contiguous().unwrap(),
                1,
                2,
                1,
                1,
            )
            .unwrap();
        let gemm =
            conv2d_gemm(&x, &w.transpose(0, 1).unwrap().contiguous().unwrap(), 2, 1).unwrap();
        let d2 = max_abs_diff(&direct, &gemm);
        assert!(d2 < 1e-4, "im2col + GEMM differs from conv2d by {d2}");
        assert_eq!(fast.dims(), slow.dims());
        let diff = max_abs_diff(&fast, &slow);
        assert!(diff < 1e-4, "max difference {diff}");
    }

    use super::*;

    fn tiny() -> RtnConfig {
        RtnConfig {
            width_multiplier: 0.125,
            input_width: 64,
            input_height: 64,
        }
    }

    #[test]
    fn output_shapes_at_every_scale_for_several_sizes() {
        // Proves the pose is [B, 6] and the five rigidity scales are ⌈size/2^s⌉ for
        // multiples of 32 and for sizes that are not (padded and cropped back).
        let net = Rtn::new(tiny(), 1).unwrap();
        for &(h, w) in &[(64, 64), (32, 96), (50, 70), (33, 1)] {
            let x = Tensor::zeros((2, 12, h, w), DType::F32, &Device::Cpu).unwrap();
            for train in [false, true] {
                let (pose, logits) = net.forward(&x, train).unwrap();
                assert_eq!(pose.dims(), &[2, 6]);
                assert_eq!(logits.len(), SCALES);
                for (s, l) in logits.iter().enumerate() {
                    let f = 1 << s;
                    assert_eq!(
                        l.dims(),
                        &[2, 2, h.div_ceil(f), w.div_ceil(f)],
                        "{h}x{w} s{s}"
                    );
                }
            }
        }
        let bad = Tensor::zeros((1, 6, 32, 32), DType::F32, &Device::Cpu).unwrap();
        assert!(net.forward(&bad, false).is_err());
    }

    #[test]
    fn width_multiplier_scales_channels_and_seed_fixes_weights() {
        // Proves the multiplier changes the layer widths (1.0 = the paper's 1024 at
        // conv6) and that one seed gives identical weights, another seed different ones.
        let paper = parameter_specs(&RtnConfig {
            width_multiplier: 1.0,
            ..tiny()
        });
        let conv6 = paper.iter().find(|s| s.0 == "conv6.weight").unwrap();
        assert_eq!(conv6.1, vec![1024, 512, 3, 3]);
        let a = Rtn::new(tiny(), 3).unwrap().tensors().unwrap();
        let b = Rtn::new(tiny(), 3).unwrap().tensors().unwrap();
        let c = Rtn::new(tiny(), 4).unwrap().tensors().unwrap();
        assert_eq!(a["conv6.weight"].dims(), &[128, 64, 3, 3]);
        let va: Vec<f32> = a["conv1.weight"].flatten_all().unwrap().to_vec1().unwrap();
        let vb: Vec<f32> = b["conv1.weight"].flatten_all().unwrap().to_vec1().unwrap();
        let vc: Vec<f32> = c["conv1.weight"].flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
        // He-uniform bound for conv1: sqrt(6 / (12·7·7)).
        let bound = (6.0f32 / 588.0).sqrt();
        assert!(va.iter().all(|v| v.abs() <= bound));
        assert!(va.iter().any(|v| v.abs() > 0.9 * bound));
    }
}
