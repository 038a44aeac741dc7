//! The environment registry: `make("CartPole-v1")` as `gymnasium.make`.
//!
//! [`make`] builds a registered environment wrapped in a
//! [`deeprl_core::wrappers::TimeLimit`] of its spec's `max_episode_steps`, as
//! `gymnasium.make` does; [`make_unwrapped`] leaves the time limit off. Environments that
//! take keyword arguments (Gymnasium's `gym.make(id, **kwargs)`) get them as string
//! key/value pairs through [`make_with`] / [`EnvOptions`]; unknown keys are errors listing
//! the valid ones. An unknown id is an error suggesting the closest registered ids.
//!
//! Registering an environment is one [`EnvEntry`] row in the table at the bottom of this
//! file: id, one-line description, accepted options and a builder that turns
//! [`EnvOptions`] into the environment (ending in [`finish`] to apply the time limit).

use deeprl_core::wrappers::TransformObservation;
use deeprl_core::{CoreError, Env, Result, Space};
use serde::Serialize;

use crate::classic::{Acrobot, CartPole, MountainCar, MountainCarContinuous, Pendulum};
pub use crate::options::{EnvOption, EnvOptions, finish};

/// Facts about a registered environment, as listed by `deeprl envs`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnvInfo {
    /// Registered id, e.g. `CartPole-v1`.
    pub id: String,
    /// One-line description.
    pub description: String,
    /// Observation space (with default options).
    pub observation_space: Space,
    /// Action space (with default options).
    pub action_space: Space,
    /// Time limit [`make`] applies, if any.
    pub max_episode_steps: Option<usize>,
    /// Return at which the task counts as solved, if defined.
    pub reward_threshold: Option<f64>,
    /// Options [`make_with`] accepts.
    pub options: Vec<EnvOption>,
    /// Physical parameters domain randomisation may vary, with their defaults.
    pub parameters: Vec<(String, f64)>,
}

/// Builds an environment from its options; `time_limit` says whether to wrap it in a
/// `TimeLimit` (pass it on to [`finish`]).
pub type EnvBuilder = fn(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>>;

/// One row of the registry.
#[derive(Clone, Copy, Debug)]
pub struct EnvEntry {
    /// Registered id, e.g. `CartPole-v1`.
    pub id: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// Options the builder reads; any other key is rejected before it runs.
    pub options: &'static [EnvOption],
    /// The builder.
    pub build: EnvBuilder,
}

/// The registered entries, in listing order.
pub fn entries() -> &'static [EnvEntry] {
    REGISTRY
}

/// The entry registered under `id`, or an error suggesting the closest ids.
pub fn entry(id: &str) -> Result<&'static EnvEntry> {
    REGISTRY.iter().find(|e| e.id == id).ok_or_else(|| unknown_id(id))
}

/// Makes the environment registered under `id` with default options, wrapped in its time
/// limit (as `gymnasium.make(id)`).
pub fn make(id: &str) -> Result<Box<dyn Env>> {
    make_with_options(id, &EnvOptions::new())
}

/// [`make`] with options as key/value pairs, e.g.
/// `make_with("FrozenLake-v1", &[("map_name", "8x8"), ("is_slippery", "false")])`.
pub fn make_with(id: &str, options: &[(&str, &str)]) -> Result<Box<dyn Env>> {
    make_with_options(id, &EnvOptions::from_pairs(options)?)
}

/// [`make`] with parsed [`EnvOptions`].
pub fn make_with_options(id: &str, options: &EnvOptions) -> Result<Box<dyn Env>> {
    build(id, options, true)
}

/// Makes the environment registered under `id` without the time limit.
pub fn make_unwrapped(id: &str) -> Result<Box<dyn Env>> {
    build(id, &EnvOptions::new(), false)
}

/// [`make_unwrapped`] with options.
pub fn make_unwrapped_with_options(id: &str, options: &EnvOptions) -> Result<Box<dyn Env>> {
    build(id, options, false)
}

/// Options every environment takes on top of its own: `pixels=N` replaces the observations by
/// grey `N × N` renders in `[0, 1]` (learning from images, notes §10.4; the env must render)
/// and `frame_stack=K` stacks the last `K` observations (`[K, N, N]` for pixels).
pub const WRAPPER_OPTIONS: &[&str] = &["pixels", "frame_stack"];

fn build(id: &str, options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let entry = entry(id)?;
    let own = |k: &str| entry.options.iter().any(|o| o.key == k);
    if let Some(key) = options.keys().find(|k| !own(k) && !WRAPPER_OPTIONS.contains(k)) {
        let valid = if entry.options.is_empty() {
            format!("{id} takes no options of its own")
        } else {
            let list: Vec<String> = entry.options.iter().map(ToString::to_string).collect();
            format!("valid options: {}", list.join(", "))
        };
        return Err(CoreError::InvalidArgument(format!(
            "{id}: unknown option `{key}`; {valid} (every env also takes {})",
            WRAPPER_OPTIONS.join(", ")
        )));
    }
    let pairs: Vec<(&str, &str)> =
        options.keys().filter(|k| own(k)).filter_map(|k| options.get(k).map(|v| (k, v))).collect();
    let env = (entry.build)(&EnvOptions::from_pairs(&pairs)?, time_limit)?;
    wrap(env, options)
}

/// The wrappers [`WRAPPER_OPTIONS`] ask for, pixels first.
fn wrap(mut env: Box<dyn Env>, options: &EnvOptions) -> Result<Box<dyn Env>> {
    if options.get("pixels").is_some() {
        let size = options.usize_or("pixels", 0)?;
        env = Box::new(deeprl_core::wrappers::PixelObservation::new(env, size)?);
    }
    if options.get("frame_stack").is_some() {
        let k = options.usize_or("frame_stack", 1)?;
        env = Box::new(deeprl_core::wrappers::FrameStack::new(env, k)?);
    }
    Ok(env)
}

/// Every registered environment, with its spaces, limits and options.
pub fn list_envs() -> Vec<EnvInfo> {
    REGISTRY
        .iter()
        .filter_map(|e| {
            // Default options always build; a registry row that did not would be caught
            // by the registry tests.
            let env = (e.build)(&EnvOptions::new(), false).ok()?;
            Some(EnvInfo {
                id: e.id.to_string(),
                description: e.description.to_string(),
                observation_space: env.observation_space().clone(),
                action_space: env.action_space().clone(),
                max_episode_steps: env.spec().max_episode_steps,
                reward_threshold: env.spec().reward_threshold,
                options: e.options.to_vec(),
                parameters: env.parameters().into_iter().map(|(n, v)| (n.to_string(), v)).collect(),
            })
        })
        .collect()
}

/// Registered ids closest to `id` by edit distance (case-insensitive), best first.
pub fn suggestions(id: &str) -> Vec<&'static str> {
    let wanted = id.to_lowercase();
    let limit = (wanted.chars().count() / 3).max(2);
    let mut scored: Vec<(usize, usize, &'static str)> = REGISTRY
        .iter()
        .enumerate()
        .map(|(i, e)| (edit_distance(&wanted, &e.id.to_lowercase()), i, e.id))
        .filter(|(d, _, _)| *d <= limit)
        .collect();
    scored.sort_unstable();
    scored.into_iter().take(3).map(|(_, _, id)| id).collect()
}

fn unknown_id(id: &str) -> CoreError {
    let close = suggestions(id);
    let hint = if close.is_empty() {
        let all: Vec<&str> = REGISTRY.iter().map(|e| e.id).collect();
        format!("registered ids: {}", all.join(", "))
    } else {
        format!("did you mean {}?", close.join(", "))
    };
    CoreError::InvalidArgument(format!("unknown environment id `{id}`; {hint}"))
}

/// Levenshtein distance between two strings, by characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let substitution = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = substitution.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

const CARTPOLE_OPTIONS: &[EnvOption] =
    &[EnvOption::new("sutton_barto_reward", "false", "reward 0 per step and -1 on termination instead of +1 per step")];
const GOAL_VELOCITY: &[EnvOption] =
    &[EnvOption::new("goal_velocity", "0", "velocity the car needs at the flag to finish")];
const PENDULUM_OPTIONS: &[EnvOption] = &[EnvOption::new("g", "10.0", "gravitational acceleration")];

/// The registry table: one row per id.
static REGISTRY: &[EnvEntry] = &[
    EnvEntry {
        id: "CartPole-v1",
        description: "balance a pole on a cart pushed left or right; +1 per step, 500 steps",
        options: CARTPOLE_OPTIONS,
        build: |o, t| Ok(finish(CartPole::new().with_sutton_barto_reward(o.bool_or("sutton_barto_reward", false)?), t)),
    },
    EnvEntry {
        id: "CartPole-v0",
        description: "CartPole with a 200-step limit",
        options: CARTPOLE_OPTIONS,
        build: |o, t| Ok(finish(CartPole::v0().with_sutton_barto_reward(o.bool_or("sutton_barto_reward", false)?), t)),
    },
    EnvEntry {
        id: "CartPoleNoVel-v1",
        description: "CartPole-v1 with both velocities hidden (always 0): a memory task (R2D2, recurrent policies)",
        options: &[],
        build: |_, t| {
            // The velocities must be inferred from successive positions: a feed-forward policy
            // sees an aliased state.
            let env =
                TransformObservation::with_space(CartPole::no_velocity(), CartPole::masked_velocity_space(), |o| {
                    o[1] = 0.0;
                    o[3] = 0.0;
                })?;
            Ok(finish(env, t))
        },
    },
    EnvEntry {
        id: "Acrobot-v1",
        description: "swing the tip of a two-link pendulum above a line by torquing the elbow",
        options: &[],
        build: |_, t| Ok(finish(Acrobot::new(), t)),
    },
    EnvEntry {
        id: "MountainCar-v0",
        description: "rock an under-powered car up a hill with 3 discrete pushes; -1 per step",
        options: GOAL_VELOCITY,
        build: |o, t| Ok(finish(MountainCar::new().with_goal_velocity(o.f64_or("goal_velocity", 0.0)?), t)),
    },
    EnvEntry {
        id: "MountainCarSparse-v0",
        description: "MountainCar-v0 rewarded only at the flag (1, else 0): a hard-exploration task",
        options: GOAL_VELOCITY,
        build: |o, t| Ok(finish(MountainCar::sparse().with_goal_velocity(o.f64_or("goal_velocity", 0.0)?), t)),
    },
    EnvEntry {
        id: "MountainCarContinuous-v0",
        description: "the mountain car with a continuous force, an energy penalty and +100 at the flag",
        options: GOAL_VELOCITY,
        build: |o, t| Ok(finish(MountainCarContinuous::new().with_goal_velocity(o.f64_or("goal_velocity", 0.0)?), t)),
    },
    EnvEntry {
        id: "Pendulum-v1",
        description: "swing up and hold an inverted pendulum with a bounded torque",
        options: PENDULUM_OPTIONS,
        build: |o, t| Ok(finish(Pendulum::new().with_gravity(o.f64_or("g", 10.0)?), t)),
    },
    EnvEntry {
        id: "FrozenLake-v1",
        description: "cross a frozen lake to the goal without falling into a hole; slippery ice",
        options: crate::toy_text::FROZEN_LAKE_OPTIONS,
        build: crate::toy_text::build_frozen_lake,
    },
    EnvEntry {
        id: "FrozenLake8x8-v1",
        description: "FrozenLake on the 8x8 map with a 200-step limit",
        options: crate::toy_text::FROZEN_LAKE_OPTIONS,
        build: crate::toy_text::build_frozen_lake_8x8,
    },
    EnvEntry {
        id: "CliffWalking-v1",
        description: "walk along a cliff to the goal; -1 per step, -100 and back to start for falling",
        options: crate::toy_text::CLIFF_WALKING_OPTIONS,
        build: crate::toy_text::build_cliff_walking,
    },
    EnvEntry {
        id: "CliffWalkingSlippery-v1",
        description: "CliffWalking where moves may slip sideways",
        options: crate::toy_text::CLIFF_WALKING_OPTIONS,
        build: crate::toy_text::build_cliff_walking_slippery,
    },
    EnvEntry {
        id: "Taxi-v4",
        description: "pick up a passenger and drop them at their destination on a 5x5 grid with walls",
        options: crate::toy_text::TAXI_OPTIONS,
        build: crate::toy_text::build_taxi,
    },
    EnvEntry {
        id: "GridWorld-v0",
        description: "a 5x5 grid with walls, a +1 goal and a -1 pit; slippery moves",
        options: crate::gridworld::GRIDWORLD_OPTIONS,
        build: crate::gridworld::build_gridworld,
    },
    EnvEntry {
        id: "DeepSea-v0",
        description: "bsuite's deep-exploration chain: N x N grid, +1 only for moving right N times in a row",
        options: crate::deep_sea::DEEP_SEA_OPTIONS,
        build: crate::deep_sea::build_deep_sea,
    },
    EnvEntry {
        id: "Navigation2D-v0",
        description: "MAML's 2-D navigation: walk from the origin to a goal in the unit square, reward -distance",
        options: crate::navigation::NAVIGATION_OPTIONS,
        build: crate::navigation::build_navigation,
    },
    EnvEntry {
        id: "PointMaze-v0",
        description: "a point mass in a 2-D maze, continuous moves, +1 only on reaching the goal",
        options: crate::point_maze::POINT_MAZE_OPTIONS,
        build: crate::point_maze::build_point_maze,
    },
    EnvEntry {
        id: "BernoulliBandit-v0",
        description: "a k-armed bandit paying 0 or 1 with a random probability per arm",
        options: crate::bandit::BANDIT_OPTIONS,
        build: crate::bandit::build_bernoulli_bandit,
    },
    EnvEntry {
        id: "GaussianBandit-v0",
        description: "the k-armed testbed: arm means drawn from N(0, 1), unit-variance rewards",
        options: crate::bandit::BANDIT_OPTIONS,
        build: crate::bandit::build_gaussian_bandit,
    },
    EnvEntry {
        id: "LinearGaussian-v0",
        description: "a noisy double integrator with quadratic cost, solvable exactly by LQR",
        options: crate::linear_gaussian::LINEAR_GAUSSIAN_OPTIONS,
        build: crate::linear_gaussian::build_linear_gaussian,
    },
    #[cfg(feature = "mujoco")]
    crate::mujoco::INVERTED_PENDULUM_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::INVERTED_DOUBLE_PENDULUM_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::REACHER_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::SWIMMER_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::HALF_CHEETAH_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::HOPPER_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::WALKER2D_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::ANT_ENTRY,
    #[cfg(feature = "mujoco")]
    crate::mujoco::HUMANOID_ENTRY,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edit_distance_hand_values() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("cartpole-v2", "cartpole-v1"), 1);
        assert_eq!(edit_distance("same", "same"), 0);
    }

    #[test]
    fn options_parse_and_reject_bad_values() {
        let o = EnvOptions::parse("map_name=8x8, is_slippery=False").unwrap();
        assert_eq!(o.str_or("map_name", "4x4"), "8x8");
        assert!(!o.bool_or("is_slippery", true).unwrap());
        assert!(o.bool_or("absent", true).unwrap());
        assert_eq!(o.to_string(), "map_name=8x8,is_slippery=False");
        assert!(EnvOptions::parse("a=1,a=2").unwrap_err().to_string().contains("twice"));
        assert!(EnvOptions::parse("novalue").unwrap_err().to_string().contains("key=value"));
        let bad = EnvOptions::from_pairs(&[("g", "heavy")]).unwrap();
        assert!(bad.f64_or("g", 10.0).unwrap_err().to_string().contains("g=heavy"));
        assert!(EnvOptions::parse("").unwrap().is_empty());
    }
}
