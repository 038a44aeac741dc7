//! What the off-policy learners share around their replay buffer: the environment-interaction
//! loop ([`Collector`]), the training schedule (`train_freq` in steps or episodes, gradient
//! steps per round), the demonstration buffer mixed into mini-batches, and loss means per round.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;

use deeprl_core::buffers::{Batch, ReplayBuffer, Transition};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};
use serde::{Deserialize, Serialize};

use crate::common::checkpoint::{load_single_env, save_single_env};
use crate::harness::callbacks::TrainContext;
use crate::harness::error::{HarnessError, Result};
use crate::nets::critic::ActionScaler;

/// What [`TrainSchedule::every`] counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainFreqUnit {
    /// Environment steps.
    #[default]
    Step,
    /// Finished episodes.
    Episode,
}

/// When to train and how many gradient steps (SB3's `train_freq` and `gradient_steps`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainSchedule {
    /// Train every this many steps or episodes.
    pub every: u64,
    /// What `every` counts.
    pub unit: TrainFreqUnit,
    /// Gradient steps per training round; −1 means one per environment step since the last
    /// round.
    pub gradient_steps: i64,
}

/// Progress towards the next training round.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScheduleState {
    /// Environment steps since the last round.
    pub steps: u64,
    /// Episodes finished since the last round.
    pub episodes: u64,
}

impl TrainSchedule {
    /// Checks the fields, naming the config keys.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.every == 0 {
            return Err("train_freq must be at least 1".into());
        }
        if self.gradient_steps == 0 || self.gradient_steps < -1 {
            return Err(format!("gradient_steps must be -1 or at least 1, got {}", self.gradient_steps));
        }
        Ok(())
    }

    /// Records one environment step (and whether it ended an episode); returns the number of
    /// gradient steps to take now (0 if this is not a training round).
    pub fn on_env_step(&self, state: &mut ScheduleState, episode_ended: bool) -> u64 {
        state.steps += 1;
        state.episodes += u64::from(episode_ended);
        let due = match self.unit {
            TrainFreqUnit::Step => state.steps >= self.every,
            TrainFreqUnit::Episode => state.episodes >= self.every,
        };
        if !due {
            return 0;
        }
        let n = if self.gradient_steps < 0 { state.steps } else { self.gradient_steps as u64 };
        *state = ScheduleState::default();
        n
    }
}

/// The training environment with its current observation and episode accounting; stores
/// each transition in the replay buffer with the action in unit-box coordinates.
pub struct Collector {
    env: Box<dyn Env>,
    scaler: ActionScaler,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Action,
    /// The last action in unit-box coordinates, clipped (what the buffer stores).
    unit_action: Vec<f32>,
    episode_return: f64,
    episode_length: usize,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
}

impl Collector {
    /// Wraps `env`; the first reset uses `reset_seed`, later ones continue the env's stream.
    pub fn new(env: Box<dyn Env>, algo: &str, reset_seed: u64) -> Result<Self> {
        let scaler = ActionScaler::from_space(env.action_space(), algo, &env.spec().id)?;
        let obs_dim = env.observation_space().flat_dim();
        Ok(Self {
            action: Action::Continuous(vec![0.0; scaler.dim()]),
            unit_action: vec![0.0; scaler.dim()],
            scaler,
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            env,
            episode_return: 0.0,
            episode_length: 0,
            needs_reset: true,
            next_reset_seed: Some(reset_seed),
        })
    }

    /// The environment.
    pub fn env(&self) -> &dyn Env {
        self.env.as_ref()
    }

    /// The action scaling.
    pub fn scaler(&self) -> &ActionScaler {
        &self.scaler
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }

    /// The current observation (resetting the env first if an episode just ended).
    pub fn observation(&mut self) -> Result<&[f32]> {
        if self.needs_reset {
            let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Env);
            self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
            self.needs_reset = false;
            self.episode_return = 0.0;
            self.episode_length = 0;
        }
        Ok(&self.obs)
    }

    /// The state the last [`step`](Self::step) arrived at (its episode's final observation if
    /// it ended the episode).
    pub fn arrived(&self) -> &[f32] {
        &self.obs
    }

    /// Takes `unit_action` (in (−1, 1)^A, clipped), stores the transition (with the real final
    /// observation, and `terminated`/`truncated` kept apart), records a finished episode in
    /// `ctx` at `step` (the step count after this one), and returns whether the episode ended.
    pub fn step(
        &mut self,
        unit_action: &[f32],
        buffer: &mut ReplayBuffer,
        ctx: &mut TrainContext,
        step: u64,
    ) -> Result<bool> {
        self.observation()?;
        if let Action::Continuous(values) = &mut self.action {
            self.scaler.to_env(unit_action, values);
        }
        let outcome = {
            let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Env);
            self.env.step_into(&self.action, &mut self.next_obs)?
        };
        for (c, &u) in self.unit_action.iter_mut().zip(unit_action) {
            *c = u.clamp(-1.0, 1.0);
        }
        buffer.add(&Transition {
            obs: &self.obs,
            action: &self.unit_action,
            reward: outcome.reward as f32,
            next_obs: &self.next_obs,
            terminated: outcome.terminated,
            truncated: outcome.truncated,
        })?;
        self.episode_return += outcome.reward;
        self.episode_length += 1;
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        if outcome.done() {
            ctx.record_episode(step, self.episode_return, self.episode_length)?;
            self.needs_reset = true;
        }
        Ok(outcome.done())
    }

    /// Writes the environment, the observation it holds and the episode so far.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        let episode = (self.episode_return, self.episode_length);
        save_single_env(out, self.env.as_ref(), &self.obs, episode, self.needs_reset, self.next_reset_seed)
    }

    /// Restores what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode_return, &mut self.episode_length);
        load_single_env(
            input,
            self.env.as_mut(),
            &mut self.obs,
            episode,
            &mut self.needs_reset,
            &mut self.next_reset_seed,
        )
    }

    /// Forces a reset with `seed` before the next step (used on resume).
    pub fn reset_with(&mut self, seed: u64) {
        self.needs_reset = true;
        self.next_reset_seed = Some(seed);
    }
}

/// A demonstration file's transitions, kept permanently apart from the agent's replay buffer
/// and mixed into every minibatch.
pub struct DemoBuffer {
    buffer: ReplayBuffer,
    batch: Batch,
}

impl DemoBuffer {
    /// Reads the demonstrations at `path` (the format of [`crate::common::demonstrations`]),
    /// checks them against `env` (id, observation and action spaces) and stores each step as
    /// a transition with its action in `scaler`'s unit box. The successor of a step is the
    /// next step's observation; a terminated step needs none (it does not bootstrap), and a
    /// truncated step, whose final observation the file does not keep, is left out.
    pub fn load(path: &Path, env: &dyn Env, scaler: &ActionScaler) -> Result<Self> {
        let demos = crate::common::demonstrations::Demonstrations::load_for_env(path, env)?;
        Self::from_demonstrations(&demos, scaler)
            .map_err(|e| HarnessError::InvalidArgument(format!("demonstrations {}: {e}", path.display())))
    }

    /// The transitions of `demos` (see [`load`](Self::load)), not checked against an env.
    pub fn from_demonstrations(
        demos: &crate::common::demonstrations::Demonstrations,
        scaler: &ActionScaler,
    ) -> Result<Self> {
        Ok(Self { buffer: Self::transitions(demos, scaler)?, batch: Batch::new() })
    }

    /// The transitions of `demos` (see [`load`](Self::load)) in a buffer of their own.
    pub fn transitions(
        demos: &crate::common::demonstrations::Demonstrations,
        scaler: &ActionScaler,
    ) -> Result<ReplayBuffer> {
        let (n, od, ad) = (demos.len(), demos.obs_dim(), demos.act_dim());
        if ad != scaler.dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "demonstrations have {ad} action values per step, the environment {}",
                scaler.dim()
            )));
        }
        let usable = |i: usize| demos.terminated()[i] == 1 || (demos.truncated()[i] == 0 && i + 1 < n);
        let count = (0..n).filter(|&i| usable(i)).count();
        if count == 0 {
            return Err(HarnessError::InvalidArgument(
                "demonstrations hold no usable transition (every step is the truncated end of an episode)".into(),
            ));
        }
        let mut buffer = ReplayBuffer::new(count, od, ad)?;
        let mut unit = vec![0.0f32; ad];
        for i in (0..n).filter(|&i| usable(i)) {
            let obs = &demos.obs()[i * od..(i + 1) * od];
            let terminated = demos.terminated()[i] == 1;
            // A terminated step's successor is never read (no bootstrap): its own row stands in.
            let next = if terminated { obs } else { &demos.obs()[(i + 1) * od..(i + 2) * od] };
            scaler.to_unit(&demos.actions()[i * ad..(i + 1) * ad], &mut unit);
            for u in &mut unit {
                *u = u.clamp(-1.0, 1.0);
            }
            buffer.add(&Transition {
                obs,
                action: &unit,
                reward: demos.rewards()[i],
                next_obs: next,
                terminated,
                truncated: false,
            })?;
        }
        Ok(buffer)
    }

    /// The stored transitions.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.buffer.len()
    }

    /// Whether no transition is stored (never true for a loaded buffer).
    pub fn is_empty(&self) -> bool {
        self.buffer.is_empty()
    }

    /// Samples `rows` demonstration transitions uniformly and appends them to `batch` (which
    /// must have the same widths), so the last `rows` rows of `batch` are demonstrations.
    pub fn append_sample(&mut self, rows: usize, rng: &mut DeepRng, batch: &mut Batch) -> Result<()> {
        if rows == 0 {
            return Ok(());
        }
        self.buffer.sample_into(rows, rng, &mut self.batch)?;
        batch.extend_from(&self.batch);
        Ok(())
    }
}

/// Rows of a minibatch of `batch_size` drawn from the demonstrations: round(ratio · B),
/// at most B − 1 so the agent's own data always takes part.
pub fn demo_rows(batch_size: usize, ratio: f64) -> usize {
    ((batch_size as f64 * ratio).round() as usize).min(batch_size.saturating_sub(1))
}

/// Means of the losses logged over one training round, by key.
#[derive(Default)]
pub struct LossMeans {
    sums: BTreeMap<Cow<'static, str>, (f64, u64)>,
}

impl LossMeans {
    /// Adds one value of `key`.
    pub fn add(&mut self, key: &'static str, value: f64) {
        self.add_sum(key, value, 1);
    }

    /// Adds `n` values of `key` that sum to `sum`.
    pub fn add_sum(&mut self, key: &'static str, sum: f64, n: u64) {
        let e = match self.sums.get_mut(key) {
            Some(e) => e,
            None => self.sums.entry(Cow::Borrowed(key)).or_insert((0.0, 0)),
        };
        e.0 += sum;
        e.1 += n;
    }

    /// Writes the sums not yet logged (a resumed run logs the same means).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.section("LossMeans");
        out.usize(self.sums.len());
        for (key, (sum, n)) in &self.sums {
            out.str(key);
            out.f64(*sum);
            out.u64(*n);
        }
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("LossMeans")?;
        self.sums.clear();
        for _ in 0..input.usize()? {
            let key = input.string()?;
            let (sum, n) = (input.f64()?, input.u64()?);
            self.sums.insert(Cow::Owned(key), (sum, n));
        }
        Ok(())
    }

    /// Logs each mean at `step` and clears.
    pub fn flush(&mut self, ctx: &mut TrainContext, step: u64) -> Result<()> {
        for (key, (sum, n)) in std::mem::take(&mut self.sums) {
            if n > 0 {
                ctx.log(step, &key, sum / n as f64)?;
            }
        }
        Ok(())
    }
}
