//! Generative adversarial imitation learning, GAIL (notes §14.7, "IRL as a GAN").
//!
//! A discriminator D_ψ(s, a) = σ(f_ψ(s, a)) — an MLP on the observation and the action (one-hot
//! for a discrete action, the clipped vector for a continuous one) — is trained by binary
//! cross-entropy to tell expert pairs (label 1) from the policy's (label 0), maximising
//! E_expert[log D] + E_π[log(1 − D)] (§14.7), optionally with a Bernoulli entropy bonus that keeps
//! it from saturating. The policy is trained by PPO (notes §8.6: GAE eq. 51–52, clipped surrogate
//! eq. 58, value loss eq. 59) on the learned reward, alternating each iteration:
//!
//! 1. collect `n_steps × n_envs` steps with the policy ([`RolloutCollector`], synchronous envs, so
//!    the order is deterministic); the environment's reward is only used to report returns;
//! 2. `disc_epochs` passes of discriminator minibatches over the rollout, each policy minibatch
//!    paired with an equal-sized minibatch drawn from the demonstrations;
//! 3. replace the rollout's rewards by r(s, a) from the updated discriminator;
//! 4. GAE and PPO epochs on those rewards.
//!
//! # The reward
//!
//! `reward = "neg_log_one_minus_d"` (the default) is r = −log(1 − D) = softplus(f): always
//! positive, so it also rewards staying alive, which suits tasks that end on failure (CartPole).
//! `reward = "logit"` is r = log D − log(1 − D) = f (the AIRL form): no sign bias, for tasks
//! whose episodes should end (reaching a goal). The notes' policy update ∇θ log π · log D is a
//! third form; both used here have the same fixed point (D = ½ where the policy matches the expert).
//!
//! The pieces shared with guided cost learning ([`super::gcl`]) live here too:
//! [`encode_action`] (the discriminator/reward input), [`PolicyLearner`] (the actor-critic with its
//! PPO update on any [`RolloutBuffer`]) and [`PpoSettings`].

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::Action;
use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::space::Space;
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::fast::{Adam as FastAdam, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, CheckpointMeta, MlpConfig, ParamStore};
use deeprl_nn::{load_checkpoint, read_checkpoint_meta, save_checkpoint};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::load_permutation;
use crate::common::demonstrations::Demonstrations;
use crate::common::rollout::{EpisodeEnd, RolloutBuffer, RolloutCollector};
use crate::common::schedule::{ScheduleKind, check_schedule};
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::shuffle;
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, LossStats, MinibatchView, NetSpec, PolicyHead, PolicyObjective,
};

// =============================================================================================
// Shared pieces: action encoding, NaN checks, the PPO policy learner
// =============================================================================================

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

// =============================================================================================
// The discriminator
// =============================================================================================

/// log σ(z) without overflow.
fn log_sigmoid(z: f32) -> f32 {
    -((-z).max(0.0) + (-z.abs()).exp().ln_1p())
}

/// σ(z).
fn sigmoid(z: f32) -> f32 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// Scalars of one discriminator loss evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DiscriminatorStats {
    /// Binary cross-entropy −mean_E log D − mean_π log(1 − D) (before the entropy bonus).
    pub loss: f64,
    /// Fraction of expert pairs with D > ½.
    pub expert_accuracy: f64,
    /// Fraction of policy pairs with D < ½.
    pub policy_accuracy: f64,
    /// Mean Bernoulli entropy of D over both sets.
    pub entropy: f64,
}

/// The discriminator's loss and its gradient with respect to the logits f (D = σ(f)):
///
/// L = −(1/N_E) Σ_E log σ(f) − (1/N_π) Σ_π log(1 − σ(f)) − c · (1/(N_E + N_π)) Σ H(σ(f)),
///
/// the negated objective of notes §14.7 with an optional entropy bonus c. With D = σ(f):
/// ∂L/∂f_E = −(1 − D)/N_E, ∂L/∂f_π = D/N_π, and ∂H/∂f = −f·D(1 − D), so the bonus adds
/// c·f·D(1 − D)/(N_E + N_π). Gradients are *written* into `d_expert` / `d_policy`.
pub fn discriminator_loss_and_grads(
    expert_logits: &[f32],
    policy_logits: &[f32],
    ent_coef: f32,
    d_expert: &mut [f32],
    d_policy: &mut [f32],
) -> Result<DiscriminatorStats> {
    let (ne, np) = (expert_logits.len(), policy_logits.len());
    if ne == 0 || np == 0 || d_expert.len() != ne || d_policy.len() != np {
        return Err(HarnessError::InvalidArgument(format!(
            "discriminator loss: {ne} expert and {np} policy logits (both must be non-empty) with {} and {} gradient \
             slots",
            d_expert.len(),
            d_policy.len()
        )));
    }
    let inv_all = 1.0 / (ne + np) as f32;
    let mut stats = DiscriminatorStats::default();
    let mut entropy_of = |f: f32, d: f32| -> f32 {
        // H = −D log D − (1 − D) log(1 − D), with log D = log σ(f), log(1 − D) = log σ(−f).
        let h = -(d * log_sigmoid(f) + (1.0 - d) * log_sigmoid(-f));
        stats.entropy += f64::from(h);
        ent_coef * f * d * (1.0 - d) * inv_all
    };
    let mut loss = 0.0f64;
    let (mut right_e, mut right_p) = (0usize, 0usize);
    for (g, &f) in d_expert.iter_mut().zip(expert_logits) {
        let d = sigmoid(f);
        loss -= f64::from(log_sigmoid(f)) / ne as f64;
        right_e += usize::from(f > 0.0);
        *g = -(1.0 - d) / ne as f32 + entropy_of(f, d);
    }
    for (g, &f) in d_policy.iter_mut().zip(policy_logits) {
        let d = sigmoid(f);
        loss -= f64::from(log_sigmoid(-f)) / np as f64;
        right_p += usize::from(f < 0.0);
        *g = d / np as f32 + entropy_of(f, d);
    }
    stats.loss = loss;
    stats.entropy /= (ne + np) as f64;
    stats.expert_accuracy = right_e as f64 / ne as f64;
    stats.policy_accuracy = right_p as f64 / np as f64;
    Ok(stats)
}

/// Which function of the discriminator the policy is rewarded with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GailReward {
    /// r = −log(1 − D) = softplus(f) > 0 (GAIL; also rewards survival).
    #[default]
    NegLogOneMinusD,
    /// r = log D − log(1 − D) = f (AIRL's form; no sign bias).
    Logit,
}

impl GailReward {
    /// The reward for discriminator logit `f` (D = σ(f)).
    pub fn of_logit(self, f: f32) -> f32 {
        match self {
            GailReward::NegLogOneMinusD => -log_sigmoid(-f),
            GailReward::Logit => f,
        }
    }
}

/// A discriminator D(s, a) = σ(f(s, a)) on [`FastMlp`], with Adam and a workspace per side.
pub struct Discriminator {
    net: FastMlp,
    adam: FastAdam,
    grads: Vec<f32>,
    grads_policy: Vec<f32>,
    ws_expert: Workspace,
    ws_policy: Workspace,
    logits_expert: Vec<f32>,
    logits_policy: Vec<f32>,
    d_expert: Vec<f32>,
    d_policy: Vec<f32>,
    batch: usize,
}

impl Discriminator {
    /// An MLP from `input_dim` inputs through `hidden` to one logit, trained on minibatches of
    /// up to `batch` rows per side.
    pub fn new(
        input_dim: usize,
        hidden: &[usize],
        activation: Activation,
        learning_rate: f64,
        batch: usize,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let nn = |e| HarnessError::algorithm("building the discriminator", e);
        let config =
            MlpConfig::new(input_dim, hidden, 1).activation(activation).orthogonal(std::f64::consts::SQRT_2, 1.0);
        let net = FastMlp::new(&config, rng).map_err(nn)?;
        let batch = batch.max(1);
        let adam =
            FastAdam::new(net.num_params(), AdamConfig { lr: learning_rate, ..AdamConfig::default() }).map_err(nn)?;
        Ok(Self {
            grads: net.zero_grads(),
            grads_policy: net.zero_grads(),
            ws_expert: net.workspace(batch).map_err(nn)?,
            ws_policy: net.workspace(batch).map_err(nn)?,
            adam,
            net,
            logits_expert: vec![0.0; batch],
            logits_policy: vec![0.0; batch],
            d_expert: vec![0.0; batch],
            d_policy: vec![0.0; batch],
            batch,
        })
    }

    /// The network.
    pub fn net(&self) -> &FastMlp {
        &self.net
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.net.input_dim()
    }

    /// Logits f of `rows [n × input_dim]` (any n) into `out [n]`.
    pub fn logits(&mut self, rows: &[f32], out: &mut [f32]) -> Result<()> {
        let nn = |e| HarnessError::algorithm("discriminator forward pass", e);
        let w = self.net.input_dim();
        let n = out.len();
        if rows.len() != n * w {
            return Err(HarnessError::InvalidArgument(format!(
                "discriminator: {} input values for {n} rows of {w}",
                rows.len()
            )));
        }
        let mut start = 0;
        while start < n {
            let m = (n - start).min(self.batch);
            self.net
                .forward(&rows[start * w..(start + m) * w], m, &mut self.ws_policy, &mut out[start..start + m])
                .map_err(nn)?;
            start += m;
        }
        Ok(())
    }

    /// One gradient step of [`discriminator_loss_and_grads`] on `expert [n_e × input_dim]` and
    /// `policy [n_p × input_dim]` (each at most the batch size).
    pub fn step(&mut self, expert: &[f32], policy: &[f32], ent_coef: f32, step: u64) -> Result<DiscriminatorStats> {
        let nn = |e| HarnessError::algorithm("discriminator update", e);
        let w = self.net.input_dim();
        let (ne, np) = (expert.len() / w.max(1), policy.len() / w.max(1));
        if ne > self.batch || np > self.batch || ne * w != expert.len() || np * w != policy.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "discriminator step: {} expert and {} policy values for rows of {w}, at most {} rows",
                expert.len(),
                policy.len(),
                self.batch
            )));
        }
        self.net.forward(expert, ne, &mut self.ws_expert, &mut self.logits_expert[..ne]).map_err(nn)?;
        self.net.forward(policy, np, &mut self.ws_policy, &mut self.logits_policy[..np]).map_err(nn)?;
        let stats = discriminator_loss_and_grads(
            &self.logits_expert[..ne],
            &self.logits_policy[..np],
            ent_coef,
            &mut self.d_expert[..ne],
            &mut self.d_policy[..np],
        )?;
        check_finite("the discriminator loss", stats.loss, step)?;
        self.net.backward(&mut self.ws_expert, &self.d_expert[..ne], &mut self.grads, None).map_err(nn)?;
        self.net.backward(&mut self.ws_policy, &self.d_policy[..np], &mut self.grads_policy, None).map_err(nn)?;
        for (g, p) in self.grads.iter_mut().zip(&self.grads_policy) {
            *g += p;
        }
        self.adam.step(self.net.params_mut(), &self.grads).map_err(nn)?;
        Ok(stats)
    }

    /// Writes the weights (`disc.*`) and Adam moments (`disc_adam.m/v`) into `store`.
    pub fn write_store(&self, store: &mut ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("saving the discriminator", e);
        store.extend(&self.net.to_param_store("disc").map_err(nn)?).map_err(nn)?;
        store_adam(store, "disc_adam", &self.adam)
    }

    /// Adam steps taken.
    pub fn adam_steps(&self) -> u64 {
        self.adam.steps()
    }

    /// Restores what [`write_store`](Self::write_store) wrote.
    pub fn restore(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        self.net.load_from_store(store, "disc").map_err(|e| HarnessError::algorithm("loading the discriminator", e))?;
        restore_adam(store, "disc_adam", &mut self.adam, adam_steps)
    }
}

// =============================================================================================
// GAIL
// =============================================================================================

/// GAIL's hyperparameters (PPO part: SB3-like defaults; discriminator: the `imitation` library's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GailConfig {
    /// Demonstrations file (safetensors, see [`Demonstrations`]); required for training.
    pub demo_path: String,
    /// Environment steps of a run when `deeprl train` is given no `--steps`.
    pub total_steps: u64,
    /// Number of synchronous environments.
    pub n_envs: usize,
    /// Steps per environment per iteration.
    pub n_steps: usize,
    /// PPO minibatch size.
    pub batch_size: usize,
    /// PPO passes over each rollout.
    pub n_epochs: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Policy Adam learning rate at the start of training.
    pub learning_rate: f64,
    /// `"constant"`, `"linear"` or `"cosine"` from `learning_rate` to `learning_rate_end`.
    pub learning_rate_schedule: ScheduleKind,
    /// Policy learning rate at the end of training.
    pub learning_rate_end: f64,
    /// Surrogate clip range ε.
    pub clip_range: f64,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Global gradient-norm clip of the policy update.
    pub max_grad_norm: f64,
    /// Hidden widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation of the policy and value networks.
    pub activation: Activation,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// Hidden widths of the discriminator.
    pub disc_hidden_sizes: Vec<usize>,
    /// Hidden activation of the discriminator.
    pub disc_activation: Activation,
    /// Discriminator Adam learning rate.
    pub disc_learning_rate: f64,
    /// Policy (and expert) pairs per discriminator minibatch.
    pub disc_batch_size: usize,
    /// Discriminator passes over each rollout.
    pub disc_epochs: usize,
    /// Bernoulli entropy bonus of the discriminator loss.
    pub disc_ent_coef: f64,
    /// The reward given to the policy (see the module docs).
    pub reward: GailReward,
}

impl Default for GailConfig {
    fn default() -> Self {
        Self {
            demo_path: String::new(),
            total_steps: 200_000,
            n_envs: 8,
            n_steps: 256,
            batch_size: 256,
            n_epochs: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            learning_rate: 3e-4,
            learning_rate_schedule: ScheduleKind::Constant,
            learning_rate_end: 0.0,
            clip_range: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            log_std_init: 0.0,
            disc_hidden_sizes: vec![64, 64],
            disc_activation: Activation::Tanh,
            disc_learning_rate: 3e-4,
            disc_batch_size: 256,
            disc_epochs: 1,
            disc_ent_coef: 0.0,
            reward: GailReward::NegLogOneMinusD,
        }
    }
}

impl AlgoConfig for GailConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let rollout = self.n_envs * self.n_steps;
        if self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_envs and n_steps must be at least 1".into());
        }
        if self.batch_size == 0 || self.batch_size > rollout {
            return Err(format!("batch_size {} must be in 1..={rollout} (n_envs × n_steps)", self.batch_size));
        }
        if self.disc_batch_size == 0 || self.disc_batch_size > rollout {
            return Err(format!(
                "disc_batch_size {} must be in 1..={rollout} (n_envs × n_steps)",
                self.disc_batch_size
            ));
        }
        if self.n_epochs == 0 || self.disc_epochs == 0 {
            return Err("n_epochs and disc_epochs must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        check_schedule("learning_rate", self.learning_rate, self.learning_rate_end)?;
        for (name, v) in [
            ("clip_range", self.clip_range),
            ("disc_learning_rate", self.disc_learning_rate),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        for (name, v) in [("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef), ("disc_ent_coef", self.disc_ent_coef)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.hidden_sizes.contains(&0) || self.disc_hidden_sizes.contains(&0) {
            return Err(format!(
                "hidden_sizes {:?} and disc_hidden_sizes {:?} must be positive",
                self.hidden_sizes, self.disc_hidden_sizes
            ));
        }
        Ok(())
    }
}

/// What the GAIL checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct GailExtra {
    seed: u64,
    adam_steps: u64,
    disc_adam_steps: u64,
    action_rng: RngState,
    minibatch_rng: RngState,
    disc_rng: RngState,
}

/// Scalars of one GAIL iteration's discriminator phase, averaged over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GailDiscStats {
    /// Mean discriminator stats.
    pub disc: DiscriminatorStats,
    /// Mean reward given to the policy on the rollout.
    pub mean_reward: f64,
}

/// A GAIL agent.
pub struct Gail {
    config: GailConfig,
    seed: u64,
    env_id: String,
    learner: PolicyLearner,
    disc: Discriminator,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    /// Encoded expert pairs `[N_E × disc_input]`, once demonstrations are set.
    expert_rows: Option<Vec<f32>>,
    action_rng: DeepRng,
    disc_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    policy_rows: Vec<f32>,
    logits: Vec<f32>,
    disc_indices: Vec<usize>,
    mb_expert: Vec<f32>,
    mb_policy: Vec<f32>,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
}

impl Gail {
    /// An agent on `config.n_envs` environments made by `env_fn`, trained on the demonstrations
    /// of `config.demo_path` (an error if it is empty, unreadable or does not fit the env).
    pub fn from_factory(config: GailConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        if config.demo_path.is_empty() {
            return Err(HarnessError::InvalidConfig(
                "GAIL needs demonstrations: set `demo_path` to a file written by `deeprl record` \
                 (e.g. `--set demo_path=demos.safetensors`)"
                    .into(),
            ));
        }
        let mut agent = Self::build(config, env_fn, seed)?;
        agent.load_demo_file()?;
        Ok(agent)
    }

    /// An agent trained on `demos` (in memory; `config.demo_path` is ignored).
    pub fn with_demonstrations(config: GailConfig, env_fn: &EnvFn, demos: &Demonstrations, seed: u64) -> Result<Self> {
        let mut agent = Self::build(config, env_fn, seed)?;
        agent.set_demonstrations(demos)?;
        Ok(agent)
    }

    fn build(config: GailConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        let seeds = SeedSequence::new(seed);
        let space = venv.action_space().clone();
        let head = PolicyHead::for_space(&space)?;
        let (n, d) = (venv.num_envs(), venv.obs_dim());
        let spec = NetSpec {
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            ortho_init: true,
            log_std_init: config.log_std_init,
            shared: false,
        };
        let adam = AdamConfig { lr: config.learning_rate, eps: 1e-5, ..AdamConfig::default() };
        let learner = PolicyLearner::new(d, head, &spec, &seeds, n, config.batch_size, adam)?;
        let disc_in = d + action_encoding_dim(&space)?;
        let disc = Discriminator::new(
            disc_in,
            &config.disc_hidden_sizes,
            config.disc_activation,
            config.disc_learning_rate,
            config.disc_batch_size,
            &mut seeds.rng("disc-init"),
        )?;
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(Box::new(venv), None, None)?;
        let buffer = RolloutBuffer::new(config.n_steps, n, d, head.act_dim());
        let len = buffer.len();
        let b = config.disc_batch_size;
        Ok(Self {
            seed,
            env_id,
            learner,
            disc,
            collector,
            collector_started: false,
            buffer,
            episodes: Vec::new(),
            expert_rows: None,
            action_rng: seeds.rng("action"),
            disc_rng: seeds.rng("disc"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            policy_rows: vec![0.0; len * disc_in],
            logits: vec![0.0; len],
            disc_indices: (0..len).collect(),
            mb_expert: vec![0.0; b * disc_in],
            mb_policy: vec![0.0; b * disc_in],
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            config,
        })
    }

    /// Sets the demonstrations the discriminator learns from (checked against the spaces).
    pub fn set_demonstrations(&mut self, demos: &Demonstrations) -> Result<()> {
        let space = self.collector.action_space();
        let venv = self.collector.vec_env();
        if demos.is_empty() {
            return Err(HarnessError::InvalidArgument("GAIL: the demonstrations hold no step".into()));
        }
        if demos.action_space() != space || demos.obs_dim() != venv.obs_dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "GAIL: demonstrations of {} with {}-value observations and actions in {} do not fit {} ({}-value \
                 observations, actions in {space})",
                demos.env_id(),
                demos.obs_dim(),
                demos.action_space(),
                self.env_id,
                venv.obs_dim()
            )));
        }
        let width = self.disc.input_dim();
        let mut rows = vec![0.0; demos.len() * width];
        encode_pairs(space, demos.obs(), demos.actions(), demos.obs_dim(), &mut rows)?;
        self.expert_rows = Some(rows);
        Ok(())
    }

    fn load_demo_file(&mut self) -> Result<()> {
        let path = Path::new(&self.config.demo_path);
        let demos = Demonstrations::load(path)?;
        if demos.env_id() != self.env_id {
            return Err(HarnessError::parse(
                path,
                format!("holds demonstrations of {}, training is on {}", demos.env_id(), self.env_id),
            ));
        }
        self.set_demonstrations(&demos)
    }

    /// The config.
    pub fn config(&self) -> &GailConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The policy and value networks.
    pub fn actor_critic(&self) -> &ActorCritic {
        self.learner.net()
    }

    /// The discriminator.
    pub fn discriminator(&mut self) -> &mut Discriminator {
        &mut self.disc
    }

    /// D(s, a) for one observation and action (a probability that the pair is the expert's).
    pub fn expert_probability(&mut self, obs: &[f32], action: &Action) -> Result<f64> {
        let space = self.collector.action_space().clone();
        let mut flat = vec![0.0; space.flat_dim()];
        space.check(action).map_err(|e| HarnessError::InvalidArgument(format!("GAIL expert_probability: {e}")))?;
        action.write_flat(&mut flat);
        let mut row = vec![0.0; self.disc.input_dim()];
        encode_pairs(&space, obs, &flat, obs.len(), &mut row)?;
        let mut logit = [0.0f32];
        self.disc.logits(&row, &mut logit)?;
        Ok(f64::from(sigmoid(logit[0])))
    }

    fn reset_seed(&self) -> u64 {
        if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) }
    }

    /// Discriminator minibatches over the rollout, then the rollout's rewards replaced by the
    /// learned reward.
    fn discriminator_phase(&mut self) -> Result<GailDiscStats> {
        let Some(expert) = self.expert_rows.as_ref() else {
            return Err(HarnessError::InvalidConfig(
                "GAIL needs demonstrations: set `demo_path` in the config (or call set_demonstrations)".into(),
            ));
        };
        let space = self.collector.action_space().clone();
        let w = self.disc.input_dim();
        let n_expert = expert.len() / w;
        encode_pairs(&space, &self.buffer.obs, &self.buffer.actions, self.buffer.obs_dim, &mut self.policy_rows)?;
        let total = self.buffer.len();
        let b = self.config.disc_batch_size;
        let ent = self.config.disc_ent_coef as f32;
        let mut sum = DiscriminatorStats::default();
        let mut count = 0usize;
        for _ in 0..self.config.disc_epochs {
            shuffle(&mut self.disc_indices, &mut self.disc_rng);
            for start in (0..total).step_by(b) {
                let idx = &self.disc_indices[start..(start + b).min(total)];
                let m = idx.len();
                for (j, &i) in idx.iter().enumerate() {
                    self.mb_policy[j * w..(j + 1) * w].copy_from_slice(&self.policy_rows[i * w..(i + 1) * w]);
                    let e = self.disc_rng.random_range(0..n_expert);
                    self.mb_expert[j * w..(j + 1) * w].copy_from_slice(&expert[e * w..(e + 1) * w]);
                }
                let s = self.disc.step(&self.mb_expert[..m * w], &self.mb_policy[..m * w], ent, self.step)?;
                sum.loss += s.loss;
                sum.expert_accuracy += s.expert_accuracy;
                sum.policy_accuracy += s.policy_accuracy;
                sum.entropy += s.entropy;
                count += 1;
            }
        }
        let c = count.max(1) as f64;
        let disc = DiscriminatorStats {
            loss: sum.loss / c,
            expert_accuracy: sum.expert_accuracy / c,
            policy_accuracy: sum.policy_accuracy / c,
            entropy: sum.entropy / c,
        };
        // The policy's reward for each rollout step, from the updated discriminator.
        self.disc.logits(&self.policy_rows, &mut self.logits)?;
        let form = self.config.reward;
        let mut reward_sum = 0.0f64;
        for (r, &f) in self.buffer.rewards.iter_mut().zip(&self.logits) {
            *r = form.of_logit(f);
            reward_sum += f64::from(*r);
        }
        let mean_reward = reward_sum / total as f64;
        check_finite("the GAIL reward", mean_reward, self.step)?;
        Ok(GailDiscStats { disc, mean_reward })
    }

    fn ppo_settings(&self, fraction_done: f64) -> PpoSettings {
        let c = &self.config;
        let lr = c.learning_rate_schedule.schedule(c.learning_rate, c.learning_rate_end).value(fraction_done);
        PpoSettings {
            n_epochs: c.n_epochs,
            batch_size: c.batch_size,
            clip_range: c.clip_range as f32,
            coefs: LossCoefs { vf_coef: c.vf_coef as f32, ent_coef: c.ent_coef as f32, clip_range_vf: None },
            max_grad_norm: c.max_grad_norm,
            learning_rate: lr,
        }
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on environments made by `env_fn`. The
    /// demonstrations are not needed to act; [`Agent::learn`] reloads them from `demo_path`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let meta = read_checkpoint_meta(dir).map_err(|e| HarnessError::algorithm("reading the GAIL checkpoint", e))?;
        if meta.algorithm != "gail" {
            return Err(HarnessError::InvalidArgument(format!(
                "{} holds a {} checkpoint, not a GAIL one",
                dir.display(),
                meta.algorithm
            )));
        }
        let config: GailConfig =
            ConfigBuilder::new()?.toml_str(&meta.config, &dir.join("meta.json").display().to_string())?.build()?;
        let extra: GailExtra = serde_json::from_value(meta.extra.clone())
            .map_err(|e| HarnessError::parse(dir.join("meta.json"), format!("GAIL state: {e}")))?;
        let mut agent = Self::build(config, env_fn, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the GAIL weights", e))?;
        agent.learner.restore(&store, extra.adam_steps, extra.minibatch_rng.restore()?)?;
        agent.disc.restore(&store, extra.disc_adam_steps)?;
        agent.step = meta.step;
        agent.action_rng = extra.action_rng.restore()?;
        agent.disc_rng = extra.disc_rng.restore()?;
        Ok(agent)
    }

    fn checkpoint_store(&self) -> Result<ParamStore> {
        let mut store = ParamStore::cpu();
        self.learner.write_store(&mut store)?;
        self.disc.write_store(&mut store)?;
        Ok(store)
    }
}

impl Agent for Gail {
    fn algo_name(&self) -> &'static str {
        "gail"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "GAIL act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_scratch.len()
            )));
        }
        self.obs_scratch.copy_from_slice(obs);
        let (obs, action) = (&self.obs_scratch, &mut self.action_scratch);
        self.learner.net_mut().act_one(obs, deterministic, &mut self.eval_rng, action)?;
        flat_to_action(self.collector.action_space(), &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if self.expert_rows.is_none() {
            if self.config.demo_path.is_empty() {
                return Err(HarnessError::InvalidConfig(
                    "GAIL needs demonstrations: set `demo_path` in the config (or call set_demonstrations)".into(),
                ));
            }
            self.load_demo_file()?;
        }
        let per_rollout = self.buffer.len() as u64;
        let n_envs = self.buffer.num_envs as u64;
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                self.collector.reset(self.reset_seed())?;
                self.collector_started = true;
            }
            self.episodes.clear();
            self.collector.collect(
                self.learner.net_mut(),
                &mut self.action_rng,
                &mut self.buffer,
                &mut self.episodes,
            )?;
            let start = self.step;
            self.step += per_rollout;
            for e in &self.episodes {
                ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
            }
            let disc = self.discriminator_phase()?;
            self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
            let settings = self.ppo_settings(self.step as f64 / total_steps.max(1) as f64);
            let stats = self.learner.update(&self.buffer, &settings, self.step)?;
            let step = self.step;
            for (key, value) in [
                ("train/policy_loss", stats.loss.policy_loss),
                ("train/value_loss", stats.loss.value_loss),
                ("train/entropy", stats.loss.entropy),
                ("train/approx_kl", stats.loss.approx_kl),
                ("train/clip_fraction", stats.loss.clip_fraction),
                ("train/grad_norm", stats.grad_norm),
                ("train/learning_rate", settings.learning_rate),
                ("train/disc_loss", disc.disc.loss),
                ("train/disc_accuracy", 0.5 * (disc.disc.expert_accuracy + disc.disc.policy_accuracy)),
                ("train/disc_expert_accuracy", disc.disc.expert_accuracy),
                ("train/disc_policy_accuracy", disc.disc.policy_accuracy),
                ("train/disc_entropy", disc.disc.entropy),
                ("train/gail_reward", disc.mean_reward),
            ] {
                ctx.log(step, key, value)?;
            }
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.collector.save_snapshot(out)?;
        out.rng(&self.eval_rng);
        out.usizes(&self.disc_indices);
        self.learner.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        self.disc_indices = load_permutation(input, self.disc_indices.len(), "minibatch permutation")?;
        self.learner.load_snapshot(input)?;
        self.collector_started = true;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("gail", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising GAIL state: {e}"));
        let extra = GailExtra {
            seed: self.seed,
            adam_steps: self.learner.adam_steps(),
            disc_adam_steps: self.disc.adam_steps(),
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(self.learner.minibatch_rng()),
            disc_rng: RngState::capture(&self.disc_rng),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the GAIL checkpoint", e))
    }
}
