//! Exploration bonuses for replay learners (notes §17.2): the bonus of each sampled
//! transition's successor state is added to its reward, `r̃ = r + c_I · b(s')`, before the
//! Bellman target (notes eq. for the bonus-augmented reward `r⁺ = r + B(N(s))`, §17.2.2).
//!
//! - **Counts**: `b(s') = 1/√N(φ(s'))` (MBIE-EB) with `φ` deeprl-core's `StateKey::for_space`,
//!   counted when the environment arrives at the state and read with the counts as they are
//!   when the transition is replayed, so a state's bonus keeps falling after it was stored.
//! - **RND**: the prediction error of [`Rnd`](crate::nets::bonus::Rnd) on the sampled
//!   successors, whose predictor takes one step on each minibatch; the errors are divided by
//!   the square root of a running mean of their squares (decay 0.99 per minibatch), which keeps
//!   the bonus of a novel state large next to familiar ones without the all-time scale that
//!   starved PPO (see [`crate::nets::bonus`]).
//! - **EX2**: `exp(logit D(s', s') / 2)` of the exemplar discriminator
//!   ([`Ex2`](crate::nets::ex2::Ex2)), which takes one step on each minibatch's successors; scaled
//!   like RND's errors.
//!
//! The bonus is episodic here (cut by the transition's own `terminated` flag, as the reward
//! is): a replay learner has one critic, and the sum goes into it.

use deeprl_core::Space;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::wrappers::BonusFunction;

use crate::common::checkpoint::WeightSet;
use crate::harness::{HarnessError, Result};
use crate::nets::bonus::{BonusSettings, Novelty};

/// Decay of the running mean square that scales RND's bonuses, per minibatch.
const SCALE_DECAY: f64 = 0.99;

/// The bonus weight at environment step `step`: falling linearly from 1 to 0 at `anneal_steps`
/// (0: constant 1), so the policy turns from exploring to exploiting what it found.
pub fn anneal_weight(step: u64, anneal_steps: u64) -> f32 {
    match anneal_steps {
        0 => 1.0,
        t => (1.0 - step as f64 / t as f64).max(0.0) as f32,
    }
}

/// Per-minibatch sums of what [`ReplayBonus`] logs, over `batches` minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BonusSums {
    /// Sum of the mean bonus added to the rewards (after `c_I`): `train/intrinsic_reward`.
    pub reward: f64,
    /// The bonus model's metric key and the sum of its training losses: RND's distillation
    /// (`train/rnd_loss`) or EX2's cross-entropy (`train/ex2_loss`); none for counts.
    pub rnd_loss: Option<(&'static str, f64)>,
    /// Minibatches summed.
    pub batches: u64,
}

/// The exploration bonus of a replay learner (see the module docs).
pub struct ReplayBonus {
    source: Novelty,
    /// The metric key of the bonus model's loss (`ExplorationBonus::model_loss_key`).
    loss_key: Option<&'static str>,
    coef: f32,
    bonuses: Vec<f32>,
    /// Running mean square of RND's raw bonuses (an exponential average; 0 before the first
    /// minibatch).
    scale_sq: f64,
    /// Sums of the mean bonus and the distillation loss over the minibatches since
    /// [`take_stats`](Self::take_stats), and their number.
    pending: (f64, f64, u64),
}

impl ReplayBonus {
    /// The bonus `s` names for states of `obs_space`, in minibatches of up to `batch_size` rows;
    /// `None` when `s.kind` is `None`.
    pub fn new(obs_space: &Space, s: &BonusSettings<'_>, batch_size: usize, rng: &mut DeepRng) -> Result<Option<Self>> {
        s.validate().map_err(HarnessError::InvalidConfig)?;
        let Some(source) = Novelty::new(obs_space, s, batch_size, rng)? else { return Ok(None) };
        Ok(Some(Self {
            source,
            loss_key: s.kind.model_loss_key(),
            coef: s.intrinsic_coef as f32,
            bonuses: vec![0.0; batch_size],
            scale_sq: 0.0,
            pending: (0.0, 0.0, 0),
        }))
    }

    /// Records the arrival at `next_obs` (one state): a visit for counts, the whitening
    /// statistics for RND.
    pub fn observe(&mut self, next_obs: &[f32]) -> Result<()> {
        match &mut self.source {
            Novelty::Counts(counts) => {
                let key = counts.key(next_obs)?;
                counts.visit(key);
            }
            Novelty::Rnd(rnd) => rnd.observe(next_obs),
            Novelty::Ex2(ex2) => ex2.observe(next_obs),
            Novelty::Density(density) => density.observe(next_obs),
        }
        Ok(())
    }

    /// Adds `c_I · weight · b(s')` to `rewards` for the successor states `next_obs` (one row
    /// per reward; `weight` is the learner's schedule); RND's predictor then takes a step on them.
    pub fn add_to(&mut self, next_obs: &[f32], rewards: &mut [f32], weight: f32) -> Result<()> {
        let rows = rewards.len();
        if rows == 0 {
            return Ok(());
        }
        if self.bonuses.len() < rows {
            return Err(HarnessError::InvalidArgument(format!(
                "exploration bonus: a minibatch of {rows} rows, built for {}",
                self.bonuses.len()
            )));
        }
        let d = next_obs.len() / rows;
        let b = &mut self.bonuses[..rows];
        let mut rnd_loss = 0.0;
        match &mut self.source {
            Novelty::Counts(counts) => {
                for (b, s) in b.iter_mut().zip(next_obs.chunks_exact(d)) {
                    let n = counts.counts().count(counts.key(s)?).max(1);
                    *b = BonusFunction::MbieEb.value(n as f64, 0.0) as f32;
                }
            }
            Novelty::Rnd(rnd) => {
                rnd.bonus(next_obs, b)?;
                Self::rescale(&mut self.scale_sq, b);
                rnd_loss = rnd.train(next_obs)?;
            }
            Novelty::Ex2(ex2) => {
                ex2.bonus(next_obs, b)?;
                Self::rescale(&mut self.scale_sq, b);
                rnd_loss = ex2.train(next_obs)?;
            }
            Novelty::Density(density) => {
                density.bonus(next_obs, b)?;
                Self::rescale(&mut self.scale_sq, b);
                rnd_loss = density.train(next_obs)?;
            }
        }
        let mut sum = 0.0f64;
        for (r, &x) in rewards.iter_mut().zip(b.iter()) {
            let bonus = self.coef * weight * x;
            *r += bonus;
            sum += f64::from(bonus);
        }
        self.pending.0 += sum / rows as f64;
        self.pending.1 += rnd_loss;
        self.pending.2 += 1;
        Ok(())
    }

    /// Divides a minibatch's raw bonuses by the root of the running mean of their squares (the
    /// first minibatch sets it; later ones move it by 1 − decay).
    fn rescale(scale_sq: &mut f64, b: &mut [f32]) {
        let batch_sq = b.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>() / b.len().max(1) as f64;
        *scale_sq = if *scale_sq > 0.0 { SCALE_DECAY * *scale_sq + (1.0 - SCALE_DECAY) * batch_sq } else { batch_sq };
        let scale = scale_sq.sqrt().max(1e-8) as f32;
        for x in b.iter_mut() {
            *x /= scale;
        }
    }

    /// The sums since the last call and the number of minibatches they cover (see
    /// [`BonusSums`]).
    pub fn take_stats(&mut self) -> BonusSums {
        let (reward, rnd_loss, batches) = std::mem::take(&mut self.pending);
        BonusSums { reward, rnd_loss: self.loss_key.map(|key| (key, rnd_loss)), batches }
    }

    /// Adds RND's networks and its predictor's Adam moments to `w` as `bonus.*` (counts have
    /// none; they travel in the resume state).
    pub fn weights(&self, w: WeightSet) -> Result<WeightSet> {
        match &self.source {
            Novelty::Rnd(rnd) => {
                let (target, predictor, adam) = rnd.parts();
                w.net("bonus.target", target)?.net("bonus.predictor", predictor)?.adam("bonus.predictor", adam)
            }
            Novelty::Ex2(ex2) => {
                let (discriminator, adam) = ex2.parts();
                w.net("bonus.discriminator", discriminator)?.adam("bonus.discriminator", adam)
            }
            Novelty::Counts(_) | Novelty::Density(_) => Ok(w),
        }
    }

    /// Restores what [`weights`](Self::weights) saved, with `adam_steps` predictor steps.
    pub fn load_weights(&mut self, w: &WeightSet, adam_steps: u64) -> Result<()> {
        match &mut self.source {
            Novelty::Rnd(rnd) => {
                let (target, predictor, adam) = rnd.parts_mut();
                w.load_net("bonus.target", target)?;
                w.load_net("bonus.predictor", predictor)?;
                w.load_adam("bonus.predictor", adam, adam_steps)?;
            }
            Novelty::Ex2(ex2) => {
                let (discriminator, adam) = ex2.parts_mut();
                w.load_net("bonus.discriminator", discriminator)?;
                w.load_adam("bonus.discriminator", adam, adam_steps)?;
            }
            Novelty::Counts(_) | Novelty::Density(_) => {}
        }
        Ok(())
    }

    /// Adam steps of RND's predictor (0 for counts).
    pub fn adam_steps(&self) -> u64 {
        match &self.source {
            Novelty::Rnd(rnd) => rnd.parts().2.steps(),
            Novelty::Ex2(ex2) => ex2.parts().1.steps(),
            Novelty::Counts(_) | Novelty::Density(_) => 0,
        }
    }

    /// Writes the counts, or RND's whitening statistics, and the bonus scale (exact resume).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("ReplayBonus");
        self.source.save_snapshot(out)?;
        out.f64(self.scale_sq);
        Ok(())
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("ReplayBonus")?;
        self.source.load_snapshot(input)?;
        self.scale_sq = input.f64()?;
        Ok(())
    }
}
