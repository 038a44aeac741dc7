//! TD3 (Fujimoto et al., 2018): DDPG (notes §7.5, a deterministic actor μ_θ(s) ≈ argmax_a Q(s, a)
//! trained through the critic) with three fixes against over-estimation:
//!
//! 1. clipped double Q: two critics, each regressed on `r + γ min(Q₁', Q₂')(s', a')`;
//! 2. target policy smoothing: `a' = clip(μ'(s') + clip(ε, −c, c), −1, 1)`, ε ~ N(0, σ²);
//! 3. delayed actor and target updates: once every `policy_delay` critic updates.
//!
//! With one critic, no smoothing and no delay this is DDPG; [`super::ddpg`] builds exactly that.
//! The loop follows SB3's `TD3`: uniform random actions before `learning_starts`, then
//! μ(s) + N(0, σ²) exploration; training every `train_freq` steps or episodes with
//! `gradient_steps` updates (−1: one per step collected); Polyak-averaged targets.
//!
//! Actions live in the unit box (−1, 1)^A inside the agent (the actor ends in tanh) and are
//! scaled to the env's bounds when stepping.
//!
//! With two threads (`--threads 2`) each gradient step splits its minibatch's rows between the
//! two cores, phase by phase (targets, critics, actor), each half into its own partial gradient.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::buffers::Batch;
use deeprl_core::seeding::SeedSequence;
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};

use super::noise::{NoiseType, OU_DT, OU_THETA, OrnsteinUhlenbeck};
pub use super::td3_config::Td3Config;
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

/// Fewest rows a minibatch needs to be split between the two cores (16 per core: below that
/// the hand-off costs more than the second core saves, as for DQN's `FastQ`).
const SPLIT_MIN_ROWS: usize = 32;

/// The rows of a minibatch one [`Lane`] works on (all of them, or one core's half), with the
/// target-smoothing noise drawn for them.
#[derive(Clone, Copy)]
struct Rows<'a> {
    obs: &'a [f32],
    actions: &'a [f32],
    rewards: &'a [f32],
    next_obs: &'a [f32],
    terminated: &'a [f32],
    noise: &'a [f32],
    len: usize,
}

impl<'a> Rows<'a> {
    /// All `len` rows of `batch`.
    fn all(batch: &'a Batch, noise: &'a [f32], len: usize) -> Self {
        Self {
            obs: &batch.obs,
            actions: &batch.actions,
            rewards: &batch.rewards,
            next_obs: &batch.next_obs,
            terminated: &batch.terminated,
            noise,
            len,
        }
    }

    /// The first `first` rows and the rest (`od`, `ad`: observation and action widths).
    fn split(self, first: usize, od: usize, ad: usize) -> (Self, Self) {
        let (obs, obs_rest) = self.obs.split_at(first * od);
        let (actions, actions_rest) = self.actions.split_at(first * ad);
        let (rewards, rewards_rest) = self.rewards.split_at(first);
        let (next_obs, next_obs_rest) = self.next_obs.split_at(first * od);
        let (terminated, terminated_rest) = self.terminated.split_at(first);
        let (noise, noise_rest) = self.noise.split_at(first * ad);
        (
            Self { obs, actions, rewards, next_obs, terminated, noise, len: first },
            Self {
                obs: obs_rest,
                actions: actions_rest,
                rewards: rewards_rest,
                next_obs: next_obs_rest,
                terminated: terminated_rest,
                noise: noise_rest,
                len: self.len - first,
            },
        )
    }
}

/// What a gradient step's lanes share read-only: the minibatch's size and widths and TD3's
/// target constants.
#[derive(Clone, Copy)]
struct StepShape {
    /// Rows of the whole minibatch (the means are over these).
    batch: usize,
    obs_dim: usize,
    act_dim: usize,
    gamma: f64,
    /// Target smoothing (σ, clip), `None` without (DDPG).
    smoothing: Option<(f32, f32)>,
}

/// One core's buffers for its rows of a minibatch: workspaces of the actor, the target actor,
/// each critic and each target critic, the critics' inputs, outputs and targets, and its own
/// (partial) weight gradients. With one thread a single lane takes every row; with two, each
/// core runs its half of the rows on its own lane and the partial gradients are summed.
struct Lane {
    actor_ws: Workspace,
    actor_target_ws: Workspace,
    critic_ws: Vec<Workspace>,
    critic_target_ws: Vec<Workspace>,
    critic_in: Vec<f32>,
    next_actions: Vec<f32>,
    /// Per critic: Q(s, a), Q'(s', a') and ∂L/∂Q.
    q: Vec<Vec<f32>>,
    q_next: Vec<Vec<f32>>,
    grad_q: Vec<Vec<f32>>,
    q_min: Vec<f32>,
    target: Vec<f32>,
    critic_in_grad: Vec<f32>,
    actor_grad_out: Vec<f32>,
    /// Per critic: its weight gradient over this lane's rows, and Σ (Q − y)² over them.
    critic_grads: Vec<Vec<f32>>,
    squared_errors: Vec<f64>,
    actor_grads: Vec<f32>,
    input_grad: InputGradScratch,
}

impl Lane {
    /// A lane for up to `rows` rows.
    fn new(actor: &FastMlp, critics: &[FastMlp], rows: usize, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let n = critics.len();
        let critic_ws = critics.iter().map(|c| critic::workspace(c, rows, "critic")).collect::<Result<Vec<_>>>()?;
        Ok(Self {
            actor_ws: critic::workspace(actor, rows, "actor")?,
            actor_target_ws: critic::workspace(actor, rows, "target actor")?,
            critic_target_ws: critic_ws.clone(),
            critic_ws,
            critic_in: vec![0.0; rows * (obs_dim + act_dim)],
            next_actions: vec![0.0; rows * act_dim],
            q: vec![vec![0.0; rows]; n],
            q_next: vec![vec![0.0; rows]; n],
            grad_q: vec![vec![0.0; rows]; n],
            q_min: vec![0.0; rows],
            target: vec![0.0; rows],
            critic_in_grad: vec![0.0; rows * (obs_dim + act_dim)],
            actor_grad_out: vec![0.0; rows * act_dim],
            critic_grads: critics.iter().map(FastMlp::zero_grads).collect(),
            squared_errors: vec![0.0; n],
            actor_grads: actor.zero_grads(),
            input_grad: InputGradScratch::default(),
        })
    }

    /// The Bellman targets of `rows` into `self.target`: the smoothed target action
    /// `a' = clip(μ'(s') + clip(ε, −c, c), −1, 1)`, then
    /// `y = r + γ (1 − terminated) min_i Q_i'(s', a')` (clipped double Q; one critic: DDPG's
    /// target). Every row on its own, so a split gives each row the same arithmetic.
    fn targets(
        &mut self,
        actor_target: &FastMlp,
        critic_targets: &[FastMlp],
        rows: Rows<'_>,
        shape: StepShape,
    ) -> Result<()> {
        let (n, od, ad) = (rows.len, shape.obs_dim, shape.act_dim);
        let next_actions = &mut self.next_actions[..n * ad];
        next_actions.copy_from_slice(critic::forward(
            actor_target,
            rows.next_obs,
            n,
            &mut self.actor_target_ws,
            "target actor",
        )?);
        if let Some((sigma, clip)) = shape.smoothing {
            for (a, &e) in next_actions.iter_mut().zip(rows.noise) {
                *a = (*a + (sigma * e).clamp(-clip, clip)).clamp(-1.0, 1.0);
            }
        }
        let critic_in = &mut self.critic_in[..n * (od + ad)];
        critic::write_critic_input(rows.next_obs, next_actions, od, ad, critic_in);
        let critic_in = &*critic_in;
        // The twin target critics side by side when the batch is not split (on two threads).
        let work = |_, (net, ws, q): (&FastMlp, &mut Workspace, &mut [f32])| -> Result<()> {
            q.copy_from_slice(critic::forward(net, critic_in, n, ws, "target critic")?);
            Ok(())
        };
        let q_min = &mut self.q_min[..n];
        match (critic_targets, &mut self.critic_target_ws[..], &mut self.q_next[..]) {
            ([n0, n1], [w0, w1], [q0, q1]) => {
                let (q0, q1) = (&mut q0[..n], &mut q1[..n]);
                critic::for_both_critics([(n0, w0, &mut *q0), (n1, w1, &mut *q1)], work)?;
                critic::clipped_double_q(q0, q1, 0.0, &[], q_min);
            }
            (nets, wss, qs) => {
                for ((net, ws), q) in nets.iter().zip(wss.iter_mut()).zip(qs.iter_mut()) {
                    work(0, (net, ws, &mut q[..n]))?;
                }
                if let Some(q) = qs.first() {
                    q_min.copy_from_slice(&q[..n]);
                }
            }
        }
        critic::bellman_target(rows.rewards, rows.terminated, q_min, shape.gamma, &mut self.target[..n]);
        Ok(())
    }

    /// Writes `[s | a]` of the minibatch's `rows` into the critic input.
    fn write_replay_input(&mut self, rows: Rows<'_>, shape: StepShape) {
        let (od, ad) = (shape.obs_dim, shape.act_dim);
        critic::write_critic_input(rows.obs, rows.actions, od, ad, &mut self.critic_in[..rows.len * (od + ad)]);
    }

    /// Every critic's regression gradient over `rows` (after [`Lane::targets`] on the same
    /// rows) into this lane's `critic_grads`, and Σ (Q − y)² into `squared_errors`.
    fn critic_gradients(&mut self, critics: &[FastMlp], rows: Rows<'_>, shape: StepShape) -> Result<()> {
        self.write_replay_input(rows, shape);
        let n = rows.len;
        let (input, target) = (&self.critic_in[..n * (shape.obs_dim + shape.act_dim)], &self.target[..n]);
        let parts = critics.iter().zip(&mut self.critic_ws).zip(&mut self.q).zip(&mut self.grad_q);
        for ((((net, ws), q), grad_q), (grads, sq)) in
            parts.zip(self.critic_grads.iter_mut().zip(&mut self.squared_errors))
        {
            *sq = critic_gradient(net, ws, input, target, shape.batch, &mut q[..n], &mut grad_q[..n], grads)?;
        }
        Ok(())
    }

    /// The actor's gradient over `rows` into `actor_grads`: maximise Q₁(s, μ(s)),
    /// ∂L/∂θ = −∂μ/∂θ · ∂Q₁/∂a (notes §7.5, DDPG), the mean over the whole minibatch. Only
    /// ∂Q₁/∂a is back-propagated through the critic: its weight gradients are never formed.
    /// Returns Σ Q₁(s, μ(s)) over the rows.
    fn actor_gradient(&mut self, actor: &FastMlp, critic0: &FastMlp, rows: Rows<'_>, shape: StepShape) -> Result<f64> {
        let (n, od, ad) = (rows.len, shape.obs_dim, shape.act_dim);
        let critic_in = &mut self.critic_in[..n * (od + ad)];
        let mu = critic::forward(actor, rows.obs, n, &mut self.actor_ws, "actor")?;
        critic::write_critic_input(rows.obs, mu, od, ad, critic_in);
        let q = critic::forward(critic0, critic_in, n, &mut self.critic_ws[0], "critic")?;
        let q_sum = q.iter().map(|&v| f64::from(v)).sum::<f64>();
        let grad_q = &mut self.grad_q[0][..n];
        grad_q.fill(-1.0 / shape.batch as f32);
        let critic_in_grad = &mut self.critic_in_grad[..n * (od + ad)];
        critic::input_gradient(critic0, &self.critic_ws[0], grad_q, critic_in_grad, &mut self.input_grad)?;
        let actor_grad_out = &mut self.actor_grad_out[..n * ad];
        for (g, row) in actor_grad_out.chunks_exact_mut(ad).zip(critic_in_grad.chunks_exact(od + ad)) {
            g.copy_from_slice(&row[od..]);
        }
        critic::backward(actor, &mut self.actor_ws, actor_grad_out, &mut self.actor_grads, "actor")?;
        Ok(q_sum)
    }
}

/// One critic's regression gradient over some rows: Q(s, a) into `q`, ∂L/∂Q into `grad_q`
/// (L = mean over the `batch` rows of the whole minibatch of (Q − y)², notes §7.1, with the
/// target fixed) and the weight gradient into `grads`; returns Σ (Q − y)² over the rows.
#[allow(clippy::too_many_arguments)]
fn critic_gradient(
    net: &FastMlp,
    ws: &mut Workspace,
    input: &[f32],
    target: &[f32],
    batch: usize,
    q: &mut [f32],
    grad_q: &mut [f32],
    grads: &mut [f32],
) -> Result<f64> {
    q.copy_from_slice(critic::forward(net, input, target.len(), ws, "critic")?);
    let squared_errors = critic::squared_error_and_grad(q, target, 1.0, batch, grad_q);
    critic::backward(net, ws, grad_q, grads, "critic")?;
    Ok(squared_errors)
}

/// Runs `work` on `rows` with `lane`, or, given a second lane, on the first `first` rows with
/// `lane` and the rest with `second`, each on its own core ([`fast::parallel::join`]); returns
/// the results (the second lane's, if any).
fn on_lanes<R: Send>(
    lane: &mut Lane,
    second: Option<&mut Lane>,
    rows: Rows<'_>,
    first: usize,
    shape: StepShape,
    work: impl Fn(&mut Lane, Rows<'_>) -> Result<R> + Sync,
) -> Result<(R, Option<R>)> {
    let Some(second) = second else {
        return Ok((work(lane, rows)?, None));
    };
    let (rows0, rows1) = rows.split(first, shape.obs_dim, shape.act_dim);
    let work = &work;
    let (r0, r1) = fast::parallel::join(move || work(lane, rows0), move || work(second, rows1));
    Ok((r0?, Some(r1?)))
}

/// A TD3 (or, with [`super::ddpg`]'s settings, DDPG) agent.
pub struct Td3 {
    config: Td3Config,
    /// The resolved config of the outer algorithm, as TOML (what checkpoints record).
    config_toml: String,
    core: OffPolicyCore,
    actor: FastMlp,
    actor_target: FastMlp,
    actor_adam: fast::Adam,
    critics: Vec<FastMlp>,
    critic_targets: Vec<FastMlp>,
    critic_adams: Vec<fast::Adam>,
    act_ws: Workspace,
    /// The target-smoothing noise of one minibatch, drawn whole on the calling thread (so the
    /// draws do not depend on how the rows are split).
    noise: Vec<f32>,
    /// The buffers of a gradient step's rows: all of them, or the first core's half.
    lane: Lane,
    /// The second core's half of the rows (`--threads 2`), made on the first split step.
    second_lane: Option<Box<Lane>>,
    /// The Ornstein–Uhlenbeck process with `noise_type = "ornstein_uhlenbeck"`.
    ou_noise: Option<OrnsteinUhlenbeck>,
    /// `frozen_layers` of the actor (network 0) and the critics (1, 2, ...).
    frozen: critic::FrozenLayers,
}

impl Td3 {
    /// A TD3 agent for `env` (a bounded `Box` action space), seeded by `seed`.
    pub fn new(config: Td3Config, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        let toml = config_to_toml(&config)?;
        Self::build(config, env, seed, "td3", toml)
    }

    /// [`Td3::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: Td3Config, env_fn: &crate::common::EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Td3::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &crate::common::EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Builds the agent under the name `algo`, recording `config_toml` in checkpoints (DDPG
    /// passes its own config).
    pub(crate) fn build(
        config: Td3Config,
        env: Box<dyn Env>,
        seed: u64,
        algo: &'static str,
        config_toml: String,
    ) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let seeds = SeedSequence::new(seed);
        let core = OffPolicyCore::new(algo, env, &seeds, &config.settings())?.with_bonus(
            &config.bonus_settings(),
            config.intrinsic_anneal_steps,
            &seeds,
        )?;
        let (obs_dim, act_dim) = (core.obs_dim, core.act_dim);
        let mut init_rng = seeds.rng("actor-critic-init");
        let actor_cfg = critic::relu_mlp(obs_dim, &config.actor_hidden, act_dim, Activation::Tanh);
        let actor = critic::build_net(&actor_cfg, "actor", &mut init_rng)?;
        let critic_cfg = critic::relu_mlp(obs_dim + act_dim, &config.critic_hidden, 1, Activation::Identity);
        let critics = (0..config.n_critics)
            .map(|_| critic::build_net(&critic_cfg, "critic", &mut init_rng))
            .collect::<Result<Vec<_>>>()?;
        let names: Vec<String> = (0..critics.len()).map(|i| format!("critic{i}")).collect();
        let mut named = vec![("actor", &actor)];
        named.extend(names.iter().map(String::as_str).zip(&critics));
        let frozen = critic::FrozenLayers::new(&config.frozen_layers, &named)?;
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let nn = |e| HarnessError::algorithm("creating the optimisers", e);
        let actor_adam = fast::Adam::new(actor.num_params(), adam).map_err(nn)?;
        let critic_adams =
            critics.iter().map(|c| fast::Adam::new(c.num_params(), adam).map_err(nn)).collect::<Result<_>>()?;
        let b = config.batch_size;
        let lane = Lane::new(&actor, &critics, b, obs_dim, act_dim)?;
        let ou_noise = match config.noise_type {
            NoiseType::Normal => None,
            NoiseType::OrnsteinUhlenbeck => {
                Some(OrnsteinUhlenbeck::new(act_dim, config.exploration_noise, OU_THETA, OU_DT)?)
            }
        };
        Ok(Self {
            frozen,
            ou_noise,
            act_ws: critic::workspace(&actor, 1, "actor")?,
            noise: vec![0.0; b * act_dim],
            lane,
            second_lane: None,
            actor_target: actor.clone(),
            critic_targets: critics.clone(),
            actor,
            actor_adam,
            critics,
            critic_adams,
            core,
            config,
            config_toml,
        })
    }

    /// The config.
    pub fn config(&self) -> &Td3Config {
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

    /// Gradient (critic) updates so far.
    pub fn updates(&self) -> u64 {
        self.core.n_updates
    }

    /// The actor μ(s) (unit-box output).
    pub fn actor(&self) -> &FastMlp {
        &self.actor
    }

    /// The critics.
    pub fn critics(&self) -> &[FastMlp] {
        &self.critics
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<Td3Config>(dir, "td3")?;
        let mut agent = Self::new(config, env, seed)?;
        agent.restore(dir)?;
        Ok(agent)
    }

    fn weight_set(&self) -> Result<WeightSet> {
        let mut w = WeightSet::new().net("actor", &self.actor)?.net("actor_target", &self.actor_target)?;
        w = w.adam("actor", &self.actor_adam)?;
        for (i, ((c, t), a)) in self.critics.iter().zip(&self.critic_targets).zip(&self.critic_adams).enumerate() {
            w = w
                .net(&format!("critic{i}"), c)?
                .net(&format!("critic{i}_target"), t)?
                .adam(&format!("critic{i}"), a)?;
        }
        self.core.bonus_weights(w)
    }

    /// Restores weights, optimiser state, counters and generators from checkpoint `dir`
    /// (written by an agent with the same config).
    pub(crate) fn restore(&mut self, dir: &Path) -> Result<()> {
        let weights = self.weight_set()?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, self.core.algo)?;
        let extra = &meta.extra;
        weights.load_net("actor", &mut self.actor)?;
        weights.load_net("actor_target", &mut self.actor_target)?;
        weights.load_adam(
            "actor",
            &mut self.actor_adam,
            crate::common::checkpoint::extra_field(extra, "actor_adam_steps")?,
        )?;
        let critic_steps: Vec<u64> = crate::common::checkpoint::extra_field(extra, "critic_adam_steps")?;
        for i in 0..self.critics.len() {
            weights.load_net(&format!("critic{i}"), &mut self.critics[i])?;
            weights.load_net(&format!("critic{i}_target"), &mut self.critic_targets[i])?;
            let steps = critic_steps.get(i).copied().unwrap_or(0);
            weights.load_adam(&format!("critic{i}"), &mut self.critic_adams[i], steps)?;
        }
        self.core.restore(&meta)?;
        self.core.load_bonus_weights(&weights, &meta)
    }

    /// The deterministic action μ(s) in the unit box, into the core's `unit_action`.
    fn policy_action(&mut self, obs: &[f32]) -> Result<()> {
        let out = critic::forward(&self.actor, obs, 1, &mut self.act_ws, "actor")?;
        self.core.unit_action.copy_from_slice(out);
        Ok(())
    }

    /// Adds the exploration noise (N(0, σ²) or the next Ornstein–Uhlenbeck value) to the
    /// core's `unit_action` and clips it to the unit box.
    fn add_exploration_noise(&mut self) {
        if let Some(ou) = &mut self.ou_noise {
            for (a, &n) in self.core.unit_action.iter_mut().zip(ou.sample(&mut self.core.explore_rng)) {
                *a = (*a + n).clamp(-1.0, 1.0);
            }
            return;
        }
        let sigma = self.config.exploration_noise as f32;
        if sigma > 0.0 {
            let mut noise = [0.0f32; 1];
            for a in &mut self.core.unit_action {
                critic::fill_standard_normal(&mut self.core.explore_rng, &mut noise);
                *a = (*a + sigma * noise[0]).clamp(-1.0, 1.0);
            }
        }
    }
}

impl OffPolicyAgent for Td3 {
    fn core(&mut self) -> &mut OffPolicyCore {
        &mut self.core
    }

    /// μ(s) + N(0, σ²), clipped to the unit box.
    fn explore(&mut self) -> Result<()> {
        let obs = self.core.collector.observation()?;
        let out = critic::forward(&self.actor, obs, 1, &mut self.act_ws, "actor")?;
        self.core.unit_action.copy_from_slice(out);
        self.add_exploration_noise();
        Ok(())
    }

    /// The Ornstein–Uhlenbeck noise restarts from zero with each episode (as SB3 resets it).
    fn after_env_step(&mut self, episode_ended: bool) {
        if let (true, Some(ou)) = (episode_ended, &mut self.ou_noise) {
            ou.reset();
        }
    }

    /// One TD3 gradient step on a minibatch: both critics, then (every `policy_delay`) the
    /// actor and the target networks. With two threads (and at least [`SPLIT_MIN_ROWS`] rows)
    /// each phase splits the minibatch's rows between the cores, each half on its own [`Lane`]
    /// into its own partial gradient, summed before the Adam steps: one hand-off per phase
    /// instead of one per matrix product. The sums over rows are then taken in two parts, so
    /// results differ from one thread's in the last bits (and are the same for every
    /// two-thread run).
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        let Self {
            config,
            core,
            noise,
            lane,
            second_lane,
            actor,
            actor_target,
            actor_adam,
            critics,
            critic_targets,
            critic_adams,
            frozen,
            ..
        } = self;
        let b = config.batch_size;
        let mut clock = Stopwatch::start();
        core.sample(b)?;
        let (obs_dim, act_dim) = (core.obs_dim, core.act_dim);
        let OffPolicyCore { batch, update_rng, phases, step, n_updates, .. } = core;
        let sigma = config.target_policy_noise as f32;
        if sigma > 0.0 {
            critic::fill_standard_normal(update_rng, noise);
        }
        let first = if b >= SPLIT_MIN_ROWS && fast::parallel::two_threads() { b.div_ceil(2) } else { b };
        if first < b && second_lane.is_none() {
            *second_lane = Some(Box::new(Lane::new(actor, critics, b - first, obs_dim, act_dim)?));
        }
        let mut second = second_lane.as_deref_mut().filter(|_| first < b);
        let shape = StepShape {
            batch: b,
            obs_dim,
            act_dim,
            gamma: config.gamma,
            smoothing: (sigma > 0.0).then_some((sigma, config.target_noise_clip as f32)),
        };
        let rows = Rows::all(batch, noise, b);
        clock.lap(phases, Phase::Sample);

        // Target with smoothing and clipped double Q (see `Lane::targets`).
        let (actor_target_ref, critic_targets_ref) = (&*actor_target, &critic_targets[..]);
        on_lanes(lane, second.as_deref_mut(), rows, first, shape, |l, r| {
            l.targets(actor_target_ref, critic_targets_ref, r, shape)
        })?;
        clock.lap(phases, Phase::Target);

        // Critic regression: L = Σ_i mean (Q_i(s, a) − y)² (notes §7.1, with the target fixed).
        let mut critic_loss = 0.0;
        match second.as_deref_mut() {
            None => {
                // Each critic's forward, backward and Adam step (on two threads with
                // `--threads 2`, so its Adam time is counted in the critic phase).
                lane.write_replay_input(rows, shape);
                let Lane { critic_in, critic_ws, q, grad_q, critic_grads, target, .. } = lane;
                let (critic_in, target) = (&critic_in[..], &target[..]);
                type Parts<'a> = (
                    &'a mut FastMlp,
                    &'a mut Workspace,
                    &'a mut fast::Adam,
                    &'a mut Vec<f32>,
                    &'a mut Vec<f32>,
                    &'a mut Vec<f32>,
                );
                let frozen = &*frozen;
                let work = |i: usize, (net, ws, adam, q, grad_q, grads): Parts<'_>| -> Result<f64> {
                    let squared_errors = critic_gradient(net, ws, critic_in, target, b, q, grad_q, grads)?;
                    frozen.zero(1 + i, grads);
                    critic::adam_step(adam, net, grads, "critic")?;
                    Ok(squared_errors / b as f64)
                };
                let (nets, wss, adams) = (&mut critics[..], &mut critic_ws[..], &mut critic_adams[..]);
                match (nets, wss, adams, &mut q[..], &mut grad_q[..], &mut critic_grads[..]) {
                    ([c0, c1], [w0, w1], [a0, a1], [q0, q1], [g0, g1], [d0, d1]) => {
                        let [l0, l1] =
                            critic::for_both_critics([(c0, w0, a0, q0, g0, d0), (c1, w1, a1, q1, g1, d1)], work)?;
                        critic_loss += l0;
                        critic_loss += l1;
                    }
                    (nets, wss, adams, qs, gs, ds) => {
                        let parts = nets.iter_mut().zip(wss.iter_mut()).zip(adams.iter_mut());
                        for (i, ((((net, ws), adam), q), (g, d))) in
                            parts.zip(qs.iter_mut()).zip(gs.iter_mut().zip(ds.iter_mut())).enumerate()
                        {
                            critic_loss += work(i, (net, ws, adam, q, g, d))?;
                        }
                    }
                }
            }
            Some(second) => {
                let critics_ref = &critics[..];
                on_lanes(lane, Some(&mut *second), rows, first, shape, |l, r| {
                    l.critic_gradients(critics_ref, r, shape)
                })?;
                for (sq0, sq1) in lane.squared_errors.iter().zip(&second.squared_errors) {
                    critic_loss += (sq0 + sq1) / b as f64;
                }
                sum_and_step_critics(critics, critic_adams, &mut lane.critic_grads, &second.critic_grads, frozen)?;
            }
        }
        clock.lap(phases, Phase::Critic);
        crate::harness::error::check_finite("critic loss", critic_loss, *step)?;
        losses.add("train/critic_loss", critic_loss);
        *n_updates += 1;
        if !n_updates.is_multiple_of(config.policy_delay) {
            return Ok(());
        }

        // Actor: maximise Q₁(s, μ(s)) (notes §7.5, DDPG; see `Lane::actor_gradient`).
        let (actor_ref, critic0) = (&*actor, &critics[0]);
        let q_sum = match on_lanes(lane, second.as_deref_mut(), rows, first, shape, |l, r| {
            l.actor_gradient(actor_ref, critic0, r, shape)
        })? {
            (q0, None) => q0,
            (q0, Some(q1)) => q0 + q1,
        };
        let actor_loss = -q_sum / b as f64;
        crate::harness::error::check_finite("actor loss", actor_loss, *step)?;
        losses.add("train/actor_loss", actor_loss);
        if let Some(second) = second.as_deref() {
            sum_partial_gradients(&mut lane.actor_grads, &second.actor_grads)?;
        }
        clock.lap(phases, Phase::Actor);
        frozen.zero(0, &mut lane.actor_grads);
        critic::adam_step(actor_adam, actor, &lane.actor_grads, "actor")?;
        clock.lap(phases, Phase::ActorAdam);

        // Delayed Polyak updates of all targets.
        for (t, c) in critic_targets.iter_mut().zip(critics.iter()) {
            critic::polyak(t, c, config.tau)?;
        }
        critic::polyak(actor_target, actor, config.tau)?;
        clock.lap(phases, Phase::Polyak);
        Ok(())
    }
}

/// `acc += other`: the two lanes' partial gradients of one minibatch (on both cores for long
/// vectors, [`fast::add_and_sum_of_squares`]; the norm it also returns is not needed).
fn sum_partial_gradients(acc: &mut [f32], other: &[f32]) -> Result<()> {
    fast::add_and_sum_of_squares(acc, other)
        .map(|_| ())
        .map_err(|e| HarnessError::algorithm("summing the two halves' gradients", e))
}

/// Sums each critic's two partial gradients (`grads[i] += other[i]`) and takes its Adam step.
fn sum_and_step_critics(
    critics: &mut [FastMlp],
    adams: &mut [fast::Adam],
    grads: &mut [Vec<f32>],
    other: &[Vec<f32>],
    frozen: &critic::FrozenLayers,
) -> Result<()> {
    let parts = critics.iter_mut().zip(adams.iter_mut()).zip(grads.iter_mut()).zip(other);
    for (i, (((net, adam), acc), other)) in parts.enumerate() {
        sum_partial_gradients(acc, other)?;
        frozen.zero(1 + i, acc);
        critic::adam_step(adam, net, acc, "critic")?;
    }
    Ok(())
}

impl Agent for Td3 {
    fn algo_name(&self) -> &'static str {
        self.core.algo
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.core.check_obs(obs)?;
        self.policy_action(obs)?;
        if !deterministic {
            self.add_exploration_noise();
        }
        Ok(self.core.env_action())
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut own = serde_json::Map::new();
        own.insert("actor_adam_steps".into(), self.actor_adam.steps().into());
        let critic_steps: Vec<u64> = self.critic_adams.iter().map(|a| a.steps()).collect();
        own.insert("critic_adam_steps".into(), critic_steps.into());
        self.core.save(dir, &self.weight_set()?, &self.config_toml, own)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.core.save_snapshot(out)?;
        out.f32s(self.ou_noise.as_ref().map(|ou| ou.state()).unwrap_or(&[]));
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.core.load_snapshot(input)?;
        let ou = input.f32s()?;
        if let Some(noise) = &mut self.ou_noise {
            noise.set_state(&ou)?;
        }
        Ok(())
    }
}
