//! What GAIL and guided cost learning share (notes §14.6–14.7): the encoding of `(s, a)` pairs
//! as discriminator/reward inputs, and [`PolicyLearner`], the actor-critic with its PPO update
//! (notes §8.6: GAE eq. 51–52, clipped surrogate eq. 58, value loss eq. 59) on any
//! [`RolloutBuffer`] whose rewards the caller has replaced with learned ones.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};

use deeprl_core::Action;
use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::space::Space;
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{AdamConfig, ParamStore};

use crate::common::checkpoint::load_permutation;
use crate::common::rollout::RolloutBuffer;
use crate::harness::error::check_finite;
use crate::harness::{HarnessError, Result};
use crate::nets::actor_critic::shuffle;
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, LossStats, MinibatchView, NetSpec, PolicyHead, PolicyObjective,
};

/// Width of the action part of a discriminator/reward input for `space`: `n` for `Discrete(n)`
/// (one-hot), the dimension for a `Box`.
pub fn action_encoding_dim(space: &Space) -> Result<usize> {
    match space {
        Space::Discrete(n) if *n > 0 => Ok(*n),
        Space::Box(b) if b.dim() > 0 => Ok(b.dim()),
        other => Err(HarnessError::InvalidArgument(format!(
            "adversarial imitation supports Discrete and Box action spaces, not {other}"
        ))),
    }
}

/// Writes the encoding of the flat action `flat` of `space` into `out`
/// ([`action_encoding_dim`] values): a one-hot row for a discrete index, the action clipped to
/// the bounds for a `Box` (the policy's raw Gaussian sample may lie outside; the expert's cannot).
pub fn encode_action(space: &Space, flat: &[f32], out: &mut [f32]) -> Result<()> {
    match space {
        Space::Discrete(n) => {
            let index = flat.first().copied().unwrap_or(f32::NAN);
            if out.len() != *n || !(index >= 0.0 && (index as usize) < *n && index.fract() == 0.0) {
                return Err(HarnessError::InvalidArgument(format!(
                    "encoding action {index} of {space} into {} values",
                    out.len()
                )));
            }
            out.fill(0.0);
            out[index as usize] = 1.0;
        }
        Space::Box(b) => {
            if flat.len() != b.dim() || out.len() != b.dim() {
                return Err(HarnessError::InvalidArgument(format!(
                    "encoding a {}-value action of {space} into {} values",
                    flat.len(),
                    out.len()
                )));
            }
            out.copy_from_slice(flat);
            b.clip(out);
        }
        other => return Err(HarnessError::InvalidArgument(format!("cannot encode actions of {other}"))),
    }
    Ok(())
}

/// Rows `[obs, encode_action(action)]` for `n` observations `[n × obs_dim]` and flat actions
/// `[n × act_dim]`, written into `out [n × (obs_dim + action_encoding_dim)]`.
pub fn encode_pairs(space: &Space, obs: &[f32], actions: &[f32], obs_dim: usize, out: &mut [f32]) -> Result<()> {
    let enc = action_encoding_dim(space)?;
    let act_dim = space.flat_dim();
    let width = obs_dim + enc;
    let n = out.len().checked_div(width).unwrap_or(0);
    if obs.len() != n * obs_dim || actions.len() != n * act_dim || out.len() != n * width {
        return Err(HarnessError::InvalidArgument(format!(
            "encoding pairs: {} observation values, {} action values and {} output values do not make rows of \
             {obs_dim} + {act_dim} → {width}",
            obs.len(),
            actions.len(),
            out.len()
        )));
    }
    for i in 0..n {
        let row = &mut out[i * width..(i + 1) * width];
        row[..obs_dim].copy_from_slice(&obs[i * obs_dim..(i + 1) * obs_dim]);
        encode_action(space, &actions[i * act_dim..(i + 1) * act_dim], &mut row[obs_dim..])?;
    }
    Ok(())
}

/// Writes Adam's moments into `store` as `{prefix}.m` / `{prefix}.v`.
pub(crate) fn store_adam(store: &mut ParamStore, prefix: &str, opt: &FastAdam) -> Result<()> {
    let nn = |e| HarnessError::algorithm("saving optimiser moments", e);
    let (m, v) = opt.moments();
    store.insert_f64(&format!("{prefix}.m"), &[m.len()], m.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
    store.insert_f64(&format!("{prefix}.v"), &[v.len()], v.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
    Ok(())
}

/// Restores Adam's moments written by [`store_adam`].
pub(crate) fn restore_adam(store: &ParamStore, prefix: &str, opt: &mut FastAdam, steps: u64) -> Result<()> {
    let nn = |e| HarnessError::algorithm("restoring optimiser moments", e);
    let read = |name: String| -> Result<Vec<f32>> {
        store.require(&name).and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)
    };
    let (m, v) = (read(format!("{prefix}.m"))?, read(format!("{prefix}.v"))?);
    opt.restore(&m, &v, steps).map_err(nn)
}

/// The PPO hyperparameters of one policy update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PpoSettings {
    /// Passes over the rollout.
    pub n_epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Surrogate clip range ε (notes eq. 58).
    pub clip_range: f32,
    /// Value and entropy coefficients.
    pub coefs: LossCoefs,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Adam learning rate of this update.
    pub learning_rate: f64,
}

/// Scalars of one PPO update, averaged over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PolicyUpdateStats {
    /// Mean loss terms.
    pub loss: LossStats,
    /// Mean gradient norm before clipping.
    pub grad_norm: f64,
    /// Minibatch steps taken.
    pub gradient_steps: usize,
}

/// An actor-critic ([`ActorCritic`], fused MLPs) with Adam and the PPO update (notes §8.6) on a
/// filled [`RolloutBuffer`] whose advantages and returns are computed.
pub struct PolicyLearner {
    net: ActorCritic,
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

impl PolicyLearner {
    /// Writes the minibatch permutation (shuffled in place each epoch, so it carries over).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.usizes(&self.indices);
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.indices = load_permutation(input, self.indices.len(), "PPO minibatch permutation")?;
        Ok(())
    }

    /// Networks for `obs_dim` observations and `head` (initialised from the `policy-init` stream
    /// of `seeds`; minibatches shuffled by its `minibatch` stream), able to act on `act_batch` rows
    /// at once, trained in minibatches of `batch_size`.
    pub fn new(
        obs_dim: usize,
        head: PolicyHead,
        spec: &NetSpec,
        seeds: &SeedSequence,
        act_batch: usize,
        batch_size: usize,
        adam: AdamConfig,
    ) -> Result<Self> {
        let minibatch_rng = seeds.rng("minibatch");
        let net = ActorCritic::new(obs_dim, head, spec, &mut seeds.rng("policy-init"), act_batch, batch_size)?;
        let optimizers = net
            .param_sizes()
            .into_iter()
            .map(|s| FastAdam::new(s, adam).map_err(|e| HarnessError::algorithm("building Adam", e)))
            .collect::<Result<Vec<_>>>()?;
        let b = batch_size.max(1);
        let a = head.act_dim();
        Ok(Self {
            net,
            optimizers,
            minibatch_rng,
            indices: Vec::new(),
            mb_obs: vec![0.0; b * obs_dim],
            mb_actions: vec![0.0; b * a],
            mb_old_log_probs: vec![0.0; b],
            mb_advantages: vec![0.0; b],
            mb_old_values: vec![0.0; b],
            mb_returns: vec![0.0; b],
        })
    }

    /// The networks.
    pub fn net(&self) -> &ActorCritic {
        &self.net
    }

    /// The networks, mutably (for acting and collecting).
    pub fn net_mut(&mut self) -> &mut ActorCritic {
        &mut self.net
    }

    /// Adam steps taken.
    pub fn adam_steps(&self) -> u64 {
        self.optimizers.first().map(FastAdam::steps).unwrap_or(0)
    }

    /// The generator that shuffles minibatches.
    pub fn minibatch_rng(&self) -> &DeepRng {
        &self.minibatch_rng
    }

    /// One PPO update: `n_epochs` passes of shuffled minibatches of the clipped surrogate, value
    /// loss and entropy bonus (notes eq. 58–60) over `buffer` (advantages normalised per
    /// minibatch). A NaN loss or gradient is an error naming the quantity and `step`.
    pub fn update(&mut self, buffer: &RolloutBuffer, s: &PpoSettings, step: u64) -> Result<PolicyUpdateStats> {
        for opt in &mut self.optimizers {
            opt.set_learning_rate(s.learning_rate);
        }
        let (d, a) = (buffer.obs_dim, buffer.act_dim);
        let total = buffer.len();
        let b = s.batch_size.min(self.mb_old_log_probs.len()).max(1);
        if self.indices.len() != total {
            self.indices = (0..total).collect();
        }
        let objective = PolicyObjective::Clipped { clip: s.clip_range };
        let mut out = PolicyUpdateStats::default();
        for _ in 0..s.n_epochs {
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
                if m > 1 {
                    normalize_advantages(&mut self.mb_advantages[..m], 1e-8)?;
                }
                let view = MinibatchView {
                    actions: &self.mb_actions[..m * a],
                    old_log_probs: &self.mb_old_log_probs[..m],
                    advantages: &self.mb_advantages[..m],
                    old_values: &self.mb_old_values[..m],
                    returns: &self.mb_returns[..m],
                };
                let stats = self.net.loss_and_grads(&self.mb_obs[..m * d], &view, objective, &s.coefs)?;
                check_finite("the policy loss", stats.policy_loss, step)?;
                check_finite("the value loss", stats.value_loss, step)?;
                let norm = self.net.clip_grad_norm(s.max_grad_norm);
                check_finite("the policy gradient norm", norm, step)?;
                let optimizers = &mut self.optimizers;
                self.net.for_each_param(|k, params, grads| {
                    optimizers[k].step(params, grads).map_err(|e| HarnessError::algorithm("Adam step", e))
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

    /// Writes the weights (`pi.*`, `vf.*`, `log_std`) and Adam moments (`adam.K.m/v`) into `store`.
    pub fn write_store(&self, store: &mut ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("saving the policy", e);
        store.extend(&self.net.to_param_store()?).map_err(nn)?;
        for (k, opt) in self.optimizers.iter().enumerate() {
            store_adam(store, &format!("adam.{k}"), opt)?;
        }
        Ok(())
    }

    /// Restores what [`write_store`](Self::write_store) wrote, and the minibatch generator.
    pub fn restore(&mut self, store: &ParamStore, adam_steps: u64, minibatch_rng: DeepRng) -> Result<()> {
        self.net.load_param_store(store)?;
        for (k, opt) in self.optimizers.iter_mut().enumerate() {
            restore_adam(store, &format!("adam.{k}"), opt, adam_steps)?;
        }
        self.minibatch_rng = minibatch_rng;
        Ok(())
    }
}

/// Converts a flat action of `space` (clipping continuous ones to the bounds).
pub(crate) fn flat_to_action(space: &Space, flat: &mut [f32]) -> Result<Action> {
    match space {
        Space::Discrete(_) => Ok(Action::Discrete(flat[0] as usize)),
        Space::Box(b) => {
            b.clip(flat);
            Ok(Action::Continuous(flat.to_vec()))
        }
        other => Err(HarnessError::InvalidArgument(format!("unsupported action space {other}"))),
    }
}
