//! CPU inference of the RTN (paper section 4.1) without the tensor library: the same
//! network as [`super::network::Rtn::forward`] in eval mode, with its parameters
//! rearranged once for speed.
//!
//! - Each encoder convolution has its batch-norm folded in (eval mode is an affine map
//!   per channel: `γ (x − μ) / √(σ² + ε) + β`), and runs as im2col + one single-threaded
//!   matrix product (`matrixmultiply`), then ReLU.
//! - Each 4×4, stride-2, padding-1 transposed convolution of the decoder is split into
//!   its four output phases: output pixel `(2m + a, 2n + b)` only sees a 2×2 window of
//!   the input (rows `m − 1, m` for `a = 0` through kernel rows 3, 1; rows `m, m + 1` for
//!   `a = 1` through rows 2, 0; columns likewise), so each phase is a 2×2 convolution and
//!   no multiply is spent on the zeros a direct or 3×3 sub-pixel form would carry.
//! - Only what inference uses is computed: the pose heads and the full-resolution
//!   rigidity head, reduced to the margin `logit(rigid) − logit(moving)`.
//!
//! Candle's CPU path spends most of its time on per-operation overheads at the RTN's
//! sizes (a 128×96 input at a quarter width is about 50 M multiply-adds per direction);
//! this one is a few milliseconds. Results agree with candle's to float rounding (the
//! test below compares them); every product is single-threaded with a fixed summation
//! order, so the output does not depend on the thread count.

use std::collections::BTreeMap;

use candle_core::Tensor;

use super::{RtnConfig, RtnError, RIGID_CLASS, STRIDE};

/// Batch-norm ε of the network (PyTorch's default), as in [`super::network`].
const BN_EPS: f32 = 1e-5;

/// A convolution as a `[out][in·kh·kw]` matrix and a bias.
struct Conv {
    weight: Vec<f32>,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
}

/// A 4×4 stride-2 transposed convolution as four 2×2 phase kernels `[out][in·2·2]`.
struct Deconv {
    phases: [Vec<f32>; 4],
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
}

/// A 1×1 convolution on a vector: `[out][in]` and a bias.
struct Dense {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

/// The RTN's parameters arranged for CPU inference.
pub struct InferenceEngine {
    encoder: Vec<Conv>,
    translation: Dense,
    rotation: Dense,
    decoder: Vec<Deconv>,
    /// Weights and bias of `logit(rigid) − logit(moving)` at full resolution.
    margin_weight: Vec<f32>,
    margin_bias: f32,
}

/// What one direction of the network gives.
pub struct EngineOutput {
    /// `[tx, ty, tz, α, β, γ]` of `cam1_from_cam0`.
    pub pose: [f32; 6],
    /// Rigid-minus-moving logit margin at the input's size, row-major.
    pub margin: Vec<f32>,
}

/// A feature map, channel-major.
struct Map {
    data: Vec<f32>,
    channels: usize,
    height: usize,
    width: usize,
}

fn values(
    tensors: &BTreeMap<String, Tensor>,
    name: &str,
) -> Result<(Vec<f32>, Vec<usize>), RtnError> {
    let t = tensors
        .get(name)
        .ok_or_else(|| RtnError::InvalidModel(format!("missing tensor {name}")))?;
    Ok((t.flatten_all()?.to_vec1::<f32>()?, t.dims().to_vec()))
}

fn shape_error(name: &str, dims: &[usize]) -> RtnError {
    RtnError::InvalidModel(format!("tensor {name} has unexpected shape {dims:?}"))
}

impl InferenceEngine {
    /// Rearranges a network's tensors (by their released-model names, as
    /// [`super::network::Rtn::tensors`] gives them).
    pub fn new(config: &RtnConfig, tensors: &BTreeMap<String, Tensor>) -> Result<Self, RtnError> {
        config.validate()?;
        let mut encoder = Vec::with_capacity(6);
        for l in 1..=6 {
            let n = format!("conv{l}");
            let (w, dims) = values(tensors, &format!("{n}.weight"))?;
            let [c_out, c_in, k, k2] = dims[..] else {
                return Err(shape_error(&n, &dims));
            };
            let get = |s: &str| -> Result<Vec<f32>, RtnError> {
                let (v, d) = values(tensors, &format!("{n}.{s}"))?;
                if d != [c_out] {
                    return Err(shape_error(&format!("{n}.{s}"), &d));
                }
                Ok(v)
            };
            let (bias, gamma, beta) = (get("bias")?, get("bn.weight")?, get("bn.bias")?);
            let (mean, var) = (get("bn.running_mean")?, get("bn.running_var")?);
            if k != k2 || k % 2 == 0 {
                return Err(shape_error(&n, &dims));
            }
            let row = c_in * k * k;
            let mut weight = w;
            let mut folded_bias = vec![0f32; c_out];
            for o in 0..c_out {
                let scale = gamma[o] / (var[o] + BN_EPS).sqrt();
                weight[o * row..(o + 1) * row]
                    .iter_mut()
                    .for_each(|v| *v *= scale);
                folded_bias[o] = (bias[o] - mean[o]) * scale + beta[o];
            }
            encoder.push(Conv {
                weight,
                bias: folded_bias,
                c_in,
                c_out,
                kernel: k,
                stride: if l == 6 { 1 } else { 2 },
                padding: (k - 1) / 2,
            });
        }
        let c6 = encoder[5].c_out;
        let dense = |n: &str| -> Result<Dense, RtnError> {
            let (weight, dims) = values(tensors, &format!("{n}.weight"))?;
            let (bias, bdims) = values(tensors, &format!("{n}.bias"))?;
            if dims != [3, c6, 1, 1] || bdims != [3] {
                return Err(shape_error(n, &dims));
            }
            Ok(Dense { weight, bias })
        };
        let (translation, rotation) = (dense("predict_translate")?, dense("predict_rotate")?);
        let mut decoder = Vec::with_capacity(5);
        let mut c_prev = c6;
        for level in (1..=5).rev() {
            let n = format!("transpose_conv{level}");
            let (w, dims) = values(tensors, &format!("{n}.weight"))?;
            let [c_in, c_out, 4, 4] = dims[..] else {
                return Err(shape_error(&n, &dims));
            };
            let (bias, bdims) = values(tensors, &format!("{n}.bias"))?;
            if c_in != c_prev || bdims != [c_out] {
                return Err(shape_error(&n, &dims));
            }
            decoder.push(Deconv {
                phases: [0, 1, 2, 3].map(|p| phase_kernel(&w, c_in, c_out, p / 2, p % 2)),
                bias,
                c_in,
                c_out,
            });
            c_prev = c_out;
        }
        let (w, dims) = values(tensors, "predict_fg1.weight")?;
        let (b, bdims) = values(tensors, "predict_fg1.bias")?;
        if dims != [2, c_prev, 1, 1] || bdims != [2] {
            return Err(shape_error("predict_fg1", &dims));
        }
        let (rigid, moving) = (RIGID_CLASS, 1 - RIGID_CLASS);
        let margin_weight = (0..c_prev)
            .map(|c| w[rigid * c_prev + c] - w[moving * c_prev + c])
            .collect();
        Ok(Self {
            encoder,
            translation,
            rotation,
            decoder,
            margin_weight,
            margin_bias: b[rigid] - b[moving],
        })
    }

    /// Runs one direction on a `[12][height][width]` input (padded internally to a
    /// multiple of 32): the pose and the rigidity margin at `width × height`.
    pub fn run(
        &self,
        input: &[f32],
        width: usize,
        height: usize,
    ) -> Result<EngineOutput, RtnError> {
        let c0 = self.encoder[0].c_in;
        if width == 0 || height == 0 || input.len() != c0 * width * height {
            return Err(RtnError::InvalidInput(format!(
                "expected {c0}×{height}×{width} input values, got {}",
                input.len()
            )));
        }
        let (ph, pw) = (
            height.div_ceil(STRIDE) * STRIDE,
            width.div_ceil(STRIDE) * STRIDE,
        );
        let mut padded = vec![0f32; c0 * ph * pw];
        for c in 0..c0 {
            for y in 0..height {
                let src = &input[(c * height + y) * width..][..width];
                padded[(c * ph + y) * pw..][..width].copy_from_slice(src);
            }
        }
        let mut x = Map {
            data: padded,
            channels: c0,
            height: ph,
            width: pw,
        };
        for conv in &self.encoder {
            x = conv.forward(&x);
        }
        let plane = (x.height * x.width) as f32;
        let pooled: Vec<f32> = x
            .data
            .chunks_exact(x.height * x.width)
            .map(|c| c.iter().sum::<f32>() / plane)
            .collect();
        let t = self.translation.forward(&pooled);
        let r = self.rotation.forward(&pooled);
        for deconv in &self.decoder {
            x = deconv.forward(&x);
        }
        // The full-resolution head, reduced to the margin, cropped to the input.
        let plane = x.height * x.width;
        let mut margin = vec![0f32; width * height];
        for y in 0..height {
            let out = &mut margin[y * width..(y + 1) * width];
            out.fill(self.margin_bias);
            for (c, &wc) in self.margin_weight.iter().enumerate() {
                let row = &x.data[c * plane + y * x.width..][..width];
                for (o, &v) in out.iter_mut().zip(row) {
                    *o += wc * v;
                }
            }
        }
        Ok(EngineOutput {
            pose: [t[0], t[1], t[2], r[0], r[1], r[2]],
            margin,
        })
    }
}

/// The 2×2 kernel `[out][in][r][s]` of output phase `(a, b)` of a `[in][out][4][4]`
/// transposed-convolution weight: window row `r` (input row `m − 1 + a + r`) uses kernel
/// row `TAP[a][r]`, and likewise for columns.
fn phase_kernel(w: &[f32], c_in: usize, c_out: usize, a: usize, b: usize) -> Vec<f32> {
    const TAP: [[usize; 2]; 2] = [[3, 1], [2, 0]];
    let mut k = vec![0f32; c_out * c_in * 4];
    for o in 0..c_out {
        for c in 0..c_in {
            for r in 0..2 {
                for s in 0..2 {
                    k[((o * c_in + c) * 2 + r) * 2 + s] =
                        w[((c * c_out + o) * 4 + TAP[a][r]) * 4 + TAP[b][s]];
                }
            }
        }
    }
    k
}

/// Geometry of one im2col: kernel size, stride, top/left padding and output size.
struct Window {
    kh: usize,
    kw: usize,
    stride: usize,
    pad_top: usize,
    pad_left: usize,
    out_h: usize,
    out_w: usize,
}

impl Window {
    /// The output columns `lo..hi` whose input column `ox·stride + kx − pad_left` lies
    /// inside `0..width` (the others read padding).
    fn valid_columns(&self, kx: usize, width: usize) -> (usize, usize) {
        let s = self.stride;
        let lo = self.pad_left.saturating_sub(kx).div_ceil(s);
        // ox·s + kx − pad_left < width  ⇔  ox < (width + pad_left − kx) / s, rounded up.
        let hi = (width + self.pad_left)
            .saturating_sub(kx)
            .div_ceil(s)
            .min(self.out_w);
        (lo.min(hi), hi)
    }
}

/// `weight · im2col(x) + bias` as `[out][out_h·out_w]` (ReLU applied when `relu`).
fn convolve(x: &Map, weight: &[f32], bias: &[f32], win: &Window, relu: bool) -> Vec<f32> {
    let (c, h, w) = (x.channels, x.height, x.width);
    let k = c * win.kh * win.kw;
    let n = win.out_h * win.out_w;
    let m = bias.len();
    // im2col: row (ci, ky, kx) holds, for every output pixel, the input value its window
    // reads there (0 in the padding). Each output row's valid columns `lo..hi` are found
    // once, then filled by a slice copy (stride 1) or a strided gather without per-element
    // bounds tests; this loop was a third of the network's time with a test per element.
    let mut cols = vec![0f32; k * n];
    for ci in 0..c {
        let ch = &x.data[ci * h * w..(ci + 1) * h * w];
        for ky in 0..win.kh {
            for kx in 0..win.kw {
                let row = &mut cols[((ci * win.kh + ky) * win.kw + kx) * n..][..n];
                let (lo, hi) = win.valid_columns(kx, w);
                if lo >= hi {
                    continue;
                }
                // The input column of output column `lo`, and the input span read.
                let start = lo * win.stride + kx - win.pad_left;
                let span = (hi - lo - 1) * win.stride + 1;
                for oy in 0..win.out_h {
                    let Some(iy) = (oy * win.stride + ky)
                        .checked_sub(win.pad_top)
                        .filter(|&iy| iy < h)
                    else {
                        continue;
                    };
                    let src = &ch[iy * w + start..][..span];
                    let dst = &mut row[oy * win.out_w + lo..oy * win.out_w + hi];
                    match win.stride {
                        1 => dst.copy_from_slice(src),
                        // The encoder's stride: a constant step the compiler vectorises.
                        2 => {
                            if let Some((last, body)) = dst.split_last_mut() {
                                for (d, two) in body.iter_mut().zip(src.chunks_exact(2)) {
                                    *d = two[0];
                                }
                                *last = src[span - 1];
                            }
                        }
                        step => {
                            for (d, s) in dst.iter_mut().zip(src.chunks(step)) {
                                *d = s[0];
                            }
                        }
                    }
                }
            }
        }
    }
    let mut out = vec![0f32; m * n];
    for (o, row) in out.chunks_exact_mut(n).enumerate() {
        row.fill(bias[o]);
    }
    // SAFETY: the three matrices are contiguous row-major buffers of exactly
    // m×k, k×n and m×n elements, and `out` does not alias the inputs.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            weight.as_ptr(),
            k as isize,
            1,
            cols.as_ptr(),
            n as isize,
            1,
            1.0,
            out.as_mut_ptr(),
            n as isize,
            1,
        );
    }
    if relu {
        out.iter_mut().for_each(|v| *v = v.max(0.0));
    }
    out
}

impl Conv {
    fn forward(&self, x: &Map) -> Map {
        debug_assert_eq!(x.channels, self.c_in);
        let out_h = (x.height + 2 * self.padding - self.kernel) / self.stride + 1;
        let out_w = (x.width + 2 * self.padding - self.kernel) / self.stride + 1;
        let win = Window {
            kh: self.kernel,
            kw: self.kernel,
            stride: self.stride,
            pad_top: self.padding,
            pad_left: self.padding,
            out_h,
            out_w,
        };
        Map {
            data: convolve(x, &self.weight, &self.bias, &win, true),
            channels: self.c_out,
            height: out_h,
            width: out_w,
        }
    }
}

impl Deconv {
    fn forward(&self, x: &Map) -> Map {
        debug_assert_eq!(x.channels, self.c_in);
        let (h, w) = (x.height, x.width);
        let (oh, ow) = (2 * h, 2 * w);
        let mut data = vec![0f32; self.c_out * oh * ow];
        for (p, kernel) in self.phases.iter().enumerate() {
            let (a, b) = (p / 2, p % 2);
            let win = Window {
                kh: 2,
                kw: 2,
                stride: 1,
                pad_top: 1 - a,
                pad_left: 1 - b,
                out_h: h,
                out_w: w,
            };
            let phase = convolve(x, kernel, &self.bias, &win, true);
            for o in 0..self.c_out {
                let src = &phase[o * h * w..(o + 1) * h * w];
                let dst = &mut data[o * oh * ow..(o + 1) * oh * ow];
                for m in 0..h {
                    let out_row = &mut dst[(2 * m + a) * ow..(2 * m + a + 1) * ow];
                    for (n, &v) in src[m * w..(m + 1) * w].iter().enumerate() {
                        out_row[2 * n + b] = v;
                    }
                }
            }
        }
        Map {
            data,
            channels: self.c_out,
            height: oh,
            width: ow,
        }
    }
}

impl Dense {
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        self.bias
            .iter()
            .enumerate()
            .map(|(o, &b)| {
                let row = &self.weight[o * x.len()..(o + 1) * x.len()];
                b + row.iter().zip(x).map(|(w, v)| w * v).sum::<f32>()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rtn::network::Rtn;
    use candle_core::Device;
    use rand::RngExt;
    use rand_chacha::rand_core::SeedableRng;

    #[test]
    fn valid_columns_are_the_columns_that_read_inside_the_row() {
        // Proves the im2col's column range against the definition, for the strides,
        // paddings and kernel offsets the network uses and some it does not.
        for stride in 1..=3usize {
            for pad_left in 0..=3usize {
                for width in 1..=9 {
                    for kx in 0..7 {
                        let out_w: usize = (width + 2 * pad_left) / stride + 1;
                        let win = Window {
                            kh: 1,
                            kw: 7,
                            stride,
                            pad_top: 0,
                            pad_left,
                            out_h: 1,
                            out_w,
                        };
                        let inside = |ox: usize| {
                            let ix = (ox * stride + kx) as isize - pad_left as isize;
                            ix >= 0 && (ix as usize) < width
                        };
                        let want: Vec<usize> = (0..out_w).filter(|&ox| inside(ox)).collect();
                        let (lo, hi) = win.valid_columns(kx, width);
                        assert_eq!(
                            (lo..hi).collect::<Vec<_>>(),
                            want,
                            "{stride} {pad_left} {width} {kx}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn engine_matches_the_candle_forward_pass() {
        // Proves the rearranged network is the same function as the candle one in eval
        // mode (folded batch-norm with non-trivial statistics, the phase split of the
        // transposed convolutions, the margin head, padding of a non-multiple-of-32
        // input and the crop): pose and margin agree to 1e-4 of their scale.
        let cfg = RtnConfig {
            width_multiplier: 0.25,
            input_width: 64,
            input_height: 64,
        };
        let net = Rtn::new(cfg, 5).unwrap();
        let mut tensors = net.tensors().unwrap();
        // Give batch-norm statistics other than (0, 1) so that folding is exercised.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (name, t) in tensors.iter_mut() {
            let n = t.elem_count();
            let fill = |lo: f32, hi: f32, rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f32> {
                (0..n).map(|_| rng.random_range(lo..hi)).collect()
            };
            let v = if name.ends_with("running_var") {
                Some(fill(0.5, 2.0, &mut rng))
            } else if name.ends_with("running_mean") || name.ends_with(".bias") {
                Some(fill(-0.2, 0.2, &mut rng))
            } else {
                None
            };
            if let Some(v) = v {
                *t = Tensor::from_vec(v, t.dims(), &Device::Cpu).unwrap();
            }
        }
        let net = Rtn::from_tensors(cfg, tensors.clone()).unwrap();
        let engine = InferenceEngine::new(&cfg, &tensors).unwrap();
        let (h, w) = (40, 52);
        let input: Vec<f32> = (0..12 * h * w)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let t = Tensor::from_vec(input.clone(), (1, 12, h, w), &Device::Cpu).unwrap();
        let (pose, logits) = net.forward(&t, false).unwrap();
        let pose: Vec<f32> = pose.flatten_all().unwrap().to_vec1().unwrap();
        let full = &logits[0];
        let margin = (full.narrow(1, RIGID_CLASS, 1).unwrap()
            - full.narrow(1, 1 - RIGID_CLASS, 1).unwrap())
        .unwrap();
        let margin: Vec<f32> = margin.flatten_all().unwrap().to_vec1().unwrap();
        let out = engine.run(&input, w, h).unwrap();
        let scale = |v: &[f32]| v.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for (a, b) in out.pose.iter().zip(&pose) {
            assert!((a - b).abs() <= 1e-4 * scale(&pose), "pose {a} vs {b}");
        }
        assert_eq!(out.margin.len(), margin.len());
        let s = scale(&margin);
        let worst = out
            .margin
            .iter()
            .zip(&margin)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(worst <= 1e-4 * s, "margin differs by {worst} (scale {s})");
    }

    #[test]
    fn wrong_input_size_is_an_error() {
        // Proves a malformed input is reported, not a panic.
        let cfg = RtnConfig {
            width_multiplier: 0.125,
            input_width: 32,
            input_height: 32,
        };
        let net = Rtn::new(cfg, 1).unwrap();
        let engine = InferenceEngine::new(&cfg, &net.tensors().unwrap()).unwrap();
        assert!(engine.run(&[0.0; 10], 32, 32).is_err());
    }
}
