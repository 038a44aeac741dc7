//! The off-policy plumbing DDPG, TD3, SAC, NAF and CEM-Q share (soft Q-learning its
//! checkpoint part), so that each algorithm's file holds its own networks and update rule and
//! nothing else:
//!
//! - [`OffPolicySettings`]: the hyperparameters every replay-buffer actor-critic has, and
//!   their checks;
//! - [`OffPolicyCore`]: the environment ([`Collector`]), the replay buffer, the step and update
//!   counters, the training schedule, the exploration and replay generators, the timers, and
//!   the part of a checkpoint that comes from them;
//! - `OffPolicyAgent` and `learn` (crate-internal): SB3's off-policy loop (uniform warm-up before
//!   `learning_starts`, the agent's exploration afterwards, `train_freq`/`gradient_steps`
//!   rounds, loss logging, `ctx.on_step` after each environment step);
//! - [`Phase`], [`PhaseTimes`]: where the time of the gradient steps goes;
//! - `q_weight_set` and `load_q_weights` (crate-internal): the checkpoint tensors of a
//!   Q-learner with one network, its target and its Adam (NAF, CEM-Q, soft Q-learning).

pub mod collect;

use std::path::Path;
use std::time::Instant;

use deeprl_core::buffers::{Batch, ReplayBuffer};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp};
use serde::de::DeserializeOwned;

use crate::common::checkpoint::{RngState, WeightSet};
use crate::harness::Agent;
use crate::harness::callbacks::TrainContext;
use crate::harness::config::{AlgoConfig, ConfigBuilder};
use crate::harness::error::{HarnessError, Result};
use crate::nets::bonus::BonusSettings;
use crate::nets::critic;
use crate::nets::replay_bonus::ReplayBonus;
use crate::off_policy::collect::{Collector, LossMeans, ScheduleState, TrainSchedule};

/// The hyperparameters every replay-buffer actor-critic here has (a view of its config).
#[derive(Clone, Copy, Debug)]
pub struct OffPolicySettings<'a> {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Replay buffer capacity.
    pub buffer_size: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Steps of uniform random actions before training starts.
    pub learning_starts: u64,
    /// Polyak coefficient of the targets.
    pub tau: f64,
    /// Discount factor.
    pub gamma: f64,
    /// When to train and how much.
    pub schedule: TrainSchedule,
    /// Hidden widths of the actor.
    pub actor_hidden: &'a [usize],
    /// Hidden widths of each critic.
    pub critic_hidden: &'a [usize],
}

impl OffPolicySettings<'_> {
    /// Checks the shared keys, naming them.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be positive, got {}", self.learning_rate));
        }
        if self.buffer_size == 0 || self.batch_size == 0 {
            return Err("buffer_size and batch_size must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return Err(format!("tau must be in [0, 1], got {}", self.tau));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if self.actor_hidden.contains(&0) || self.critic_hidden.contains(&0) {
            return Err("hidden layer widths must be at least 1".into());
        }
        self.schedule.validate()
    }
}

// ---------------------------------------------------------------------------------------------
// Phase timing

/// A part of a gradient step, for [`PhaseTimes`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Drawing the minibatch (and the step's noise).
    Sample,
    /// The Bellman target: target (or next-state) actor, target critics, y.
    Target,
    /// The critics' forward and backward passes on the minibatch and their Adam steps (one
    /// phase: with two threads SAC runs the two critics side by side, TD3 each half of the
    /// minibatch's rows on its own core).
    Critic,
    /// The actor's objective through the critics and its backward pass (SAC: and α).
    Actor,
    /// The actor's (and SAC's temperature and gSDE) Adam steps.
    ActorAdam,
    /// The Polyak updates of the target networks.
    Polyak,
}

impl Phase {
    /// Every phase, in the order of a gradient step.
    pub const ALL: [Phase; 6] =
        [Phase::Sample, Phase::Target, Phase::Critic, Phase::Actor, Phase::ActorAdam, Phase::Polyak];

    /// A short name (for tables).
    pub fn name(self) -> &'static str {
        match self {
            Phase::Sample => "sample",
            Phase::Target => "target",
            Phase::Critic => "critic",
            Phase::Actor => "actor",
            Phase::ActorAdam => "actor adam",
            Phase::Polyak => "polyak",
        }
    }
}

/// Seconds spent in each [`Phase`] of the gradient steps so far (in this process; not saved).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PhaseTimes {
    seconds: [f64; Phase::ALL.len()],
}

impl PhaseTimes {
    /// Seconds spent in `phase`.
    pub fn seconds(&self, phase: Phase) -> f64 {
        self.seconds[phase as usize]
    }

    /// Seconds over all phases.
    pub fn total(&self) -> f64 {
        self.seconds.iter().sum()
    }
}

/// Charges the time since its last lap to a phase.
pub(crate) struct Stopwatch(Instant);

impl Stopwatch {
    /// Starts timing now.
    pub(crate) fn start() -> Self {
        Self(Instant::now())
    }

    /// Adds the time since the last lap (or the start) to `phase`.
    pub(crate) fn lap(&mut self, times: &mut PhaseTimes, phase: Phase) {
        let now = Instant::now();
        times.seconds[phase as usize] += (now - self.0).as_secs_f64();
        self.0 = now;
    }
}

// ---------------------------------------------------------------------------------------------
// The shared state

/// The environment, replay buffer, counters, schedule and generators of an off-policy agent.
pub struct OffPolicyCore {
    /// `"td3"`, `"ddpg"`, `"sac"`, `"naf"` or `"cem_q"` (errors and checkpoints name it).
    pub(crate) algo: &'static str,
    pub(crate) seed: u64,
    /// Environment steps taken.
    pub(crate) step: u64,
    /// Gradient steps taken.
    pub(crate) n_updates: u64,
    pub(crate) schedule: TrainSchedule,
    pub(crate) schedule_state: ScheduleState,
    pub(crate) learning_starts: u64,
    pub(crate) batch_size: usize,
    pub(crate) collector: Collector,
    pub(crate) buffer: ReplayBuffer,
    /// The minibatch of the current gradient step.
    pub(crate) batch: Batch,
    /// The acting action in the unit box (what the collector steps with).
    pub(crate) unit_action: Vec<f32>,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    /// Warm-up actions and exploration noise.
    pub(crate) explore_rng: DeepRng,
    /// Minibatch indices and the noise of the gradient steps.
    pub(crate) update_rng: DeepRng,
    /// Seconds spent in gradient steps (for benchmarks).
    pub(crate) update_seconds: f64,
    pub(crate) phases: PhaseTimes,
    /// Loss sums since they were last logged.
    pub(crate) losses: LossMeans,
    /// The exploration bonus added to sampled rewards (`exploration_bonus`), if any.
    pub(crate) bonus: Option<ReplayBonus>,
    /// Environment steps over which the bonus weight falls linearly to 0 (0: constant).
    pub(crate) bonus_anneal_steps: u64,
}

impl OffPolicyCore {
    /// The state of a fresh agent named `algo` for `env`, with its generators drawn from `seeds`
    /// (the streams `"exploration"` and `"replay"`, and env seed 0 for the first reset).
    pub(crate) fn new(
        algo: &'static str,
        env: Box<dyn Env>,
        seeds: &SeedSequence,
        settings: &OffPolicySettings<'_>,
    ) -> Result<Self> {
        let collector = Collector::new(env, algo, seeds.env_seed(0))?;
        let (obs_dim, act_dim) = (collector.obs_dim(), collector.scaler().dim());
        Ok(Self {
            algo,
            seed: seeds.seed(),
            step: 0,
            n_updates: 0,
            schedule: settings.schedule,
            schedule_state: ScheduleState::default(),
            learning_starts: settings.learning_starts,
            batch_size: settings.batch_size,
            buffer: ReplayBuffer::new(settings.buffer_size, obs_dim, act_dim)?,
            collector,
            batch: Batch::new(),
            unit_action: vec![0.0; act_dim],
            obs_dim,
            act_dim,
            explore_rng: seeds.rng("exploration"),
            update_rng: seeds.rng("replay"),
            update_seconds: 0.0,
            phases: PhaseTimes::default(),
            losses: LossMeans::default(),
            bonus: None,
            bonus_anneal_steps: 0,
        })
    }

    /// Adds the exploration bonus `settings` names (notes §17.2; none for `"none"`), its weight
    /// falling linearly to 0 over `anneal_steps` environment steps (0: constant), its networks
    /// drawn from the seed stream `"exploration-bonus"`.
    pub(crate) fn with_bonus(
        mut self,
        settings: &BonusSettings<'_>,
        anneal_steps: u64,
        seeds: &SeedSequence,
    ) -> Result<Self> {
        self.bonus_anneal_steps = anneal_steps;
        let space = self.collector.env().observation_space().clone();
        let mut rng = seeds.rng("exploration-bonus");
        self.bonus = ReplayBonus::new(&space, settings, self.batch_size, &mut rng)?;
        Ok(self)
    }

    /// Adds the bonus's networks to a checkpoint's weights (nothing without one).
    pub(crate) fn bonus_weights(&self, w: WeightSet) -> Result<WeightSet> {
        match &self.bonus {
            Some(bonus) => bonus.weights(w),
            None => Ok(w),
        }
    }

    /// Restores the bonus's networks from loaded `weights` (after [`restore`](Self::restore)).
    pub(crate) fn load_bonus_weights(&mut self, weights: &WeightSet, meta: &deeprl_nn::CheckpointMeta) -> Result<()> {
        if let Some(bonus) = &mut self.bonus {
            let steps = crate::common::checkpoint::extra_field(&meta.extra, "bonus_adam_steps")?;
            bonus.load_weights(weights, steps)?;
        }
        Ok(())
    }

    /// An error unless `obs` has the observation width.
    pub(crate) fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() == self.obs_dim {
            return Ok(());
        }
        Err(HarnessError::InvalidArgument(format!(
            "{}: observation of {} values, the agent expects {}",
            self.algo,
            obs.len(),
            self.obs_dim
        )))
    }

    /// `unit_action` scaled to the environment's bounds.
    pub(crate) fn env_action(&self) -> Action {
        let mut env_action = vec![0.0; self.act_dim];
        self.collector.scaler().to_env(&self.unit_action, &mut env_action);
        Action::Continuous(env_action)
    }

    /// Draws the minibatch of a gradient step into `batch`.
    pub(crate) fn sample(&mut self, rows: usize) -> Result<()> {
        self.buffer.sample_into(rows, &mut self.update_rng, &mut self.batch)?;
        if let Some(bonus) = &mut self.bonus {
            let weight = crate::nets::replay_bonus::anneal_weight(self.step, self.bonus_anneal_steps);
            bonus.add_to(&self.batch.next_obs, &mut self.batch.rewards, weight)?;
        }
        Ok(())
    }

    /// The checkpoint metadata this state needs to resume (`extra`'s shared keys).
    pub(crate) fn checkpoint_extra(&self) -> serde_json::Map<String, serde_json::Value> {
        let mut extra = serde_json::Map::new();
        extra.insert("seed".into(), self.seed.into());
        extra.insert("n_updates".into(), self.n_updates.into());
        extra.insert("schedule".into(), serde_json::json!(self.schedule_state));
        extra.insert("explore_rng".into(), serde_json::json!(RngState::capture(&self.explore_rng)));
        extra.insert("update_rng".into(), serde_json::json!(RngState::capture(&self.update_rng)));
        if let Some(bonus) = &self.bonus {
            extra.insert("bonus_adam_steps".into(), bonus.adam_steps().into());
        }
        extra
    }

    /// Saves `weights`, the resolved `config_toml`, this state and the algorithm's own
    /// metadata `own` into checkpoint folder `dir`.
    pub(crate) fn save(
        &self,
        dir: &Path,
        weights: &WeightSet,
        config_toml: &str,
        own: serde_json::Map<String, serde_json::Value>,
    ) -> Result<()> {
        let mut extra = self.checkpoint_extra();
        extra.extend(own);
        let env_id = self.collector.env().spec().id.clone();
        crate::common::checkpoint::save_weights(
            dir,
            weights,
            self.algo,
            &env_id,
            self.step,
            config_toml,
            serde_json::Value::Object(extra),
        )
    }

    /// Restores the counters, schedule and generators from a checkpoint's metadata. The replay
    /// buffer is not saved: a resumed run refills it and trains once it holds a minibatch.
    pub(crate) fn restore(&mut self, meta: &deeprl_nn::CheckpointMeta) -> Result<()> {
        let extra = &meta.extra;
        self.step = meta.step;
        self.n_updates = crate::common::checkpoint::extra_field(extra, "n_updates")?;
        self.schedule_state = crate::common::checkpoint::extra_field(extra, "schedule")?;
        self.explore_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "explore_rng")?.restore()?;
        self.update_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "update_rng")?.restore()?;
        self.collector.reset_with(deeprl_core::seeding::mix64(self.seed ^ self.step));
        Ok(())
    }

    /// Writes the run-time state an exact resume needs (the checkpoint holds the rest): the
    /// environment mid-episode, the replay buffer and the loss sums not yet logged.
    pub(crate) fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.collector.save_snapshot(out)?;
        self.buffer.save_snapshot(out);
        self.losses.save_snapshot(out);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
        }
        Ok(())
    }

    /// Restores what [`save_snapshot`](Self::save_snapshot) wrote (after [`restore`](Self::restore)).
    pub(crate) fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.buffer.load_snapshot(input)?;
        self.losses.load_snapshot(input)?;
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
        }
        Ok(())
    }
}

/// The config and seed recorded in the `algo` checkpoint in `dir` (to rebuild the agent before
/// loading its weights); errors if `dir` holds another algorithm's checkpoint.
pub(crate) fn checkpoint_config<C: AlgoConfig + DeserializeOwned>(dir: &Path, algo: &str) -> Result<(C, u64)> {
    let meta = crate::common::checkpoint::read_meta(dir, algo)?;
    let config: C = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
    let seed = crate::common::checkpoint::extra_field(&meta.extra, "seed")?;
    Ok((config, seed))
}

/// The weights of a Q-learner with one network: `net` as `name`, its target as `{name}_target`
/// and the network's Adam moments as `name`.
pub(crate) fn q_weight_set(name: &str, net: &FastMlp, target: &FastMlp, adam: &fast::Adam) -> Result<WeightSet> {
    WeightSet::new().net(name, net)?.net(&format!("{name}_target"), target)?.adam(name, adam)
}

/// Loads what [`q_weight_set`] saved into the `algo` checkpoint in `dir` into `net`, `target`
/// and `adam` (its step count from the metadata's `adam_steps`), and the exploration bonus's
/// networks if there is one (saved by [`ReplayBonus::weights`], steps in `bonus_adam_steps`);
/// returns the metadata, for the rest of the agent's state.
pub(crate) fn load_q_weights(
    dir: &Path,
    algo: &str,
    name: &str,
    (net, target, adam): (&mut FastMlp, &mut FastMlp, &mut fast::Adam),
    bonus: Option<&mut ReplayBonus>,
) -> Result<deeprl_nn::CheckpointMeta> {
    let mut weights = q_weight_set(name, net, target, adam)?;
    if let Some(bonus) = &bonus {
        weights = bonus.weights(weights)?;
    }
    let meta = crate::common::checkpoint::load_weights(dir, &weights, algo)?;
    weights.load_net(name, net)?;
    weights.load_net(&format!("{name}_target"), target)?;
    weights.load_adam(name, adam, crate::common::checkpoint::extra_field(&meta.extra, "adam_steps")?)?;
    if let Some(bonus) = bonus {
        bonus.load_weights(&weights, crate::common::checkpoint::extra_field(&meta.extra, "bonus_adam_steps")?)?;
    }
    Ok(meta)
}

/// The `adam_steps` entry [`load_q_weights`] reads, for [`OffPolicyCore::save`]'s `own`.
pub(crate) fn adam_steps_extra(adam: &fast::Adam) -> serde_json::Map<String, serde_json::Value> {
    serde_json::Map::from_iter([("adam_steps".to_string(), adam.steps().into())])
}

// ---------------------------------------------------------------------------------------------
// The loop

/// What an off-policy agent adds to the shared loop: its exploration and its gradient step.
pub(crate) trait OffPolicyAgent: Agent + Sized {
    /// The shared state.
    fn core(&mut self) -> &mut OffPolicyCore;

    /// Writes the exploration action for the current observation into the core's
    /// `unit_action` (after `learning_starts`; before it the loop draws uniform actions).
    fn explore(&mut self) -> Result<()>;

    /// Called before each environment step (gSDE resamples its exploration matrix here).
    fn before_env_step(&mut self) {}

    /// Called after each environment step, with whether it ended the episode.
    fn after_env_step(&mut self, _episode_ended: bool) {}

    /// Called at the start of each training round, before its gradient steps (MBPO refits its
    /// model and branches rollouts here).
    fn on_training_round(&mut self) -> Result<()> {
        Ok(())
    }

    /// One gradient step; adds its losses to `losses`.
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()>;
}

/// SB3's off-policy loop up to `total_steps` environment steps: uniform actions in the unit box
/// before `learning_starts`, the agent's exploration after; every transition into the replay
/// buffer; `gradient_steps` updates per `train_freq` round once past `learning_starts` with a
/// minibatch's worth of data; loss means logged every 1000 steps and at episode ends.
pub(crate) fn learn<A: OffPolicyAgent>(agent: &mut A, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
    while agent.core().step < total_steps && !ctx.should_stop() {
        agent.before_env_step();
        let core = agent.core();
        if core.step < core.learning_starts {
            critic::uniform_unit_action(&mut core.explore_rng, &mut core.unit_action);
        } else {
            agent.explore()?;
        }
        let core = agent.core();
        core.step += 1;
        let step = core.step;
        let ended = core.collector.step(&core.unit_action, &mut core.buffer, ctx, step)?;
        if let Some(bonus) = &mut core.bonus {
            bonus.observe(core.collector.arrived())?;
        }
        let n = core.schedule.on_env_step(&mut core.schedule_state, ended);
        agent.after_env_step(ended);
        let core = agent.core();
        if n > 0 && step > core.learning_starts && core.buffer.len() >= core.batch_size {
            agent.on_training_round()?;
            let started = Instant::now();
            // The sums live in the core between rounds, so a checkpoint keeps the unlogged ones.
            let mut losses = std::mem::take(&mut agent.core().losses);
            for _ in 0..n {
                // With two threads the agents use the second core at a coarser grain (SAC: its
                // twin critics side by side; TD3/DDPG: each half of the minibatch's rows, through
                // `fast::parallel::join`); splitting each product as well measured slower.
                fast::gemm::on_this_thread(|| agent.gradient_step(&mut losses))?;
                if ctx.should_stop() {
                    break;
                }
            }
            let core = agent.core();
            core.losses = losses;
            if let Some(sums) = core.bonus.as_mut().map(ReplayBonus::take_stats).filter(|s| s.batches > 0) {
                core.losses.add_sum("train/intrinsic_reward", sums.reward, sums.batches);
                if let Some((key, loss)) = sums.rnd_loss {
                    core.losses.add_sum(key, loss, sums.batches);
                }
            }
            core.update_seconds += started.elapsed().as_secs_f64();
            if step.is_multiple_of(1000) || ended {
                core.losses.flush(ctx, step)?;
                ctx.log(step, "train/n_updates", core.n_updates as f64)?;
            }
        }
        if ctx.on_step(agent, step)?.is_break() {
            break;
        }
    }
    let core = agent.core();
    core.losses.flush(ctx, core.step)
}
