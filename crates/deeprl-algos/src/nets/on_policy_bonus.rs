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
use crate::nets::bonus::{BonusSettings, IntrinsicCritic, IntrinsicStats};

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

    /// `Â ← c_E Â + c_I Â_I` for the rollout's states `obs` (its last observations
    /// `last_obs`): the bonuses of each step's successor and their non-episodic GAE(λ) under
    /// `V_I` (§17.2; see [`IntrinsicCritic::add_advantages`]).
    pub fn add_advantages(&mut self, obs: &[f32], last_obs: &[f32], lambda: f32, advantages: &mut [f32]) -> Result<()> {
        self.stats.reward = self.critic.add_advantages(obs, last_obs, lambda, advantages)?;
        Ok(())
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
