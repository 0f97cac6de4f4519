//! Adam (Kingma & Ba 2015; the paper's optimiser, section 4.1: β1 0.9, β2 0.999) with its
//! state in the open, so that a checkpoint can hold the moments and the step count and a
//! resumed run continues bit for bit. The update is candle's `AdamW` without weight
//! decay, operation for operation (same rounding): m ← β1 m + (1−β1) g,
//! v ← β2 v + (1−β2) g², θ ← θ − lr · (m / (1−β1ᵗ)) / (√(v / (1−β2ᵗ)) + ε).

use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::rtn::RtnError;

/// β1 of the paper.
pub const BETA1: f64 = 0.9;
/// β2 of the paper.
pub const BETA2: f64 = 0.999;
/// ε of the update's denominator.
pub const EPS: f64 = 1e-8;

/// One parameter and its two moment estimates.
struct Slot {
    name: String,
    var: Var,
    first_moment: Var,
    second_moment: Var,
}

/// The optimiser: named parameters, their moments and the number of updates so far.
pub struct Adam {
    slots: Vec<Slot>,
    step_t: usize,
    lr: f64,
}

/// What a checkpoint keeps of an [`Adam`]: the update count and both moments per
/// parameter name.
#[derive(Clone, Debug)]
pub struct AdamState {
    /// Updates done (t of the bias correction).
    pub step_t: usize,
    /// `(m, v)` of every parameter by name.
    pub moments: BTreeMap<String, (Tensor, Tensor)>,
}

impl Adam {
    /// An optimiser over `vars` (name, variable) with zero moments.
    pub fn new(vars: Vec<(String, Var)>, lr: f64) -> Result<Self, RtnError> {
        let mut slots = Vec::with_capacity(vars.len());
        for (name, var) in vars {
            let first_moment = Var::zeros(var.shape(), var.dtype(), var.device())?;
            let second_moment = Var::zeros(var.shape(), var.dtype(), var.device())?;
            slots.push(Slot {
                name,
                var,
                first_moment,
                second_moment,
            });
        }
        Ok(Self {
            slots,
            step_t: 0,
            lr,
        })
    }

    /// Sets the learning rate of the next updates.
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Updates done so far.
    pub fn step_count(&self) -> usize {
        self.step_t
    }

    /// Back-propagates `loss` and applies one update.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<(), RtnError> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    /// One update from gradients (parameters without a gradient are left alone).
    pub fn step(&mut self, grads: &GradStore) -> Result<(), RtnError> {
        self.step_t += 1;
        let lr = self.lr;
        let scale_m = 1f64 / (1f64 - BETA1.powi(self.step_t as i32));
        let scale_v = 1f64 / (1f64 - BETA2.powi(self.step_t as i32));
        for s in &self.slots {
            let Some(g) = grads.get(&s.var) else {
                continue;
            };
            let next_m = ((s.first_moment.as_tensor() * BETA1)? + (g * (1.0 - BETA1))?)?;
            let next_v = ((s.second_moment.as_tensor() * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let m_hat = (&next_m * scale_m)?;
            let v_hat = (&next_v * scale_v)?;
            let adjusted = (m_hat / (v_hat.sqrt()? + EPS)?)?;
            // AdamW's decay factor (1 − lr·0 = 1) stays an operation so that signed
            // zeros round exactly as in candle's AdamW.
            let decayed = (s.var.as_tensor() * 1f64)?;
            let next_theta = (decayed - (adjusted * lr)?)?;
            s.first_moment.set(&next_m)?;
            s.second_moment.set(&next_v)?;
            s.var.set(&next_theta)?;
        }
        Ok(())
    }

    /// Copies of the state (for a checkpoint).
    pub fn state(&self) -> Result<AdamState, RtnError> {
        let mut moments = BTreeMap::new();
        for s in &self.slots {
            moments.insert(
                s.name.clone(),
                (
                    s.first_moment.as_tensor().detach().copy()?,
                    s.second_moment.as_tensor().detach().copy()?,
                ),
            );
        }
        Ok(AdamState {
            step_t: self.step_t,
            moments,
        })
    }

    /// Restores a state saved by [`Adam::state`]: every parameter needs its moments,
    /// of its shape (moved to the parameter's device).
    pub fn restore(&mut self, state: &AdamState) -> Result<(), RtnError> {
        for s in &self.slots {
            let (m, v) = state.moments.get(&s.name).ok_or_else(|| {
                RtnError::InvalidModel(format!("optimiser state misses {}", s.name))
            })?;
            for (t, what) in [(m, "m"), (v, "v")] {
                if t.dims() != s.var.dims() {
                    return Err(RtnError::InvalidModel(format!(
                        "optimiser {what} of {} has shape {:?}, expected {:?}",
                        s.name,
                        t.dims(),
                        s.var.dims()
                    )));
                }
            }
            s.first_moment.set(&m.to_device(s.var.device())?)?;
            s.second_moment.set(&v.to_device(s.var.device())?)?;
        }
        self.step_t = state.step_t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};

    fn quadratic_steps(opt_step: &mut dyn FnMut(&Tensor), x: &Var, steps: usize) {
        let target = Tensor::new(&[1.0f32, -2.0, 0.5], &Device::Cpu).unwrap();
        for _ in 0..steps {
            let loss = (x.as_tensor() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            opt_step(&loss);
        }
    }

    #[test]
    fn matches_candle_adamw_without_weight_decay_bit_for_bit() {
        // Proves the update is candle's AdamW (wd 0) exactly, so the old training
        // recipe (which used AdamW) gives the same weights with this optimiser.
        let init = Tensor::new(&[0.3f32, 0.1, -0.7], &Device::Cpu).unwrap();
        let a = Var::from_tensor(&init).unwrap();
        let b = Var::from_tensor(&init).unwrap();
        let mut ours = Adam::new(vec![("x".into(), a.clone())], 0.05).unwrap();
        let mut theirs = AdamW::new(
            vec![b.clone()],
            ParamsAdamW {
                lr: 0.05,
                beta1: BETA1,
                beta2: BETA2,
                eps: EPS,
                weight_decay: 0.0,
            },
        )
        .unwrap();
        quadratic_steps(&mut |l| ours.backward_step(l).unwrap(), &a, 7);
        quadratic_steps(&mut |l| theirs.backward_step(l).unwrap(), &b, 7);
        let va: Vec<f32> = a.as_tensor().to_vec1().unwrap();
        let vb: Vec<f32> = b.as_tensor().to_vec1().unwrap();
        assert_eq!(va, vb);
        assert_ne!(va, init.to_vec1::<f32>().unwrap());
    }

    #[test]
    fn restored_state_continues_identically() {
        // Proves state()/restore(): 3 + 4 steps through a restored optimiser equal 7
        // straight steps bit for bit; a state with a wrong shape is rejected.
        let init = Tensor::new(&[0.3f32, 0.1, -0.7], &Device::Cpu).unwrap();
        let a = Var::from_tensor(&init).unwrap();
        let mut straight = Adam::new(vec![("x".into(), a.clone())], 0.05).unwrap();
        quadratic_steps(&mut |l| straight.backward_step(l).unwrap(), &a, 7);

        let b = Var::from_tensor(&init).unwrap();
        let mut first = Adam::new(vec![("x".into(), b.clone())], 0.05).unwrap();
        quadratic_steps(&mut |l| first.backward_step(l).unwrap(), &b, 3);
        let state = first.state().unwrap();
        let c = Var::from_tensor(&b.as_tensor().copy().unwrap()).unwrap();
        let mut resumed = Adam::new(vec![("x".into(), c.clone())], 0.05).unwrap();
        resumed.restore(&state).unwrap();
        assert_eq!(resumed.step_count(), 3);
        quadratic_steps(&mut |l| resumed.backward_step(l).unwrap(), &c, 4);
        assert_eq!(
            a.as_tensor().to_vec1::<f32>().unwrap(),
            c.as_tensor().to_vec1::<f32>().unwrap()
        );

        let wrong = Var::zeros(4, candle_core::DType::F32, &Device::Cpu).unwrap();
        let mut bad = Adam::new(vec![("x".into(), wrong)], 0.05).unwrap();
        assert!(bad.restore(&state).is_err());
    }
}
