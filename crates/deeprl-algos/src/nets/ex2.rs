//! EX2 exemplar models (Fu et al. 2017; notes §17.2.4): the density of a state from how easily a
//! classifier tells it apart from the other states the agent has seen. For an exemplar `x*`
//! against states drawn from the agent's distribution `p`, the optimal discriminator of "this is
//! `x*`" satisfies `D*(x*) = 1 / (1 + p(x*))` (for a point mass; the noise added to positives
//! smooths it), so
//!
//! ```text
//! p̂(x*) = (1 − D(x*)) / D(x*),      N̂(x*) = n p̂(x*),      bonus(x*) = 1/√N̂ ∝ exp(logit D(x*) / 2)
//! ```
//!
//! the density turned into a pseudo-count and MBIE-EB's `1/√N` (§17.2.2–17.2.3; the paper's
//! `−log p̂ = logit D` ranks states the same way but, on a log scale, tells a rare state from a
//! common one by a factor of about 3 where this tells them apart by 10 — DQN on DeepSea-10 solved
//! 1 seed of 3 with it). Large where a state is easy to single out, i.e. rare. The amortised model takes the exemplar
//! as an input, one network `D(x*, x)` for every exemplar: each minibatch trains it on positives
//! `(s_i, s_i + ε)` and negatives `(s_i, s_{i+1} + ε)` (the next state of the minibatch stands for
//! a draw from `p`), `ε ~ N(0, σ²)` in whitened coordinates, by binary cross-entropy; the bonus
//! of `s` reads `D(s, s)`, its logit clipped to ±20. Inputs are whitened by running statistics
//! and clipped to ±5, as RND's.

use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::wrappers::RunningMeanStd;
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};
use rand_distr::{Distribution, StandardNormal};

use crate::harness::{HarnessError, Result};
use crate::nets::critic;

/// Standard deviation of the noise on the positive (and negative) partners, whitened units.
const NOISE_STD: f32 = 0.1;

/// The amortised exemplar discriminator (see the module docs).
pub struct Ex2 {
    discriminator: FastMlp,
    adam: fast::Adam,
    obs_stats: RunningMeanStd,
    ws: Workspace,
    grads: Vec<f32>,
    /// `[2 × max_batch, 2d]`: positive pairs, then negative pairs.
    pairs: Vec<f32>,
    grad_out: Vec<f32>,
    whitened: Vec<f32>,
    rng: DeepRng,
    max_batch: usize,
}

impl Ex2 {
    /// A discriminator for `obs_dim`-value states, `hidden` wide and trained by Adam at
    /// `learning_rate`, `max_batch` states at a time; its noise drawn from a generator split off
    /// `rng`.
    pub fn new(
        obs_dim: usize,
        (hidden, learning_rate): (&[usize], f64),
        max_batch: usize,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let config = critic::relu_mlp(2 * obs_dim, hidden, 1, Activation::Identity);
        let discriminator = critic::build_net(&config, "EX2 discriminator", rng)?;
        let adam =
            fast::Adam::new(discriminator.num_params(), AdamConfig { lr: learning_rate, ..AdamConfig::default() })
                .map_err(|e| HarnessError::algorithm("creating the EX2 optimiser", e))?;
        use rand::SeedableRng;
        Ok(Self {
            ws: critic::workspace(&discriminator, 2 * max_batch, "EX2 discriminator")?,
            grads: discriminator.zero_grads(),
            pairs: vec![0.0; 2 * max_batch * 2 * obs_dim],
            grad_out: vec![0.0; 2 * max_batch],
            whitened: vec![0.0; max_batch * obs_dim],
            obs_stats: RunningMeanStd::new(obs_dim),
            rng: DeepRng::seed_from_u64(rand::RngExt::random(rng)),
            discriminator,
            adam,
            max_batch,
        })
    }

    /// Merges states into the whitening statistics.
    pub fn observe(&mut self, obs: &[f32]) {
        self.obs_stats.update_batch(obs);
    }

    fn whiten(&mut self, obs: &[f32]) -> usize {
        critic::whiten_rows(&self.obs_stats, obs, &mut self.whitened)
    }

    /// Bonuses `exp(logit D(s, s) / 2)` of the states in `obs`, into `out` (one per row).
    pub fn bonus(&mut self, obs: &[f32], out: &mut [f32]) -> Result<()> {
        let d = self.obs_stats.dim();
        for (chunk, out) in obs.chunks(self.max_batch * d).zip(out.chunks_mut(self.max_batch)) {
            let rows = self.whiten(chunk);
            for (pair, x) in self.pairs.chunks_exact_mut(2 * d).zip(self.whitened.chunks_exact(d)).take(rows) {
                pair[..d].copy_from_slice(x);
                pair[d..].copy_from_slice(x);
            }
            let logits = critic::forward(&self.discriminator, &self.pairs[..rows * 2 * d], rows, &mut self.ws, "EX2")?;
            for (o, &z) in out.iter_mut().zip(logits) {
                *o = (0.5 * z.clamp(-20.0, 20.0)).exp();
            }
        }
        Ok(())
    }

    /// One Adam step of the discriminator on the states in `obs` (at most `max_batch` rows, at
    /// least 2); returns the mean binary cross-entropy.
    pub fn train(&mut self, obs: &[f32]) -> Result<f64> {
        let rows = self.whiten(obs);
        if rows < 2 {
            return Ok(0.0);
        }
        let d = self.obs_stats.dim();
        for i in 0..2 * rows {
            // Rows 0..rows pair s_i with a noisy copy; rows..2·rows with the next state's.
            let (anchor, partner) = if i < rows { (i, i) } else { (i - rows, (i - rows + 1) % rows) };
            let pair = &mut self.pairs[i * 2 * d..(i + 1) * 2 * d];
            pair[..d].copy_from_slice(&self.whitened[anchor * d..(anchor + 1) * d]);
            for (p, &x) in pair[d..].iter_mut().zip(&self.whitened[partner * d..(partner + 1) * d]) {
                let noise: f32 = StandardNormal.sample(&mut self.rng);
                *p = x + NOISE_STD * noise;
            }
        }
        let n = 2 * rows;
        let logits = critic::forward(&self.discriminator, &self.pairs[..n * 2 * d], n, &mut self.ws, "EX2")?;
        let mut loss = 0.0f64;
        for (i, (g, &z)) in self.grad_out[..n].iter_mut().zip(logits).enumerate() {
            let label = if i < rows { 1.0 } else { 0.0 };
            // BCE with logits: softplus(z) − y z, gradient σ(z) − y.
            let softplus = if z > 0.0 { z + (-z).exp().ln_1p() } else { z.exp().ln_1p() };
            loss += f64::from(softplus - label * z) / n as f64;
            *g = (1.0 / (1.0 + (-z).exp()) - label) / n as f32;
        }
        critic::backward(&self.discriminator, &mut self.ws, &self.grad_out[..n], &mut self.grads, "EX2")?;
        critic::adam_step(&mut self.adam, &mut self.discriminator, &self.grads, "EX2 discriminator")?;
        Ok(loss)
    }

    /// The discriminator and its Adam (for checkpoints).
    pub fn parts(&self) -> (&FastMlp, &fast::Adam) {
        (&self.discriminator, &self.adam)
    }

    /// [`parts`](Self::parts), mutably (restoring a checkpoint).
    pub fn parts_mut(&mut self) -> (&mut FastMlp, &mut fast::Adam) {
        (&mut self.discriminator, &mut self.adam)
    }

    /// Writes the whitening statistics and the noise generator (exact resume).
    pub fn save_stats(&self, out: &mut SnapshotWriter) {
        self.obs_stats.save_snapshot(out);
        out.rng(&self.rng);
    }

    /// Reads what [`save_stats`](Self::save_stats) wrote.
    pub fn load_stats(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.obs_stats.load_snapshot(input)?;
        self.rng = input.rng()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    #[test]
    fn the_bonus_of_a_common_state_matches_the_optimal_discriminator_and_a_rare_one_is_larger() {
        // States are one-hot over 3 cells: rows 0–17 of each minibatch are cell 0, row 18 cell
        // 1, row 19 cell 2. Cell 0's negatives are the next row: 17 of its 18 are cell 0 again,
        // so the optimal D(0, 0) is 18 / (18 + 17) and the bonus √(D / (1 − D)) = √(18/17).
        // A rare cell's negatives are never itself: its D tends to 1 and its bonus grows.
        let mut ex2 = Ex2::new(3, (&[32, 32], 1e-3), 20, &mut rng_from_seed(0)).unwrap();
        let one_hot = |c: usize| (0..3).map(|i| f32::from(u8::from(i == c))).collect::<Vec<f32>>();
        let batch: Vec<f32> = (0..20).flat_map(|i| one_hot(if i < 18 { 0 } else { i - 17 })).collect();
        ex2.observe(&batch);
        let losses: Vec<f64> = (0..400).map(|_| ex2.train(&batch).unwrap()).collect();
        assert!(losses[399] < losses[0], "BCE {} → {}", losses[0], losses[399]);
        let mut b = vec![0.0; 2];
        ex2.bonus(&[one_hot(0), one_hot(1)].concat(), &mut b).unwrap();
        let optimal = (18.0f32 / 17.0).sqrt();
        assert!((b[0] - optimal).abs() < 0.05, "common cell's bonus {} against √(18/17) = {optimal}", b[0]);
        assert!(b[1] > 3.0 * b[0], "bonuses: common {}, rare {}", b[0], b[1]);
    }
}
