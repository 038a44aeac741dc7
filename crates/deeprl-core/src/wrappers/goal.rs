//! Goal-conditioned observations (notes §19.2, "learning without a reward function by reaching
//! goals"): at every reset the wrapper takes the next goal `x_g` from a [`GoalPool`] shared with
//! the learner, which refills it from its goal proposer (Skew-Fit's VAE); the observation is
//! `[x, x_g]` and the reward is the negative distance to the goal, `r = −‖x' − x_g‖`, in place
//! of the environment's. Goals live in the observation's own coordinates (a state-based task).
//! The pool, the current goal and the inner observation are part of the snapshot.

use std::sync::{Arc, Mutex, MutexGuard};

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// The goals the next episodes pursue, in order (cycling when the pool runs out), written by
/// the learner and read by [`GoalConditioned`] at each reset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoalPool {
    dim: usize,
    /// `len × dim` goals.
    goals: Vec<f32>,
    next: usize,
}

impl GoalPool {
    /// An empty pool of `dim`-value goals (an episode started from an empty pool pursues its
    /// own first observation).
    pub fn new(dim: usize) -> Self {
        Self { dim, goals: Vec::new(), next: 0 }
    }

    /// Values per goal.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Goals held.
    pub fn len(&self) -> usize {
        self.goals.len() / self.dim.max(1)
    }

    /// Whether the pool holds no goal.
    pub fn is_empty(&self) -> bool {
        self.goals.is_empty()
    }

    /// The held goals, `len × dim` values.
    pub fn goals(&self) -> &[f32] {
        &self.goals
    }

    /// Replaces the goals (`k × dim` finite values) and starts again from the first.
    pub fn replace(&mut self, goals: &[f32]) -> Result<()> {
        if self.dim == 0 || !goals.len().is_multiple_of(self.dim) {
            return Err(CoreError::Shape(format!("{} goal values are not whole goals of {}", goals.len(), self.dim)));
        }
        if goals.iter().any(|v| !v.is_finite()) {
            return Err(CoreError::InvalidArgument("a proposed goal holds a non-finite value".into()));
        }
        self.goals.clear();
        self.goals.extend_from_slice(goals);
        self.next = 0;
        Ok(())
    }

    /// Copies the next goal into `out`; false (and `out` untouched) when the pool is empty.
    fn take_into(&mut self, out: &mut [f32]) -> bool {
        let n = self.len();
        if n == 0 {
            return false;
        }
        let i = self.next % n;
        out.copy_from_slice(&self.goals[i * self.dim..(i + 1) * self.dim]);
        self.next = (i + 1) % n;
        true
    }
}

/// A [`GoalPool`] shared between a learner and the environment it acts in.
pub type SharedGoalPool = Arc<Mutex<GoalPool>>;

/// Locks a shared pool (a panic elsewhere cannot leave it half-written: every write is one
/// [`GoalPool::replace`], so a poisoned lock is taken as it is).
pub fn lock_goal_pool(pool: &SharedGoalPool) -> MutexGuard<'_, GoalPool> {
    pool.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Appends a goal from a shared pool to the observations of `inner` and rewards closeness to it.
#[derive(Debug)]
pub struct GoalConditioned<E> {
    inner: E,
    pool: SharedGoalPool,
    goal: Vec<f32>,
    inner_obs: Vec<f32>,
    observation_space: Space,
}

impl<E: Env> GoalConditioned<E> {
    /// Wraps `inner` (a flat `Box` observation space) with goals taken from `pool` (of the
    /// observation's width).
    pub fn new(inner: E, pool: SharedGoalPool) -> Result<Self> {
        let id = inner.spec().id.clone();
        let Space::Box(b) = inner.observation_space() else {
            return Err(CoreError::InvalidArgument(format!("{id}: goals need Box observations")));
        };
        let d = b.dim();
        if lock_goal_pool(&pool).dim() != d {
            return Err(CoreError::Shape(format!(
                "{id}: goals of {} values for observations of {d}",
                lock_goal_pool(&pool).dim()
            )));
        }
        let mut low = b.low.clone();
        let mut high = b.high.clone();
        low.extend_from_within(..);
        high.extend_from_within(..);
        let observation_space = Space::Box(BoxSpace { low, high, shape: vec![2 * d] });
        Ok(Self { inner, pool, goal: vec![0.0; d], inner_obs: vec![0.0; d], observation_space })
    }

    /// The goal of the current episode.
    pub fn goal(&self) -> &[f32] {
        &self.goal
    }

    fn write(&self, obs: &mut [f32]) -> Result<()> {
        let d = self.inner_obs.len();
        if obs.len() != 2 * d {
            return Err(CoreError::Shape(format!(
                "{}: observation buffer has {} values, a state and a goal need {}",
                self.inner.spec().id,
                obs.len(),
                2 * d
            )));
        }
        obs[..d].copy_from_slice(&self.inner_obs);
        obs[d..].copy_from_slice(&self.goal);
        Ok(())
    }
}

/// `−‖x − g‖`, the goal-reaching reward (§19.2).
pub fn goal_reward(x: &[f32], goal: &[f32]) -> f32 {
    -x.iter().zip(goal).map(|(a, b)| (a - b) * (a - b)).sum::<f32>().sqrt()
}

impl<E: Env> Env for GoalConditioned<E> {
    forward_env!(spec, action_space, render, state, elapsed_steps, last_episode, parameters);

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, &mut self.inner_obs)?;
        if !lock_goal_pool(&self.pool).take_into(&mut self.goal) {
            self.goal.copy_from_slice(&self.inner_obs);
        }
        self.write(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, &mut self.inner_obs)?;
        self.write(obs)?;
        Ok(StepOutcome { reward: f64::from(goal_reward(&self.inner_obs, &self.goal)), ..outcome })
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, &mut self.inner_obs)?;
        self.write(obs)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("GoalConditioned");
        out.f32s(&self.inner_obs);
        out.f32s(&self.goal);
        let pool = lock_goal_pool(&self.pool);
        out.f32s(&pool.goals);
        out.usize(pool.next);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("GoalConditioned")?;
        input.f32s_into(&mut self.inner_obs, "the inner observation")?;
        input.f32s_into(&mut self.goal, "the goal")?;
        let goals = input.f32s()?;
        let next = input.usize()?;
        let mut pool = lock_goal_pool(&self.pool);
        pool.replace(&goals)?;
        if next > pool.len() {
            return Err(CoreError::InvalidArgument(format!("a snapshot's next goal {next} of {}", pool.len())));
        }
        pool.next = next;
        Ok(())
    }

    /// A copy with its own copy of the pool (a learner refilling the original does not reach it).
    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(GoalConditioned {
            inner,
            pool: Arc::new(Mutex::new(lock_goal_pool(&self.pool).clone())),
            goal: self.goal.clone(),
            inner_obs: self.inner_obs.clone(),
            observation_space: self.observation_space.clone(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvSpec;

    /// A point on a line: the action moves it, the observation is its position.
    #[derive(Clone, Debug)]
    struct Line {
        spec: EnvSpec,
        space: Space,
        action_space: Space,
        x: f32,
    }

    impl Env for Line {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn observation_space(&self) -> &Space {
            &self.space
        }
        fn action_space(&self) -> &Space {
            &self.action_space
        }
        fn reset_into(&mut self, _seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
            self.x = 0.5;
            obs[0] = self.x;
            Ok(())
        }
        fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
            let Action::Continuous(a) = action else { return Err(CoreError::InvalidArgument("box".into())) };
            self.x += a[0];
            obs[0] = self.x;
            Ok(StepOutcome { reward: 7.0, terminated: false, truncated: false })
        }
        fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
            out.f64(f64::from(self.x));
            Ok(())
        }
        fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
            self.x = input.f64()? as f32;
            Ok(())
        }
        fn boxed_clone(&self) -> Option<Box<dyn Env>> {
            Some(Box::new(self.clone()))
        }
    }

    fn line() -> Line {
        Line {
            spec: EnvSpec::new("Line-v0"),
            space: Space::Box(BoxSpace::new(vec![-5.0], vec![5.0])),
            action_space: Space::Box(BoxSpace::new(vec![-1.0], vec![1.0])),
            x: 0.0,
        }
    }

    #[test]
    fn episodes_pursue_the_pooled_goals_in_turn_and_are_paid_their_distance() {
        let pool: SharedGoalPool = Arc::new(Mutex::new(GoalPool::new(1)));
        let mut env = GoalConditioned::new(line(), pool.clone()).unwrap();
        assert_eq!(env.observation_space().flat_dim(), 2);
        let mut obs = vec![0.0; 2];
        // An empty pool: the first observation is the goal.
        env.reset_into(None, &mut obs).unwrap();
        assert_eq!(obs, [0.5, 0.5]);
        pool.lock().unwrap().replace(&[2.0, -1.0]).unwrap();
        env.reset_into(None, &mut obs).unwrap();
        assert_eq!(obs, [0.5, 2.0]);
        let out = env.step_into(&Action::Continuous(vec![1.0]), &mut obs).unwrap();
        assert_eq!((obs.clone(), out.reward), (vec![1.5, 2.0], -0.5), "the env's own reward 7 is replaced");
        env.reset_into(None, &mut obs).unwrap();
        assert_eq!(obs[1], -1.0);
        env.reset_into(None, &mut obs).unwrap();
        assert_eq!(obs[1], 2.0, "the pool cycles");
        assert!(pool.lock().unwrap().replace(&[f32::NAN]).is_err());
        assert!(GoalConditioned::new(line(), Arc::new(Mutex::new(GoalPool::new(3)))).is_err());
    }

    #[test]
    fn a_snapshot_restores_the_goal_and_the_pool() {
        let pool: SharedGoalPool = Arc::new(Mutex::new(GoalPool::new(1)));
        pool.lock().unwrap().replace(&[1.0, 2.0, 3.0]).unwrap();
        let mut env = GoalConditioned::new(line(), pool.clone()).unwrap();
        let mut obs = vec![0.0; 2];
        env.reset_into(None, &mut obs).unwrap();
        env.step_into(&Action::Continuous(vec![0.25]), &mut obs).unwrap();
        let mut out = SnapshotWriter::new();
        env.save_snapshot(&mut out).unwrap();
        let bytes = out.into_bytes();
        let other_pool: SharedGoalPool = Arc::new(Mutex::new(GoalPool::new(1)));
        let mut other = GoalConditioned::new(line(), other_pool.clone()).unwrap();
        other.load_snapshot(&mut SnapshotReader::new(&bytes)).unwrap();
        assert_eq!(other.goal(), [1.0]);
        assert_eq!(*other_pool.lock().unwrap(), *pool.lock().unwrap());
        let (mut a, mut b) = (vec![0.0; 2], vec![0.0; 2]);
        let ra = env.step_into(&Action::Continuous(vec![0.5]), &mut a).unwrap();
        let rb = other.step_into(&Action::Continuous(vec![0.5]), &mut b).unwrap();
        assert_eq!((a, ra.reward), (b, rb.reward));
        env.reset_into(None, &mut obs).unwrap();
        assert_eq!(obs[1], 2.0, "the next goal after the snapshot's");
    }
}
