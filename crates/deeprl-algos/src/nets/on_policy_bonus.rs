//! The exploration bonus of an on-policy learner in one piece (notes §17.2): the
//! [`IntrinsicCritic`] (the bonus model, `V_I` and the intrinsic GAE), the generator of its
//! fitting minibatches and what it measured on the last rollout. PPO, A2C and TRPO hold an
//! `Option<OnPolicyBonus>` and call it at the same points: [`add_advantages`] after their own
//! advantages, [`fit`] after their update, and its checkpoint and resume-state methods.
//!
//! [`add_advantages`]: OnPolicyBonus::add_advantages
//! [`fit`]: OnPolicyBonus::fit

use deeprl_core::Space;
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_nn::ParamStore;

use crate::harness::Result;
use crate::harness::error::check_finite;
use crate::nets::bonus::BonusSettings;
use crate::nets::intrinsic_critic::{IntrinsicCritic, IntrinsicStats};

/// An on-policy learner's exploration bonus (see the module docs).
pub struct OnPolicyBonus {
    critic: IntrinsicCritic,
    /// The fit's minibatches (seed stream `"intrinsic-minibatch"`).
    rng: DeepRng,
    stats: IntrinsicStats,
    /// The bonus model's loss key (`train/rnd_loss`, `train/ex2_loss`, ...; none for counts).
    loss_key: Option<&'static str>,
}

impl OnPolicyBonus {
    /// The bonus `settings` names for rollouts of `n_steps × n_envs` states of `obs_space`,
    /// fitted in minibatches of `batch_size`, its networks from the seed stream `"rnd-init"`;
    /// `None` when the settings name no bonus.
    pub fn new(
        obs_space: &Space,
        settings: &BonusSettings<'_>,
        shape: (usize, usize, usize),
        seeds: &SeedSequence,
    ) -> Result<Option<Self>> {
        let Some(critic) = IntrinsicCritic::new(obs_space, settings, shape, &mut seeds.rng("rnd-init"))? else {
            return Ok(None);
        };
        Ok(Some(Self {
            critic,
            rng: seeds.rng("intrinsic-minibatch"),
            stats: IntrinsicStats::default(),
            loss_key: settings.kind.model_loss_key(),
        }))
    }

    /// [`new`](Self::new) for batches of whole episodes (REINFORCE's `episodes_per_batch`) from
    /// `n_envs` environments, whose length varies: fitted in minibatches of `minibatch` states.
    pub fn for_whole_episodes(
        obs_space: &Space,
        settings: &BonusSettings<'_>,
        (n_envs, minibatch): (usize, usize),
        seeds: &SeedSequence,
    ) -> Result<Option<Self>> {
        let bonus = Self::new(obs_space, settings, (1, n_envs, minibatch), seeds)?;
        Ok(bonus.map(|b| Self { critic: b.critic.with_varying_rollouts(), ..b }))
    }

    /// [`add_advantages`](Self::add_advantages) for a batch of whole episodes, environment by
    /// environment: `segments` rows each, `successors` the state after each one's last step
    /// (see [`IntrinsicCritic::add_advantages_segments`]).
    pub fn add_advantages_segments(
        &mut self,
        obs: &[f32],
        segments: &[usize],
        successors: &[f32],
        lambda: f32,
        advantages: &mut [f32],
    ) -> Result<()> {
        self.stats.reward = self.critic.add_advantages_segments(obs, segments, successors, lambda, advantages)?;
        Ok(())
    }

    /// `Â ← c_E Â + c_I Â_I` for the rollout's states `obs` (its last observations
    /// `last_obs`): the bonuses of each step's successor and their non-episodic GAE(λ) under
    /// `V_I` (§17.2; see [`IntrinsicCritic::add_advantages`]).
    pub fn add_advantages(&mut self, obs: &[f32], last_obs: &[f32], lambda: f32, advantages: &mut [f32]) -> Result<()> {
        self.stats.reward = self.critic.add_advantages(obs, last_obs, lambda, advantages)?;
        Ok(())
    }

    /// [`add_advantages`](Self::add_advantages) for a rollout laid out environment by
    /// environment (`[N][T]`, REINFORCE's batch): transposed to `[T][N]` and back.
    pub fn add_advantages_env_major(
        &mut self,
        obs: &[f32],
        last_obs: &[f32],
        n_envs: usize,
        lambda: f32,
        advantages: &mut [f32],
    ) -> Result<()> {
        let steps = advantages.len() / n_envs.max(1);
        let width = obs.len() / advantages.len().max(1);
        let obs_t = transpose_rows(obs, n_envs, steps, width);
        let mut adv_t = transpose_rows(advantages, n_envs, steps, 1);
        self.add_advantages(&obs_t, last_obs, lambda, &mut adv_t)?;
        advantages.copy_from_slice(&transpose_rows(&adv_t, steps, n_envs, 1));
        Ok(())
    }

    /// [`fit`](Self::fit) on a rollout laid out environment by environment (`[N][T]`).
    pub fn fit_env_major(&mut self, obs: &[f32], n_envs: usize, epochs: usize, step: u64) -> Result<()> {
        let len = self.critic.rollout_len();
        let steps = len / n_envs.max(1);
        self.fit(&transpose_rows(obs, n_envs, steps, obs.len() / len.max(1)), epochs, step)
    }

    /// `epochs` passes fitting `V_I` and the bonus model on the rollout's states; a loss that is
    /// not finite is a [`Diverged`](crate::harness::HarnessError::Diverged) error at `step`.
    pub fn fit(&mut self, obs: &[f32], epochs: usize, step: u64) -> Result<()> {
        self.critic.fit(obs, epochs, &mut self.rng, &mut self.stats)?;
        check_finite("the bonus model's loss", self.stats.rnd_loss, step)?;
        check_finite("the intrinsic value loss", self.stats.value_loss, step)
    }

    /// The last rollout's metrics by key: the mean normalised bonus, the bonus model's loss (a
    /// model's only: counts have none) and the intrinsic value loss.
    pub fn metrics(&self) -> Vec<(&'static str, f64)> {
        let mut out = vec![("train/intrinsic_reward", self.stats.reward)];
        out.extend(self.loss_key.map(|key| (key, self.stats.rnd_loss)));
        out.push(("train/intrinsic_value_loss", self.stats.value_loss));
        out
    }

    /// Adds the networks and Adam moments to a checkpoint's store.
    pub fn insert_into(&self, store: &mut ParamStore) -> Result<()> {
        self.critic.insert_into(store)
    }

    /// Restores what [`insert_into`](Self::insert_into) saved, with `adam_steps` steps taken.
    pub fn restore_from(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        self.critic.restore_from(store, adam_steps)
    }

    /// Adam steps of the intrinsic networks (the checkpoint's `intrinsic_adam_steps`).
    pub fn adam_steps(&self) -> u64 {
        self.critic.adam_steps()
    }

    /// Writes the bonus model's statistics or counts and the fit's generator (exact resume).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.critic.save_snapshot(out)?;
        out.rng(&self.rng);
        Ok(())
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.critic.load_snapshot(input)?;
        self.rng = input.rng()?;
        Ok(())
    }
}

/// The `[b][a]` layout of rows of `width` values laid out `[a][b]` (`a` blocks of `b` rows).
fn transpose_rows(x: &[f32], a: usize, b: usize, width: usize) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    for i in 0..a {
        for j in 0..b {
            let (src, dst) = ((i * b + j) * width, (j * a + i) * width);
            out[dst..dst + width].copy_from_slice(&x[src..src + width]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::{OnPolicyBonus, transpose_rows};
    use crate::nets::bonus::{BonusSettings, ExplorationBonus};
    use deeprl_core::seeding::SeedSequence;
    use deeprl_core::space::{BoxSpace, Space};

    #[test]
    fn whole_episode_segments_give_the_columns_of_a_rollout_of_steps() {
        // 3 environments × 4 steps of 2-value states: as one [T][N] rollout, and as three
        // environment-major segments with the same successors. Same networks (same seed), the
        // same states seen, so RND's bonuses and V_I, and each column's intrinsic GAE, agree.
        let (n, t, d) = (3, 4, 2);
        let space = Space::Box(BoxSpace::uniform(-1.0, 1.0, &[d]));
        let settings = BonusSettings::replay(ExplorationBonus::Rnd, 0.5, &[16]).with_rnd(8, 1e-3, 16);
        let settings = BonusSettings { gamma: 0.9, ..settings };
        let seeds = SeedSequence::new(7);
        let env_major: Vec<f32> = (0..n * t * d).map(|i| ((i * 37 % 11) as f32 / 5.5) - 1.0).collect();
        let successors: Vec<f32> = (0..n * d).map(|i| 0.1 * i as f32 - 0.2).collect();
        let extrinsic: Vec<f32> = (0..n * t).map(|i| i as f32 * 0.25 - 1.0).collect();

        let mut steps = OnPolicyBonus::new(&space, &settings, (t, n, n * t), &seeds).unwrap().unwrap();
        let mut adv_steps = extrinsic.clone();
        steps.add_advantages_env_major(&env_major, &successors, n, 0.95, &mut adv_steps).unwrap();

        let mut episodes = OnPolicyBonus::for_whole_episodes(&space, &settings, (n, 8), &seeds).unwrap().unwrap();
        let mut adv_segments = extrinsic.clone();
        episodes.add_advantages_segments(&env_major, &[t; 3], &successors, 0.95, &mut adv_segments).unwrap();
        for (i, (a, b)) in adv_steps.iter().zip(&adv_segments).enumerate() {
            assert!((a - b).abs() < 1e-5, "row {i}: steps {a}, segments {b}");
        }
        assert!(adv_steps.iter().zip(&extrinsic).any(|(a, e)| (a - 0.5 * e).abs() > 1e-3), "no intrinsic part");
        // Segments of other lengths fit too (a batch of whole episodes), and wrong shapes are refused.
        let mut adv = extrinsic.clone();
        episodes.add_advantages_segments(&env_major, &[5, 6, 1], &successors, 0.95, &mut adv).unwrap();
        episodes.fit(&env_major, 2, 100).unwrap();
        let err = episodes.add_advantages_segments(&env_major, &[5, 6, 2], &successors, 0.95, &mut adv).unwrap_err();
        assert!(err.to_string().contains("segments"), "{err}");
        let err = episodes.add_advantages_segments(&env_major, &[6, 6], &successors, 0.95, &mut adv).unwrap_err();
        assert!(err.to_string().contains("successor"), "{err}");
    }

    #[test]
    fn transposing_rows_swaps_the_blocks_and_back() {
        // 2 environments × 3 steps of 2 values, environment-major.
        let env_major: Vec<f32> = (0..12).map(|v| v as f32).collect();
        let step_major = transpose_rows(&env_major, 2, 3, 2);
        assert_eq!(step_major, [0.0, 1.0, 6.0, 7.0, 2.0, 3.0, 8.0, 9.0, 4.0, 5.0, 10.0, 11.0]);
        assert_eq!(transpose_rows(&step_major, 3, 2, 2), env_major);
    }
}
