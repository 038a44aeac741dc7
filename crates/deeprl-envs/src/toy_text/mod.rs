//! Gymnasium's toy-text environments, with their explicit transition tables:
//!
//! - [`FrozenLake`] (`FrozenLake-v1`, and `FrozenLake8x8-v1`),
//! - [`CliffWalking`] (`CliffWalking-v1`, and `CliffWalkingSlippery-v1`),
//! - [`Taxi`] (`Taxi-v4`).
//!
//! Each is a [`TabularEnv`] (an environment that samples its next state from a
//! [`TabularMdp`]) plus a picture. The tables equal Gymnasium 1.4.0's `env.unwrapped.P`
//! entry for entry, in Gymnasium's order, duplicates included; stepping draws one uniform
//! number and picks the first outcome whose cumulative probability exceeds it, as
//! Gymnasium's `categorical_sample` does.

mod cliff_walking;
mod frozen_lake;
mod taxi;

pub use cliff_walking::CliffWalking;
pub use frozen_lake::{FrozenLake, FrozenLakeConfig, MAP_4X4, MAP_8X8, generate_random_map};
pub use taxi::{Taxi, TaxiConfig};

use rand::{RngExt, SeedableRng};

use deeprl_core::env::check_action;
use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::Space;
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, StepOutcome};

use crate::options::{EnvOption, EnvOptions, finish};

/// Index of the first entry whose running sum of `probs` exceeds `u`, or 0 when none
/// does (NumPy's `argmax` of an all-false array), as Gymnasium's `categorical_sample`.
pub fn categorical_sample(probs: impl IntoIterator<Item = f64>, u: f64) -> usize {
    let mut cumulative = 0.0;
    for (i, p) in probs.into_iter().enumerate() {
        cumulative += p;
        if cumulative > u {
            return i;
        }
    }
    0
}

/// An environment that steps a [`TabularMdp`]: the observation is the state index
/// (`Discrete(n_states)`), and each step samples one outcome of `P[s][a]`.
///
/// The environment never truncates; the time limit in its [`EnvSpec`] is applied by the
/// registry's `TimeLimit` wrapper, as in Gymnasium.
#[derive(Clone, Debug)]
pub struct TabularEnv {
    spec: EnvSpec,
    mdp: TabularMdp,
    observation_space: Space,
    action_space: Space,
    state: usize,
    started: bool,
    last_action: Option<usize>,
    rng: DeepRng,
}

impl TabularEnv {
    /// An environment over `mdp`, after checking the table with [`TabularMdp::validate`].
    /// The generator starts from seed 0 until `reset(Some(seed))` reseeds it.
    pub fn new(spec: EnvSpec, mdp: TabularMdp) -> Result<Self> {
        mdp.validate().map_err(|reason| CoreError::InvalidArgument(format!("{}: invalid MDP: {reason}", spec.id)))?;
        if mdp.n_states == 0 || mdp.n_actions == 0 {
            return Err(CoreError::InvalidArgument(format!(
                "{}: the MDP needs at least one state and action",
                spec.id
            )));
        }
        Ok(Self {
            observation_space: Space::Discrete(mdp.n_states),
            action_space: Space::Discrete(mdp.n_actions),
            spec,
            mdp,
            state: 0,
            started: false,
            last_action: None,
            rng: DeepRng::seed_from_u64(0),
        })
    }

    /// The transition table.
    pub fn table(&self) -> &TabularMdp {
        &self.mdp
    }

    /// Replaces the spec (id, time limit, reward threshold), e.g. for a registered variant.
    pub fn set_spec(&mut self, spec: EnvSpec) {
        self.spec = spec;
    }

    /// The current state index.
    pub fn state_index(&self) -> usize {
        self.state
    }

    /// The last action taken in this episode, if any.
    pub fn last_action(&self) -> Option<usize> {
        self.last_action
    }

    /// The environment's random generator (for variants that draw extra randomness).
    pub fn rng_mut(&mut self) -> &mut DeepRng {
        &mut self.rng
    }

    /// Starts an episode: reseeds when asked, then samples the initial state.
    pub fn reset_index(&mut self, seed: Option<u64>) -> usize {
        if let Some(seed) = seed {
            self.rng = DeepRng::seed_from_u64(seed);
        }
        let u: f64 = self.rng.random();
        self.state = categorical_sample(self.mdp.initial.iter().copied(), u);
        self.last_action = None;
        self.started = true;
        self.state
    }

    /// Takes `action`, samples the outcome from `P[s][a]`, moves there and returns it.
    pub fn step_index(&mut self, action: &Action) -> Result<Transition> {
        check_action(&self.spec.id, &self.action_space, action)?;
        if !self.started {
            return Err(CoreError::NeedsReset { env: self.spec.id.clone(), reason: "step called before reset".into() });
        }
        let a = action.as_discrete().unwrap_or_default();
        let outcomes = &self.mdp.transitions[self.state][a];
        let u: f64 = self.rng.random();
        let t = outcomes[categorical_sample(outcomes.iter().map(|t| t.prob), u)];
        self.state = t.next_state;
        self.last_action = Some(a);
        Ok(t)
    }

    /// Puts the environment into state `s` (and counts as a reset: stepping is allowed).
    pub fn set_state_index(&mut self, s: usize) -> Result<()> {
        if s >= self.mdp.n_states {
            return Err(CoreError::InvalidState {
                env: self.spec.id.clone(),
                reason: format!("state {s} is out of range 0..{}", self.mdp.n_states),
            });
        }
        self.state = s;
        self.started = true;
        self.last_action = None;
        Ok(())
    }

    /// Moves to `s` mid-step (a variant overriding the sampled outcome); `s` must be a
    /// state index of the table.
    pub(crate) fn redirect(&mut self, s: usize) {
        debug_assert!(s < self.mdp.n_states);
        self.state = s;
    }

    /// Parses a `state()` vector (one integer value) into a state index.
    pub fn parse_state(&self, state: &[f64]) -> Result<usize> {
        deeprl_core::env::check_state(&self.spec.id, state, 1)?;
        let v = state[0];
        if v < 0.0 || v.fract() != 0.0 || v >= self.mdp.n_states as f64 {
            return Err(CoreError::InvalidState {
                env: self.spec.id.clone(),
                reason: format!("{v} is not a state index in 0..{}", self.mdp.n_states),
            });
        }
        Ok(v as usize)
    }

    /// Writes the current state index as the (one-value) observation.
    pub fn write_obs(&self, obs: &mut [f32]) -> Result<()> {
        match obs {
            [slot] => {
                *slot = self.state as f32;
                Ok(())
            }
            _ => Err(CoreError::Shape(format!(
                "{}: observation buffer has {} values, expected 1",
                self.spec.id,
                obs.len()
            ))),
        }
    }
}

impl Env for TabularEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.reset_index(seed);
        self.write_obs(obs)
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let t = self.step_index(action)?;
        self.write_obs(obs)?;
        Ok(StepOutcome { reward: t.reward, terminated: t.terminated, truncated: false })
    }
    fn state(&self) -> Option<Vec<f64>> {
        Some(vec![self.state as f64])
    }
    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        let s = self.parse_state(state)?;
        self.set_state_index(s)?;
        self.write_obs(obs)
    }
    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section(&self.spec.id);
        out.usize(self.state);
        out.bool(self.started);
        out.opt_u64(self.last_action.map(|v| v as u64));
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section(&self.spec.id)?;
        self.state = input.usize()?;
        self.started = input.bool()?;
        self.last_action = input.opt_u64()?.map(|v| v as usize);
        self.rng = input.rng()?;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
    fn mdp(&self) -> Option<&TabularMdp> {
        Some(&self.mdp)
    }
    fn tabular_state(&self) -> Option<usize> {
        Some(self.state)
    }
}

/// Implements the [`Env`] methods that a wrapper of [`TabularEnv`] (in field `$core`)
/// forwards unchanged; the wrapper adds `render` and `boxed_clone`.
macro_rules! forward_tabular_env {
    ($core:ident) => {
        fn spec(&self) -> &deeprl_core::EnvSpec {
            deeprl_core::Env::spec(&self.$core)
        }
        fn observation_space(&self) -> &deeprl_core::Space {
            deeprl_core::Env::observation_space(&self.$core)
        }
        fn action_space(&self) -> &deeprl_core::Space {
            deeprl_core::Env::action_space(&self.$core)
        }
        fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
            deeprl_core::Env::reset_into(&mut self.$core, seed, obs)
        }
        fn step_into(
            &mut self,
            action: &deeprl_core::Action,
            obs: &mut [f32],
        ) -> deeprl_core::Result<deeprl_core::StepOutcome> {
            deeprl_core::Env::step_into(&mut self.$core, action, obs)
        }
        fn state(&self) -> Option<Vec<f64>> {
            deeprl_core::Env::state(&self.$core)
        }
        fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> deeprl_core::Result<()> {
            deeprl_core::Env::set_state(&mut self.$core, state, obs)
        }
        fn mdp(&self) -> Option<&deeprl_core::tabular::TabularMdp> {
            deeprl_core::Env::mdp(&self.$core)
        }
        fn tabular_state(&self) -> Option<usize> {
            deeprl_core::Env::tabular_state(&self.$core)
        }
    };
}
pub(crate) use forward_tabular_env;

/// Fills cell `(row, col)` of a grid picture with `colour`, leaving a one-pixel border in
/// `border` so the cells stay visible.
pub(crate) fn paint_cell(frame: &mut RgbFrame, row: usize, col: usize, cell: (usize, usize), colour: Rgb, border: Rgb) {
    let (w, h) = (cell.0 as f64, cell.1 as f64);
    let (x0, y0) = (col as f64 * w, row as f64 * h);
    frame.fill_rect(x0, y0, x0 + w, y0 + h, border);
    frame.fill_rect(x0 + 1.0, y0 + 1.0, x0 + w - 1.0, y0 + h - 1.0, colour);
}

/// Draws the agent as a disc in the middle of cell `(row, col)`.
pub(crate) fn paint_agent(frame: &mut RgbFrame, row: usize, col: usize, cell: (usize, usize), colour: Rgb) {
    let (w, h) = (cell.0 as f64, cell.1 as f64);
    frame.fill_circle((col as f64 + 0.5) * w, (row as f64 + 0.5) * h, 0.3 * w.min(h), colour);
}

/// Options of `FrozenLake-v1` and `FrozenLake8x8-v1` in the registry.
pub(crate) const FROZEN_LAKE_OPTIONS: &[EnvOption] = &[
    EnvOption::new("map_name", "4x4", "predefined map: 4x4 or 8x8 (FrozenLake8x8-v1: 8x8)"),
    EnvOption::new("desc", "none", "custom map, rows separated by '/', e.g. SFFF/FHFH/FFFH/HFFG (overrides map_name)"),
    EnvOption::new("is_slippery", "true", "moves may slip to either perpendicular direction"),
    EnvOption::new("success_rate", "0.333...", "probability of moving as intended when slippery"),
];

/// Options of `CliffWalking-v1` and `CliffWalkingSlippery-v1` in the registry.
pub(crate) const CLIFF_WALKING_OPTIONS: &[EnvOption] = &[EnvOption::new(
    "is_slippery",
    "false",
    "move as intended or to either side with probability 1/3 each (CliffWalkingSlippery-v1: true)",
)];

/// Options of `Taxi-v4` in the registry.
pub(crate) const TAXI_OPTIONS: &[EnvOption] = &[
    EnvOption::new("is_rainy", "false", "moves may drift sideways"),
    EnvOption::new("fickle_passenger", "false", "the passenger may change destination after pickup"),
    EnvOption::new("rainy_probability", "0.8", "probability of moving as intended when rainy"),
    EnvOption::new("fickle_probability", "0.3", "probability that a fickle passenger changes their mind"),
];

fn frozen_lake_config(options: &EnvOptions, default_map: &str) -> Result<FrozenLakeConfig> {
    let mut config = match options.get("desc") {
        Some(desc) => FrozenLakeConfig::custom(desc.split('/').map(|r| r.trim().to_string()).collect()),
        None => FrozenLakeConfig::map_name(options.str_or("map_name", default_map))?,
    };
    config.is_slippery = options.bool_or("is_slippery", true)?;
    config.success_rate = options.f64_or("success_rate", 1.0 / 3.0)?;
    Ok(config)
}

/// Registry builder of `FrozenLake-v1`.
pub(crate) fn build_frozen_lake(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    Ok(finish(FrozenLake::new(&frozen_lake_config(options, "4x4")?)?, time_limit))
}

/// Registry builder of `FrozenLake8x8-v1` (time limit 200, threshold 0.85).
pub(crate) fn build_frozen_lake_8x8(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let spec = EnvSpec { id: "FrozenLake8x8-v1".into(), max_episode_steps: Some(200), reward_threshold: Some(0.85) };
    Ok(finish(FrozenLake::new(&frozen_lake_config(options, "8x8")?)?.with_spec(spec), time_limit))
}

/// Registry builder of `CliffWalking-v1`.
pub(crate) fn build_cliff_walking(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    Ok(finish(CliffWalking::new(options.bool_or("is_slippery", false)?)?, time_limit))
}

/// Registry builder of `CliffWalkingSlippery-v1`.
pub(crate) fn build_cliff_walking_slippery(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let env = CliffWalking::new(options.bool_or("is_slippery", true)?)?;
    Ok(finish(env.with_spec(EnvSpec::new("CliffWalkingSlippery-v1")), time_limit))
}

/// Registry builder of `Taxi-v4`.
pub(crate) fn build_taxi(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let defaults = TaxiConfig::default();
    let config = TaxiConfig {
        is_rainy: options.bool_or("is_rainy", defaults.is_rainy)?,
        fickle_passenger: options.bool_or("fickle_passenger", defaults.fickle_passenger)?,
        rainy_probability: options.f64_or("rainy_probability", defaults.rainy_probability)?,
        fickle_probability: options.f64_or("fickle_probability", defaults.fickle_probability)?,
    };
    Ok(finish(Taxi::new(config)?, time_limit))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn categorical_sample_follows_cumulative_sum() {
        let p = [0.25, 0.5, 0.25];
        assert_eq!(categorical_sample(p, 0.0), 0);
        assert_eq!(categorical_sample(p, 0.2499), 0);
        assert_eq!(categorical_sample(p, 0.25), 1, "strictly greater, as NumPy's csprob > u");
        assert_eq!(categorical_sample(p, 0.7499), 1);
        assert_eq!(categorical_sample(p, 0.75), 2);
        assert_eq!(categorical_sample([0.5, 0.4], 0.95), 0, "no entry exceeds u: argmax of all-false is 0");
    }
}
