//! Experts: oracles that label observations with actions (notes §2.2, step 3).
//!
//! An [`ExpertPolicy`] answers "what would you do here?" for any observation; DAgger asks it
//! about the states the learner visits. Implementations: [`AgentExpert`] (any trained
//! [`Agent`], acting deterministically), [`FnExpert`] (a closure) and the scripted
//! [`CartPoleExpert`], a linear state-feedback controller that balances CartPole-v1 for the
//! full 500 steps. Experts that also give log π*(a|s) implement [`ExpertLogProb`], which the
//! imitation reward of §2.4 needs.

use deeprl_core::{Action, Space};

use crate::harness::{Agent, HarnessError, Result};

/// An expert oracle: labels an observation with the expert's action.
pub trait ExpertPolicy {
    /// The expert's action for observation `obs`.
    fn label(&mut self, obs: &[f32]) -> Result<Action>;
}

/// An expert whose policy has a log-probability log π*(a|s) (for the imitation reward, §2.4).
pub trait ExpertLogProb {
    /// log π*(`action` | `obs`).
    fn log_prob(&mut self, obs: &[f32], action: &Action) -> Result<f64>;
}

/// A trained [`Agent`] as an expert: its deterministic action (`act(obs, true)`).
pub struct AgentExpert<'a> {
    agent: &'a mut dyn Agent,
}

impl<'a> AgentExpert<'a> {
    /// Wraps `agent`.
    pub fn new(agent: &'a mut dyn Agent) -> Self {
        Self { agent }
    }
}

impl ExpertPolicy for AgentExpert<'_> {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        self.agent.act(obs, true)
    }
}

/// A trained agent the expert owns (DAgger's expert loaded from a run directory).
impl ExpertPolicy for Box<dyn Agent> {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        self.act(obs, true)
    }
}

/// A closure as an expert (scripted controllers, lookup tables).
pub struct FnExpert<F> {
    label: F,
}

impl<F: FnMut(&[f32]) -> Result<Action>> FnExpert<F> {
    /// An expert that answers with `label(obs)`.
    pub fn new(label: F) -> Self {
        Self { label }
    }
}

impl<F: FnMut(&[f32]) -> Result<Action>> ExpertPolicy for FnExpert<F> {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        (self.label)(obs)
    }
}

/// Counts the labels asked of an expert (every call to [`ExpertPolicy::label`] counts).
pub struct CountingExpert<'a> {
    expert: &'a mut dyn ExpertPolicy,
    labels: usize,
}

impl<'a> CountingExpert<'a> {
    /// Wraps `expert` with a zero count.
    pub fn new(expert: &'a mut dyn ExpertPolicy) -> Self {
        Self { expert, labels: 0 }
    }

    /// Number of labels given so far.
    pub fn labels(&self) -> usize {
        self.labels
    }
}

impl ExpertPolicy for CountingExpert<'_> {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        self.labels += 1;
        self.expert.label(obs)
    }
}

/// A scripted CartPole-v1 expert: push right (action 1) when the linear feedback
/// `u = k·[x, ẋ, θ, θ̇]` is positive, else left.
///
/// With the default gains it balances every start state of CartPole-v1 for the full 500 steps
/// (asserted in the tests). As a stochastic policy for log-probabilities it is the logistic
/// π*(1|s) = σ(u / temperature), whose mode is the action [`label`](ExpertPolicy::label) gives.
#[derive(Clone, Debug, PartialEq)]
pub struct CartPoleExpert {
    gains: [f64; 4],
    temperature: f64,
}

impl Default for CartPoleExpert {
    fn default() -> Self {
        // All gains positive: lean right → push right; cart right of centre → push right first,
        // which tips the pole left so the following pushes bring the cart back.
        Self { gains: [0.5, 1.0, 20.0, 3.0], temperature: 0.1 }
    }
}

impl CartPoleExpert {
    /// The expert with the default gains and temperature 0.1.
    pub fn new() -> Self {
        Self::default()
    }

    /// An expert with feedback gains `[k_x, k_ẋ, k_θ, k_θ̇]`.
    pub fn with_gains(gains: [f64; 4]) -> Self {
        Self { gains, ..Self::default() }
    }

    /// Sets the temperature of the logistic policy used for log-probabilities (> 0).
    pub fn with_temperature(mut self, temperature: f64) -> Result<Self> {
        if !(temperature.is_finite() && temperature > 0.0) {
            return Err(HarnessError::InvalidArgument(format!(
                "CartPoleExpert: temperature {temperature} must be finite and > 0"
            )));
        }
        self.temperature = temperature;
        Ok(self)
    }

    /// The feedback gains.
    pub fn gains(&self) -> [f64; 4] {
        self.gains
    }

    /// The feedback value `u = k·obs`.
    pub fn feedback(&self, obs: &[f32]) -> Result<f64> {
        if obs.len() != 4 {
            return Err(HarnessError::InvalidArgument(format!(
                "CartPoleExpert: expected a 4-value CartPole observation, got {} values",
                obs.len()
            )));
        }
        Ok(self.gains.iter().zip(obs).map(|(k, o)| k * f64::from(*o)).sum())
    }
}

impl ExpertPolicy for CartPoleExpert {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        Ok(Action::Discrete(usize::from(self.feedback(obs)? > 0.0)))
    }
}

impl ExpertLogProb for CartPoleExpert {
    fn log_prob(&mut self, obs: &[f32], action: &Action) -> Result<f64> {
        let z = self.feedback(obs)? / self.temperature;
        match action {
            Action::Discrete(1) => Ok(log_sigmoid(z)),
            Action::Discrete(0) => Ok(log_sigmoid(-z)),
            other => Err(HarnessError::InvalidArgument(format!(
                "CartPoleExpert: action {other} is not in {}",
                Space::Discrete(2)
            ))),
        }
    }
}

/// log σ(z) = −softplus(−z), with softplus(x) = max(x, 0) + ln(1 + e^(−|x|)) (no overflow).
pub fn log_sigmoid(z: f64) -> f64 {
    -((-z).max(0.0) + (-z.abs()).exp().ln_1p())
}
