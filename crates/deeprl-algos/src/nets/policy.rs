//! The stochastic policy and value networks shared by the policy-gradient algorithms.
//!
//! [`PolicyNet`] is an MLP from observations to the parameters of an action distribution:
//!
//! - `Discrete(n)` → logits of a [`Categorical`] over `n` actions;
//! - `Box` → the mean of a [`DiagGaussian`] with a state-independent log-std parameter
//!   (`{prefix}.log_std`, initialised to 0), as in PPO/A2C practice.
//!
//! Its parameters live in a caller's [`ParamStore`] under a prefix (`pi.0.weight`, ...,
//! `pi.log_std`), so an algorithm can put policy and value function in one store or two.
//! Losses go through [`PolicyNet::distribution`] (candle tensors, autograd); rollouts go
//! through a [`PolicySnapshot`], a host copy of the weights taken once per rollout (the policy
//! is fixed while it collects) that acts without building any tensor.
//!
//! Flat actions: one `f32` per discrete action (its index), `A` per continuous action, as
//! [`Action::write_flat`] writes them; [`PolicyNet::actions_tensor`] turns a flat buffer back
//! into what [`Distribution::log_prob`] takes.

use std::collections::BTreeMap;

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Action, Space};
use deeprl_nn::candle_core::{Device, Tensor, Var};
use deeprl_nn::distributions::Distribution;
use deeprl_nn::fast::{FastMlp, Workspace};
use deeprl_nn::{ActionDistribution, Activation, Categorical, DiagGaussian, Mlp, MlpConfig, MlpInit, ParamStore};
use rand::RngExt;

use crate::harness::error::with_context as nn;
use crate::harness::{HarnessError, Result};

/// The distribution family a [`PolicyNet`] outputs.
#[derive(Clone, Debug)]
enum Head {
    /// Logits over `n` actions.
    Categorical { n: usize },
    /// Mean of `dim` actions and the state-independent log σ `[dim]`.
    Gaussian { dim: usize, log_std: Var },
}

/// An MLP policy with a Categorical (discrete) or diagonal-Gaussian (continuous) head.
#[derive(Clone, Debug)]
pub struct PolicyNet {
    prefix: String,
    mlp: Mlp,
    head: Head,
    obs_dim: usize,
    action_space: Space,
    activation: Activation,
    device: Device,
}

impl PolicyNet {
    /// Registers a policy for `obs_dim`-dimensional observations and `action_space` in `store`
    /// under `prefix`: `hidden` layer widths with `activation`, weights initialised by `init`
    /// (e.g. `MlpInit::Orthogonal { hidden_gain: √2, output_gain: 0.01 }`) from `rng`.
    ///
    /// Errors for action spaces other than `Discrete` and `Box`, and for zero widths.
    // Each argument is a distinct, required part of the network; a builder would only rename them.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        obs_dim: usize,
        action_space: &Space,
        hidden: &[usize],
        activation: Activation,
        init: MlpInit,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let out_dim = match action_space {
            Space::Discrete(n) => *n,
            Space::Box(b) => b.dim(),
            other => {
                return Err(HarnessError::InvalidArgument(format!(
                    "the policy network supports Discrete and Box action spaces, not {other}"
                )));
            }
        };
        if obs_dim == 0 || out_dim == 0 {
            return Err(HarnessError::InvalidArgument(format!(
                "policy network: observation dim {obs_dim} and action dim {out_dim} must be positive"
            )));
        }
        let config = MlpConfig { init, ..MlpConfig::new(obs_dim, hidden, out_dim).activation(activation) };
        let mlp = nn("building the policy network", Mlp::new(store, prefix, &config, rng))?;
        let head = match action_space {
            Space::Box(_) => {
                let name = format!("{prefix}.log_std");
                let log_std =
                    nn("building the policy log-std", store.insert_f64(&name, &[out_dim], vec![0.0; out_dim]))?;
                Head::Gaussian { dim: out_dim, log_std }
            }
            _ => Head::Categorical { n: out_dim },
        };
        Ok(Self {
            prefix: prefix.to_string(),
            mlp,
            head,
            obs_dim,
            action_space: action_space.clone(),
            activation,
            device: store.device().clone(),
        })
    }

    /// The parameter-name prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// The action space.
    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    /// Number of `f32` values in one flat action (1 for discrete, `A` for continuous).
    pub fn action_dim(&self) -> usize {
        match self.head {
            Head::Categorical { .. } => 1,
            Head::Gaussian { dim, .. } => dim,
        }
    }

    /// Number of discrete actions (Categorical head), `None` for a continuous policy.
    pub fn num_actions(&self) -> Option<usize> {
        match self.head {
            Head::Categorical { n } => Some(n),
            Head::Gaussian { .. } => None,
        }
    }

    /// Whether the policy is discrete (Categorical head).
    pub fn is_discrete(&self) -> bool {
        matches!(self.head, Head::Categorical { .. })
    }

    /// The log-std parameter of a Gaussian policy.
    pub fn log_std(&self) -> Option<&Var> {
        match &self.head {
            Head::Gaussian { log_std, .. } => Some(log_std),
            Head::Categorical { .. } => None,
        }
    }

    /// The MLP body (logits or mean).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// Observations `[batch × obs_dim]` (row-major) as a tensor `[batch, obs_dim]`.
    pub fn obs_tensor(&self, obs: &[f32], batch: usize) -> Result<Tensor> {
        if obs.len() != batch * self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "policy: {} observation values for a batch of {batch} x {}",
                obs.len(),
                self.obs_dim
            )));
        }
        nn("observation tensor", Tensor::from_slice(obs, (batch, self.obs_dim), &self.device))
    }

    /// Flat actions `[batch × action_dim]` as the tensor [`Distribution::log_prob`] takes:
    /// indices `[batch]` for a discrete policy, `[batch, A]` for a continuous one.
    pub fn actions_tensor(&self, actions: &[f32], batch: usize) -> Result<Tensor> {
        let d = self.action_dim();
        if actions.len() != batch * d {
            return Err(HarnessError::InvalidArgument(format!(
                "policy: {} action values for a batch of {batch} x {d}",
                actions.len()
            )));
        }
        let t = match self.head {
            Head::Categorical { .. } => Tensor::from_slice(actions, batch, &self.device),
            Head::Gaussian { dim, .. } => Tensor::from_slice(actions, (batch, dim), &self.device),
        };
        nn("action tensor", t)
    }

    /// The logits (discrete) or means (continuous) for `obs [B, obs_dim]`: `[B, out]`.
    pub fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        nn("policy forward pass", self.mlp.forward(obs))
    }

    /// The action distribution for observations `obs [B, obs_dim]` (differentiable).
    pub fn distribution(&self, obs: &Tensor) -> Result<ActionDistribution> {
        let out = self.forward(obs)?;
        match &self.head {
            Head::Categorical { .. } => {
                Ok(ActionDistribution::Categorical(nn("policy logits", Categorical::from_logits(&out))?))
            }
            Head::Gaussian { log_std, .. } => {
                Ok(ActionDistribution::DiagGaussian(nn("policy Gaussian", DiagGaussian::new(&out, log_std))?))
            }
        }
    }

    /// log π(a|s) for `obs [B, obs_dim]` and `actions` as from [`actions_tensor`](Self::actions_tensor): `[B]`.
    pub fn log_prob(&self, obs: &Tensor, actions: &Tensor) -> Result<Tensor> {
        let dist = self.distribution(obs)?;
        nn("policy log-probability", dist.log_prob(actions))
    }

    /// Entropy of π(·|s) for `obs [B, obs_dim]`: `[B]`.
    pub fn entropy(&self, obs: &Tensor) -> Result<Tensor> {
        let dist = self.distribution(obs)?;
        nn("policy entropy", dist.entropy())
    }

    /// The action for one observation: the mode if `deterministic`, else a sample from `rng`.
    /// Builds a one-row batch; rollouts should act through a [`snapshot`](Self::snapshot).
    pub fn act(&self, obs: &[f32], deterministic: bool, rng: &mut DeepRng) -> Result<Action> {
        let mut snapshot = self.snapshot(1)?;
        snapshot.act(obs, deterministic, rng)
    }

    /// A host copy of the current weights, to act on batches of up to `max_batch` observations
    /// without tensors. Take a new one after every update.
    pub fn snapshot(&self, max_batch: usize) -> Result<PolicySnapshot> {
        let (fast, workspace) = fast_copy(&self.mlp, &self.prefix, self.activation, max_batch)?;
        let std = match &self.head {
            Head::Gaussian { log_std, .. } => {
                let v: Vec<f32> = nn("reading the log-std", log_std.as_tensor().to_vec1())?;
                v.iter().map(|x| x.exp()).collect()
            }
            Head::Categorical { .. } => Vec::new(),
        };
        let out_dim = fast.output_dim();
        Ok(PolicySnapshot {
            fast,
            workspace,
            std,
            discrete: self.is_discrete(),
            out: vec![0.0; max_batch.max(1) * out_dim],
            action_space: self.action_space.clone(),
        })
    }
}

/// A host copy of a [`PolicyNet`]'s weights that samples actions without tensors (the rollout
/// hot path). Sampling follows the same rules as the tensor distributions: a categorical draw by
/// inverting the CDF of the softmax with one uniform, a Gaussian draw as μ + σ·ε.
pub struct PolicySnapshot {
    fast: FastMlp,
    workspace: Workspace,
    /// σ per action dimension (continuous policies).
    std: Vec<f32>,
    discrete: bool,
    /// Network output buffer `[max_batch × out]`.
    out: Vec<f32>,
    action_space: Space,
}

impl PolicySnapshot {
    /// Number of `f32` values in one flat action.
    pub fn action_dim(&self) -> usize {
        if self.discrete { 1 } else { self.std.len() }
    }

    /// The largest batch [`act_batch`](Self::act_batch) takes.
    pub fn max_batch(&self) -> usize {
        self.workspace.max_batch()
    }

    /// Acts on `n` observations `obs [n × obs_dim]`, writing flat actions into `actions
    /// [n × action_dim]` and, if given, log π(a|s) into `log_probs [n]`. Modes if
    /// `deterministic`, else samples from `rng`. Allocates nothing.
    pub fn act_batch(
        &mut self,
        obs: &[f32],
        n: usize,
        deterministic: bool,
        rng: &mut DeepRng,
        actions: &mut [f32],
        mut log_probs: Option<&mut [f32]>,
    ) -> Result<()> {
        let k = self.fast.output_dim();
        let d = self.action_dim();
        if actions.len() != n * d || log_probs.as_ref().is_some_and(|l| l.len() != n) {
            return Err(HarnessError::InvalidArgument(format!(
                "policy: action buffer of {} values (expected {}) or log-prob buffer of the wrong size for {n} rows",
                actions.len(),
                n * d
            )));
        }
        let out = &mut self.out[..n * k];
        nn("policy forward pass", self.fast.forward(obs, n, &mut self.workspace, out))?;
        for i in 0..n {
            let row = &out[i * k..(i + 1) * k];
            let lp = if self.discrete {
                let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let total: f64 = row.iter().map(|&x| f64::from(x - max).exp()).sum();
                let chosen = if deterministic {
                    // First maximum, as argmax.
                    row.iter().position(|&x| x == max).unwrap_or(0)
                } else {
                    let u: f64 = rng.random::<f64>();
                    let mut cumulative = 0.0;
                    let mut chosen = k - 1;
                    for (j, &x) in row.iter().enumerate() {
                        cumulative += f64::from(x - max).exp() / total;
                        if u < cumulative {
                            chosen = j;
                            break;
                        }
                    }
                    chosen
                };
                actions[i] = chosen as f32;
                f64::from(row[chosen] - max) - total.ln()
            } else {
                let a = &mut actions[i * d..(i + 1) * d];
                let mut lp = 0.0f64;
                for j in 0..d {
                    let eps = if deterministic { 0.0 } else { standard_normal_one(rng) };
                    let std = f64::from(self.std[j]);
                    a[j] = (f64::from(row[j]) + std * eps) as f32;
                    // log N(a; μ, σ²) = −ε²/2 − log σ − ½ log 2π
                    lp += -0.5 * eps * eps - std.ln() - 0.5 * LN_2PI;
                }
                lp
            };
            if let Some(l) = log_probs.as_deref_mut() {
                l[i] = lp as f32;
            }
        }
        Ok(())
    }

    /// The action for one observation (mode if `deterministic`, else a sample from `rng`).
    pub fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut DeepRng) -> Result<Action> {
        let d = self.action_dim();
        let mut flat = [0.0f32; 1];
        if self.discrete {
            self.act_batch(obs, 1, deterministic, rng, &mut flat, None)?;
            return Ok(Action::Discrete(flat[0] as usize));
        }
        let mut values = vec![0.0f32; d];
        self.act_batch(obs, 1, deterministic, rng, &mut values, None)?;
        match self.action_space {
            Space::Box(_) => Ok(Action::Continuous(values)),
            _ => Err(HarnessError::InvalidArgument(format!("policy: unsupported action space {}", self.action_space))),
        }
    }
}

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// One standard normal draw (the first of a Box–Muller pair, as `standard_normal_f64(rng, 1)`).
fn standard_normal_one(rng: &mut DeepRng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A state-value network V(s): an MLP with one output, registered under a prefix
/// (`vf.0.weight`, ...).
#[derive(Clone, Debug)]
pub struct ValueNet {
    prefix: String,
    mlp: Mlp,
    obs_dim: usize,
    activation: Activation,
    device: Device,
}

impl ValueNet {
    /// Registers V(s) for `obs_dim`-dimensional observations in `store` under `prefix`
    /// (e.g. `MlpInit::Orthogonal { hidden_gain: √2, output_gain: 1.0 }`).
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        obs_dim: usize,
        hidden: &[usize],
        activation: Activation,
        init: MlpInit,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let config = MlpConfig { init, ..MlpConfig::new(obs_dim, hidden, 1).activation(activation) };
        let mlp = nn("building the value network", Mlp::new(store, prefix, &config, rng))?;
        Ok(Self { prefix: prefix.to_string(), mlp, obs_dim, activation, device: store.device().clone() })
    }

    /// The parameter-name prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Observations `[batch × obs_dim]` (row-major) as a tensor `[batch, obs_dim]`.
    pub fn obs_tensor(&self, obs: &[f32], batch: usize) -> Result<Tensor> {
        if obs.len() != batch * self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "value network: {} observation values for a batch of {batch} x {}",
                obs.len(),
                self.obs_dim
            )));
        }
        nn("observation tensor", Tensor::from_slice(obs, (batch, self.obs_dim), &self.device))
    }

    /// V(s) for `obs [B, obs_dim]`: `[B]` (differentiable).
    pub fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        let v = nn("value forward pass", self.mlp.forward(obs))?;
        nn("value forward pass", v.squeeze(1))
    }

    /// V(s) for `n` observations `obs [n × obs_dim]` on the host.
    pub fn predict(&self, obs: &[f32], n: usize) -> Result<Vec<f32>> {
        let mut snapshot = self.snapshot(n)?;
        let mut out = vec![0.0; n];
        snapshot.predict(obs, n, &mut out)?;
        Ok(out)
    }

    /// The current weights as a [`FastMlp`] (same widths and activations; parameter names
    /// `{prefix}.{i}.weight`/`.bias` for [`FastMlp::write_to_store`]), for a hand-written
    /// training loop.
    pub fn to_fast(&self) -> Result<FastMlp> {
        Ok(fast_copy(&self.mlp, &self.prefix, self.activation, 1)?.0)
    }

    /// A host copy of the current weights for batches of up to `max_batch` observations.
    pub fn snapshot(&self, max_batch: usize) -> Result<ValueSnapshot> {
        let (fast, workspace) = fast_copy(&self.mlp, &self.prefix, self.activation, max_batch)?;
        Ok(ValueSnapshot { fast, workspace })
    }
}

/// A host copy of a [`ValueNet`]'s weights.
pub struct ValueSnapshot {
    fast: FastMlp,
    workspace: Workspace,
}

impl ValueSnapshot {
    /// V(s) of `n` observations `obs [n × obs_dim]` into `out [n]`. Allocates nothing.
    pub fn predict(&mut self, obs: &[f32], n: usize, out: &mut [f32]) -> Result<()> {
        nn("value forward pass", self.fast.forward(obs, n, &mut self.workspace, out))
    }
}

/// A [`FastMlp`] holding the current weights of `mlp` (registered under `prefix`) and a
/// workspace for `max_batch` rows.
fn fast_copy(mlp: &Mlp, prefix: &str, activation: Activation, max_batch: usize) -> Result<(FastMlp, Workspace)> {
    let widths: Vec<usize> = std::iter::once(mlp.input_dim()).chain(mlp.layers().iter().map(|l| l.out_dim())).collect();
    let mut fast = nn("host copy of a network", FastMlp::zeros(&widths, activation, Activation::Identity))?;
    let mut tensors = BTreeMap::new();
    for (i, layer) in mlp.layers().iter().enumerate() {
        tensors.insert(format!("{prefix}.{i}.weight"), layer.weight().as_tensor().clone());
        if let Some(b) = layer.bias() {
            tensors.insert(format!("{prefix}.{i}.bias"), b.as_tensor().clone());
        }
    }
    nn("host copy of a network", fast.load_tensors(prefix, &tensors))?;
    let workspace = nn("host copy of a network", fast.workspace(max_batch.max(1)))?;
    Ok((fast, workspace))
}
