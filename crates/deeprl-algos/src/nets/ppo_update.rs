//! The PPO update (notes §8.6) on an [`ActorCritic`]: `n_epochs` passes of shuffled minibatches
//! of the clipped surrogate (eq. 58) or the KL-penalised one (§8.4.1), the value loss (eq. 59)
//! and the entropy bonus (eq. 60), global gradient-norm clipping and Adam. PPO, GAIL and guided
//! cost learning all step through [`PpoUpdater::update`]; what differs between them (the rewards
//! in the buffer, PPO's imitation term) comes in through the buffer and the `extra_gradient` hook.

use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{AdamConfig, ParamStore};

use crate::common::checkpoint::{adam_steps, load_permutation, put_adam_moments, restore_adam_moments};
use crate::common::rollout::RolloutBuffer;
use crate::harness::error::check_finite;
use crate::harness::{HarnessError, Result};
use crate::nets::actor_critic::{ActorCritic, LossCoefs, LossStats, MinibatchView, PolicyObjective, shuffle};

/// The hyperparameters of one PPO update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PpoSettings {
    /// Passes over the rollout.
    pub n_epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// The surrogate: clipped with range ε (notes eq. 58) or KL-penalised (§8.4.1).
    pub objective: PolicyObjective,
    /// Value and entropy coefficients.
    pub coefs: LossCoefs,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Adam learning rate of this update.
    pub learning_rate: f64,
    /// Whether each minibatch's advantages are normalised to zero mean and unit variance.
    pub normalize_advantage: bool,
    /// Stops the epochs, without taking that minibatch's step, once a minibatch's approximate KL
    /// exceeds 1.5 × this (SB3's rule); 0 never stops.
    pub target_kl: f64,
}

/// Scalars of one PPO update, averaged over its minibatch steps.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PolicyUpdateStats {
    /// Mean loss terms.
    pub loss: LossStats,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Minibatch steps taken.
    pub gradient_steps: usize,
    /// Whether the target KL stopped the epochs early.
    pub early_stopped: bool,
}

/// Adam (one per parameter buffer of the network), the minibatch permutation and generator, and
/// the minibatch buffers of the PPO update.
pub struct PpoUpdater {
    optimizers: Vec<FastAdam>,
    minibatch_rng: DeepRng,
    indices: Vec<usize>,
    mb_obs: Vec<f32>,
    mb_actions: Vec<f32>,
    mb_old_log_probs: Vec<f32>,
    mb_advantages: Vec<f32>,
    mb_old_values: Vec<f32>,
    mb_returns: Vec<f32>,
}

impl PpoUpdater {
    /// An updater for `net` (on `obs_dim` observations) in minibatches of up to `batch_size` rows of a rollout of
    /// `rollout_len` rows (0: sized by the first update), shuffled by `minibatch_rng`.
    pub fn new(
        net: &ActorCritic,
        obs_dim: usize,
        adam: AdamConfig,
        batch_size: usize,
        rollout_len: usize,
        minibatch_rng: DeepRng,
    ) -> Result<Self> {
        let optimizers = net
            .param_sizes()
            .into_iter()
            .map(|s| FastAdam::new(s, adam).map_err(|e| HarnessError::algorithm("building Adam", e)))
            .collect::<Result<Vec<_>>>()?;
        let (b, d, a) = (batch_size.max(1), obs_dim, net.head().act_dim());
        Ok(Self {
            optimizers,
            minibatch_rng,
            indices: (0..rollout_len).collect(),
            mb_obs: vec![0.0; b * d],
            mb_actions: vec![0.0; b * a],
            mb_old_log_probs: vec![0.0; b],
            mb_advantages: vec![0.0; b],
            mb_old_values: vec![0.0; b],
            mb_returns: vec![0.0; b],
        })
    }

    /// Adam steps taken.
    pub fn adam_steps(&self) -> u64 {
        adam_steps(&self.optimizers)
    }

    /// The generator that shuffles minibatches.
    pub fn minibatch_rng(&self) -> &DeepRng {
        &self.minibatch_rng
    }

    /// Replaces the minibatch generator (when a checkpoint is restored).
    pub fn set_minibatch_rng(&mut self, rng: DeepRng) {
        self.minibatch_rng = rng;
    }

    /// Adds the Adam moments to `store` as `adam.K.m` / `adam.K.v` (`label` names the algorithm
    /// in errors).
    pub fn write_moments(&self, store: &mut ParamStore, label: &str) -> Result<()> {
        put_adam_moments(store, &self.optimizers, label)
    }

    /// Restores what [`write_moments`](Self::write_moments) wrote, with `steps` Adam steps taken.
    pub fn restore_moments(&mut self, store: &ParamStore, steps: u64, label: &str) -> Result<()> {
        restore_adam_moments(store, &mut self.optimizers, steps, label)
    }

    /// Writes the minibatch permutation (each epoch shuffles the previous one, so it carries over
    /// between updates).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.usizes(&self.indices);
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote: a permutation of the rollout's
    /// rows (of any length while the rollout length is not yet known).
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.indices = load_permutation(input, self.indices.len(), "PPO minibatch permutation")?;
        Ok(())
    }

    /// One PPO update of `net` on `buffer` (advantages and returns computed). `extra_gradient`
    /// runs after each minibatch's loss gradient and before clipping, to add a term to it (PPO's
    /// imitation loss); a NaN loss or gradient is an error naming the quantity and `step`.
    pub fn update(
        &mut self,
        net: &mut ActorCritic,
        buffer: &RolloutBuffer,
        s: &PpoSettings,
        step: u64,
        mut extra_gradient: impl FnMut(&mut ActorCritic) -> Result<()>,
    ) -> Result<PolicyUpdateStats> {
        for opt in &mut self.optimizers {
            opt.set_learning_rate(s.learning_rate);
        }
        let (d, a) = (buffer.obs_dim, buffer.act_dim);
        let total = buffer.len();
        let b = s.batch_size.min(self.mb_old_log_probs.len()).max(1);
        if self.indices.len() != total {
            self.indices = (0..total).collect();
        }
        let mut out = PolicyUpdateStats::default();
        'epochs: for _ in 0..s.n_epochs {
            shuffle(&mut self.indices, &mut self.minibatch_rng);
            for start in (0..total).step_by(b) {
                let idx = &self.indices[start..(start + b).min(total)];
                let m = idx.len();
                for (j, &i) in idx.iter().enumerate() {
                    self.mb_obs[j * d..(j + 1) * d].copy_from_slice(&buffer.obs[i * d..(i + 1) * d]);
                    self.mb_actions[j * a..(j + 1) * a].copy_from_slice(&buffer.actions[i * a..(i + 1) * a]);
                    self.mb_old_log_probs[j] = buffer.log_probs[i];
                    self.mb_advantages[j] = buffer.advantages[i];
                    self.mb_old_values[j] = buffer.values[i];
                    self.mb_returns[j] = buffer.returns[i];
                }
                if s.normalize_advantage && m > 1 {
                    normalize_advantages(&mut self.mb_advantages[..m], 1e-8)?;
                }
                let view = MinibatchView {
                    actions: &self.mb_actions[..m * a],
                    old_log_probs: &self.mb_old_log_probs[..m],
                    advantages: &self.mb_advantages[..m],
                    old_values: &self.mb_old_values[..m],
                    returns: &self.mb_returns[..m],
                };
                // Notes eq. 58–60: surrogate, value loss and entropy bonus, gradients by hand.
                let stats = net.loss_and_grads(&self.mb_obs[..m * d], &view, s.objective, &s.coefs)?;
                check_finite("the policy loss", stats.policy_loss, step)?;
                check_finite("the value loss", stats.value_loss, step)?;
                if s.target_kl > 0.0 && stats.approx_kl > 1.5 * s.target_kl {
                    out.early_stopped = true;
                    break 'epochs;
                }
                extra_gradient(net)?;
                // Global-norm clipping, applied by Adam as it reads each gradient (the same bits
                // as scaling the gradients first).
                let (norm, scale) = net.clip_scale(s.max_grad_norm);
                check_finite("the gradient norm", norm, step)?;
                let optimizers = &mut self.optimizers;
                net.for_each_param(|k, params, grads| {
                    optimizers[k].step_scaled(params, grads, scale).map_err(|e| HarnessError::algorithm("Adam step", e))
                })?;
                let l = &mut out.loss;
                l.policy_loss += stats.policy_loss;
                l.value_loss += stats.value_loss;
                l.entropy += stats.entropy;
                l.approx_kl += stats.approx_kl;
                l.clip_fraction += stats.clip_fraction;
                l.total += stats.total;
                out.grad_norm += norm;
                out.gradient_steps += 1;
            }
        }
        if out.gradient_steps > 0 {
            let n = out.gradient_steps as f64;
            let l = &mut out.loss;
            for v in [&mut l.policy_loss, &mut l.value_loss, &mut l.entropy, &mut l.approx_kl, &mut l.clip_fraction] {
                *v /= n;
            }
            l.total /= n;
            out.grad_norm /= n;
        }
        Ok(out)
    }
}
