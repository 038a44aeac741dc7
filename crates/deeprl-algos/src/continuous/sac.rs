//! Soft actor-critic (Haarnoja et al., 2018): maximum-entropy RL (notes §13.7) with a
//! tanh-squashed Gaussian policy, twin critics and automatic temperature tuning.
//!
//! - Soft Bellman backup (notes §13.7, V(s) = E_a[Q(s, a) − α log π(a|s)]):
//!   `y = r + γ (1 − terminated) (min_i Q_i'(s', a') − α log π(a'|s'))`, a' ~ π(·|s');
//!   each critic minimises ½ mean (Q_i(s, a) − y)².
//! - Policy improvement towards π ∝ exp(Q/α) (notes §13.8) with the reparameterised
//!   `a = tanh(μ(s) + σ(s) ε)`: minimise mean(α log π(a|s) − min_i Q_i(s, a)).
//! - Temperature: minimise −log α · mean(log π + H̄) with target entropy H̄ = −|A| by default,
//!   so α grows when the policy's entropy falls below H̄ and shrinks above it.
//!
//! log π of the squashed sample uses the change of variables
//! log π(a) = log N(u; μ, σ²) − Σ log(1 − tanh² u), with the stable form
//! log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u)) (as [`deeprl_nn::TanhGaussian`]).
//! The loop follows SB3's `SAC` (uniform warm-up, train every step, log σ clamped to [−20, 2]).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};

use crate::common::checkpoint::WeightSet;
use crate::harness::Agent;
use crate::harness::callbacks::TrainContext;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::{HarnessError, Result};
use crate::nets::critic;
use crate::nets::critic::InputGradScratch;
use crate::off_policy;
use crate::off_policy::collect::LossMeans;
use crate::off_policy::{OffPolicyAgent, OffPolicyCore, Phase, PhaseTimes, Stopwatch};

pub use crate::continuous::sac_config::SacConfig;
pub use crate::nets::squashed_gaussian::{
    LOG_STD_MAX, LOG_STD_MIN, SDE_CLIP_MEAN, SdeSample, SquashedSample, actor_output_grad, bc_loss_and_grad,
    sde_actor_grads, sde_sample, squashed_gaussian_sample, temperature_loss_and_grad,
};

/// gSDE's parameters and buffers.
struct SdeState {
    /// Width F of the actor's last hidden layer (the features h).
    features: usize,
    /// The log-std matrix L, `[F × A]`.
    log_std: Vec<f32>,
    adam: fast::Adam,
    grads: Vec<f32>,
    /// exp(2L), for the variances.
    std_sq: Vec<f32>,
    /// The exploration matrix of acting, resampled every `sde_sample_freq` steps.
    explore_w: Vec<f32>,
    /// The matrix of the current gradient step (resampled at each, as SB3).
    train_w: Vec<f32>,
    eps: Vec<f32>,
    pi: SdeSample,
    next: SdeSample,
    act: SdeSample,
}

impl SdeState {
    /// Draws W = exp(L) ⊙ ε into `explore_w` or `train_w`, refreshing exp(2L).
    fn resample(&mut self, rng: &mut DeepRng, explore: bool) {
        critic::fill_standard_normal(rng, &mut self.eps);
        let w = if explore { &mut self.explore_w } else { &mut self.train_w };
        for (((w, s2), &l), &e) in w.iter_mut().zip(self.std_sq.iter_mut()).zip(&self.log_std).zip(&self.eps) {
            let std = l.exp();
            *s2 = std * std;
            *w = std * e;
        }
    }
}

/// Preallocated minibatch buffers of one gradient step.
struct Scratch {
    eps: Vec<f32>,
    eps_next: Vec<f32>,
    actions_pi: Vec<f32>,
    stds_pi: Vec<f32>,
    log_probs_pi: Vec<f32>,
    actions_next: Vec<f32>,
    stds_next: Vec<f32>,
    log_probs_next: Vec<f32>,
    critic_in: Vec<f32>,
    q: [Vec<f32>; 2],
    v_next: Vec<f32>,
    target: Vec<f32>,
    grad_q: [Vec<f32>; 2],
    /// ∂(actor loss)/∂(critic input) through each critic.
    critic_in_grad: [Vec<f32>; 2],
    dq_da: Vec<f32>,
    actor_grad_out: Vec<f32>,
    /// Each critic's own gradient buffer (the two critics may update on two threads).
    critic_grads: [Vec<f32>; 2],
    actor_grads: Vec<f32>,
    input_grad: [InputGradScratch; 2],
    /// The acting observation (a copy, so the policy can borrow the agent).
    obs: Vec<f32>,
    act_out: Vec<f32>,
    act_eps: Vec<f32>,
    act_std: Vec<f32>,
}

/// A SAC agent.
pub struct Sac {
    config: SacConfig,
    config_toml: String,
    core: OffPolicyCore,
    target_entropy: f32,
    actor: FastMlp,
    actor_adam: fast::Adam,
    critics: [FastMlp; 2],
    critic_targets: [FastMlp; 2],
    critic_adams: [fast::Adam; 2],
    /// log α, one parameter of its own Adam.
    log_alpha: [f32; 1],
    alpha_adam: fast::Adam,
    actor_ws: Workspace,
    actor_next_ws: Workspace,
    act_ws: Workspace,
    critic_ws: [Workspace; 2],
    critic_target_ws: [Workspace; 2],
    scratch: Scratch,
    /// gSDE's state when `use_sde`.
    sde: Option<SdeState>,
    /// Draw a new gSDE exploration matrix before the next step.
    resample_explore: bool,
    /// Demonstration transitions mixed into every minibatch (`demo_path`).
    demos: Option<crate::off_policy::collect::DemoBuffer>,
    /// `frozen_layers` of the actor (network 0) and the critics (1, 2).
    frozen: critic::FrozenLayers,
}

impl Sac {
    /// A SAC agent for `env` (a bounded `Box` action space), seeded by `seed`.
    pub fn new(config: SacConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        Self::named("sac", config, env, seed)
    }

    /// [`Sac::new`] for a learner built on SAC (MBPO): its checkpoints and errors say `algo`.
    pub(crate) fn named(algo: &'static str, config: SacConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let seeds = SeedSequence::new(seed);
        let core = OffPolicyCore::new(algo, env, &seeds, &config.settings())?.with_bonus(
            &config.bonus_settings(),
            config.intrinsic_anneal_steps,
            &seeds,
        )?;
        let collector = &core.collector;
        let demos = match &config.demo_path {
            Some(path) => Some(crate::off_policy::collect::DemoBuffer::load(
                Path::new(path),
                collector.env(),
                collector.scaler(),
            )?),
            None => None,
        };
        let (obs_dim, act_dim) = (core.obs_dim, core.act_dim);
        let mut init_rng = seeds.rng("actor-critic-init");
        let head = if config.use_sde { act_dim } else { 2 * act_dim };
        let actor_cfg = critic::relu_mlp(obs_dim, &config.actor_hidden, head, Activation::Identity);
        let actor = critic::build_net(&actor_cfg, "actor", &mut init_rng)?;
        let critic_cfg = critic::relu_mlp(obs_dim + act_dim, &config.critic_hidden, 1, Activation::Identity);
        let critics = [
            critic::build_net(&critic_cfg, "critic", &mut init_rng)?,
            critic::build_net(&critic_cfg, "critic", &mut init_rng)?,
        ];
        let named = [("actor", &actor), ("critic0", &critics[0]), ("critic1", &critics[1])];
        let frozen = critic::FrozenLayers::new(&config.frozen_layers, &named)?;
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let nn = |e| HarnessError::algorithm("creating the optimisers", e);
        let critic_adams = [
            fast::Adam::new(critics[0].num_params(), adam).map_err(nn)?,
            fast::Adam::new(critics[1].num_params(), adam).map_err(nn)?,
        ];
        let b = config.batch_size;
        let critic_ws = [critic::workspace(&critics[0], b, "critic")?, critic::workspace(&critics[1], b, "critic")?];
        let scratch = Scratch {
            eps: vec![0.0; b * act_dim],
            eps_next: vec![0.0; b * act_dim],
            actions_pi: vec![0.0; b * act_dim],
            stds_pi: vec![0.0; b * act_dim],
            log_probs_pi: vec![0.0; b],
            actions_next: vec![0.0; b * act_dim],
            stds_next: vec![0.0; b * act_dim],
            log_probs_next: vec![0.0; b],
            critic_in: vec![0.0; b * (obs_dim + act_dim)],
            q: [vec![0.0; b], vec![0.0; b]],
            v_next: vec![0.0; b],
            target: vec![0.0; b],
            grad_q: [vec![0.0; b], vec![0.0; b]],
            critic_in_grad: [vec![0.0; b * (obs_dim + act_dim)], vec![0.0; b * (obs_dim + act_dim)]],
            dq_da: vec![0.0; b * act_dim],
            actor_grad_out: vec![0.0; b * 2 * act_dim],
            critic_grads: [critics[0].zero_grads(), critics[1].zero_grads()],
            actor_grads: actor.zero_grads(),
            input_grad: [InputGradScratch::default(), InputGradScratch::default()],
            obs: vec![0.0; obs_dim],
            act_out: vec![0.0; head],
            act_eps: vec![0.0; act_dim],
            act_std: vec![0.0; act_dim],
        };
        let sde = match config.actor_hidden.last() {
            Some(&features) if config.use_sde => {
                let n = features * act_dim;
                Some(SdeState {
                    features,
                    log_std: vec![config.log_std_init as f32; n],
                    adam: fast::Adam::new(n, adam).map_err(nn)?,
                    grads: vec![0.0; n],
                    std_sq: vec![0.0; n],
                    explore_w: vec![0.0; n],
                    train_w: vec![0.0; n],
                    eps: vec![0.0; n],
                    pi: SdeSample::new(b, act_dim),
                    next: SdeSample::new(b, act_dim),
                    act: SdeSample::new(1, act_dim),
                })
            }
            _ => None,
        };
        Ok(Self {
            frozen,
            demos,
            sde,
            resample_explore: true,
            target_entropy: (config.target_entropy_per_dim * act_dim as f64) as f32,
            actor_adam: fast::Adam::new(actor.num_params(), adam).map_err(nn)?,
            actor_ws: critic::workspace(&actor, b, "actor")?,
            actor_next_ws: critic::workspace(&actor, b, "actor")?,
            act_ws: critic::workspace(&actor, 1, "actor")?,
            actor,
            critic_target_ws: critic_ws.clone(),
            critic_ws,
            critic_targets: critics.clone(),
            critics,
            critic_adams,
            log_alpha: [config.ent_coef_init.ln() as f32],
            alpha_adam: fast::Adam::new(1, adam).map_err(nn)?,
            scratch,
            core,
            config,
            config_toml,
        })
    }

    /// [`Sac::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: SacConfig, env_fn: &crate::common::EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Sac::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &crate::common::EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// Seconds spent in gradient steps so far in this process (not saved).
    pub fn update_seconds(&self) -> f64 {
        self.core.update_seconds
    }

    /// Seconds spent in each phase of the gradient steps so far in this process (not saved).
    pub fn phase_seconds(&self) -> &PhaseTimes {
        &self.core.phases
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.core.step
    }

    /// Gradient steps so far.
    pub fn updates(&self) -> u64 {
        self.core.n_updates
    }

    /// The current temperature α.
    pub fn alpha(&self) -> f64 {
        f64::from(self.log_alpha[0]).exp()
    }

    /// Number of demonstration transitions mixed into minibatches (0 without `demo_path`).
    pub fn demo_transitions(&self) -> usize {
        self.demos.as_ref().map_or(0, crate::off_policy::collect::DemoBuffer::len)
    }

    /// The target entropy H̄.
    pub fn target_entropy(&self) -> f64 {
        f64::from(self.target_entropy)
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<SacConfig>(dir, "sac")?;
        let mut agent = Self::new(config, env, seed)?;
        let weights = agent.weight_set()?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "sac")?;
        agent.restore_weights(&weights, &meta, dir)?;
        Ok(agent)
    }

    /// Restores the networks, optimisers, temperature and counters from a loaded checkpoint
    /// (`weights` laid out by [`weight_set`](Self::weight_set); `dir` names it in errors).
    pub(crate) fn restore_weights(
        &mut self,
        weights: &WeightSet,
        meta: &deeprl_nn::CheckpointMeta,
        dir: &Path,
    ) -> Result<()> {
        let agent = self;
        let extra = &meta.extra;
        weights.load_net("actor", &mut agent.actor)?;
        let steps: Vec<u64> = crate::common::checkpoint::extra_field(extra, "adam_steps")?;
        let step_of = |i: usize| steps.get(i).copied().unwrap_or(0);
        weights.load_adam("actor", &mut agent.actor_adam, step_of(0))?;
        for i in 0..2 {
            weights.load_net(&format!("critic{i}"), &mut agent.critics[i])?;
            weights.load_net(&format!("critic{i}_target"), &mut agent.critic_targets[i])?;
            weights.load_adam(&format!("critic{i}"), &mut agent.critic_adams[i], step_of(1 + i))?;
        }
        let log_alpha = weights.load_vector("log_alpha")?;
        agent.log_alpha = [log_alpha.first().copied().unwrap_or(0.0)];
        weights.load_adam("log_alpha", &mut agent.alpha_adam, step_of(3))?;
        if let Some(sde) = &mut agent.sde {
            sde.log_std = weights.load_vector("sde_log_std")?;
            if sde.log_std.len() != sde.std_sq.len() {
                return Err(HarnessError::InvalidArgument(format!(
                    "{}: sde_log_std has {} values, the actor needs {}",
                    dir.display(),
                    sde.log_std.len(),
                    sde.std_sq.len()
                )));
            }
            weights.load_adam("sde_log_std", &mut sde.adam, step_of(4))?;
        }
        agent.core.restore(meta)?;
        agent.core.load_bonus_weights(weights, meta)
    }

    /// The policy network (a tanh-Gaussian head: means, then log standard deviations).
    pub(crate) fn actor(&self) -> &FastMlp {
        &self.actor
    }

    /// The shared off-policy state.
    pub(crate) fn off_policy_core(&self) -> &OffPolicyCore {
        &self.core
    }

    /// The checkpoint metadata of the networks' optimisers (`adam_steps`).
    pub(crate) fn checkpoint_own(&self) -> serde_json::Map<String, serde_json::Value> {
        let adam_steps = vec![
            self.actor_adam.steps(),
            self.critic_adams[0].steps(),
            self.critic_adams[1].steps(),
            self.alpha_adam.steps(),
            self.sde.as_ref().map_or(0, |sde| sde.adam.steps()),
        ];
        serde_json::Map::from_iter([("adam_steps".to_string(), adam_steps.into())])
    }

    /// The tensors of a checkpoint: networks, targets, optimisers, temperature (and gSDE, bonus).
    pub(crate) fn weight_set(&self) -> Result<WeightSet> {
        let mut w = WeightSet::new().net("actor", &self.actor)?.adam("actor", &self.actor_adam)?;
        for i in 0..2 {
            w = w
                .net(&format!("critic{i}"), &self.critics[i])?
                .net(&format!("critic{i}_target"), &self.critic_targets[i])?
                .adam(&format!("critic{i}"), &self.critic_adams[i])?;
        }
        w = w.vector("log_alpha", &self.log_alpha)?.adam("log_alpha", &self.alpha_adam)?;
        if let Some(sde) = &self.sde {
            w = w.vector("sde_log_std", &sde.log_std)?.adam("sde_log_std", &sde.adam)?;
        }
        self.core.bonus_weights(w)
    }

    /// The unit-box action for `obs` into `scratch.unit_action`: tanh(μ) if `deterministic`,
    /// else a sample.
    fn policy_action(&mut self, obs: &[f32], deterministic: bool) -> Result<()> {
        let out = critic::forward(&self.actor, obs, 1, &mut self.act_ws, "actor")?;
        let (s, core) = (&mut self.scratch, &mut self.core);
        s.act_out.copy_from_slice(out);
        if let Some(sde) = &mut self.sde {
            if deterministic {
                for (a, &m) in core.unit_action.iter_mut().zip(&s.act_out) {
                    *a = m.clamp(-SDE_CLIP_MEAN, SDE_CLIP_MEAN).tanh();
                }
            } else {
                let latent = self.act_ws.layer_output(self.config.actor_hidden.len() - 1).unwrap_or(&[]);
                if latent.len() != sde.features {
                    return Err(HarnessError::InvalidArgument("sac: gSDE features of the wrong width".into()));
                }
                sde_sample(&s.act_out, latent, &sde.explore_w, &sde.std_sq, core.act_dim, &mut sde.act);
                core.unit_action.copy_from_slice(&sde.act.actions);
            }
        } else if deterministic {
            for (a, &m) in core.unit_action.iter_mut().zip(&s.act_out[..core.act_dim]) {
                *a = m.tanh();
            }
        } else {
            critic::fill_standard_normal(&mut core.explore_rng, &mut s.act_eps);
            let mut log_prob = [0.0f32];
            squashed_gaussian_sample(
                &s.act_out,
                &s.act_eps,
                core.act_dim,
                &mut core.unit_action,
                &mut s.act_std,
                &mut log_prob,
            );
        }
        Ok(())
    }
}

impl OffPolicyAgent for Sac {
    fn core(&mut self) -> &mut OffPolicyCore {
        &mut self.core
    }

    /// A sample of the policy at the current observation.
    fn explore(&mut self) -> Result<()> {
        let obs = self.core.collector.observation()?;
        self.scratch.obs.copy_from_slice(obs);
        let obs = std::mem::take(&mut self.scratch.obs);
        let sampled = self.policy_action(&obs, false);
        self.scratch.obs = obs;
        sampled
    }

    /// gSDE: a new exploration matrix every `sde_sample_freq` steps, or after each training
    /// round when it is −1.
    fn before_env_step(&mut self) {
        if let Some(sde) = &mut self.sde {
            let freq = self.config.sde_sample_freq;
            if self.resample_explore || (freq > 0 && self.core.step.is_multiple_of(freq as u64)) {
                sde.resample(&mut self.core.explore_rng, true);
                self.resample_explore = false;
            }
        }
    }

    fn on_training_round(&mut self) -> Result<()> {
        // SB3 draws a new exploration matrix at the start of each rollout.
        self.resample_explore |= self.config.sde_sample_freq < 0;
        Ok(())
    }

    /// One SAC gradient step on a minibatch of the replay buffer (and the demonstrations).
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        let mut clock = Stopwatch::start();
        let b = self.config.batch_size;
        // The last `n_demo` rows come from the demonstrations (notes §17.4).
        let n_demo =
            if self.demos.is_some() { crate::off_policy::collect::demo_rows(b, self.config.demo_ratio) } else { 0 };
        self.core.sample(b - n_demo)?;
        if let Some(d) = self.demos.as_mut() {
            d.append_sample(n_demo, &mut self.core.update_rng, &mut self.core.batch)?;
        }
        clock.lap(&mut self.core.phases, Phase::Sample);
        self.update_on_batch(n_demo, losses)
    }
}

impl Sac {
    /// The SAC update on the minibatch in `core.batch` (`batch_size` rows, the last `n_demo`
    /// of them demonstrations): temperature, critics, actor, then (every
    /// `target_update_interval`) the target critics. MBPO calls it on model rollouts.
    pub(crate) fn update_on_batch(&mut self, n_demo: usize, losses: &mut LossMeans) -> Result<()> {
        let Self {
            config,
            core,
            scratch: s,
            actor,
            actor_adam,
            critics,
            critic_targets,
            critic_adams,
            log_alpha,
            alpha_adam,
            actor_ws,
            actor_next_ws,
            critic_ws,
            critic_target_ws,
            target_entropy,
            sde,
            frozen,
            ..
        } = self;
        let (b, od, ad) = (config.batch_size, core.obs_dim, core.act_dim);
        let last_hidden = config.actor_hidden.len().saturating_sub(1);
        let mut clock = Stopwatch::start();
        let OffPolicyCore { batch, update_rng, phases, step, n_updates, .. } = core;
        if batch.len() != b {
            return Err(HarnessError::InvalidArgument(format!(
                "sac update: a minibatch of {} rows, batch_size is {b}",
                batch.len()
            )));
        }

        // a ~ π(·|s), reparameterised, with log π(a|s) (gSDE: one fresh W for the whole step).
        critic::forward(actor, &batch.obs, b, actor_ws, "actor")?;
        if let Some(sde) = sde.as_mut() {
            sde.resample(update_rng, false);
            let latent = actor_ws.layer_output(last_hidden).unwrap_or(&[]);
            sde_sample(actor_ws.output(), latent, &sde.train_w, &sde.std_sq, ad, &mut sde.pi);
            s.actions_pi.copy_from_slice(&sde.pi.actions);
            s.log_probs_pi.copy_from_slice(&sde.pi.log_probs);
        } else {
            critic::fill_standard_normal(update_rng, &mut s.eps);
            let out = actor_ws.output();
            squashed_gaussian_sample(out, &s.eps, ad, &mut s.actions_pi, &mut s.stds_pi, &mut s.log_probs_pi);
        }

        // Temperature: α is read before its update, as in SB3.
        let alpha = log_alpha[0].exp();
        let (ent_coef_loss, grad) = temperature_loss_and_grad(log_alpha[0], &s.log_probs_pi, *target_entropy);
        if config.auto_ent_coef {
            alpha_adam.step(log_alpha, &[grad]).map_err(|e| HarnessError::algorithm("temperature Adam step", e))?;
        }

        // Soft target: y = r + γ (1 − terminated) (min_i Q_i'(s', a') − α log π(a'|s')), a' ~ π(·|s').
        let out_next = critic::forward(actor, &batch.next_obs, b, actor_next_ws, "actor")?;
        if let Some(sde) = sde.as_mut() {
            let latent = actor_next_ws.layer_output(last_hidden).unwrap_or(&[]);
            sde_sample(actor_next_ws.output(), latent, &sde.train_w, &sde.std_sq, ad, &mut sde.next);
            s.actions_next.copy_from_slice(&sde.next.actions);
            s.log_probs_next.copy_from_slice(&sde.next.log_probs);
        } else {
            critic::fill_standard_normal(update_rng, &mut s.eps_next);
            squashed_gaussian_sample(
                out_next,
                &s.eps_next,
                ad,
                &mut s.actions_next,
                &mut s.stds_next,
                &mut s.log_probs_next,
            );
        }
        critic::write_critic_input(&batch.next_obs, &s.actions_next, od, ad, &mut s.critic_in);
        critic::forward_each(
            &critic_targets[..],
            &mut critic_target_ws[..],
            &mut s.q,
            &s.critic_in,
            b,
            "target critic",
        )?;
        critic::clipped_double_q(&s.q[0], &s.q[1], alpha, &s.log_probs_next, &mut s.v_next);
        critic::bellman_target(&batch.rewards, &batch.terminated, &s.v_next, config.gamma, &mut s.target);
        clock.lap(phases, Phase::Target);

        // Critics: ½ Σ_i mean (Q_i(s, a) − y)².
        critic::write_critic_input(&batch.obs, &batch.actions, od, ad, &mut s.critic_in);
        // Each critic's forward, backward and Adam step (on two threads with `--threads 2`, so
        // its Adam time is counted in the critic phase).
        let [loss0, loss1] = {
            let (critic_in, target) = (&s.critic_in, &s.target);
            let ([c0, c1], [w0, w1], [a0, a1]) = (&mut *critics, &mut *critic_ws, &mut *critic_adams);
            let ([q0, q1], [g0, g1], [d0, d1]) = (&mut s.q, &mut s.grad_q, &mut s.critic_grads);
            critic::for_both_critics(
                [(c0, w0, a0, q0, g0, d0), (c1, w1, a1, q1, g1, d1)],
                |i, (net, ws, adam, q, grad_q, grads)| {
                    q.copy_from_slice(critic::forward(net, critic_in, b, ws, "critic")?);
                    let loss = critic::mse_and_grad(q, target, 0.5, grad_q);
                    critic::backward(net, ws, grad_q, grads, "critic")?;
                    frozen.zero(1 + i, grads);
                    critic::adam_step(adam, net, grads, "critic")?;
                    Ok(loss)
                },
            )?
        };
        clock.lap(phases, Phase::Critic);
        let critic_loss = 0.5 * loss0 + 0.5 * loss1;
        crate::harness::error::check_finite("critic loss", critic_loss, *step)?;

        // Actor: mean(α log π(a|s) − min_i Q_i(s, a)) through the updated critics.
        critic::write_critic_input(&batch.obs, &s.actions_pi, od, ad, &mut s.critic_in);
        critic::forward_each(&critics[..], &mut critic_ws[..], &mut s.q, &s.critic_in, b, "critic")?;
        let mut actor_loss = 0.0f64;
        for r in 0..b {
            let (q0, q1) = (s.q[0][r], s.q[1][r]);
            let first = q0 <= q1;
            actor_loss += f64::from(alpha * s.log_probs_pi[r] - q0.min(q1));
            // Only the smaller critic receives the gradient of the minimum.
            s.grad_q[0][r] = if first { 1.0 } else { 0.0 };
            s.grad_q[1][r] = if first { 0.0 } else { 1.0 };
        }
        actor_loss /= b as f64;
        crate::harness::error::check_finite("actor loss", actor_loss, *step)?;
        s.dq_da.fill(0.0);
        let mut bc_loss = None;
        {
            let ([c0, c1], [w0, w1], [g0, g1]) = (&*critics, &*critic_ws, &s.grad_q);
            let ([d0, d1], [x0, x1]) = (&mut s.critic_in_grad, &mut s.input_grad);
            critic::for_both_critics([(c0, w0, g0, d0, x0), (c1, w1, g1, d1, x1)], |_, (net, ws, g, d, x)| {
                critic::input_gradient(net, ws, g, d, x)
            })?;
        }
        for critic_in_grad in &s.critic_in_grad {
            for (g, row) in s.dq_da.chunks_exact_mut(ad).zip(critic_in_grad.chunks_exact(od + ad)) {
                for (gj, &rj) in g.iter_mut().zip(&row[od..]) {
                    *gj += rj;
                }
            }
        }
        if let Some(sde) = sde.as_mut() {
            let latent = actor_ws.layer_output(last_hidden).unwrap_or(&[]);
            let grad_mean = &mut s.actor_grad_out[..b * ad];
            let (mean, w, s2) = (actor_ws.output(), &sde.train_w, &sde.std_sq);
            sde_actor_grads(mean, latent, w, s2, &sde.pi, &s.dq_da, alpha, ad, grad_mean, &mut sde.grads);
            critic::backward(actor, actor_ws, &s.actor_grad_out[..b * ad], &mut s.actor_grads, "actor")?;
            clock.lap(phases, Phase::Actor);
            sde.adam
                .step(&mut sde.log_std, &sde.grads)
                .map_err(|e| HarnessError::algorithm("gSDE log-std Adam step", e))?;
        } else {
            let sample =
                SquashedSample { actor_out: actor_ws.output(), eps: &s.eps, actions: &s.actions_pi, stds: &s.stds_pi };
            actor_output_grad(&sample, &s.dq_da, alpha, ad, &mut s.actor_grad_out);
            if n_demo > 0 && config.bc_coef > 0.0 {
                // Behaviour cloning on the demonstration rows: + bc_coef · mean(−log π(a_demo|s_demo)).
                let first = b - n_demo;
                let out = &actor_ws.output()[first * 2 * ad..];
                let grad = &mut s.actor_grad_out[first * 2 * ad..];
                let loss = bc_loss_and_grad(out, &batch.actions[first * ad..], ad, config.bc_coef as f32, grad);
                crate::harness::error::check_finite("behaviour-cloning loss", loss, *step)?;
                bc_loss = Some(loss);
            }
            critic::backward(actor, actor_ws, &s.actor_grad_out, &mut s.actor_grads, "actor")?;
            clock.lap(phases, Phase::Actor);
        }
        frozen.zero(0, &mut s.actor_grads);
        critic::adam_step(actor_adam, actor, &s.actor_grads, "actor")?;
        clock.lap(phases, Phase::ActorAdam);

        *n_updates += 1;
        if n_updates.is_multiple_of(config.target_update_interval) {
            for (t, c) in critic_targets.iter_mut().zip(critics.iter()) {
                critic::polyak(t, c, config.tau)?;
            }
            clock.lap(phases, Phase::Polyak);
        }
        let entropy = -s.log_probs_pi.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
        losses.add("train/critic_loss", critic_loss);
        losses.add("train/actor_loss", actor_loss);
        losses.add("train/ent_coef_loss", ent_coef_loss);
        losses.add("train/ent_coef", f64::from(alpha));
        losses.add("train/entropy", entropy);
        if let Some(bc) = bc_loss {
            losses.add("train/bc_loss", bc);
        }
        Ok(())
    }
}

impl Agent for Sac {
    fn algo_name(&self) -> &'static str {
        "sac"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.core.check_obs(obs)?;
        self.policy_action(obs, deterministic)?;
        Ok(self.core.env_action())
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.core.save(dir, &self.weight_set()?, &self.config_toml, self.checkpoint_own())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.core.save_snapshot(out)?;
        // gSDE's exploration matrix is held between resamples.
        out.f32s(self.sde.as_ref().map(|sde| &sde.explore_w[..]).unwrap_or(&[]));
        out.bool(self.resample_explore);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.core.load_snapshot(input)?;
        let explore_w = input.f32s()?;
        if let Some(sde) = &mut self.sde {
            input.check_len(explore_w.len(), sde.explore_w.len(), "gSDE exploration matrix")?;
            sde.explore_w = explore_w;
        }
        self.resample_explore = input.bool()?;
        Ok(())
    }
}
