//! GAIL's discriminator `D_ψ(s, a) = σ(f_ψ(s, a))` (notes §14.7): an MLP on the observation and
//! the encoded action, trained by binary cross-entropy (expert pairs label 1, the policy's 0)
//! with an optional Bernoulli entropy bonus, and the rewards it gives the policy.

use deeprl_core::seeding::DeepRng;
use deeprl_nn::fast::{Adam as FastAdam, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig, ParamStore};
use serde::{Deserialize, Serialize};

use crate::harness::error::check_finite;
use crate::harness::{HarnessError, Result};
use crate::imitation::policy_learner::{restore_adam, store_adam};

/// log σ(z) without overflow.
fn log_sigmoid(z: f32) -> f32 {
    -((-z).max(0.0) + (-z.abs()).exp().ln_1p())
}

/// σ(z).
pub(crate) fn sigmoid(z: f32) -> f32 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// Scalars of one discriminator loss evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DiscriminatorStats {
    /// Binary cross-entropy −mean_E log D − mean_π log(1 − D) (before the entropy bonus).
    pub loss: f64,
    /// Fraction of expert pairs with D > ½.
    pub expert_accuracy: f64,
    /// Fraction of policy pairs with D < ½.
    pub policy_accuracy: f64,
    /// Mean Bernoulli entropy of D over both sets.
    pub entropy: f64,
}

/// The discriminator's loss and its gradient with respect to the logits f (D = σ(f)):
///
/// L = −(1/N_E) Σ_E log σ(f) − (1/N_π) Σ_π log(1 − σ(f)) − c · (1/(N_E + N_π)) Σ H(σ(f)),
///
/// the negated objective of notes §14.7 with an optional entropy bonus c. With D = σ(f):
/// ∂L/∂f_E = −(1 − D)/N_E, ∂L/∂f_π = D/N_π, and ∂H/∂f = −f·D(1 − D), so the bonus adds
/// c·f·D(1 − D)/(N_E + N_π). Gradients are *written* into `d_expert` / `d_policy`.
pub fn discriminator_loss_and_grads(
    expert_logits: &[f32],
    policy_logits: &[f32],
    ent_coef: f32,
    d_expert: &mut [f32],
    d_policy: &mut [f32],
) -> Result<DiscriminatorStats> {
    let (ne, np) = (expert_logits.len(), policy_logits.len());
    if ne == 0 || np == 0 || d_expert.len() != ne || d_policy.len() != np {
        return Err(HarnessError::InvalidArgument(format!(
            "discriminator loss: {ne} expert and {np} policy logits (both must be non-empty) with {} and {} gradient \
             slots",
            d_expert.len(),
            d_policy.len()
        )));
    }
    let inv_all = 1.0 / (ne + np) as f32;
    let mut stats = DiscriminatorStats::default();
    let mut entropy_of = |f: f32, d: f32| -> f32 {
        // H = −D log D − (1 − D) log(1 − D), with log D = log σ(f), log(1 − D) = log σ(−f).
        let h = -(d * log_sigmoid(f) + (1.0 - d) * log_sigmoid(-f));
        stats.entropy += f64::from(h);
        ent_coef * f * d * (1.0 - d) * inv_all
    };
    let mut loss = 0.0f64;
    let (mut right_e, mut right_p) = (0usize, 0usize);
    for (g, &f) in d_expert.iter_mut().zip(expert_logits) {
        let d = sigmoid(f);
        loss -= f64::from(log_sigmoid(f)) / ne as f64;
        right_e += usize::from(f > 0.0);
        *g = -(1.0 - d) / ne as f32 + entropy_of(f, d);
    }
    for (g, &f) in d_policy.iter_mut().zip(policy_logits) {
        let d = sigmoid(f);
        loss -= f64::from(log_sigmoid(-f)) / np as f64;
        right_p += usize::from(f < 0.0);
        *g = d / np as f32 + entropy_of(f, d);
    }
    stats.loss = loss;
    stats.entropy /= (ne + np) as f64;
    stats.expert_accuracy = right_e as f64 / ne as f64;
    stats.policy_accuracy = right_p as f64 / np as f64;
    Ok(stats)
}

/// Which function of the discriminator the policy is rewarded with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GailReward {
    /// r = −log(1 − D) = softplus(f) > 0 (GAIL; also rewards survival).
    #[default]
    NegLogOneMinusD,
    /// r = log D − log(1 − D) = f (AIRL's form; no sign bias).
    Logit,
}

impl GailReward {
    /// The reward for discriminator logit `f` (D = σ(f)).
    pub fn of_logit(self, f: f32) -> f32 {
        match self {
            GailReward::NegLogOneMinusD => -log_sigmoid(-f),
            GailReward::Logit => f,
        }
    }
}

/// A discriminator D(s, a) = σ(f(s, a)) on [`FastMlp`], with Adam and a workspace per side.
pub struct Discriminator {
    net: FastMlp,
    adam: FastAdam,
    grads: Vec<f32>,
    grads_policy: Vec<f32>,
    ws_expert: Workspace,
    ws_policy: Workspace,
    logits_expert: Vec<f32>,
    logits_policy: Vec<f32>,
    d_expert: Vec<f32>,
    d_policy: Vec<f32>,
    batch: usize,
}

impl Discriminator {
    /// An MLP from `input_dim` inputs through `hidden` to one logit, trained on minibatches of
    /// up to `batch` rows per side.
    pub fn new(
        input_dim: usize,
        hidden: &[usize],
        activation: Activation,
        learning_rate: f64,
        batch: usize,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let nn = |e| HarnessError::algorithm("building the discriminator", e);
        let config =
            MlpConfig::new(input_dim, hidden, 1).activation(activation).orthogonal(std::f64::consts::SQRT_2, 1.0);
        let net = FastMlp::new(&config, rng).map_err(nn)?;
        let batch = batch.max(1);
        let adam =
            FastAdam::new(net.num_params(), AdamConfig { lr: learning_rate, ..AdamConfig::default() }).map_err(nn)?;
        Ok(Self {
            grads: net.zero_grads(),
            grads_policy: net.zero_grads(),
            ws_expert: net.workspace(batch).map_err(nn)?,
            ws_policy: net.workspace(batch).map_err(nn)?,
            adam,
            net,
            logits_expert: vec![0.0; batch],
            logits_policy: vec![0.0; batch],
            d_expert: vec![0.0; batch],
            d_policy: vec![0.0; batch],
            batch,
        })
    }

    /// The network.
    pub fn net(&self) -> &FastMlp {
        &self.net
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.net.input_dim()
    }

    /// Logits f of `rows [n × input_dim]` (any n) into `out [n]`.
    pub fn logits(&mut self, rows: &[f32], out: &mut [f32]) -> Result<()> {
        let nn = |e| HarnessError::algorithm("discriminator forward pass", e);
        let w = self.net.input_dim();
        let n = out.len();
        if rows.len() != n * w {
            return Err(HarnessError::InvalidArgument(format!(
                "discriminator: {} input values for {n} rows of {w}",
                rows.len()
            )));
        }
        let mut start = 0;
        while start < n {
            let m = (n - start).min(self.batch);
            self.net
                .forward(&rows[start * w..(start + m) * w], m, &mut self.ws_policy, &mut out[start..start + m])
                .map_err(nn)?;
            start += m;
        }
        Ok(())
    }

    /// One gradient step of [`discriminator_loss_and_grads`] on `expert [n_e × input_dim]` and
    /// `policy [n_p × input_dim]` (each at most the batch size).
    pub fn step(&mut self, expert: &[f32], policy: &[f32], ent_coef: f32, step: u64) -> Result<DiscriminatorStats> {
        let nn = |e| HarnessError::algorithm("discriminator update", e);
        let w = self.net.input_dim();
        let (ne, np) = (expert.len() / w.max(1), policy.len() / w.max(1));
        if ne > self.batch || np > self.batch || ne * w != expert.len() || np * w != policy.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "discriminator step: {} expert and {} policy values for rows of {w}, at most {} rows",
                expert.len(),
                policy.len(),
                self.batch
            )));
        }
        self.net.forward(expert, ne, &mut self.ws_expert, &mut self.logits_expert[..ne]).map_err(nn)?;
        self.net.forward(policy, np, &mut self.ws_policy, &mut self.logits_policy[..np]).map_err(nn)?;
        let stats = discriminator_loss_and_grads(
            &self.logits_expert[..ne],
            &self.logits_policy[..np],
            ent_coef,
            &mut self.d_expert[..ne],
            &mut self.d_policy[..np],
        )?;
        check_finite("the discriminator loss", stats.loss, step)?;
        self.net.backward(&mut self.ws_expert, &self.d_expert[..ne], &mut self.grads, None).map_err(nn)?;
        self.net.backward(&mut self.ws_policy, &self.d_policy[..np], &mut self.grads_policy, None).map_err(nn)?;
        for (g, p) in self.grads.iter_mut().zip(&self.grads_policy) {
            *g += p;
        }
        self.adam.step(self.net.params_mut(), &self.grads).map_err(nn)?;
        Ok(stats)
    }

    /// Writes the weights (`disc.*`) and Adam moments (`disc_adam.m/v`) into `store`.
    pub fn write_store(&self, store: &mut ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("saving the discriminator", e);
        store.extend(&self.net.to_param_store("disc").map_err(nn)?).map_err(nn)?;
        store_adam(store, "disc_adam", &self.adam)
    }

    /// Adam steps taken.
    pub fn adam_steps(&self) -> u64 {
        self.adam.steps()
    }

    /// Restores what [`write_store`](Self::write_store) wrote.
    pub fn restore(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        self.net.load_from_store(store, "disc").map_err(|e| HarnessError::algorithm("loading the discriminator", e))?;
        restore_adam(store, "disc_adam", &mut self.adam, adam_steps)
    }
}
