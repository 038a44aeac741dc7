//! `DeepSea-v0`: bsuite's deep-exploration chain (Osband et al., 2019, "Behaviour Suite for
//! Reinforcement Learning"; notes §17.2: why dithering exploration fails).
//!
//! An `N x N` grid; the agent starts in the top-left cell and falls one row per step, moving
//! one column left or right (clipped at the walls), so every episode lasts exactly `N` steps.
//! Moving right costs `0.01 / N`; moving right from the last column pays `+1`, which only the
//! one path that moves right at every step reaches (its return is `0.99`). Which action index
//! means "right" is drawn per cell from `mapping_seed`, so no fixed action sequence works and an
//! agent that dithers (ε-greedy, Boltzmann) finds the treasure with probability about `2^-N`.
//!
//! The observation is the one-hot `N x N` grid (row-major, the agent's cell 1, all zeros after
//! the last step), as bsuite's. With `deterministic=false` the "right" move fails (the agent
//! still falls, without moving) with probability `1/N` and the two end states of the last row
//! add `N(0, 1)` noise to the reward, as bsuite's stochastic version.
//!
//! bsuite draws its action mapping with NumPy's `RandomState(mapping_seed).binomial`; this one
//! draws it from our ChaCha stream, so the particular mapping differs while its distribution
//! (each cell independent, each index equally likely) is the same.

use deeprl_core::env::check_action;
use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, Space, StepOutcome};
use rand::{RngExt, SeedableRng};

use crate::classic::check_obs_len;
use crate::linear_gaussian::standard_normal;
use crate::options::{EnvOption, EnvOptions, finish};

/// The largest grid the registry builds (the observation has `size²` values).
pub const MAX_SIZE: usize = 100;

/// The options of `DeepSea-v0`.
pub const DEEP_SEA_OPTIONS: &[EnvOption] = &[
    EnvOption::new("size", "10", "N: the grid is N x N and every episode N steps (1..=100)"),
    EnvOption::new("deterministic", "true", "false: the right move fails with probability 1/N, noisy end rewards"),
    EnvOption::new("mapping_seed", "42", "seed of the per-cell mapping of action indices to left/right"),
    EnvOption::new("randomize_actions", "true", "false: action 1 is right in every cell (debugging only)"),
    EnvOption::new("unscaled_move_cost", "0.01", "total cost of moving right at every step (each move costs it / N)"),
];

/// The registry's builder for `DeepSea-v0`.
pub fn build_deep_sea(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let env = DeepSea::new(
        options.usize_or("size", 10)?,
        options.bool_or("deterministic", true)?,
        options.usize_or("mapping_seed", 42)? as u64,
        options.bool_or("randomize_actions", true)?,
        options.f64_or("unscaled_move_cost", 0.01)?,
    )?;
    Ok(finish(env, time_limit))
}

/// The deep-sea environment; see the module documentation.
#[derive(Clone, Debug)]
pub struct DeepSea {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    size: usize,
    deterministic: bool,
    move_cost: f64,
    /// `right_action[row * size + col]`: the action index that moves right in that cell.
    right_action: Vec<usize>,
    row: usize,
    column: usize,
    ready: bool,
    /// Whether this episode left the optimal path (bsuite's "bad episode").
    bad_episode: bool,
    /// Transition failures and reward noise of the stochastic version.
    rng: DeepRng,
}

impl DeepSea {
    /// An `size x size` deep sea; errors name the bad option.
    pub fn new(
        size: usize,
        deterministic: bool,
        mapping_seed: u64,
        randomize_actions: bool,
        unscaled_move_cost: f64,
    ) -> Result<Self> {
        if !(1..=MAX_SIZE).contains(&size) {
            return Err(CoreError::InvalidArgument(format!("DeepSea-v0: size must lie in 1..={MAX_SIZE}, got {size}")));
        }
        if !(unscaled_move_cost.is_finite() && unscaled_move_cost >= 0.0) {
            return Err(CoreError::InvalidArgument(format!(
                "DeepSea-v0: unscaled_move_cost must be finite and >= 0, got {unscaled_move_cost}"
            )));
        }
        let mut mapping = DeepRng::seed_from_u64(mapping_seed);
        let right_action = (0..size * size)
            .map(|_| if randomize_actions { usize::from(mapping.random::<bool>()) } else { 1 })
            .collect();
        let mut spec = EnvSpec::new("DeepSea-v0");
        // The optimal return less a tenth: a policy that finds the treasure passes, any other
        // (return ≤ 0) does not.
        spec.reward_threshold = Some(Self::optimal_return_of(size, deterministic, unscaled_move_cost) - 0.1);
        Ok(Self {
            spec,
            observation_space: Space::Box(BoxSpace::uniform(0.0, 1.0, &[size * size])),
            action_space: Space::Discrete(2),
            size,
            deterministic,
            move_cost: unscaled_move_cost / size as f64,
            right_action,
            row: 0,
            column: 0,
            ready: false,
            bad_episode: false,
            rng: DeepRng::seed_from_u64(0),
        })
    }

    fn optimal_return_of(size: usize, deterministic: bool, unscaled_move_cost: f64) -> f64 {
        let no_cost = if deterministic { 1.0 } else { (1.0 - 1.0 / size as f64).powi(size as i32 - 1) };
        no_cost - unscaled_move_cost
    }

    /// `N`.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The expected return of the optimal policy (`0.99` deterministic, bsuite's figure).
    pub fn optimal_return(&self) -> f64 {
        Self::optimal_return_of(self.size, self.deterministic, self.move_cost * self.size as f64)
    }

    /// The action index that moves right in cell `(row, column)`.
    pub fn right_action(&self, row: usize, column: usize) -> Option<usize> {
        (row < self.size && column < self.size).then(|| self.right_action[row * self.size + column])
    }

    /// Whether the current (or last) episode left the optimal path.
    pub fn bad_episode(&self) -> bool {
        self.bad_episode
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs.fill(0.0);
        if self.row < self.size {
            obs[self.row * self.size + self.column] = 1.0;
        }
    }
}

impl Env for DeepSea {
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
        check_obs_len(&self.spec.id, obs, self.size * self.size)?;
        if let Some(seed) = seed {
            self.rng = DeepRng::seed_from_u64(seed);
        }
        (self.row, self.column, self.bad_episode, self.ready) = (0, 0, false, true);
        self.write_obs(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.spec.id, &self.action_space, action)?;
        check_obs_len(&self.spec.id, obs, self.size * self.size)?;
        let Action::Discrete(a) = *action else { unreachable!("check_action admits only Discrete(0 | 1)") };
        if !self.ready || self.row >= self.size {
            return Err(CoreError::NeedsReset {
                env: self.spec.id.clone(),
                reason: "the episode has ended; call reset".into(),
            });
        }
        let n = self.size;
        let right = a == self.right_action[self.row * n + self.column];
        let mut reward = 0.0;
        if self.column == n - 1 && right {
            reward += 1.0;
        }
        if !self.deterministic && self.row == n - 1 && (self.column == 0 || self.column == n - 1) {
            reward += standard_normal(&mut self.rng);
        }
        if right {
            if self.deterministic || self.rng.random::<f64>() > 1.0 / n as f64 {
                self.column = (self.column + 1).min(n - 1);
            }
            reward -= self.move_cost;
        } else {
            if self.row == self.column {
                self.bad_episode = true;
            }
            self.column = self.column.saturating_sub(1);
        }
        self.row += 1;
        self.write_obs(obs);
        Ok(StepOutcome { reward, terminated: self.row == n, truncated: false })
    }

    fn render(&self) -> Option<RgbFrame> {
        const WATER: Rgb = [24, 60, 120];
        const AGENT: Rgb = [250, 250, 250];
        const TREASURE: Rgb = [240, 200, 40];
        let cell = (240 / self.size).max(4);
        let side = cell * self.size;
        let mut frame = RgbFrame::new(side, side, WATER);
        let paint = |frame: &mut RgbFrame, row: usize, col: usize, c: Rgb| {
            let (x, y) = ((col * cell) as f64, (row * cell) as f64);
            frame.fill_rect(x + 1.0, y + 1.0, x + cell as f64 - 1.0, y + cell as f64 - 1.0, c);
        };
        paint(&mut frame, self.size - 1, self.size - 1, TREASURE);
        if self.row < self.size {
            paint(&mut frame, self.row, self.column, AGENT);
        }
        Some(frame)
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(vec![self.row as f64, self.column as f64])
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        deeprl_core::env::check_state(&self.spec.id, state, 2)?;
        check_obs_len(&self.spec.id, obs, self.size * self.size)?;
        let cell = |v: f64, what: &str| -> Result<usize> {
            if v.fract() == 0.0 && (0.0..=self.size as f64).contains(&v) {
                Ok(v as usize)
            } else {
                Err(CoreError::InvalidArgument(format!(
                    "DeepSea-v0: {what} {v} is not a cell of the {0}x{0} grid",
                    self.size
                )))
            }
        };
        let (row, column) = (cell(state[0], "row")?, cell(state[1], "column")?);
        if column >= self.size || column > row {
            return Err(CoreError::InvalidArgument(format!(
                "DeepSea-v0: column {column} cannot be reached at row {row} (columns 0..={row})"
            )));
        }
        (self.row, self.column, self.ready, self.bad_episode) = (row, column, true, false);
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("DeepSea-v0");
        out.u64(self.row as u64);
        out.u64(self.column as u64);
        out.bool(self.ready);
        out.bool(self.bad_episode);
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("DeepSea-v0")?;
        let (row, column) = (input.u64()? as usize, input.u64()? as usize);
        if row > self.size || column >= self.size {
            return Err(CoreError::InvalidArgument(format!(
                "DeepSea-v0 snapshot: cell ({row}, {column}) is outside the {0}x{0} grid",
                self.size
            )));
        }
        (self.row, self.column) = (row, column);
        self.ready = input.bool()?;
        self.bad_episode = input.bool()?;
        self.rng = input.rng()?;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rights(env: &DeepSea) -> Vec<usize> {
        (0..env.size()).map(|r| env.right_action(r, r).unwrap()).collect()
    }

    #[test]
    fn the_all_right_path_pays_the_optimal_return_and_every_episode_lasts_n_steps() {
        let mut env = DeepSea::new(5, true, 42, true, 0.01).unwrap();
        let mut obs = vec![0.0; 25];
        env.reset_into(Some(0), &mut obs).unwrap();
        assert_eq!(obs.iter().position(|&v| v == 1.0), Some(0));
        let mut total = 0.0;
        for (t, a) in rights(&env).into_iter().enumerate() {
            let out = env.step_into(&Action::Discrete(a), &mut obs).unwrap();
            total += out.reward;
            assert_eq!(out.terminated, t == 4);
            if t < 4 {
                // Row t + 1, column t + 1.
                assert_eq!(obs.iter().position(|&v| v == 1.0), Some((t + 1) * 5 + t + 1));
            }
        }
        assert!(obs.iter().all(|&v| v == 0.0), "the final observation is all zeros");
        // Five moves right at 0.01 / 5 each, and +1 from the last column.
        assert!((total - 0.99).abs() < 1e-12, "{total}");
        assert!((env.optimal_return() - 0.99).abs() < 1e-12);
        assert!(!env.bad_episode());
        assert!(env.step_into(&Action::Discrete(0), &mut obs).is_err(), "stepping past the end needs a reset");
    }

    #[test]
    fn leaving_the_diagonal_is_a_bad_episode_with_no_treasure() {
        let mut env = DeepSea::new(4, true, 7, true, 0.01).unwrap();
        let mut obs = vec![0.0; 16];
        env.reset_into(None, &mut obs).unwrap();
        let left = 1 - env.right_action(0, 0).unwrap();
        let out = env.step_into(&Action::Discrete(left), &mut obs).unwrap();
        assert_eq!(out.reward, 0.0);
        assert!(env.bad_episode());
        // Left at column 0 stays at column 0 (clipped) and falls to row 1.
        assert_eq!(env.state().unwrap(), vec![1.0, 0.0]);
        let mut total = 0.0;
        for _ in 0..3 {
            let (r, c) = (env.state().unwrap()[0] as usize, env.state().unwrap()[1] as usize);
            total += env.step_into(&Action::Discrete(env.right_action(r, c).unwrap()), &mut obs).unwrap().reward;
        }
        // Three moves right, none from the last column: cost only.
        assert!((total + 3.0 * 0.01 / 4.0).abs() < 1e-12, "{total}");
    }

    #[test]
    fn the_mapping_depends_on_the_seed_and_is_balanced() {
        let a = DeepSea::new(30, true, 42, true, 0.01).unwrap();
        let b = DeepSea::new(30, true, 43, true, 0.01).unwrap();
        assert_ne!(a.right_action, b.right_action);
        let ones = a.right_action.iter().sum::<usize>();
        assert!((350..550).contains(&ones), "{ones} of 900 cells map 1 to right");
        assert!(DeepSea::new(6, true, 1, false, 0.01).unwrap().right_action.iter().all(|&r| r == 1));
        assert!(DeepSea::new(0, true, 1, true, 0.01).is_err());
        assert!(DeepSea::new(101, true, 1, true, 0.01).is_err());
    }

    #[test]
    fn stochastic_rights_fail_about_one_time_in_n() {
        let n = 10;
        let mut env = DeepSea::new(n, false, 3, true, 0.01).unwrap();
        let mut obs = vec![0.0; n * n];
        let (mut tries, mut failures) = (0, 0);
        for episode in 0..400 {
            env.reset_into(Some(episode), &mut obs).unwrap();
            for _ in 0..n - 1 {
                let s = env.state().unwrap();
                let (r, c) = (s[0] as usize, s[1] as usize);
                if c == n - 1 {
                    break;
                }
                env.step_into(&Action::Discrete(env.right_action(r, c).unwrap()), &mut obs).unwrap();
                tries += 1;
                failures += usize::from(env.state().unwrap()[1] as usize == c);
            }
        }
        let rate = failures as f64 / tries as f64;
        assert!((rate - 0.1).abs() < 0.02, "failure rate {rate}");
    }

    #[test]
    fn a_snapshot_restores_the_episode() {
        let mut env = DeepSea::new(6, false, 42, true, 0.01).unwrap();
        let mut obs = vec![0.0; 36];
        env.reset_into(Some(9), &mut obs).unwrap();
        env.step_into(&Action::Discrete(1), &mut obs).unwrap();
        let mut out = SnapshotWriter::new();
        env.save_snapshot(&mut out).unwrap();
        let bytes = out.into_bytes();
        let mut copy = DeepSea::new(6, false, 42, true, 0.01).unwrap();
        copy.load_snapshot(&mut SnapshotReader::new(&bytes)).unwrap();
        let (mut o1, mut o2) = (vec![0.0; 36], vec![0.0; 36]);
        for a in [0, 1, 1, 0, 1] {
            let r1 = env.step_into(&Action::Discrete(a), &mut o1).unwrap();
            let r2 = copy.step_into(&Action::Discrete(a), &mut o2).unwrap();
            assert_eq!((r1.reward.to_bits(), r1.terminated, &o1), (r2.reward.to_bits(), r2.terminated, &o2));
        }
    }
}
