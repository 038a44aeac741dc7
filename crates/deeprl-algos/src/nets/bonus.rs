//! Exploration bonuses for deep learners (notes §17.2): random network distillation (Burda et
//! al., 2019), visit counts of SimHash codes (Tang et al., 2017; §17.2.3), EX2's exemplar
//! densities (Fu et al., 2017; §17.2.4, [`crate::nets::ex2`]), pseudo-counts of a learned density
//! model (Bellemare et al., 2016; §17.2.2, [`crate::nets::density`]), and the intrinsic return
//! any of them feeds an on-policy learner.
//!
//! **Counts.** `B(N(φ(s')))` with `φ` deeprl-core's `StateKey::for_space` (a SimHash code;
//! exact counts for discrete observations) and MBIE-EB's `B(N) = 1/√N`, counted on arrival. The hash reads
//! the observations the learner stores, so with `normalize_obs` it hashes normalised ones.
//!
//! **RND.** A fixed, randomly initialised target network `g` and a predictor `ĝ` trained to
//! match it on the states the agent visits; the bonus of a state is the prediction error
//! `‖ĝ(s) − g(s)‖² / d`, large on states unlike any seen before and shrinking as they are
//! revisited: a learned novelty measure that plays the part of `1/√N(s)` in count bonuses
//! (§17.2.2–17.2.4) on states that never repeat exactly. Inputs are whitened by running
//! statistics and clipped to ±5, as the paper. The bonuses of each rollout are divided by their
//! own standard deviation, so what drives the policy is which states are novel *now*. The
//! paper divides by an all-time running std of their discounted sums instead; on states the
//! predictor can learn exactly (one-hot cells) the bonuses of visited states fall by five
//! orders of magnitude, the all-time scale then shrinks every later bonus to nothing, and PPO
//! stopped exploring: DeepSea-14, seeds 0–2, 200k steps, 0 of 3 solved that way, 3 of 3 this way.
//!
//! **The intrinsic return** ([`IntrinsicCritic`](crate::nets::intrinsic_critic::IntrinsicCritic)). As in the RND paper the intrinsic reward is
//! treated as non-episodic (novelty does not end with an episode: the bonus of a step is that of
//! the state the environment holds next, the first state of the next episode after a reset) and
//! gets its own value function `V_I` and discount; its GAE advantages are added to the
//! extrinsic ones, `A = c_E A_E + c_I A_I`, before the policy step. The extrinsic value function
//! still fits the extrinsic return alone.

use deeprl_core::Space;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::wrappers::{BonusFunction, CountBasedBonus, RunningMeanStd, StateKey, VisitCounts};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};
use serde::{Deserialize, Serialize};

use crate::harness::{HarnessError, Result};
use crate::nets::critic;
use crate::nets::density::DensityModel;
use crate::nets::ex2::Ex2;

/// Which exploration bonus a learner adds to its rewards (config key `exploration_bonus`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExplorationBonus {
    /// No bonus.
    #[default]
    None,
    /// Random network distillation.
    Rnd,
    /// SimHash visit counts, `1/√N(φ(s'))`.
    Counts,
    /// EX2's amortised exemplar model: `−log p̂(s)` from a discriminator ([`crate::nets::ex2`]).
    Ex2,
    /// Pseudo-counts of a learned mixture density with its recoding probability, `1/√N̂(s')`
    /// ([`crate::nets::density`]).
    Density,
}

impl ExplorationBonus {
    /// The metric key of the bonus model's own training loss (`None` for counts or no bonus).
    pub fn model_loss_key(self) -> Option<&'static str> {
        match self {
            Self::Rnd => Some("train/rnd_loss"),
            Self::Ex2 => Some("train/ex2_loss"),
            Self::Density => Some("train/density_nll"),
            Self::None | Self::Counts => None,
        }
    }
}

/// The bonus keys of a learner's config (a view, checked in one place).
#[derive(Clone, Copy, Debug)]
pub struct BonusSettings<'a> {
    /// Which bonus.
    pub kind: ExplorationBonus,
    /// Weight `c_I` of the intrinsic advantages.
    pub intrinsic_coef: f64,
    /// Weight `c_E` of the extrinsic advantages (with a bonus only).
    pub extrinsic_coef: f64,
    /// Discount of the intrinsic return.
    pub gamma: f64,
    /// Output width of the target and predictor networks.
    pub output_dim: usize,
    /// Hidden widths of the target, predictor and intrinsic value networks.
    pub hidden: &'a [usize],
    /// Adam learning rate of the predictor and the intrinsic value network.
    pub learning_rate: f64,
    /// Bits of the SimHash code the counts use (1 to 64).
    pub count_bits: usize,
}

impl<'a> BonusSettings<'a> {
    /// A replay learner's bonus (added to sampled rewards: no extrinsic weight or intrinsic
    /// discount) of `kind` and weight `intrinsic_coef`, RND's networks `hidden` wide.
    pub fn replay(kind: ExplorationBonus, intrinsic_coef: f64, hidden: &'a [usize]) -> Self {
        Self {
            kind,
            intrinsic_coef,
            extrinsic_coef: 1.0,
            gamma: 0.0,
            output_dim: 64,
            hidden,
            learning_rate: 1e-3,
            count_bits: 16,
        }
    }

    /// These settings with RND's output width and learning rate and the counts' code bits.
    pub fn with_rnd(self, output_dim: usize, learning_rate: f64, count_bits: usize) -> Self {
        Self { output_dim, learning_rate, count_bits, ..self }
    }

    /// Checks the keys, naming them.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.kind == ExplorationBonus::None {
            return Ok(());
        }
        for (name, v) in [("intrinsic_coef", self.intrinsic_coef), ("extrinsic_coef", self.extrinsic_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return Err(format!("intrinsic_gamma must lie in [0, 1), got {}", self.gamma));
        }
        if self.output_dim == 0 || self.hidden.contains(&0) {
            return Err(format!(
                "rnd_output_dim and rnd_hidden_sizes must be positive, got {} and {:?}",
                self.output_dim, self.hidden
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("rnd_learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        if !(1..=64).contains(&self.count_bits) {
            return Err(format!("count_bits must lie in 1..=64, got {}", self.count_bits));
        }
        Ok(())
    }
}

/// Random network distillation: the novelty bonus of states (see the module docs).
pub struct Rnd {
    target: FastMlp,
    predictor: FastMlp,
    adam: fast::Adam,
    obs_stats: RunningMeanStd,
    target_ws: Workspace,
    predictor_ws: Workspace,
    grads: Vec<f32>,
    grad_out: Vec<f32>,
    whitened: Vec<f32>,
    max_batch: usize,
}

impl Rnd {
    /// Networks for `obs_dim`-value states, processed `max_batch` rows at a time.
    pub fn new(obs_dim: usize, s: &BonusSettings<'_>, max_batch: usize, rng: &mut DeepRng) -> Result<Self> {
        let config = critic::relu_mlp(obs_dim, s.hidden, s.output_dim, Activation::Identity);
        let target = critic::build_net(&config, "RND target", rng)?;
        let predictor = critic::build_net(&config, "RND predictor", rng)?;
        let adam = fast::Adam::new(predictor.num_params(), AdamConfig { lr: s.learning_rate, ..AdamConfig::default() })
            .map_err(|e| HarnessError::algorithm("creating the RND optimiser", e))?;
        Ok(Self {
            target_ws: critic::workspace(&target, max_batch, "RND target")?,
            predictor_ws: critic::workspace(&predictor, max_batch, "RND predictor")?,
            grads: predictor.zero_grads(),
            grad_out: vec![0.0; max_batch * s.output_dim],
            whitened: vec![0.0; max_batch * obs_dim],
            obs_stats: RunningMeanStd::new(obs_dim),
            target,
            predictor,
            adam,
            max_batch,
        })
    }

    /// Merges `rows` states into the whitening statistics.
    pub fn observe(&mut self, obs: &[f32]) {
        self.obs_stats.update_batch(obs);
    }

    fn whiten(&mut self, obs: &[f32]) -> usize {
        critic::whiten_rows(&self.obs_stats, obs, &mut self.whitened)
    }

    /// Raw bonuses `‖ĝ(s) − g(s)‖² / d` of the states in `obs`, into `out` (one per row).
    pub fn bonus(&mut self, obs: &[f32], out: &mut [f32]) -> Result<()> {
        let d = self.obs_stats.dim();
        for (chunk, out) in obs.chunks(self.max_batch * d).zip(out.chunks_mut(self.max_batch)) {
            let rows = self.whiten(chunk);
            let x = &self.whitened[..chunk.len()];
            let t = critic::forward(&self.target, x, rows, &mut self.target_ws, "RND target")?;
            let p = critic::forward(&self.predictor, x, rows, &mut self.predictor_ws, "RND predictor")?;
            let k = self.target.output_dim();
            for ((o, t), p) in out.iter_mut().zip(t.chunks_exact(k)).zip(p.chunks_exact(k)) {
                *o = t.iter().zip(p).map(|(t, p)| (p - t) * (p - t)).sum::<f32>() / k as f32;
            }
        }
        Ok(())
    }

    /// The target network, the predictor and its Adam (for checkpoints).
    pub fn parts(&self) -> (&FastMlp, &FastMlp, &fast::Adam) {
        (&self.target, &self.predictor, &self.adam)
    }

    /// [`parts`](Self::parts), mutably (restoring a checkpoint).
    pub fn parts_mut(&mut self) -> (&mut FastMlp, &mut FastMlp, &mut fast::Adam) {
        (&mut self.target, &mut self.predictor, &mut self.adam)
    }

    /// Writes the whitening statistics (exact resume).
    pub fn save_stats(&self, out: &mut SnapshotWriter) {
        self.obs_stats.save_snapshot(out);
    }

    /// Reads what [`save_stats`](Self::save_stats) wrote.
    pub fn load_stats(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        Ok(self.obs_stats.load_snapshot(input)?)
    }

    /// Divides a rollout's bonuses by their standard deviation (see the module docs); all
    /// equal (or one) leaves them as they are.
    pub fn normalize_rewards(rewards: &mut [f32]) {
        let n = rewards.len().max(1) as f64;
        let mean = rewards.iter().map(|&r| f64::from(r)).sum::<f64>() / n;
        let var = rewards.iter().map(|&r| (f64::from(r) - mean).powi(2)).sum::<f64>() / n;
        if var > 0.0 {
            let std = var.sqrt();
            for r in rewards.iter_mut() {
                *r = (f64::from(*r) / std) as f32;
            }
        }
    }

    /// One Adam step of the predictor towards the target on the states in `obs` (at most
    /// `max_batch` rows); returns the distillation loss.
    pub fn train(&mut self, obs: &[f32]) -> Result<f64> {
        let rows = self.whiten(obs);
        let x = &self.whitened[..obs.len()];
        let k = self.target.output_dim();
        let t = critic::forward(&self.target, x, rows, &mut self.target_ws, "RND target")?;
        let p = critic::forward(&self.predictor, x, rows, &mut self.predictor_ws, "RND predictor")?;
        let scale = 1.0 / (rows * k) as f32;
        let mut loss = 0.0f64;
        for ((g, t), p) in self.grad_out[..rows * k].iter_mut().zip(t).zip(p) {
            loss += f64::from((p - t) * (p - t) * scale);
            *g = 2.0 * (p - t) * scale;
        }
        critic::backward(&self.predictor, &mut self.predictor_ws, &self.grad_out[..rows * k], &mut self.grads, "RND")?;
        critic::adam_step(&mut self.adam, &mut self.predictor, &self.grads, "RND predictor")?;
        Ok(loss)
    }
}

/// Where the bonuses come from: RND's prediction error, SimHash visit counts or EX2's
/// discriminator (the on-policy
/// [`IntrinsicCritic`](crate::nets::intrinsic_critic::IntrinsicCritic) and the replay learners' `ReplayBonus` share it).
pub(crate) enum Novelty {
    Rnd(Box<Rnd>),
    Counts(CountBasedBonus),
    Ex2(Box<Ex2>),
    Density(Box<DensityModel>),
}

impl Novelty {
    /// The source `s.kind` names for states of `obs_space` (RND processing `max_batch` rows at a
    /// time); `None` for no bonus.
    pub(crate) fn new(
        obs_space: &Space,
        s: &BonusSettings<'_>,
        max_batch: usize,
        rng: &mut DeepRng,
    ) -> Result<Option<Self>> {
        Ok(Some(match s.kind {
            ExplorationBonus::None => return Ok(None),
            ExplorationBonus::Rnd => Self::Rnd(Box::new(Rnd::new(obs_space.flat_dim(), s, max_batch, rng)?)),
            ExplorationBonus::Counts => {
                let key = StateKey::for_space(obs_space, s.count_bits, rand::RngExt::random(rng))?;
                Self::Counts(CountBasedBonus::new(key, BonusFunction::MbieEb, 1.0)?)
            }
            ExplorationBonus::Ex2 => {
                Self::Ex2(Box::new(Ex2::new(obs_space.flat_dim(), (s.hidden, s.learning_rate), max_batch, rng)?))
            }
            ExplorationBonus::Density => Self::Density(Box::new(DensityModel::new(obs_space.flat_dim(), rng)?)),
        }))
    }

    /// Writes RND's whitening statistics or the visit counts (exact resume).
    pub(crate) fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        match self {
            Self::Rnd(rnd) => rnd.save_stats(out),
            Self::Ex2(ex2) => ex2.save_stats(out),
            Self::Density(density) => density.save_stats(out),
            Self::Counts(counts) => out.str(
                &serde_json::to_string(counts.counts())
                    .map_err(|e| HarnessError::InvalidArgument(format!("saving the visit counts: {e}")))?,
            ),
        }
        Ok(())
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub(crate) fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        match self {
            Self::Rnd(rnd) => rnd.load_stats(input),
            Self::Ex2(ex2) => ex2.load_stats(input),
            Self::Density(density) => density.load_stats(input),
            Self::Counts(counts) => {
                let text = input.string()?;
                let saved: VisitCounts = serde_json::from_str(&text)
                    .map_err(|e| HarnessError::InvalidArgument(format!("the resume state's visit counts: {e}")))?;
                counts.set_counts(saved);
                Ok(())
            }
        }
    }
}
