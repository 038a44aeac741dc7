//! Model-predictive path integral control (Williams et al. 2017), a soft relative of CEM
//! (notes §9.3): perturb the nominal sequence with Gaussian noise `ε ~ N(0, σ²)`,
//! simulate, and move the nominal by the return-weighted average perturbation with
//! weights `exp((R_k − max R) / λ)`.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Result, Space};
use rand::SeedableRng;

use super::dynamics::DynamicsModel;
use super::shooting::{ActionDomain, PopulationEvaluator, SequenceOptimizer, check_model_action_dim, standard_normal};

/// Settings of [`Mppi`].
#[derive(Clone, Debug, PartialEq)]
pub struct MppiOptions {
    /// Planning horizon.
    pub horizon: usize,
    /// Perturbed sequences per iteration.
    pub samples: usize,
    /// Update rounds per optimisation (1 is the classic MPPI).
    pub iterations: usize,
    /// Temperature `λ > 0`: small values follow the best sample, large ones average.
    pub temperature: f64,
    /// Noise standard deviation `σ`, as a fraction of each coordinate's half range.
    pub noise_std: f64,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for MppiOptions {
    fn default() -> Self {
        Self { horizon: 30, samples: 200, iterations: 1, temperature: 1.0, noise_std: 0.5, seed: 0 }
    }
}

/// MPPI over a bounded Box action space.
#[derive(Clone, Debug)]
pub struct Mppi {
    options: MppiOptions,
    domain: ActionDomain,
    mean: Vec<f64>,
    sequences: Vec<f64>,
    returns: Vec<f64>,
    rng: DeepRng,
    evaluator: PopulationEvaluator,
}

impl Mppi {
    /// An MPPI planner for a bounded Box `action_space`.
    pub fn new(action_space: &Space, options: MppiOptions) -> Result<Self> {
        let o = &options;
        if o.horizon == 0
            || o.samples == 0
            || o.iterations == 0
            || !(o.temperature > 0.0 && o.temperature.is_finite())
            || !(o.noise_std > 0.0 && o.noise_std.is_finite())
        {
            return Err(CoreError::InvalidArgument(format!(
                "MPPI options: need horizon, samples, iterations ≥ 1 and finite temperature, noise_std > 0, got {o:?}"
            )));
        }
        let domain = ActionDomain::from_space(action_space, "MPPI", false)?;
        let m = domain.dim();
        let mut mppi = Self {
            rng: DeepRng::seed_from_u64(options.seed),
            mean: vec![0.0; options.horizon * m],
            sequences: vec![0.0; options.samples * options.horizon * m],
            returns: vec![0.0; options.samples],
            domain,
            options,
            evaluator: PopulationEvaluator::default(),
        };
        mppi.reset();
        Ok(mppi)
    }
}

impl SequenceOptimizer for Mppi {
    fn horizon(&self) -> usize {
        self.options.horizon
    }

    fn action_dim(&self) -> usize {
        self.domain.dim()
    }

    fn optimize<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, state: &[f64]) -> Result<f64> {
        let m = self.domain.dim();
        check_model_action_dim("MPPI", model.action_dim(), m)?;
        let (horizon, samples) = (self.options.horizon, self.options.samples);
        let len = horizon * m;
        for _ in 0..self.options.iterations {
            for k in 0..samples {
                for i in 0..len {
                    let sigma = self.options.noise_std * self.domain.half_range(i % m);
                    let v = self.mean[i] + sigma * standard_normal(&mut self.rng);
                    self.sequences[k * len + i] = self.domain.clamp(i % m, v);
                }
            }
            // Sample 0 is the nominal itself.
            self.sequences[..len].copy_from_slice(&self.mean);
            self.evaluator.evaluate(model, state, &self.sequences, horizon, &mut self.returns)?;
            let best = self.returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if !best.is_finite() {
                return Err(CoreError::InvalidArgument("MPPI: every sampled return is non-finite".into()));
            }
            // w_k ∝ exp((R_k − max R)/λ); the nominal moves to the weighted mean of the
            // (clipped) samples, i.e. by the weighted mean perturbation.
            let mut total = 0.0;
            for r in self.returns.iter_mut() {
                *r = if r.is_finite() { ((*r - best) / self.options.temperature).exp() } else { 0.0 };
                total += *r;
            }
            for i in 0..len {
                let mut s = 0.0;
                for k in 0..samples {
                    s += self.returns[k] * self.sequences[k * len + i];
                }
                self.mean[i] = s / total;
            }
        }
        let mut ret = [0.0];
        self.evaluator.evaluate(model, state, &self.mean, horizon, &mut ret)?;
        Ok(ret[0])
    }

    fn plan(&self) -> &[f64] {
        &self.mean
    }

    fn shift(&mut self) {
        let m = self.domain.dim();
        let len = self.mean.len();
        self.mean.copy_within(m.., 0);
        if len >= 2 * m {
            self.mean.copy_within(len - 2 * m..len - m, len - m);
        }
    }

    fn reset(&mut self) {
        let m = self.domain.dim();
        for (i, v) in self.mean.iter_mut().enumerate() {
            *v = self.domain.clamp(i % m, 0.0);
        }
    }
}
