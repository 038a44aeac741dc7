//! Environment wrappers with Gymnasium's semantics.
//!
//! Each wrapper is a struct generic over the wrapped `E: Env` and itself implements
//! [`Env`], forwarding every method it does not change (rendering, physical state,
//! tabular MDP, episode counters, ...). Wrappers are `Clone` when the inner environment
//! is, and [`Env::boxed_clone`] returns `Some` exactly when the inner one does.
//!
//! [`EnvExt`] adds builder methods: `env.time_limit(500).record_stats()`.

mod actions;
mod count_bonus;
mod domain_randomization;
mod goal;
mod normalize;
mod observation;
mod pixels;
mod record_stats;
mod record_visits;
mod skill;
mod time_limit;
mod transform;

pub use actions::{ClipAction, RescaleAction};
pub use count_bonus::{BonusFunction, CountBasedBonus, CountBonus, SimHash, StateKey, VisitCounts, pseudo_count};
pub use domain_randomization::{DomainRandomization, ParameterRange, SharedParameterLog};
pub use goal::{GoalConditioned, GoalPool, SharedGoalPool, goal_reward, lock_goal_pool};
pub use normalize::{NormalizeObservation, NormalizeReward, RunningMeanStd};
pub use observation::{FlattenObservation, FramePadding, FrameStack, OneHot};
pub use pixels::{MAX_PIXEL_SIZE, PixelObservation, grey_downsample};
pub use record_stats::{EpisodeStats, RecordEpisodeStatistics};
pub use record_visits::{RecordVisits, SharedVisits, VisitGrid};
pub use skill::SkillConditioned;
pub use time_limit::TimeLimit;
pub use transform::{ObservationFn, RewardFn, TransformObservation, TransformReward};

/// Implements `Env` methods by forwarding to `self.inner`, one arm per method name.
macro_rules! forward_env {
    ($($method:ident),* $(,)?) => { $(forward_env!(@ $method);)* };
    (@spec) => {
        fn spec(&self) -> &$crate::env::EnvSpec { self.inner.spec() }
    };
    (@observation_space) => {
        fn observation_space(&self) -> &$crate::space::Space { self.inner.observation_space() }
    };
    (@action_space) => {
        fn action_space(&self) -> &$crate::space::Space { self.inner.action_space() }
    };
    (@render) => {
        fn render(&self) -> Option<$crate::render::RgbFrame> { self.inner.render() }
    };
    (@state) => {
        fn state(&self) -> Option<Vec<f64>> { self.inner.state() }
    };
    (@set_state) => {
        fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> $crate::error::Result<()> {
            self.inner.set_state(state, obs)
        }
    };
    (@elapsed_steps) => {
        fn elapsed_steps(&self) -> Option<usize> { self.inner.elapsed_steps() }
    };
    (@last_episode) => {
        fn last_episode(&self) -> Option<(f64, usize)> { self.inner.last_episode() }
    };
    (@mdp) => {
        fn mdp(&self) -> Option<&$crate::tabular::TabularMdp> { self.inner.mdp() }
    };
    (@snapshot) => {
        fn save_snapshot(&self, out: &mut $crate::snapshot::SnapshotWriter) -> $crate::error::Result<()> {
            self.inner.save_snapshot(out)
        }
        fn load_snapshot(&mut self, input: &mut $crate::snapshot::SnapshotReader<'_>) -> $crate::error::Result<()> {
            self.inner.load_snapshot(input)
        }
    };
    (@parameters) => {
        fn parameters(&self) -> Vec<(&'static str, f64)> { self.inner.parameters() }
        fn set_parameter(&mut self, name: &str, value: f64) -> $crate::error::Result<()> {
            self.inner.set_parameter(name, value)
        }
    };
    (@tabular_state) => {
        fn tabular_state(&self) -> Option<usize> { self.inner.tabular_state() }
    };
}
pub(crate) use forward_env;

use crate::env::Env;
use crate::error::Result;

/// Builder methods that wrap any environment: `env.time_limit(200).record_stats()`.
pub trait EnvExt: Env + Sized {
    /// Wraps in [`TimeLimit`].
    fn time_limit(self, max_episode_steps: usize) -> TimeLimit<Self> {
        TimeLimit::new(self, max_episode_steps)
    }

    /// Wraps in [`RecordEpisodeStatistics`].
    fn record_stats(self) -> RecordEpisodeStatistics<Self> {
        RecordEpisodeStatistics::new(self)
    }

    /// Wraps in [`ClipAction`]; errors unless the action space is a Box.
    fn clip_action(self) -> Result<ClipAction<Self>> {
        ClipAction::new(self)
    }

    /// Wraps in [`RescaleAction`] mapping `[min_action, max_action]` onto the bounds.
    fn rescale_action(self, min_action: f32, max_action: f32) -> Result<RescaleAction<Self>> {
        RescaleAction::new(self, min_action, max_action)
    }

    /// Wraps in [`NormalizeObservation`]; errors unless the observation space is a Box.
    fn normalize_obs(self) -> Result<NormalizeObservation<Self>> {
        NormalizeObservation::new(self)
    }

    /// Wraps in [`NormalizeReward`] with discount `gamma`.
    fn normalize_reward(self, gamma: f64) -> Result<NormalizeReward<Self>> {
        NormalizeReward::new(self, gamma)
    }

    /// Wraps in [`FrameStack`] with `stack` frames.
    fn frame_stack(self, stack: usize) -> Result<FrameStack<Self>> {
        FrameStack::new(self, stack)
    }

    /// Wraps in [`FlattenObservation`].
    fn flatten_obs(self) -> FlattenObservation<Self> {
        FlattenObservation::new(self)
    }

    /// Wraps in [`OneHot`]; errors unless the observation space is (Multi)Discrete.
    fn one_hot(self) -> Result<OneHot<Self>> {
        OneHot::new(self)
    }

    /// Wraps in [`TransformObservation`].
    fn transform_obs(self, transform: impl Fn(&mut [f32]) + Send + Sync + 'static) -> TransformObservation<Self> {
        TransformObservation::new(self, transform)
    }

    /// Wraps in [`TransformReward`].
    fn transform_reward(self, transform: impl Fn(f64) -> f64 + Send + Sync + 'static) -> TransformReward<Self> {
        TransformReward::new(self, transform)
    }

    /// Boxes the environment as a trait object.
    fn boxed(self) -> Box<dyn Env>
    where
        Self: 'static,
    {
        Box::new(self)
    }
}

impl<E: Env> EnvExt for E {}
