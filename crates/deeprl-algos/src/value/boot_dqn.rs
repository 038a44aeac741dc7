//! Bootstrapped DQN with randomised prior functions (notes §17.2.5, posterior sampling with deep
//! nets; Osband et al. 2016, "Deep Exploration via Bootstrapped DQN", and 2018, "Randomized
//! Prior Functions for Deep RL").
//!
//! K Q-functions `Q_k = f_k + β p_k` stand in for samples of the posterior over Q: each `f_k`
//! is trained, each prior `p_k` is a fixed random network of the same shape, so the members
//! disagree where there is no data and agree where there is. At the start of every episode the
//! agent draws one member and acts greedily under it for the whole episode (Thompson sampling,
//! §17.2.5): that commitment is what gives deep exploration, where ε-greedy dithers. Each stored
//! transition carries a bootstrap mask `m_k ~ Bernoulli(mask_prob)`, so each member learns from
//! its own resample of the data.
//!
//! The members are either K separate networks (`shared_torso = false`, the 2018 paper's and
//! bsuite's form) or K heads of one network (`shared_torso = true`, the 2016 paper's form, K
//! times cheaper). Acting deterministically (evaluation) uses the mean of the K members.
//! Defaults are bsuite's `boot_dqn` baseline: 2 × 50 hidden units, β = 3, mask 0.5, Adam
//! 1e-3, batch 128, a replay of 10,000, one gradient step per environment step, the target
//! copied every 4 gradient steps, and ε = 10 / (10 + t) on top of the sampled member.
//!
//! Each transition's row in the replay buffer stores, after the action, its K mask bits and
//! the priors' values at `s` and `s'` (the priors never change, so they are computed once).

use std::path::Path;

use deeprl_core::buffers::{Batch, ReplayBuffer, Transition};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig};
use rand::RngExt;

use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet, extra_field, load_single_env, save_single_env};
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::critic;
use crate::nets::qnet::argmax;
use crate::nets::replay_bonus::{ReplayBonus, anneal_weight};
use crate::off_policy::checkpoint_config;
use crate::off_policy::collect::LossMeans;

pub use crate::value::boot_dqn_config::BootDqnConfig;

// ---------------------------------------------------------------------------------------------
// The update rule, as plain functions over one network's heads (unit-tested by hand).

/// Where a stored row keeps its extras: `[action | K masks | p(s) K×A | p(s') K×A]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowLayout {
    /// Ensemble members K.
    pub heads: usize,
    /// Actions A.
    pub n_actions: usize,
}

impl RowLayout {
    /// Values per stored action row.
    pub fn width(&self) -> usize {
        1 + self.heads + 2 * self.heads * self.n_actions
    }

    /// Member `k`'s mask in `row`.
    pub fn mask(&self, row: &[f32], k: usize) -> f32 {
        row[1 + k]
    }

    /// Member `k`'s prior values at `s` (`next = false`) or `s'`.
    pub fn prior<'r>(&self, row: &'r [f32], k: usize, next: bool) -> &'r [f32] {
        let a = self.n_actions;
        let start = 1 + self.heads + usize::from(next) * self.heads * a + k * a;
        &row[start..start + a]
    }
}

/// The TD targets of the `heads` members `first..first + heads` on a minibatch (notes §7.1 with
/// the prior added, §17.2.5): `y_bk = r_b + γ (1 − terminated_b) max_a' [f̄_k(s'_b, a') + β p_k(s'_b, a')]`.
/// `next_f [B × heads·A]` is the target network's output; `targets [B × heads]`.
pub fn ensemble_targets(
    batch: &Batch,
    layout: RowLayout,
    first: usize,
    next_f: &[f32],
    beta: f32,
    gamma: f32,
    targets: &mut [f32],
) {
    let (a, heads) = (layout.n_actions, targets.len() / batch.len().max(1));
    for b in 0..batch.len() {
        let row = &batch.actions[b * batch.action_dim..(b + 1) * batch.action_dim];
        for h in 0..heads {
            let prior = layout.prior(row, first + h, true);
            let f = &next_f[(b * heads + h) * a..(b * heads + h + 1) * a];
            let best = f.iter().zip(prior).map(|(f, p)| f + beta * p).fold(f32::NEG_INFINITY, f32::max);
            targets[b * heads + h] = batch.rewards[b] + gamma * (1.0 - batch.terminated[b]) * best;
        }
    }
}

/// The masked squared TD error of those members and its gradient with respect to the network's
/// output `f [B × heads·A]` (notes §7.1; each member sees only its bootstrap resample):
/// `L = Σ_b Σ_k m_bk (f_k(s_b, a_b) + β p_k(s_b, a_b) − y_bk)² / (B·K_total)`. Returns `L`'s
/// part from these members.
pub fn masked_loss_and_grad(
    batch: &Batch,
    layout: RowLayout,
    first: usize,
    f: &[f32],
    targets: &[f32],
    beta: f32,
    grad: &mut [f32],
) -> f64 {
    let (a, heads, rows) = (layout.n_actions, targets.len() / batch.len().max(1), batch.len());
    let scale = 1.0 / (rows * layout.heads) as f32;
    grad.fill(0.0);
    let mut loss = 0.0f64;
    for b in 0..rows {
        let row = &batch.actions[b * batch.action_dim..(b + 1) * batch.action_dim];
        let action = row[0] as usize;
        for h in 0..heads {
            let k = first + h;
            let at = (b * heads + h) * a + action;
            let td = f[at] + beta * layout.prior(row, k, false)[action] - targets[b * heads + h];
            let m = layout.mask(row, k);
            loss += f64::from(m * td * td * scale);
            grad[at] = 2.0 * m * td * scale;
        }
    }
    loss
}

// ---------------------------------------------------------------------------------------------

/// One trained network (one member, or all K heads on a shared torso) with its target, prior
/// and optimiser.
#[derive(Clone)]
struct Member {
    net: FastMlp,
    target: FastMlp,
    prior: FastMlp,
    adam: fast::Adam,
}

/// One core's buffers for the gradient steps of its share of the networks.
struct Lane {
    train_ws: Workspace,
    target_ws: Workspace,
    targets: Vec<f32>,
    grad_out: Vec<f32>,
    grads: Vec<f32>,
    /// Each network's loss, in network order.
    losses: Vec<f64>,
}

impl Lane {
    fn new(net: &FastMlp, batch: usize, heads_per_net: usize) -> Result<Self> {
        Ok(Self {
            train_ws: critic::workspace(net, batch, "Q")?,
            target_ws: critic::workspace(net, batch, "target Q")?,
            targets: vec![0.0; batch * heads_per_net],
            grad_out: vec![0.0; batch * net.output_dim()],
            grads: net.zero_grads(),
            losses: Vec::new(),
        })
    }
}

/// What every network's gradient step on one minibatch shares.
struct Step<'a> {
    batch: &'a Batch,
    layout: RowLayout,
    heads_per_net: usize,
    beta: f32,
    gamma: f32,
    max_grad_norm: f64,
}

impl Step<'_> {
    /// One Adam step of each of `members` (the first is network `first`) on the minibatch.
    fn train(&self, members: &mut [Member], first: usize, lane: &mut Lane) -> Result<()> {
        let (batch, hp) = (self.batch, self.heads_per_net);
        for (j, m) in members.iter_mut().enumerate() {
            let k0 = (first + j) * hp;
            let next_f = critic::forward(&m.target, &batch.next_obs, batch.len(), &mut lane.target_ws, "target Q")?;
            ensemble_targets(batch, self.layout, k0, next_f, self.beta, self.gamma, &mut lane.targets);
            let f = critic::forward(&m.net, &batch.obs, batch.len(), &mut lane.train_ws, "Q")?;
            let loss = masked_loss_and_grad(batch, self.layout, k0, f, &lane.targets, self.beta, &mut lane.grad_out);
            lane.losses.push(loss);
            critic::backward(&m.net, &mut lane.train_ws, &lane.grad_out, &mut lane.grads, "Q")?;
            if self.max_grad_norm > 0.0 {
                fast::clip_grad_norm(&mut lane.grads, self.max_grad_norm)
                    .map_err(|e| HarnessError::algorithm("clipping the Q gradient", e))?;
            }
            critic::adam_step(&mut m.adam, &mut m.net, &lane.grads, "Q")?;
        }
        Ok(())
    }
}

/// The priors of all members at one observation into `out` (`[K × A]`).
fn priors_into(members: &[Member], ws: &mut Workspace, obs: &[f32], out: &mut [f32]) -> Result<()> {
    for (m, out) in members.iter().zip(out.chunks_exact_mut(out.len() / members.len())) {
        out.copy_from_slice(critic::forward(&m.prior, obs, 1, ws, "prior")?);
    }
    Ok(())
}

/// A bootstrapped-DQN agent on one environment with discrete actions.
pub struct BootDqn {
    config: BootDqnConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    layout: RowLayout,
    obs_dim: usize,
    /// Heads per network: K with a shared torso, else 1.
    heads_per_net: usize,
    members: Vec<Member>,
    /// Gradient-step buffers of the two cores.
    lanes: [Lane; 2],
    act_ws: Workspace,
    buffer: ReplayBuffer,
    /// The member acting this episode.
    active: usize,
    explore_rng: DeepRng,
    mask_rng: DeepRng,
    update_rng: DeepRng,
    seed: u64,
    step: u64,
    n_updates: u64,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    /// The priors' values at the current observation, `[K × A]`.
    obs_prior: Vec<f32>,
    /// The row being stored: action, masks, priors at `s` and `s'`.
    row: Vec<f32>,
    episode: (f64, usize),
    losses: LossMeans,
    batch: Batch,
    q_sum: Vec<f32>,
    /// The exploration bonus added to sampled rewards (`exploration_bonus`), if any.
    bonus: Option<ReplayBonus>,
}

impl std::fmt::Debug for BootDqn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BootDqn").field("env_id", &self.env_id).field("step", &self.step).finish_non_exhaustive()
    }
}

impl BootDqn {
    /// A fresh agent on `env` (discrete actions, `Box` observations), all randomness from `seed`.
    pub fn new(config: BootDqnConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let env_id = env.spec().id.clone();
        let n_actions = env.action_space().n().ok_or_else(|| {
            HarnessError::InvalidArgument(format!(
                "boot_dqn needs discrete actions; {env_id} has {}",
                env.action_space()
            ))
        })?;
        if env.observation_space().as_box().is_none() {
            return Err(HarnessError::InvalidArgument(format!(
                "boot_dqn needs a Box observation space; {env_id} has {}",
                env.observation_space()
            )));
        }
        let obs_dim = env.observation_space().flat_dim();
        let k = config.n_heads;
        let heads_per_net = if config.shared_torso { k } else { 1 };
        let net_config = MlpConfig::new(obs_dim, &config.hidden_sizes, heads_per_net * n_actions)
            .activation(config.activation)
            .output_activation(Activation::Identity);
        let seeds = SeedSequence::new(seed);
        let (mut init_rng, mut prior_rng) = (seeds.rng("q-init"), seeds.rng("prior-init"));
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let members = (0..k / heads_per_net)
            .map(|_| {
                let net = critic::build_net(&net_config, "Q", &mut init_rng)?;
                let prior = critic::build_net(&net_config, "prior", &mut prior_rng)?;
                let adam = fast::Adam::new(net.num_params(), adam)
                    .map_err(|e| HarnessError::algorithm("creating the Q-network optimiser", e))?;
                Ok(Member { target: net.clone(), net, prior, adam })
            })
            .collect::<Result<Vec<_>>>()?;
        let layout = RowLayout { heads: k, n_actions };
        let b = config.batch_size;
        let bonus_rng = &mut seeds.rng("exploration-bonus");
        let bonus = ReplayBonus::new(env.observation_space(), &config.bonus_settings(), b, bonus_rng)?;
        Ok(Self {
            buffer: ReplayBuffer::new(config.buffer_size, obs_dim, layout.width())?,
            lanes: [Lane::new(&members[0].net, b, heads_per_net)?, Lane::new(&members[0].net, b, heads_per_net)?],
            act_ws: critic::workspace(&members[0].net, 1, "Q")?,
            members,
            config_toml: config_to_toml(&config)?,
            env,
            env_id,
            layout,
            obs_dim,
            heads_per_net,
            active: 0,
            explore_rng: seeds.rng("exploration"),
            mask_rng: seeds.rng("bootstrap-masks"),
            update_rng: seeds.rng("replay"),
            seed,
            step: 0,
            n_updates: 0,
            needs_reset: true,
            next_reset_seed: Some(seeds.env_seed(0)),
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            obs_prior: vec![0.0; k * n_actions],
            row: vec![0.0; layout.width()],
            episode: (0.0, 0),
            losses: LossMeans::default(),
            batch: Batch::new(),
            q_sum: vec![0.0; n_actions],
            bonus,
            config,
        })
    }

    /// [`BootDqn::new`] on an environment made by `env_fn` (the registry's form).
    pub fn from_factory(config: BootDqnConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`BootDqn::load`] on an environment made by `env_fn` (the registry's form).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &BootDqnConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Gradient steps taken so far (one per network per step).
    pub fn updates(&self) -> u64 {
        self.n_updates
    }

    /// The member acting in the current episode.
    pub fn active_head(&self) -> usize {
        self.active
    }

    /// ε at the current step: `h / (h + t)`.
    pub fn epsilon(&self) -> f64 {
        let h = self.config.epsilon_halflife;
        if h == 0.0 { 0.0 } else { h / (h + self.step as f64) }
    }

    /// `Q_k(s, ·) = f_k(s, ·) + β p_k(s, ·)` of every member for one observation, `[K × A]`.
    pub fn member_q_values(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        self.check_obs(obs)?;
        let mut priors = vec![0.0; self.obs_prior.len()];
        priors_into(&self.members, &mut self.act_ws, obs, &mut priors)?;
        let (a, hp, beta) = (self.layout.n_actions, self.heads_per_net, self.config.prior_scale as f32);
        let mut q = Vec::with_capacity(priors.len());
        for m in &self.members {
            q.extend_from_slice(critic::forward(&m.net, obs, 1, &mut self.act_ws, "Q")?);
        }
        debug_assert_eq!(q.len(), hp * a * self.members.len());
        for (q, p) in q.iter_mut().zip(&priors) {
            *q += beta * p;
        }
        Ok(q)
    }

    fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() == self.obs_dim {
            return Ok(());
        }
        Err(HarnessError::InvalidArgument(format!(
            "boot_dqn: observation of {} values, the agent expects {} ({})",
            obs.len(),
            self.obs_dim,
            self.env_id
        )))
    }

    /// The greedy action of member `k` at the current observation.
    fn member_action(&mut self, k: usize) -> Result<usize> {
        let (a, hp) = (self.layout.n_actions, self.heads_per_net);
        let (j, h) = (k / hp, k % hp);
        let f = critic::forward(&self.members[j].net, &self.obs, 1, &mut self.act_ws, "Q")?;
        let beta = self.config.prior_scale as f32;
        let p = &self.obs_prior[k * a..(k + 1) * a];
        for ((q, f), p) in self.q_sum.iter_mut().zip(&f[h * a..(h + 1) * a]).zip(p) {
            *q = f + beta * p;
        }
        Ok(argmax(&self.q_sum))
    }

    /// One gradient step of every network on one minibatch; returns the loss. With two threads
    /// each half of the members trains on its own core (the same bits as one thread).
    fn gradient_step(&mut self) -> Result<f64> {
        let Self { config, buffer, batch, members, lanes, update_rng, layout, heads_per_net, bonus, .. } = self;
        buffer.sample_into(config.batch_size, update_rng, batch)?;
        if let Some(bonus) = bonus {
            // Notes §17.2.2: r⁺ = r + c_I · b(s') on the sampled successors, for every member.
            let weight = anneal_weight(self.step, config.intrinsic_anneal_steps);
            bonus.add_to(&batch.next_obs, &mut batch.rewards, weight)?;
        }
        let step = Step {
            batch,
            layout: *layout,
            heads_per_net: *heads_per_net,
            beta: config.prior_scale as f32,
            gamma: config.gamma as f32,
            max_grad_norm: config.max_grad_norm,
        };
        let [lane_a, lane_b] = lanes;
        let half = members.len().div_ceil(2);
        let (first, second) = members.split_at_mut(half);
        if fast::parallel::two_threads() && !second.is_empty() {
            let (a, b) = fast::parallel::join(|| step.train(first, 0, lane_a), || step.train(second, half, lane_b));
            a?;
            b?;
        } else {
            step.train(first, 0, lane_a)?;
            step.train(second, half, lane_b)?;
        }
        let loss = lane_a.losses.drain(..).chain(lane_b.losses.drain(..)).sum::<f64>();
        crate::harness::error::check_finite("bootstrapped DQN loss", loss, self.step)?;
        self.n_updates += 1;
        // Targets are copied every few gradient steps, as bsuite's agent (notes §7.2).
        if self.n_updates.is_multiple_of(config.target_update_interval) {
            for m in members.iter_mut() {
                m.target.params_mut().copy_from_slice(m.net.params());
            }
        }
        Ok(loss)
    }

    /// Resets the env if the last episode ended, drawing the member for the new one.
    fn start_env_episode(&mut self) -> Result<()> {
        self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
        priors_into(&self.members, &mut self.act_ws, &self.obs, &mut self.obs_prior)?;
        // One member for the whole episode: Thompson sampling (notes §17.2.5).
        self.active = self.explore_rng.random_range(0..self.config.n_heads);
        (self.needs_reset, self.episode) = (false, (0.0, 0));
        Ok(())
    }

    /// Steps the env with `action`, stores the transition with fresh masks and its priors.
    fn env_step(&mut self, action: usize, ctx: &mut TrainContext) -> Result<()> {
        let outcome = self.env.step_into(&Action::Discrete(action), &mut self.next_obs)?;
        if let Some(bonus) = &mut self.bonus {
            bonus.observe(&self.next_obs)?;
        }
        let (k, a) = (self.layout.heads, self.layout.n_actions);
        let row = &mut self.row;
        row[0] = action as f32;
        for m in &mut row[1..1 + k] {
            *m = f32::from(u8::from(self.mask_rng.random::<f64>() < self.config.mask_prob));
        }
        row[1 + k..1 + k + k * a].copy_from_slice(&self.obs_prior);
        priors_into(&self.members, &mut self.act_ws, &self.next_obs, &mut row[1 + k + k * a..])?;
        self.buffer.add(&Transition {
            obs: &self.obs,
            action: row,
            reward: outcome.reward as f32,
            next_obs: &self.next_obs,
            terminated: outcome.terminated,
            truncated: outcome.truncated,
        })?;
        self.obs_prior.copy_from_slice(&row[1 + k + k * a..]);
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        self.episode = (self.episode.0 + outcome.reward, self.episode.1 + 1);
        if outcome.done() {
            ctx.record_episode(self.step, self.episode.0, self.episode.1)?;
            self.needs_reset = true;
        }
        Ok(())
    }

    fn weight_set(&self) -> Result<WeightSet> {
        let mut w = WeightSet::new();
        for (j, m) in self.members.iter().enumerate() {
            w = w.net(&format!("q{j}"), &m.net)?.net(&format!("q{j}_target"), &m.target)?;
            w = w.net(&format!("prior{j}"), &m.prior)?.adam(&format!("q{j}"), &m.adam)?;
        }
        match &self.bonus {
            Some(bonus) => bonus.weights(w),
            None => Ok(w),
        }
    }

    /// Loads an agent saved by [`Agent::save`] in `dir`, to act or to resume training on `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let saved_env = crate::common::checkpoint::read_meta(dir, "boot_dqn")?.env_id;
        if saved_env != env.spec().id {
            return Err(HarnessError::InvalidArgument(format!(
                "{} holds a boot_dqn agent for {saved_env}, not {}",
                dir.display(),
                env.spec().id
            )));
        }
        let (config, seed): (BootDqnConfig, u64) = checkpoint_config(dir, "boot_dqn")?;
        let mut agent = Self::new(config, env, seed)?;
        let weights = agent.weight_set()?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "boot_dqn")?;
        let e = &meta.extra;
        let adam_steps = extra_field(e, "adam_steps")?;
        for (j, m) in agent.members.iter_mut().enumerate() {
            weights.load_net(&format!("q{j}"), &mut m.net)?;
            weights.load_net(&format!("q{j}_target"), &mut m.target)?;
            weights.load_net(&format!("prior{j}"), &mut m.prior)?;
            weights.load_adam(&format!("q{j}"), &mut m.adam, adam_steps)?;
        }
        if let Some(bonus) = &mut agent.bonus {
            bonus.load_weights(&weights, extra_field(e, "bonus_adam_steps")?)?;
        }
        agent.step = meta.step;
        agent.n_updates = extra_field(e, "n_updates")?;
        agent.active = extra_field::<usize>(e, "active_head")?.min(agent.config.n_heads - 1);
        agent.explore_rng = extra_field::<RngState>(e, "explore_rng")?.restore()?;
        agent.mask_rng = extra_field::<RngState>(e, "mask_rng")?.restore()?;
        agent.update_rng = extra_field::<RngState>(e, "update_rng")?.restore()?;
        // Without the resume state the buffer is empty and a fresh episode starts.
        agent.next_reset_seed = Some(deeprl_core::seeding::mix64(agent.seed ^ agent.step));
        Ok(agent)
    }
}

impl Agent for BootDqn {
    fn algo_name(&self) -> &'static str {
        "boot_dqn"
    }

    /// Deterministic: greedy under the mean of the K members. Otherwise greedy under the member
    /// drawn for this episode (Thompson sampling; [`Agent::start_episode`] draws it).
    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        let q = self.member_q_values(obs)?;
        let a = self.layout.n_actions;
        if deterministic {
            self.q_sum.fill(0.0);
            for row in q.chunks_exact(a) {
                self.q_sum.iter_mut().zip(row).for_each(|(s, q)| *s += q);
            }
            return Ok(Action::Discrete(argmax(&self.q_sum)));
        }
        Ok(Action::Discrete(argmax(&q[self.active * a..(self.active + 1) * a])))
    }

    fn start_episode(&mut self) {
        self.active = self.explore_rng.random_range(0..self.config.n_heads);
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        while self.step < total_steps && !ctx.should_stop() {
            if self.needs_reset {
                self.start_env_episode()?;
            }
            let action = if self.explore_rng.random::<f64>() < self.epsilon() {
                self.explore_rng.random_range(0..self.layout.n_actions)
            } else {
                self.member_action(self.active)?
            };
            self.step += 1;
            self.env_step(action, ctx)?;
            if self.buffer.len() as u64 >= self.config.learning_starts.max(1)
                && self.step.is_multiple_of(self.config.train_freq)
            {
                let loss = self.gradient_step()?;
                self.losses.add("train/loss", loss);
                if let Some(sums) = self.bonus.as_mut().map(ReplayBonus::take_stats).filter(|s| s.batches > 0) {
                    self.losses.add_sum("train/intrinsic_reward", sums.reward, sums.batches);
                    if let Some((key, loss)) = sums.rnd_loss {
                        self.losses.add_sum(key, loss, sums.batches);
                    }
                }
            }
            if self.step.is_multiple_of(1000) {
                self.losses.add("train/epsilon", self.epsilon());
                self.losses.flush(ctx, self.step)?;
                ctx.log(self.step, "train/n_updates", self.n_updates as f64)?;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        self.losses.flush(ctx, self.step)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let extra = serde_json::json!({
            "seed": self.seed,
            "n_updates": self.n_updates,
            "active_head": self.active,
            "explore_rng": RngState::capture(&self.explore_rng),
            "mask_rng": RngState::capture(&self.mask_rng),
            "update_rng": RngState::capture(&self.update_rng),
            "adam_steps": self.members[0].adam.steps(),
            "bonus_adam_steps": self.bonus.as_ref().map_or(0, ReplayBonus::adam_steps),
        });
        let weights = self.weight_set()?;
        crate::common::checkpoint::save_weights(
            dir,
            &weights,
            "boot_dqn",
            &self.env_id,
            self.step,
            &self.config_toml,
            extra,
        )
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_single_env(out, self.env.as_ref(), &self.obs, self.episode, self.needs_reset, self.next_reset_seed)?;
        out.f32s(&self.obs_prior);
        self.buffer.save_snapshot(out);
        self.losses.save_snapshot(out);
        match &self.bonus {
            Some(bonus) => bonus.save_snapshot(out),
            None => Ok(()),
        }
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode.0, &mut self.episode.1);
        let (obs, needs_reset, seed) = (&mut self.obs, &mut self.needs_reset, &mut self.next_reset_seed);
        load_single_env(input, self.env.as_mut(), obs, episode, needs_reset, seed)?;
        input.f32s_into(&mut self.obs_prior, "the priors at the current observation")?;
        self.buffer.load_snapshot(input)?;
        self.losses.load_snapshot(input)?;
        match &mut self.bonus {
            Some(bonus) => bonus.load_snapshot(input),
            None => Ok(()),
        }
    }
}
