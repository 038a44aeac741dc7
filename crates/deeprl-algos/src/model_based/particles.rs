//! The learned ensemble ([`crate::nets::ensemble`]) as a planning model (notes §10.3).
//!
//! [`ParticleModel`] puts the ensemble behind the planners' [`DynamicsModel`] trait: a plan's
//! state holds `P` particles, particle `p` is propagated by member `p mod K` for the whole
//! horizon, sampling each next state from that member's Gaussian, and a step's reward is the
//! particles' mean (§10.3's "sample θ, sample s_{t+1}, average the reward over samples";
//! PETS's TS∞ trajectory sampling). Each particle also carries the probability that its
//! episode is still running, multiplied by `1 − p(terminated)` at every step, and earns its
//! reward weighted by it: the expected return under the model's termination predictions, so
//! plans that keep a pole up (or a hopper healthy) score higher than plans that end the episode.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Space};

use crate::harness::{HarnessError, Result};
use crate::nets::critic;
use crate::nets::ensemble::ProbabilisticEnsemble;
use crate::planning::dynamics::{DynamicsModel, Transition};

/// Below this probability of still running, a particle counts as ended.
const MIN_RUNNING: f64 = 1e-3;

/// The ensemble as a planning model over `particles` copies of the state (see the module
/// docs): the model state is `particles × (obs_dim + 1)` values, each particle's observation
/// followed by the probability that its episode is still running; the action is that of the env.
pub struct ParticleModel<'a> {
    ensemble: &'a mut ProbabilisticEnsemble,
    action_space: &'a Space,
    particles: usize,
    /// Draws the next-state noise; `None` propagates the means.
    rng: Option<&'a mut DeepRng>,
    inputs: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    /// N(0, 1) draws for one member's rows.
    noise: Vec<f32>,
    /// Predicted termination probabilities of one member's rows.
    p_done: Vec<f32>,
    /// Particles of each plan row still likely to be running after the step.
    alive: Vec<usize>,
    /// Where row `r` of a member's batch comes from: (plan row, particle).
    origin: Vec<(usize, usize)>,
}

impl<'a> ParticleModel<'a> {
    /// The planning model; `particles` must be a multiple of the ensemble's size.
    pub fn new(
        ensemble: &'a mut ProbabilisticEnsemble,
        action_space: &'a Space,
        particles: usize,
        rng: Option<&'a mut DeepRng>,
    ) -> Result<Self> {
        if particles == 0 || !particles.is_multiple_of(ensemble.len()) {
            return Err(HarnessError::InvalidConfig(format!(
                "particles ({particles}) must be a positive multiple of the ensemble size ({})",
                ensemble.len()
            )));
        }
        if action_space.flat_dim() != ensemble.act_dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "the model takes {}-value actions, the action space {action_space} has {}",
                ensemble.act_dim(),
                action_space.flat_dim()
            )));
        }
        Ok(Self {
            ensemble,
            action_space,
            particles,
            rng,
            inputs: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            noise: Vec::new(),
            p_done: Vec::new(),
            alive: Vec::new(),
            origin: Vec::new(),
        })
    }

    /// The plan start state of an observation: `particles` copies of it.
    pub fn start_state(&self, obs: &[f32]) -> Vec<f64> {
        obs.iter().map(|&v| f64::from(v)).chain([1.0]).collect::<Vec<_>>().repeat(self.particles)
    }
}

impl DynamicsModel for ParticleModel<'_> {
    fn state_dim(&self) -> usize {
        self.particles * (self.ensemble.obs_dim() + 1)
    }

    fn action_space(&self) -> &Space {
        self.action_space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> deeprl_core::Result<Transition> {
        let mut t = [Transition::default()];
        self.step_batch(state, action, next_state, &mut t)?;
        Ok(t[0])
    }

    fn step_batch(
        &mut self,
        states: &[f64],
        actions: &[f64],
        next_states: &mut [f64],
        transitions: &mut [Transition],
    ) -> deeprl_core::Result<()> {
        let (d, m, p) = (self.ensemble.obs_dim(), self.ensemble.act_dim(), self.particles);
        let w = d + 1;
        let n = transitions.len();
        if states.len() != n * p * w || next_states.len() != n * p * w || actions.len() != n * m {
            return Err(CoreError::Shape(format!(
                "particle model step of {n} rows: states {} and next states {} (want {}), actions {} (want {})",
                states.len(),
                next_states.len(),
                n * p * w,
                actions.len(),
                n * m
            )));
        }
        let members = self.ensemble.len();
        let rows = n * p / members;
        let out_dim = d + 1;
        self.inputs.resize(rows * (d + m), 0.0);
        self.mean.resize(rows * out_dim, 0.0);
        self.std.resize(rows * out_dim, 0.0);
        self.p_done.resize(rows, 0.0);
        self.alive.clear();
        self.alive.resize(n, 0);
        transitions.iter_mut().for_each(|t| *t = Transition::default());
        for k in 0..members {
            // Member k carries particles k, k + K, k + 2K, … of every plan row (TS∞).
            self.origin.clear();
            for i in 0..n {
                for particle in (k..p).step_by(members) {
                    self.origin.push((i, particle));
                }
            }
            for (r, &(i, particle)) in self.origin.iter().enumerate() {
                let row = &mut self.inputs[r * (d + m)..(r + 1) * (d + m)];
                let s = &states[(i * p + particle) * w..(i * p + particle) * w + d];
                for (dst, &v) in row[..d].iter_mut().zip(s) {
                    *dst = v as f32;
                }
                for (dst, &v) in row[d..].iter_mut().zip(&actions[i * m..(i + 1) * m]) {
                    *dst = v as f32;
                }
            }
            self.ensemble
                .predict(k, &self.inputs, rows, &mut self.mean, &mut self.std, &mut self.p_done)
                .map_err(|e| CoreError::InvalidArgument(format!("dynamics model: {e}")))?;
            // The sampled change: μ + σ ε, or μ alone when propagating means.
            self.noise.resize(rows * out_dim, 0.0);
            match self.rng.as_deref_mut() {
                Some(rng) => critic::fill_standard_normal(rng, &mut self.noise),
                None => self.noise.iter_mut().for_each(|e| *e = 0.0),
            }
            for (r, &(i, particle)) in self.origin.iter().enumerate() {
                let base = (i * p + particle) * w;
                let running = states[base + d];
                if running < MIN_RUNNING {
                    // Ended (almost surely): the particle stays where it is and earns nothing.
                    next_states[base..base + w].copy_from_slice(&states[base..base + w]);
                    continue;
                }
                let span = r * out_dim..(r + 1) * out_dim;
                let (mu, sd, eps) = (&self.mean[span.clone()], &self.std[span.clone()], &self.noise[span]);
                let change = |j: usize| f64::from(mu[j] + sd[j] * eps[j]);
                for j in 0..d {
                    next_states[base + j] = states[base + j] + change(j);
                }
                // E[r · 1{running}]: this step's reward counts if the episode is running before it.
                transitions[i].reward += running * change(d) / p as f64;
                let still = running * (1.0 - f64::from(self.p_done[r]));
                next_states[base + d] = still;
                self.alive[i] += usize::from(still >= MIN_RUNNING);
            }
        }
        for (t, &alive) in transitions.iter_mut().zip(&self.alive) {
            t.done = alive == 0;
        }
        Ok(())
    }
}
