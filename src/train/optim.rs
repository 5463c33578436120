//! SurfEmb's optimiser (spec surfemb-training.md §3): Adam (β = 0.9, 0.999, ε = 1e-8, no weight decay) from
//! burn, with two parameter groups, `cnn` at lr 1e-4 and `mlps` at 3e-5, and the linear warm-up
//! lr_k = base·min(1, k/warmup) per optimizer step k (0-based, so step 0 has lr 0 while the moments still move).
//! BatchNorm buffers are not optimised. The moments are exported for checkpoints so `--resume` continues exactly.

use crate::nets::burn_net::{to_vec, BurnMember, ParamGroup};
use crate::{Error, Result};
use burn::optim::{AdamConfig, AdamState, AdaptiveMomentumState, Optimizer};
use burn::tensor::{Gradients, Tensor, TensorData};

/// Learning rates and the warm-up.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OptimConfig {
    /// Base lr of the encoder, decoders and heads (SurfEmb: 1e-4).
    pub lr_cnn: f64,
    /// Base lr of the key nets (SurfEmb: 3e-5).
    pub lr_mlp: f64,
    /// Optimizer steps of the linear warm-up (SurfEmb: 2000; 0 = none).
    pub warmup_steps: u64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig { lr_cnn: 1e-4, lr_mlp: 3e-5, warmup_steps: 2000 }
    }
}

impl OptimConfig {
    /// The warm-up factor of optimizer step `k` (0-based): min(1, k/warmup), 1 without warm-up.
    pub fn warmup_factor(&self, k: u64) -> f64 {
        if self.warmup_steps == 0 {
            1.0
        } else {
            (k as f64 / self.warmup_steps as f64).min(1.0)
        }
    }
}

/// One parameter's Adam moments on the host (for checkpoints).
#[derive(Clone, Debug, PartialEq)]
pub struct MomentState {
    /// Steps taken.
    pub time: usize,
    /// First moment.
    pub m1: Vec<f32>,
    /// Second moment.
    pub m2: Vec<f32>,
}

/// Adam over a member's parameters.
pub struct TrainOptimizer {
    adam: burn::optim::Adam,
    state: Vec<Option<AdamState<1>>>,
    /// The configuration.
    pub config: OptimConfig,
    /// Optimizer steps taken.
    pub step: u64,
}

impl TrainOptimizer {
    /// Fresh state for `member`'s parameters.
    pub fn new(member: &BurnMember, config: OptimConfig) -> Self {
        let adam = AdamConfig::new().with_beta_1(0.9).with_beta_2(0.999).with_epsilon(1e-8).build();
        TrainOptimizer { adam, state: vec![None; member.params().len()], config, step: 0 }
    }

    /// One optimizer step with `grads` (from `loss.backward()`): each Cnn/Mlp parameter moves by Adam at its
    /// group's lr × the warm-up factor; a parameter with no gradient (an object absent from the batch) keeps
    /// moving on its momentum once it has any, as PyTorch ≤ 1.x's zeroed grads do (spec §5).
    pub fn step(&mut self, member: &mut BurnMember, grads: &Gradients) -> Result<()> {
        let f = self.config.warmup_factor(self.step);
        for (i, p) in member.params_mut().iter_mut().enumerate() {
            let lr = match p.group {
                ParamGroup::Cnn => self.config.lr_cnn * f,
                ParamGroup::Mlp => self.config.lr_mlp * f,
                ParamGroup::Buffer => continue,
            };
            let grad = match p.value.grad(grads) {
                Some(g) => g,
                None if self.state[i].is_some() => p.value.clone().inner().zeros_like(),
                None => continue,
            };
            let (new, st) = self.adam.step(lr, p.value.clone().inner(), grad, self.state[i].take());
            self.state[i] = st;
            p.value = Tensor::from_inner(new).require_grad();
        }
        self.step += 1;
        Ok(())
    }

    /// The moments of every parameter (None where no step touched it yet).
    pub fn export(&self) -> Result<Vec<Option<MomentState>>> {
        self.state
            .iter()
            .map(|s| {
                s.as_ref()
                    .map(|s| {
                        Ok(MomentState {
                            time: s.momentum.time,
                            m1: to_vec(&s.momentum.moment_1)?,
                            m2: to_vec(&s.momentum.moment_2)?,
                        })
                    })
                    .transpose()
            })
            .collect()
    }

    /// Restores moments exported by [`Self::export`] for the same member layout, and the step count.
    pub fn import(&mut self, member: &BurnMember, moments: Vec<Option<MomentState>>, step: u64) -> Result<()> {
        if moments.len() != member.params().len() {
            return Err(Error::invalid(
                "optimizer state",
                format!("{} entries for {} parameters", moments.len(), member.params().len()),
            ));
        }
        let device = member.device().clone();
        for (i, (m, p)) in moments.into_iter().zip(member.params()).enumerate() {
            let n = p.shape.iter().product::<usize>();
            self.state[i] = match m {
                None => None,
                Some(m) if m.m1.len() != n || m.m2.len() != n => {
                    return Err(Error::invalid(
                        format!("optimizer state of {}", p.key),
                        format!("{} / {} values for {n}", m.m1.len(), m.m2.len()),
                    ))
                }
                Some(m) => {
                    let t = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [n]), &device).inner();
                    Some(AdamState::new(AdaptiveMomentumState {
                        time: m.time,
                        moment_1: t(m.m1),
                        moment_2: t(m.m2),
                        max_moment_2: None,
                    }))
                }
            };
        }
        self.step = step;
        Ok(())
    }
}
