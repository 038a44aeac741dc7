//! Pseudo-counts from a learned density model (Bellemare et al., 2016; notes §17.2.2): fit a
//! density `p_θ(s)` to the states seen, and read how many times a state has effectively been
//! seen from how much one more sight of it would raise its density. With `p' = p_θ'(s)` the
//! *recoding* density, the model's density after one more update on `s`,
//!
//! ```text
//! N̂(s) = p(s) (1 − p'(s)) / (p'(s) − p(s))  ≈  1 / (p'(s)/p(s) − 1)   (p ≪ 1)
//! bonus(s) = 1 / √(N̂(s) + 0.01)                                       (MBIE-EB's 1/√N)
//! ```
//!
//! the second form being the one that carries over to densities of continuous states, where
//! `p` is not a probability. The model is a mixture of [`COMPONENTS`] diagonal Gaussians over
//! whitened states (running statistics, clipped to ±5 as RND's):
//!
//! - its weights are smoothed soft counts, `π_k = (c_k + 1) / (n + K)`, each state adding its
//!   responsibilities `r_k(s)` to `c_k` (online EM's weight update), so for a state inside one
//!   component `p'/p − 1 ≈ 1/c_k − 1/n` and `N̂` is that component's count, as §17.2.2 asks of
//!   a density model (learning-positive, and a count where states repeat);
//! - its means and log standard deviations follow gradient ascent on each minibatch's mean
//!   log-likelihood; in the recoding step `s` moves them by its share of a minibatch step. A
//!   state outside everything seen has a large log-likelihood gradient, so that step raises its
//!   density a lot: a small `N̂` even when the nearest component's count is large.
//!
//! The recoding density is computed exactly (the mixture is small enough to update and
//! re-evaluate per state); the model itself is unchanged by a bonus.

use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::wrappers::RunningMeanStd;
use rand_distr::{Distribution, StandardNormal};

use crate::harness::{HarnessError, Result};
use crate::nets::critic;

/// Mixture components.
pub const COMPONENTS: usize = 16;
/// Step size of the gradient ascent of the means and log standard deviations.
pub const STEP_SIZE: f32 = 0.05;
/// Bounds of the components' log standard deviations (whitened units).
const LOG_STD_RANGE: (f32, f32) = (-4.0, 2.0);
/// ½ log 2π.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// A diagonal Gaussian mixture: `K` soft counts (and their total), `K × d` means and log σ,
/// with `1/σ` and each component's `Σ log σ` cached (refreshed after every update).
#[derive(Clone, Debug, PartialEq)]
struct Mixture {
    counts: Vec<f64>,
    total: f64,
    means: Vec<f32>,
    log_stds: Vec<f32>,
    inv_stds: Vec<f32>,
    log_std_sums: Vec<f32>,
}

/// `log N(x; μ, σ)` of one diagonal Gaussian from `(x − μ)/σ` and `Σ log σ`.
fn log_normal(sq_sum: f32, log_std_sum: f32, d: usize) -> f32 {
    -0.5 * sq_sum - log_std_sum - d as f32 * HALF_LN_2PI
}

impl Mixture {
    fn new(means: Vec<f32>, k: usize) -> Self {
        let n = means.len();
        let mut m = Self {
            counts: vec![0.0; k],
            total: 0.0,
            means,
            log_stds: vec![0.0; n],
            inv_stds: vec![1.0; n],
            log_std_sums: vec![0.0; k],
        };
        m.refresh();
        m
    }

    fn refresh(&mut self) {
        let d = self.means.len() / self.counts.len();
        for (inv, ls) in self.inv_stds.iter_mut().zip(&self.log_stds) {
            *inv = (-ls).exp();
        }
        for (sum, ls) in self.log_std_sums.iter_mut().zip(self.log_stds.chunks_exact(d)) {
            *sum = ls.iter().sum();
        }
    }

    /// `log π_k` of component `k` with `extra` added to its count and `extra_total` to the total.
    fn log_weight(&self, k: usize, extra: f64, extra_total: f64) -> f32 {
        ((self.counts[k] + extra + 1.0).ln() - (self.total + extra_total + self.counts.len() as f64).ln()) as f32
    }

    /// `log p(x)`, and the components' log joint `log π_k + log N(x; μ_k, σ_k)` into `joint`.
    fn log_density(&self, x: &[f32], joint: &mut [f32]) -> f32 {
        let d = x.len();
        for (k, j) in joint.iter_mut().enumerate() {
            let (mu, inv) = (&self.means[k * d..(k + 1) * d], &self.inv_stds[k * d..(k + 1) * d]);
            let sq: f32 = x.iter().zip(mu).zip(inv).map(|((&x, &m), &i)| ((x - m) * i).powi(2)).sum();
            *j = self.log_weight(k, 0.0, 0.0) + log_normal(sq, self.log_std_sums[k], d);
        }
        log_sum_exp(joint)
    }

    /// The recoding density `log p'(x)`: the mixture after [`update`](Self::update) on `x`
    /// alone with step `share`, evaluated at `x` without building it (`joint`, `log_p` from
    /// [`log_density`](Self::log_density); `joint` is overwritten).
    fn recoded_log_density(&self, x: &[f32], joint: &mut [f32], log_p: f32, share: f32) -> f32 {
        let d = x.len();
        for (k, j) in joint.iter_mut().enumerate() {
            let r = (*j - log_p).exp();
            let (mut sq, mut log_std_sum) = (0.0f32, 0.0f32);
            for i in k * d..(k + 1) * d {
                let u = (x[i - k * d] - self.means[i]) * self.inv_stds[i];
                let mean = self.means[i] + share * r * u * self.inv_stds[i];
                let ls = (self.log_stds[i] + share * r * (u * u - 1.0)).clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
                sq += ((x[i - k * d] - mean) * (-ls).exp()).powi(2);
                log_std_sum += ls;
            }
            *j = self.log_weight(k, f64::from(r), 1.0) + log_normal(sq, log_std_sum, d);
        }
        log_sum_exp(joint)
    }

    /// Adds `scale · ∇ log p(x)` over the means and log σ to `grad`, and `r_k(x)` to its
    /// counts, given `joint` and `log_p` from [`log_density`](Self::log_density).
    fn add_gradient(&self, x: &[f32], (joint, log_p): (&[f32], f32), scale: f32, grad: &mut Mixture) {
        let d = x.len();
        for (k, &jk) in joint.iter().enumerate() {
            // Responsibility r_k; ∂/∂μ = r_k u/σ, ∂/∂log σ = r_k (u² − 1).
            let r = (jk - log_p).exp();
            grad.counts[k] += f64::from(r);
            for j in k * d..(k + 1) * d {
                let u = (x[j - k * d] - self.means[j]) * self.inv_stds[j];
                grad.means[j] += scale * r * u * self.inv_stds[j];
                grad.log_stds[j] += scale * r * (u * u - 1.0);
            }
        }
    }

    /// Adds the states' responsibilities in `g` to the counts (`rows` states), and takes
    /// `step` along `g`'s shape gradient, log σ kept in [`LOG_STD_RANGE`].
    fn update(&mut self, g: &Mixture, rows: f64, step: f32) {
        for (c, r) in self.counts.iter_mut().zip(&g.counts) {
            *c += r;
        }
        self.total += rows;
        for (p, g) in self.means.iter_mut().zip(&g.means) {
            *p += step * g;
        }
        for (p, g) in self.log_stds.iter_mut().zip(&g.log_stds) {
            *p = (*p + step * g).clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
        }
        self.refresh();
    }

    fn clear(&mut self) {
        self.counts.iter_mut().for_each(|v| *v = 0.0);
        self.total = 0.0;
        self.means.iter_mut().chain(&mut self.log_stds).for_each(|v| *v = 0.0);
    }
}

fn log_sum_exp(values: &[f32]) -> f32 {
    let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    max + values.iter().map(|v| (v - max).exp()).sum::<f32>().ln()
}

/// The mixture density model and its pseudo-counts (see the module docs).
pub struct DensityModel {
    mixture: Mixture,
    obs_stats: RunningMeanStd,
    /// Rows of the last training minibatch: a state's share of a shape step is `1/rows`.
    batch_rows: usize,
    whitened: Vec<f32>,
    joint: Vec<f32>,
    grad: Mixture,
}

impl DensityModel {
    /// A mixture over `obs_dim`-value states, its means drawn from `rng` (standard normal, in
    /// whitened units), every count 0.
    pub fn new(obs_dim: usize, rng: &mut DeepRng) -> Result<Self> {
        if obs_dim == 0 {
            return Err(HarnessError::InvalidArgument("a density model needs states of at least 1 value".into()));
        }
        let n = COMPONENTS * obs_dim;
        let means = (0..n).map(|_| StandardNormal.sample(rng)).collect();
        let mixture = Mixture::new(means, COMPONENTS);
        let mut grad = mixture.clone();
        grad.clear();
        Ok(Self {
            grad,
            mixture,
            obs_stats: RunningMeanStd::new(obs_dim),
            batch_rows: 1,
            whitened: Vec::new(),
            joint: vec![0.0; COMPONENTS],
        })
    }

    /// Merges states into the whitening statistics.
    pub fn observe(&mut self, obs: &[f32]) {
        self.obs_stats.update_batch(obs);
    }

    fn whiten(&mut self, obs: &[f32]) -> usize {
        self.whitened.resize(obs.len(), 0.0);
        critic::whiten_rows(&self.obs_stats, obs, &mut self.whitened)
    }

    /// Pseudo-counts `N̂(s) = 1 / (p'(s)/p(s) − 1)` of the states in `obs`, into `out`: each
    /// from the recoding density after one more update on that state alone, the model itself
    /// unchanged.
    pub fn pseudo_counts(&mut self, obs: &[f32], out: &mut [f32]) -> Result<()> {
        let rows = self.whiten(obs);
        let d = self.obs_stats.dim();
        let share = STEP_SIZE / self.batch_rows as f32;
        for (i, o) in out.iter_mut().enumerate().take(rows) {
            let x = &self.whitened[i * d..(i + 1) * d];
            let log_p = self.mixture.log_density(x, &mut self.joint);
            // §17.2.2 with p ≪ 1: N̂ = 1 / (p'/p − 1).
            let gain = self.mixture.recoded_log_density(x, &mut self.joint, log_p, share) - log_p;
            *o = 1.0 / gain.exp_m1().max(1e-12);
            if !o.is_finite() {
                return Err(HarnessError::InvalidArgument("the density model's pseudo-count is not finite".into()));
            }
        }
        Ok(())
    }

    /// Bonuses `1/√(N̂(s) + 0.01)` of the states in `obs`, into `out` (one per row).
    pub fn bonus(&mut self, obs: &[f32], out: &mut [f32]) -> Result<()> {
        self.pseudo_counts(obs, out)?;
        for o in out.iter_mut() {
            *o = 1.0 / (*o + 0.01).sqrt();
        }
        Ok(())
    }

    /// One update on the states in `obs`: their responsibilities added to the counts and a
    /// gradient step on their mean log-likelihood; returns their mean negative log-likelihood
    /// (whitened units) before it.
    pub fn train(&mut self, obs: &[f32]) -> Result<f64> {
        let rows = self.whiten(obs);
        if rows == 0 {
            return Ok(0.0);
        }
        let d = self.obs_stats.dim();
        self.grad.clear();
        let mut nll = 0.0f64;
        for i in 0..rows {
            let x = &self.whitened[i * d..(i + 1) * d];
            let log_p = self.mixture.log_density(x, &mut self.joint);
            nll -= f64::from(log_p) / rows as f64;
            self.mixture.add_gradient(x, (&self.joint, log_p), 1.0 / rows as f32, &mut self.grad);
        }
        if !nll.is_finite() {
            return Err(HarnessError::InvalidArgument("the density model's log-likelihood is not finite".into()));
        }
        self.mixture.update(&self.grad, rows as f64, STEP_SIZE);
        self.batch_rows = rows;
        Ok(nll)
    }

    /// Writes the mixture and the whitening statistics (exact resume).
    pub fn save_stats(&self, out: &mut SnapshotWriter) {
        self.obs_stats.save_snapshot(out);
        out.f64s(&self.mixture.counts);
        out.f64(self.mixture.total);
        out.f32s(&self.mixture.means);
        out.f32s(&self.mixture.log_stds);
        out.usize(self.batch_rows);
    }

    /// Reads what [`save_stats`](Self::save_stats) wrote.
    pub fn load_stats(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.obs_stats.load_snapshot(input)?;
        input.f64s_into(&mut self.mixture.counts, "the density model's counts")?;
        self.mixture.total = input.f64()?;
        input.f32s_into(&mut self.mixture.means, "the density model's means")?;
        input.f32s_into(&mut self.mixture.log_stds, "the density model's log standard deviations")?;
        self.mixture.refresh();
        self.batch_rows = input.usize()?.max(1);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    #[test]
    fn the_gradient_matches_finite_differences_and_repeated_sights_raise_the_count() {
        let model = DensityModel::new(2, &mut rng_from_seed(3)).unwrap();
        let mix = model.mixture.clone();
        let x = [0.3f32, -0.8];
        let mut joint = vec![0.0; COMPONENTS];
        let log_p = mix.log_density(&x, &mut joint);
        let mut grad = mix.clone();
        grad.clear();
        mix.add_gradient(&x, (&joint, log_p), 1.0, &mut grad);
        let h = 1e-3f32;
        for (which, i) in [(0, 3), (1, 5), (0, 0), (1, 30)] {
            let bump = |delta: f32| {
                let mut m = mix.clone();
                [&mut m.means, &mut m.log_stds][which][i] += delta;
                m.refresh();
                m.log_density(&x, &mut [0.0; COMPONENTS])
            };
            let numeric = (bump(h) - bump(-h)) / (2.0 * h);
            let analytic = [&grad.means, &grad.log_stds][which][i];
            assert!((numeric - analytic).abs() < 2e-3, "parameter {which}/{i}: {analytic} vs {numeric}");
        }
        assert!((grad.counts.iter().sum::<f64>() - 1.0).abs() < 1e-5, "responsibilities sum to 1");
        // The recoding density evaluated in place equals the updated mixture's.
        let mut stepped = mix.clone();
        stepped.update(&grad, 1.0, 0.01);
        let want = stepped.log_density(&x, &mut [0.0; COMPONENTS]);
        let mut j = joint.clone();
        let got = mix.recoded_log_density(&x, &mut j, log_p, 0.01);
        assert!((got - want).abs() < 1e-4 && got > log_p, "recoded {got} vs {want} (before {log_p})");
        // Repeated sights of one state raise its pseudo-count (10 sights: about 128; 50: 169).
        let mut model = DensityModel::new(1, &mut rng_from_seed(0)).unwrap();
        model.observe(&[1.0, -1.0]);
        let state = [0.2f32];
        let mut counts = Vec::new();
        for n in 1..=50 {
            model.train(&state).unwrap();
            if n % 10 == 0 {
                let mut c = [0.0f32];
                model.pseudo_counts(&state, &mut c).unwrap();
                counts.push(c[0]);
            }
        }
        assert!(counts[4] > 1.2 * counts[0] && counts[0] > 10.0, "pseudo-counts every 10 sights: {counts:?}");
    }

    #[test]
    fn a_state_seen_often_earns_a_larger_pseudo_count_and_a_smaller_bonus_than_a_rare_one() {
        let mut model = DensityModel::new(2, &mut rng_from_seed(0)).unwrap();
        let mut rng = rng_from_seed(1);
        // 95% of states near (0, 0), 5% near (3, 3).
        let batch = |rng: &mut DeepRng| -> Vec<f32> {
            (0..64)
                .flat_map(|i| {
                    let c = if i % 20 == 0 { 3.0 } else { 0.0 };
                    let (a, b): (f32, f32) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
                    [c + 0.3 * a, c + 0.3 * b]
                })
                .collect()
        };
        let mut counts = [0.0f32; 2];
        let probe = [0.0, 0.0, 3.0, 3.0];
        let mut history = Vec::new();
        for step in 0..2000 {
            let b = batch(&mut rng);
            model.observe(&b);
            model.train(&b).unwrap();
            if step % 500 == 499 {
                model.pseudo_counts(&probe, &mut counts).unwrap();
                history.push(counts);
            }
        }
        let mut bonus = [0.0f32; 2];
        model.bonus(&probe, &mut bonus).unwrap();
        let mut far = [0.0f32];
        model.pseudo_counts(&[-4.0, 4.0], &mut far).unwrap();
        eprintln!("pseudo-counts (common, rare) every 500 steps: {history:?}; bonuses {bonus:?}; unseen {far:?}");
        // About 1,450 against 590 and 3.9 for a state never seen: the shape step caps the counts
        // of states seen thousands of times, and is what singles out a novel one.
        assert!(counts[0] > 2.0 * counts[1], "common {} vs rare {}", counts[0], counts[1]);
        assert!(history[3][0] > history[0][0], "the common state's count grows: {history:?}");
        assert!(bonus[1] > 1.4 * bonus[0], "bonuses: common {}, rare {}", bonus[0], bonus[1]);
        assert!(far[0] < 0.01 * counts[1], "unseen {} vs rare {}", far[0], counts[1]);
    }
}
