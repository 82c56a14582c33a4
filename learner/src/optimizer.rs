//! The optimisers, written out so their state is ours to checkpoint (tch's wrappers of the
//! C++ optimisers cannot save momentum buffers). Update rules are PyTorch's:
//! - SGD: g ← ∇ + λ·p; b ← μ·b + g (b = g on the first step); p ← p − lr·b.
//! - Adam: g ← ∇ + λ·p; m ← β1·m + (1 − β1)·g; v ← β2·v + (1 − β2)·g²;
//!   p ← p − lr · (m / (1 − β1ᵗ)) / (√(v / (1 − β2ᵗ)) + ε).

use std::collections::{BTreeMap, HashMap};

use opg_common::config::OptimizerKind;
use tch::nn::VarStore;
use tch::Tensor;

/// Adam's β2 and ε (PyTorch's defaults).
const ADAM_BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;

/// Hyperparameters of one optimiser.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizerSettings {
    /// SGD or Adam.
    pub kind: OptimizerKind,
    /// Learning rate.
    pub learning_rate: f64,
    /// SGD momentum μ, or Adam's β1.
    pub momentum: f64,
    /// L2 weight decay λ.
    pub weight_decay: f64,
}

/// An optimiser over the trainable variables of one var store, by name.
#[derive(Debug)]
pub struct Optimizer {
    settings: OptimizerSettings,
    params: BTreeMap<String, Tensor>,
    first: BTreeMap<String, Tensor>,
    second: BTreeMap<String, Tensor>,
    steps: u64,
}

impl Optimizer {
    /// Takes the trainable variables of `vs`.
    pub fn new(vs: &VarStore, settings: OptimizerSettings) -> Self {
        let params: BTreeMap<String, Tensor> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        Optimizer {
            settings,
            params,
            first: BTreeMap::new(),
            second: BTreeMap::new(),
            steps: 0,
        }
    }

    /// The settings in force.
    pub fn settings(&self) -> OptimizerSettings {
        self.settings
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for p in self.params.values_mut() {
            p.zero_grad();
        }
    }

    /// One update from the gradients in place (parameters without a gradient are skipped).
    pub fn step(&mut self) {
        let s = self.settings;
        self.steps += 1;
        let t = self.steps as i32;
        tch::no_grad(|| {
            for (name, p) in &self.params {
                let grad = p.grad();
                if !grad.defined() {
                    continue;
                }
                let g = if s.weight_decay > 0.0 {
                    &grad + p * s.weight_decay
                } else {
                    grad.shallow_clone()
                };
                let mut p = p.shallow_clone();
                match s.kind {
                    OptimizerKind::Sgd => {
                        let update = if s.momentum > 0.0 {
                            let buf = match self.first.get_mut(name) {
                                Some(buf) => {
                                    let _ = buf.g_mul_scalar_(s.momentum).g_add_(&g);
                                    buf.shallow_clone()
                                }
                                None => {
                                    let buf = g.copy();
                                    self.first.insert(name.clone(), buf.shallow_clone());
                                    buf
                                }
                            };
                            buf
                        } else {
                            g
                        };
                        let _ = p.g_sub_(&(update * s.learning_rate));
                    }
                    OptimizerKind::Adam => {
                        let m = self
                            .first
                            .entry(name.clone())
                            .or_insert_with(|| p.zeros_like());
                        let _ = m
                            .g_mul_scalar_(s.momentum)
                            .g_add_(&(&g * (1.0 - s.momentum)));
                        let v = self
                            .second
                            .entry(name.clone())
                            .or_insert_with(|| p.zeros_like());
                        let _ = v
                            .g_mul_scalar_(ADAM_BETA2)
                            .g_add_(&(&g * &g * (1.0 - ADAM_BETA2)));
                        let m_hat = &*m / (1.0 - s.momentum.powi(t));
                        let v_hat = &*v / (1.0 - ADAM_BETA2.powi(t));
                        let _ = p.g_sub_(&(m_hat / (v_hat.sqrt() + ADAM_EPS) * s.learning_rate));
                    }
                }
            }
        });
    }

    /// The state as named tensors (`first.<param>`, `second.<param>`) and the step count.
    pub fn state(&self) -> (Vec<(String, Tensor)>, u64) {
        let mut out = Vec::new();
        for (prefix, map) in [("first.", &self.first), ("second.", &self.second)] {
            for (n, t) in map {
                out.push((format!("{prefix}{n}"), t.shallow_clone()));
            }
        }
        (out, self.steps)
    }

    /// Restores a state saved by [`Self::state`]; every buffer must belong to a parameter of
    /// this optimiser with its shape. `origin` names the source in errors.
    pub fn restore(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        steps: u64,
        origin: &str,
    ) -> Result<(), String> {
        let mut first = BTreeMap::new();
        let mut second = BTreeMap::new();
        for (name, t) in tensors {
            let (map, param) = if let Some(p) = name.strip_prefix("first.") {
                (&mut first, p)
            } else if let Some(p) = name.strip_prefix("second.") {
                (&mut second, p)
            } else {
                return Err(format!("{origin}: tensor `{name}` is not optimiser state"));
            };
            let Some(target) = self.params.get(param) else {
                return Err(format!(
                    "{origin}: state for `{param}`, which this network does not have"
                ));
            };
            if target.size() != t.size() {
                return Err(format!(
                    "{origin}: state for `{param}` has shape {:?}, the parameter {:?}",
                    t.size(),
                    target.size()
                ));
            }
            map.insert(param.to_string(), t.to_device(target.device()).copy());
        }
        if self.settings.kind == OptimizerKind::Adam && first.len() != second.len() {
            return Err(format!(
                "{origin}: Adam state has unequal first and second moments"
            ));
        }
        self.first = first;
        self.second = second;
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn one_param(value: f32) -> (VarStore, Tensor) {
        let vs = VarStore::new(Device::Cpu);
        let p = vs.root().var("w", &[1], tch::nn::Init::Const(value as f64));
        (vs, p)
    }

    fn value(t: &Tensor) -> f64 {
        t.double_value(&[0])
    }

    /// Settings of `kind` at `learning_rate` and `weight_decay`, with momentum (Adam's β1) 0.9.
    fn settings(kind: OptimizerKind, learning_rate: f64, weight_decay: f64) -> OptimizerSettings {
        OptimizerSettings {
            kind,
            learning_rate,
            momentum: 0.9,
            weight_decay,
        }
    }

    /// One step of `opt` on the loss `slope`·w of the one parameter `p`.
    fn step_on(opt: &mut Optimizer, p: &Tensor, slope: f64) {
        opt.zero_grad();
        (p * slope).sum(Kind::Float).backward();
        opt.step();
    }

    #[test]
    fn sgd_follows_pytorch_with_the_configured_learning_rate() {
        let (vs, p) = one_param(2.0);
        let mut opt = Optimizer::new(&vs, settings(OptimizerKind::Sgd, 0.1, 0.01));
        // loss = 3·w → ∇ = 3; with decay g = 3 + 0.01·2 = 3.02; first step b = g.
        step_on(&mut opt, &p, 3.0);
        assert!((value(&p) - (2.0 - 0.1 * 3.02)).abs() < 1e-6);
        // Second step: g = 3 + 0.01·1.698 = 3.01698; b = 0.9·3.02 + 3.01698.
        step_on(&mut opt, &p, 3.0);
        let b = 0.9 * 3.02 + (3.0 + 0.01 * 1.698);
        assert!(
            (value(&p) - (1.698 - 0.1 * b)).abs() < 1e-5,
            "{}",
            value(&p)
        );
    }

    #[test]
    fn adam_first_step_moves_by_the_learning_rate() {
        let (vs, p) = one_param(1.0);
        let mut opt = Optimizer::new(&vs, settings(OptimizerKind::Adam, 0.05, 0.0));
        step_on(&mut opt, &p, -4.0);
        // Bias-corrected m̂ / √v̂ = g / |g| = −1: the step is exactly lr.
        assert!((value(&p) - 1.05).abs() < 1e-6);
    }

    #[test]
    fn state_round_trips_and_a_foreign_state_is_named() {
        let (vs, p) = one_param(1.0);
        let sgd = settings(OptimizerKind::Sgd, 0.1, 0.0);
        let mut opt = Optimizer::new(&vs, sgd);
        step_on(&mut opt, &p, 2.0);
        let (state, steps) = opt.state();
        let map: HashMap<String, Tensor> = state.into_iter().collect();
        let (vs2, _) = one_param(1.0);
        let mut again = Optimizer::new(&vs2, sgd);
        again.restore(&map, steps, "opt").unwrap();
        assert_eq!(again.steps(), 1);
        assert_eq!(value(&again.first["w"]), 2.0);
        let mut foreign = HashMap::new();
        foreign.insert(
            "first.v".to_string(),
            Tensor::zeros([1], (Kind::Float, Device::Cpu)),
        );
        let err = again.restore(&foreign, 1, "opt.safetensors").unwrap_err();
        assert!(err.contains("`v`"), "{err}");
    }
}
