//! Trust Region Policy Optimization and the natural policy gradient (notes §8.4.2, §8.5).
//!
//! Each iteration collects `n_steps` steps from `n_envs` synchronous environments
//! ([`RolloutCollector`]) and computes GAE(λ) advantages (eq. 51–52). The policy then takes one
//! step on the surrogate `L(θ') = mean(π_θ'(a|s)/π_θ(a|s) · Â)` (eq. 56) under the constraint
//! `mean KL(π_θ ‖ π_θ') ≤ ε`:
//!
//! 1. the gradient `g = ∇L(θ)` at the collecting policy;
//! 2. the search direction `s ≈ F⁻¹g` by conjugate gradient ([`conjugate_gradient`]) on the
//!    damped Fisher `F + λI`, whose products come from the distribution's analytic Fisher
//!    (`F = E[Jᵀ M J]`, [`NaturalGradient::fisher_vector_product`]): `J v` by a forward-mode pass
//!    of the MLP, `Jᵀ u` by its backward pass;
//! 3. the largest step along `s` whose quadratic KL model equals ε, `β = √(2ε / sᵀFs)`;
//! 4. `"trpo"`: a backtracking line search on `β s` that accepts the first candidate whose
//!    measured mean KL is ≤ ε and whose surrogate improves, and otherwise keeps the old policy;
//!    `"npg"`: the natural-gradient step `θ + β s` (or `θ + α s` with a fixed `npg_learning_rate`)
//!    without a line search.
//!
//! The critic is fitted separately with Adam: `n_critic_updates` epochs of shuffled minibatches
//! of mean((V − R)²) on the GAE returns. The networks are PPO's [`ActorCritic`] (separate policy
//! and value MLPs on [`deeprl_nn::fast`], a state-independent log-std for Gaussian policies).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::Env;
use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::fast::gemm::{Mat, matmul};
use deeprl_nn::fast::{Adam as FastAdam, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, CheckpointMeta, ParamStore};
use deeprl_nn::{load_checkpoint, save_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::load_permutation;
use crate::common::rollout::{
    EpisodeEnd, NormalizationState, ObsNormalizer, RewardNormalizer, RolloutBuffer, RolloutCollector,
};
use crate::common::rollout::{explained_variance, flat_to_action, replicate_env};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{ActorCritic, NetSpec, PolicyHead, read_actor_critic_checkpoint, shuffle};

/// Conjugate gradient stops once the squared residual norm falls below this.
const CG_RESIDUAL_TOL: f64 = 1e-10;

// =============================================================================================
// Fisher-vector products, conjugate gradient and the trust-region step
// =============================================================================================

/// The batch a policy step is computed on, rows aligned.
#[derive(Clone, Copy, Debug)]
pub struct PolicyBatch<'a> {
    /// Observations `[B × obs_dim]` (normalised as the policy saw them).
    pub obs: &'a [f32],
    /// Actions `[B × act_dim]` (a discrete action is its index as f32).
    pub actions: &'a [f32],
    /// Advantages `[B]`.
    pub advantages: &'a [f32],
}

/// How the policy step is taken (the config's `mode`: `"trpo"` or `"npg"`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// Natural-gradient direction, largest KL-feasible step, backtracking line search (§8.5).
    #[default]
    Trpo,
    /// The natural-gradient step itself, no line search (§8.4.2).
    Npg,
}

/// The options of one policy step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOptions {
    /// TRPO or NPG.
    pub rule: StepRule,
    /// The KL limit ε on mean KL(π_old ‖ π_new).
    pub max_kl: f64,
    /// Conjugate-gradient iterations.
    pub cg_iters: usize,
    /// Damping λ added to the Fisher (`F + λI`).
    pub cg_damping: f64,
    /// Candidates tried by the line search (TRPO).
    pub line_search_max_iter: usize,
    /// Factor by which each line-search candidate shrinks the step.
    pub line_search_shrink: f64,
    /// NPG only: a fixed step size α (`θ + α F⁻¹g`); 0 uses `√(2ε / gᵀF⁻¹g)`.
    pub npg_learning_rate: f64,
    /// Multiplies the step before the line search (1 in training; tests force bad steps with it).
    pub step_scale: f64,
}

/// What one policy step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PolicyStep {
    /// Whether the parameters changed.
    pub accepted: bool,
    /// Measured mean KL(π_old ‖ π_new) of the adopted parameters (0 if rejected).
    pub kl: f64,
    /// Measured surrogate improvement L(θ_new) − L(θ_old) of the adopted parameters.
    pub surrogate_improvement: f64,
    /// First-order prediction of the improvement, β gᵀs, of the full step.
    pub expected_improvement: f64,
    /// Candidates evaluated (1 for NPG).
    pub line_search_steps: usize,
    /// The full step size β (before the line search shrinks it).
    pub step_size: f64,
    /// The fraction of the full step adopted (0 if rejected).
    pub step_fraction: f64,
    /// ‖g‖ of the surrogate gradient.
    pub grad_norm: f64,
    /// Conjugate-gradient iterations run.
    pub cg_iterations: usize,
    /// Mean entropy of the old policy on the batch.
    pub entropy: f64,
}

/// Surrogate and KL of a candidate policy on the prepared batch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CandidateEval {
    /// mean(π_θ(a|s)/π_old(a|s) · Â) (notes eq. 56).
    pub surrogate: f64,
    /// mean over the batch of KL(π_old(·|s) ‖ π_θ(·|s)), in closed form.
    pub kl: f64,
}

/// `J v`: the tangent of an MLP's output when its parameters move along `v` (forward mode),
/// linearised at the forward pass held in `ws` on input `x [n × in]`.
fn mlp_jvp(
    net: &FastMlp,
    ws: &Workspace,
    x: &[f32],
    v: &[f32],
    bufs: &mut [Vec<f32>; 2],
    out: &mut [f32],
) -> Result<()> {
    let nn = |e| HarnessError::algorithm("forward-mode pass of the policy", e);
    let n = ws.batch();
    let layers = net.layers();
    let [buf_a, buf_b] = bufs;
    let (mut prev, mut next) = (buf_a, buf_b);
    for (l, layout) in layers.iter().enumerate() {
        let last = l + 1 == layers.len();
        let (in_dim, out_dim) = (layout.in_dim, layout.out_dim);
        let h_prev: &[f32] = if l == 0 {
            x
        } else {
            ws.layer_output(l - 1).ok_or_else(|| HarnessError::InvalidArgument("missing layer output".into()))?
        };
        let (weight, _) = net.layer(l).ok_or_else(|| HarnessError::InvalidArgument("missing layer".into()))?;
        let dw = &v[layout.weight_offset..layout.bias_offset];
        let db = &v[layout.bias_offset..layout.end()];
        let dz: &mut [f32] = if last { &mut out[..n * out_dim] } else { &mut next[..n * out_dim] };
        // dZ = H·dWᵀ + dH·Wᵀ + db (the input itself does not move: dH₀ = 0).
        matmul(1.0, Mat::new(h_prev, n, in_dim).map_err(nn)?, Mat::new(dw, out_dim, in_dim).map_err(nn)?.t(), 0.0, dz)
            .map_err(nn)?;
        if l > 0 {
            let dh = Mat::new(&prev[..n * in_dim], n, in_dim).map_err(nn)?;
            matmul(1.0, dh, Mat::new(weight, out_dim, in_dim).map_err(nn)?.t(), 1.0, dz).map_err(nn)?;
        }
        let act = if last { net.output_activation() } else { net.activation() };
        let h = ws.layer_output(l).ok_or_else(|| HarnessError::InvalidArgument("missing layer output".into()))?;
        for (row, h_row) in dz.chunks_exact_mut(out_dim).zip(h.chunks_exact(out_dim)) {
            for ((t, b), &y) in row.iter_mut().zip(db).zip(h_row) {
                // act' read off the activation's output, as the backward pass does.
                let slope = match act {
                    Activation::Tanh => 1.0 - y * y,
                    Activation::Relu => {
                        if y > 0.0 {
                            1.0
                        } else {
                            0.0
                        }
                    }
                    Activation::Elu => {
                        if y > 0.0 {
                            1.0
                        } else {
                            y + 1.0
                        }
                    }
                    Activation::Identity => 1.0,
                };
                *t = (*t + b) * slope;
            }
        }
        std::mem::swap(&mut prev, &mut next);
    }
    Ok(())
}

/// The natural-gradient machinery on one batch: the old policy's outputs, the surrogate
/// gradient, Fisher-vector products, candidate evaluation and the trust-region step.
///
/// Parameters are flat: the policy MLP's parameters ([`FastMlp`] layout), then the log-std of a
/// Gaussian policy.
pub struct NaturalGradient {
    head: PolicyHead,
    obs_dim: usize,
    max_rows: usize,
    rows: usize,
    /// The policy at θ_old (its forward pass in `ws_old` linearises J).
    old_net: FastMlp,
    /// The network candidates are evaluated with.
    candidate_net: FastMlp,
    ws_old: Workspace,
    ws_candidate: Workspace,
    obs: Vec<f32>,
    actions: Vec<f32>,
    advantages: Vec<f32>,
    old_out: Vec<f32>,
    old_probs: Vec<f32>,
    old_log_pi: Vec<f32>,
    old_log_std: Vec<f32>,
    old_surrogate: f64,
    entropy: f64,
    theta_old: Vec<f32>,
    theta_new: Vec<f32>,
    head_buf: Vec<f32>,
    tangent: [Vec<f32>; 2],
    grad: Vec<f32>,
    direction: Vec<f32>,
    fisher_direction: Vec<f32>,
}

impl NaturalGradient {
    /// Buffers for `policy` (whose output parameterises `head`) on batches of up to `max_rows`.
    pub fn new(policy: &FastMlp, head: PolicyHead, max_rows: usize) -> Result<Self> {
        let nn = |e| HarnessError::algorithm("building the natural-gradient buffers", e);
        if policy.output_dim() != head.out_dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "the policy network outputs {} values, the {head:?} head needs {}",
                policy.output_dim(),
                head.out_dim()
            )));
        }
        let max_rows = max_rows.max(1);
        let k = head.out_dim();
        let ls = if let PolicyHead::Gaussian { dim } = head { dim } else { 0 };
        let p = policy.num_params() + ls;
        let widest = policy.widths()[1..].iter().copied().max().unwrap_or(1);
        Ok(Self {
            head,
            obs_dim: policy.input_dim(),
            max_rows,
            rows: 0,
            old_net: policy.clone(),
            candidate_net: policy.clone(),
            ws_old: policy.workspace(max_rows).map_err(nn)?,
            ws_candidate: policy.workspace(max_rows).map_err(nn)?,
            obs: vec![0.0; max_rows * policy.input_dim()],
            actions: vec![0.0; max_rows * head.act_dim()],
            advantages: vec![0.0; max_rows],
            old_out: vec![0.0; max_rows * k],
            old_probs: vec![0.0; max_rows * k],
            old_log_pi: vec![0.0; max_rows],
            old_log_std: vec![0.0; ls],
            old_surrogate: 0.0,
            entropy: 0.0,
            theta_old: vec![0.0; p],
            theta_new: vec![0.0; p],
            head_buf: vec![0.0; max_rows * k],
            tangent: [vec![0.0; max_rows * widest], vec![0.0; max_rows * widest]],
            grad: vec![0.0; p],
            direction: vec![0.0; p],
            fisher_direction: vec![0.0; p],
        })
    }

    /// Number of flat parameters (network, then log-std).
    pub fn num_params(&self) -> usize {
        self.theta_old.len()
    }

    /// Rows of the prepared batch.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The flat parameters the batch was prepared at.
    pub fn theta_old(&self) -> &[f32] {
        &self.theta_old
    }

    /// The flat parameters after the last [`step`](Self::step) (θ_old if it was rejected).
    pub fn theta_new(&self) -> &[f32] {
        &self.theta_new
    }

    /// Mean entropy of the old policy on the prepared batch.
    pub fn entropy(&self) -> f64 {
        self.entropy
    }

    /// Fixes θ_old = (`policy`, `log_std`) and the batch: runs the old policy forward and keeps
    /// its distribution parameters, log-probabilities and entropy.
    pub fn prepare(&mut self, policy: &FastMlp, log_std: &[f32], batch: &PolicyBatch<'_>) -> Result<()> {
        let nn = |e| HarnessError::algorithm("preparing the policy step", e);
        let n = batch.advantages.len();
        let (d, a, k) = (self.obs_dim, self.head.act_dim(), self.head.out_dim());
        if n == 0
            || n > self.max_rows
            || batch.obs.len() != n * d
            || batch.actions.len() != n * a
            || log_std.len() != self.old_log_std.len()
        {
            return Err(HarnessError::InvalidArgument(format!(
                "policy step on {n} rows (capacity {}): {} observation values (obs_dim {d}), {} action values \
                 (act_dim {a}), {} log-stds (expected {})",
                self.max_rows,
                batch.obs.len(),
                batch.actions.len(),
                log_std.len(),
                self.old_log_std.len()
            )));
        }
        self.old_net.check_same_layout(policy).map_err(nn)?;
        self.old_net.set_params(policy.params()).map_err(nn)?;
        self.rows = n;
        self.obs[..n * d].copy_from_slice(batch.obs);
        self.actions[..n * a].copy_from_slice(batch.actions);
        self.advantages[..n].copy_from_slice(batch.advantages);
        self.old_log_std.copy_from_slice(log_std);
        let np = policy.num_params();
        self.theta_old[..np].copy_from_slice(policy.params());
        self.theta_old[np..].copy_from_slice(log_std);
        self.theta_new.copy_from_slice(&self.theta_old);
        self.old_net.forward(&self.obs[..n * d], n, &mut self.ws_old, &mut self.old_out[..n * k]).map_err(nn)?;
        let mut entropy = 0.0f64;
        for i in 0..n {
            let row = &self.old_out[i * k..(i + 1) * k];
            let act = &self.actions[i * a..(i + 1) * a];
            let (log_pi, h) = match self.head {
                PolicyHead::Categorical { .. } => {
                    let probs = &mut self.old_probs[i * k..(i + 1) * k];
                    let lse = log_sum_exp(row);
                    let mut h = 0.0f32;
                    for (p, z) in probs.iter_mut().zip(row) {
                        *p = (z - lse).exp();
                        h -= *p * (z - lse);
                    }
                    (row[action_index(act[0], k)] - lse, h)
                }
                PolicyHead::Gaussian { .. } => {
                    (gaussian_log_prob(row, log_std, act), log_std.iter().map(|s| s + 0.5 + 0.5 * LN_2PI).sum())
                }
            };
            self.old_log_pi[i] = log_pi;
            entropy += f64::from(h);
        }
        self.entropy = entropy / n as f64;
        self.old_surrogate = self.advantages[..n].iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
        Ok(())
    }

    /// `g = ∇_θ mean(π_θ(a|s)/π_old(a|s) · Â)` at θ_old, which is mean(∇log π(a|s) · Â)
    /// (notes eq. 56–57), into `out`.
    pub fn surrogate_gradient(&mut self, out: &mut [f32]) -> Result<()> {
        let nn = |e| HarnessError::algorithm("the surrogate gradient", e);
        self.check_vector("surrogate_gradient output", out.len())?;
        let (n, a, k) = (self.rows, self.head.act_dim(), self.head.out_dim());
        let np = self.old_net.num_params();
        let inv_n = 1.0 / n as f32;
        let (net_out, ls_out) = out.split_at_mut(np);
        ls_out.fill(0.0);
        for i in 0..n {
            let row = &self.old_out[i * k..(i + 1) * k];
            let act = &self.actions[i * a..(i + 1) * a];
            let w = self.advantages[i] * inv_n;
            let d_row = &mut self.head_buf[i * k..(i + 1) * k];
            match self.head {
                PolicyHead::Categorical { .. } => {
                    // ∂log p_a/∂z_j = 1[j = a] − p_j.
                    let chosen = action_index(act[0], k);
                    for (j, (d, p)) in d_row.iter_mut().zip(&self.old_probs[i * k..(i + 1) * k]).enumerate() {
                        *d = w * (if j == chosen { 1.0 } else { 0.0 } - p);
                    }
                }
                PolicyHead::Gaussian { .. } => {
                    // ∂log π/∂μ = (a − μ)/σ², ∂log π/∂log σ = (a − μ)²/σ² − 1.
                    for (dd, ((d, (m, x)), s)) in
                        d_row.iter_mut().zip(row.iter().zip(act)).zip(&self.old_log_std).enumerate()
                    {
                        let z = (x - m) * (-s).exp();
                        *d = w * z * (-s).exp();
                        ls_out[dd] += w * (z * z - 1.0);
                    }
                }
            }
        }
        self.old_net.backward(&mut self.ws_old, &self.head_buf[..n * k], net_out, None).map_err(nn)
    }

    /// `out = (F + damping·I) v`, with F the Fisher of the policy at θ_old averaged over the
    /// batch, F = mean_s Jᵀ M J (M: diag(p) − ppᵀ on categorical logits; diag(1/σ²) on Gaussian
    /// means and 2 on each log-std), which is also the Hessian of the mean KL at θ_old
    /// (notes §8.4.2).
    pub fn fisher_vector_product(&mut self, v: &[f32], damping: f64, out: &mut [f32]) -> Result<()> {
        let nn = |e| HarnessError::algorithm("the Fisher-vector product", e);
        self.check_vector("fisher_vector_product input", v.len())?;
        self.check_vector("fisher_vector_product output", out.len())?;
        let (n, d, k) = (self.rows, self.obs_dim, self.head.out_dim());
        let np = self.old_net.num_params();
        let (v_net, v_ls) = v.split_at(np);
        mlp_jvp(
            &self.old_net,
            &self.ws_old,
            &self.obs[..n * d],
            v_net,
            &mut self.tangent,
            &mut self.head_buf[..n * k],
        )?;
        let inv_n = 1.0 / n as f32;
        match self.head {
            PolicyHead::Categorical { .. } => {
                for (t, p) in self.head_buf[..n * k].chunks_exact_mut(k).zip(self.old_probs.chunks_exact(k)) {
                    let pt: f32 = t.iter().zip(p).map(|(a, b)| a * b).sum();
                    for (x, &pj) in t.iter_mut().zip(p) {
                        *x = pj * (*x - pt) * inv_n;
                    }
                }
            }
            PolicyHead::Gaussian { .. } => {
                for t in self.head_buf[..n * k].chunks_exact_mut(k) {
                    for (x, s) in t.iter_mut().zip(&self.old_log_std) {
                        *x *= (-2.0 * s).exp() * inv_n;
                    }
                }
            }
        }
        let (out_net, out_ls) = out.split_at_mut(np);
        self.old_net.backward(&mut self.ws_old, &self.head_buf[..n * k], out_net, None).map_err(nn)?;
        for (o, x) in out_ls.iter_mut().zip(v_ls) {
            *o = 2.0 * x;
        }
        let damping = damping as f32;
        for (o, x) in out.iter_mut().zip(v) {
            *o += damping * x;
        }
        Ok(())
    }

    /// The surrogate and the mean KL(π_old ‖ π_θ) of the flat parameters `theta` on the batch.
    pub fn evaluate(&mut self, theta: &[f32]) -> Result<CandidateEval> {
        let nn = |e| HarnessError::algorithm("evaluating a policy candidate", e);
        self.check_vector("evaluate parameters", theta.len())?;
        let (n, d, a, k) = (self.rows, self.obs_dim, self.head.act_dim(), self.head.out_dim());
        let np = self.candidate_net.num_params();
        let (theta_net, log_std) = theta.split_at(np);
        self.candidate_net.set_params(theta_net).map_err(nn)?;
        let out = self.candidate_net.forward_ws(&self.obs[..n * d], n, &mut self.ws_candidate).map_err(nn)?;
        let (mut surrogate, mut kl) = (0.0f64, 0.0f64);
        for i in 0..n {
            let row = &out[i * k..(i + 1) * k];
            let act = &self.actions[i * a..(i + 1) * a];
            let (log_pi, row_kl) = match self.head {
                PolicyHead::Categorical { .. } => {
                    let lse = log_sum_exp(row);
                    let p_old = &self.old_probs[i * k..(i + 1) * k];
                    let old_lse = log_sum_exp(&self.old_out[i * k..(i + 1) * k]);
                    // KL(p_old ‖ p) = Σ p_old (log p_old − log p).
                    let mut row_kl = 0.0f32;
                    for ((p, z_old), z) in p_old.iter().zip(&self.old_out[i * k..(i + 1) * k]).zip(row) {
                        if *p > 0.0 {
                            row_kl += p * ((z_old - old_lse) - (z - lse));
                        }
                    }
                    (row[action_index(act[0], k)] - lse, row_kl)
                }
                PolicyHead::Gaussian { .. } => {
                    let mu_old = &self.old_out[i * k..(i + 1) * k];
                    // KL = Σ log σ/σ_old + (σ_old² + (μ_old − μ)²)/(2σ²) − ½.
                    let mut row_kl = 0.0f32;
                    for ((m, m_old), (s, s_old)) in row.iter().zip(mu_old).zip(log_std.iter().zip(&self.old_log_std)) {
                        let diff = m_old - m;
                        row_kl += (s - s_old) + ((2.0 * s_old).exp() + diff * diff) * 0.5 * (-2.0 * s).exp() - 0.5;
                    }
                    (gaussian_log_prob(row, log_std, act), row_kl)
                }
            };
            let ratio = f64::from(log_pi - self.old_log_pi[i]).exp();
            surrogate += ratio * f64::from(self.advantages[i]);
            kl += f64::from(row_kl);
        }
        Ok(CandidateEval { surrogate: surrogate / n as f64, kl: kl / n as f64 })
    }

    /// One policy step (see the module docs) from θ_old; the result is in
    /// [`theta_new`](Self::theta_new).
    pub fn step(&mut self, options: &StepOptions) -> Result<PolicyStep> {
        if self.rows == 0 {
            return Err(HarnessError::InvalidArgument("policy step before prepare()".into()));
        }
        let mut stats = PolicyStep { entropy: self.entropy, ..PolicyStep::default() };
        self.theta_new.copy_from_slice(&self.theta_old);
        let mut grad = std::mem::take(&mut self.grad);
        let mut direction = std::mem::take(&mut self.direction);
        let mut fisher_direction = std::mem::take(&mut self.fisher_direction);
        let result = (|| -> Result<()> {
            self.surrogate_gradient(&mut grad)?;
            stats.grad_norm = dot(&grad, &grad).sqrt();
            if !stats.grad_norm.is_finite() {
                // The caller knows the environment step and puts it in.
                let what = format!("the surrogate gradient norm = {} (a NaN advantage or loss)", stats.grad_norm);
                return Err(HarnessError::Diverged { step: 0, what });
            }
            if stats.grad_norm == 0.0 {
                return Ok(());
            }
            // s ≈ (F + λI)⁻¹ g (notes §8.4.2: the natural gradient F⁻¹∇J).
            let damping = options.cg_damping;
            stats.cg_iterations = conjugate_gradient(
                |v, out| self.fisher_vector_product(v, damping, out),
                &grad,
                options.cg_iters,
                CG_RESIDUAL_TOL,
                &mut direction,
            )?;
            self.fisher_vector_product(&direction, damping, &mut fisher_direction)?;
            let s_f_s = dot(&direction, &fisher_direction);
            let g_s = dot(&grad, &direction);
            if !(s_f_s.is_finite() && s_f_s > 0.0 && g_s.is_finite()) {
                return Err(HarnessError::algorithm(
                    "the policy step",
                    std::io::Error::other(format!("sᵀFs = {s_f_s}, gᵀs = {g_s} (Fisher not positive definite)")),
                ));
            }
            // With s = F⁻¹g, sᵀFs = gᵀF⁻¹g: β = √(2ε / gᵀF⁻¹g) puts ½βsᵀFsβ = ε (notes §8.4.2).
            let natural = (2.0 * options.max_kl / s_f_s).sqrt();
            let beta = match options.rule {
                StepRule::Npg if options.npg_learning_rate > 0.0 => options.npg_learning_rate,
                _ => natural,
            } * options.step_scale;
            stats.step_size = beta;
            stats.expected_improvement = beta * g_s;
            let tries = match options.rule {
                StepRule::Trpo => options.line_search_max_iter,
                StepRule::Npg => 1,
            };
            let mut fraction = 1.0f64;
            for _ in 0..tries {
                let scale = (beta * fraction) as f32;
                for ((t, old), s) in self.theta_new.iter_mut().zip(&self.theta_old).zip(&direction) {
                    *t = old + scale * s;
                }
                let theta = std::mem::take(&mut self.theta_new);
                let eval = self.evaluate(&theta);
                self.theta_new = theta;
                let eval = eval?;
                stats.line_search_steps += 1;
                let improvement = eval.surrogate - self.old_surrogate;
                if !(eval.kl.is_finite() && improvement.is_finite()) {
                    return Err(HarnessError::algorithm(
                        "the policy step",
                        std::io::Error::other(format!("candidate KL {} and surrogate {}", eval.kl, eval.surrogate)),
                    ));
                }
                // TRPO (§8.5): accept only a step inside the trust region that improves L.
                if options.rule == StepRule::Npg || (eval.kl <= options.max_kl && improvement > 0.0) {
                    stats.accepted = true;
                    stats.kl = eval.kl;
                    stats.surrogate_improvement = improvement;
                    stats.step_fraction = fraction;
                    return Ok(());
                }
                fraction *= options.line_search_shrink;
            }
            self.theta_new.copy_from_slice(&self.theta_old);
            Ok(())
        })();
        self.grad = grad;
        self.direction = direction;
        self.fisher_direction = fisher_direction;
        result.map(|()| stats)
    }

    fn check_vector(&self, what: &str, len: usize) -> Result<()> {
        if self.rows == 0 {
            return Err(HarnessError::InvalidArgument(format!("{what}: no batch prepared")));
        }
        if len != self.theta_old.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "{what}: {len} values for {} policy parameters",
                self.theta_old.len()
            )));
        }
        Ok(())
    }
}

const LN_2PI: f32 = 1.837_877_1;

fn log_sum_exp(row: &[f32]) -> f32 {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    max + row.iter().map(|z| (z - max).exp()).sum::<f32>().ln()
}

fn action_index(action: f32, k: usize) -> usize {
    (action as usize).min(k - 1)
}

fn gaussian_log_prob(mean: &[f32], log_std: &[f32], act: &[f32]) -> f32 {
    mean.iter()
        .zip(act)
        .zip(log_std)
        .map(|((m, x), s)| {
            let z = (x - m) * (-s).exp();
            -0.5 * z * z - s - 0.5 * LN_2PI
        })
        .sum()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| f64::from(x) * f64::from(y)).sum()
}

/// Solves `A x = b` for a symmetric positive-definite `A` given by its products
/// (`apply(v, out)` writes `A v`), starting from x = 0, for at most `iters` iterations or until
/// ‖r‖² ≤ `residual_tol`. The iterates are kept in f64; returns the iterations run.
pub fn conjugate_gradient(
    mut apply: impl FnMut(&[f32], &mut [f32]) -> Result<()>,
    b: &[f32],
    iters: usize,
    residual_tol: f64,
    x: &mut [f32],
) -> Result<usize> {
    if x.len() != b.len() {
        return Err(HarnessError::InvalidArgument(format!(
            "conjugate gradient: solution buffer of {} values for a right-hand side of {}",
            x.len(),
            b.len()
        )));
    }
    let mut x64 = vec![0.0f64; b.len()];
    let mut r: Vec<f64> = b.iter().map(|&v| f64::from(v)).collect();
    let mut p = r.clone();
    let mut p32: Vec<f32> = b.to_vec();
    let mut ap = vec![0.0f32; b.len()];
    let mut rr: f64 = r.iter().map(|v| v * v).sum();
    let mut done = 0;
    for _ in 0..iters {
        if rr <= residual_tol {
            break;
        }
        for (d, s) in p32.iter_mut().zip(&p) {
            *d = *s as f32;
        }
        apply(&p32, &mut ap)?;
        let p_ap: f64 = p.iter().zip(&ap).map(|(a, &b)| a * f64::from(b)).sum();
        if !(p_ap.is_finite() && p_ap > 0.0) {
            return Err(HarnessError::algorithm(
                "conjugate gradient",
                std::io::Error::other(format!("pᵀAp = {p_ap}: the operator is not positive definite")),
            ));
        }
        let alpha = rr / p_ap;
        for ((xi, ri), (pi, &api)) in x64.iter_mut().zip(r.iter_mut()).zip(p.iter().zip(&ap)) {
            *xi += alpha * pi;
            *ri -= alpha * f64::from(api);
        }
        let rr_new: f64 = r.iter().map(|v| v * v).sum();
        let mu = rr_new / rr;
        for (pi, ri) in p.iter_mut().zip(&r) {
            *pi = ri + mu * *pi;
        }
        rr = rr_new;
        done += 1;
    }
    for (d, s) in x.iter_mut().zip(&x64) {
        *d = *s as f32;
    }
    Ok(done)
}

// =============================================================================================
// TRPO / NPG agent
// =============================================================================================

/// TRPO's (and NPG's) hyperparameters (defaults: sb3-contrib's TRPO).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrpoConfig {
    /// `"trpo"` (line search, notes §8.5) or `"npg"` (the natural-gradient step, §8.4.2).
    pub mode: StepRule,
    /// Number of synchronous environments.
    pub n_envs: usize,
    /// Steps per environment per rollout (one policy step per rollout).
    pub n_steps: usize,
    /// Minibatch size of the critic fit.
    pub batch_size: usize,
    /// Passes of the critic fit over each rollout.
    pub n_critic_updates: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Adam learning rate of the critic.
    pub learning_rate: f64,
    /// Adam ε of the critic.
    pub adam_eps: f64,
    /// The KL limit ε on mean KL(π_old ‖ π_new).
    pub max_kl: f64,
    /// Conjugate-gradient iterations.
    pub cg_iters: usize,
    /// Damping λ of the Fisher (`F + λI`).
    pub cg_damping: f64,
    /// Candidates tried by the line search.
    pub line_search_max_iter: usize,
    /// Shrink factor of each line-search candidate, in (0, 1).
    pub line_search_shrink: f64,
    /// NPG only: fixed step size α of θ + α F⁻¹g; 0 uses √(2ε / gᵀF⁻¹g).
    pub npg_learning_rate: f64,
    /// Normalise the advantages of each rollout.
    pub normalize_advantage: bool,
    /// Hidden widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal initialisation.
    pub ortho_init: bool,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// Normalise observations with running statistics (saved in checkpoints).
    pub normalize_obs: bool,
    /// Scale rewards by the running std of the discounted return.
    pub normalize_reward: bool,
    /// Bound of normalised observations.
    pub clip_obs: f64,
    /// Bound of normalised rewards.
    pub clip_reward: f64,
}

impl Default for TrpoConfig {
    fn default() -> Self {
        Self {
            mode: StepRule::Trpo,
            n_envs: 1,
            n_steps: 2048,
            batch_size: 128,
            n_critic_updates: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            learning_rate: 1e-3,
            adam_eps: 1e-5,
            max_kl: 0.01,
            cg_iters: 15,
            cg_damping: 0.1,
            line_search_max_iter: 10,
            line_search_shrink: 0.8,
            npg_learning_rate: 0.0,
            normalize_advantage: true,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            ortho_init: true,
            log_std_init: 0.0,
            normalize_obs: false,
            normalize_reward: false,
            clip_obs: 10.0,
            clip_reward: 10.0,
        }
    }
}

impl TrpoConfig {
    /// The policy-step options this config describes.
    pub fn step_options(&self) -> StepOptions {
        StepOptions {
            rule: self.mode,
            max_kl: self.max_kl,
            cg_iters: self.cg_iters,
            cg_damping: self.cg_damping,
            line_search_max_iter: self.line_search_max_iter,
            line_search_shrink: self.line_search_shrink,
            npg_learning_rate: self.npg_learning_rate,
            step_scale: 1.0,
        }
    }
}

impl AlgoConfig for TrpoConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let rollout = self.n_envs * self.n_steps;
        if self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_envs and n_steps must be at least 1".into());
        }
        if self.batch_size == 0 || self.batch_size > rollout {
            return Err(format!("batch_size {} must be in 1..={rollout} (n_envs × n_steps)", self.batch_size));
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        for (name, v) in [("learning_rate", self.learning_rate), ("max_kl", self.max_kl), ("adam_eps", self.adam_eps)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and positive, got {v}"));
            }
        }
        for (name, v) in [("cg_damping", self.cg_damping), ("npg_learning_rate", self.npg_learning_rate)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.cg_iters == 0 || self.line_search_max_iter == 0 {
            return Err(format!(
                "cg_iters ({}) and line_search_max_iter ({}) must be at least 1",
                self.cg_iters, self.line_search_max_iter
            ));
        }
        if !(self.line_search_shrink > 0.0 && self.line_search_shrink < 1.0) {
            return Err(format!("line_search_shrink must lie in (0, 1), got {}", self.line_search_shrink));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes {:?} must be positive", self.hidden_sizes));
        }
        if !(self.clip_obs > 0.0 && self.clip_reward > 0.0) {
            return Err("clip_obs and clip_reward must be positive".into());
        }
        Ok(())
    }
}

/// What the TRPO checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct TrpoExtra {
    seed: u64,
    adam_steps: u64,
    action_rng: RngState,
    minibatch_rng: RngState,
}

/// Scalars of one TRPO update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrpoUpdateStats {
    /// The policy step.
    pub policy: PolicyStep,
    /// Mean critic loss mean((V − R)²) over the critic's minibatch steps.
    pub value_loss: f64,
    /// Explained variance of the collection-time values against the returns.
    pub explained_variance: f64,
}

/// A TRPO (or NPG) agent.
pub struct Trpo {
    config: TrpoConfig,
    seed: u64,
    env_id: String,
    net: ActorCritic,
    natural: NaturalGradient,
    value_adam: FastAdam,
    value_ws: Workspace,
    value_grads: Vec<f32>,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    action_rng: DeepRng,
    minibatch_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    last_update: Option<TrpoUpdateStats>,
    indices: Vec<usize>,
    advantages: Vec<f32>,
    mb_obs: Vec<f32>,
    mb_returns: Vec<f32>,
    mb_values: Vec<f32>,
    d_values: Vec<f32>,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
}

impl Trpo {
    /// A TRPO agent on `config.n_envs` copies of `env` (made with [`Env::boxed_clone`]).
    pub fn new(config: TrpoConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = replicate_env(env, config.n_envs)?;
        Self::with_vec_env(config, venv, seed)
    }

    /// An agent on `config.n_envs` environments made by `env_fn` (what the registry uses).
    pub fn from_factory(config: TrpoConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        Self::with_vec_env(config, Box::new(venv), seed)
    }

    /// An agent on a vector env (its size overrides `config.n_envs`).
    pub fn with_vec_env(mut config: TrpoConfig, venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
        config.n_envs = venv.num_envs();
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let nn = |e| HarnessError::algorithm("building the TRPO critic", e);
        let seeds = SeedSequence::new(seed);
        let head = PolicyHead::for_space(venv.action_space())?;
        let (n, d) = (venv.num_envs(), venv.obs_dim());
        let spec = NetSpec {
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            ortho_init: config.ortho_init,
            log_std_init: config.log_std_init,
            shared: false,
        };
        let net = ActorCritic::new(d, head, &spec, &mut seeds.rng("policy-init"), n, 1)?;
        let rollout = n * config.n_steps;
        let natural = NaturalGradient::new(&net.nets()[0], head, rollout)?;
        let value_net = &net.nets()[1];
        let adam = AdamConfig { lr: config.learning_rate, eps: config.adam_eps, ..AdamConfig::default() };
        let value_adam = FastAdam::new(value_net.num_params(), adam).map_err(nn)?;
        let value_ws = value_net.workspace(config.batch_size).map_err(nn)?;
        let value_grads = value_net.zero_grads();
        let obs_norm = config.normalize_obs.then(|| ObsNormalizer::new(d, config.clip_obs as f32));
        let reward_norm =
            config.normalize_reward.then(|| RewardNormalizer::new(n, config.gamma, config.clip_reward as f32));
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(venv, obs_norm, reward_norm)?;
        let buffer = RolloutBuffer::new(config.n_steps, n, d, head.act_dim());
        let b = config.batch_size;
        Ok(Self {
            seed,
            env_id,
            net,
            natural,
            value_adam,
            value_ws,
            value_grads,
            collector,
            collector_started: false,
            indices: (0..rollout).collect(),
            advantages: vec![0.0; rollout],
            buffer,
            episodes: Vec::new(),
            action_rng: seeds.rng("action"),
            minibatch_rng: seeds.rng("minibatch"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            last_update: None,
            mb_obs: vec![0.0; b * d],
            mb_returns: vec![0.0; b],
            mb_values: vec![0.0; b],
            d_values: vec![0.0; b],
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            config,
        })
    }

    /// The config.
    pub fn config(&self) -> &TrpoConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The networks (`nets()[0]` the policy, `nets()[1]` the critic).
    pub fn actor_critic(&self) -> &ActorCritic {
        &self.net
    }

    /// The observation normalisation, if on.
    pub fn obs_normalizer(&self) -> Option<&ObsNormalizer> {
        self.collector.obs_normalizer()
    }

    /// The scalars of the last update, if any.
    pub fn last_update(&self) -> Option<&TrpoUpdateStats> {
        self.last_update.as_ref()
    }

    /// One update on the collected rollout: the policy step, then the critic fit.
    fn update(&mut self) -> Result<TrpoUpdateStats> {
        let total = self.buffer.len();
        // Notes eq. 51–52: GAE(λ) advantages, returns = advantages + values.
        self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
        self.advantages.copy_from_slice(&self.buffer.advantages);
        if self.config.normalize_advantage && total > 1 {
            normalize_advantages(&mut self.advantages, 1e-8)?;
        }
        let batch = PolicyBatch { obs: &self.buffer.obs, actions: &self.buffer.actions, advantages: &self.advantages };
        self.natural.prepare(&self.net.nets()[0], self.net.log_std(), &batch)?;
        let policy = self.natural.step(&self.config.step_options()).map_err(|e| match e {
            HarnessError::Diverged { what, .. } => HarnessError::Diverged { step: self.step, what },
            other => other,
        })?;
        check_finite("the policy KL", policy.kl, self.step)?;
        check_finite("the surrogate improvement", policy.surrogate_improvement, self.step)?;
        if policy.accepted {
            let theta = self.natural.theta_new();
            let np = self.net.nets()[0].num_params();
            let log_std_slot = self.net.nets().len();
            self.net.for_each_param(|k, params, _| {
                if k == 0 {
                    params.copy_from_slice(&theta[..np]);
                } else if k == log_std_slot {
                    params.copy_from_slice(&theta[np..]);
                }
                Ok(())
            })?;
        }
        let value_loss = self.fit_critic()?;
        let explained_variance = explained_variance(&self.buffer.values, &self.buffer.returns);
        Ok(TrpoUpdateStats { policy, value_loss, explained_variance })
    }

    /// `n_critic_updates` epochs of Adam on mean((V(s) − R)²) over shuffled minibatches.
    fn fit_critic(&mut self) -> Result<f64> {
        let nn = |e| HarnessError::algorithm("fitting the TRPO critic", e);
        let (d, total, b) = (self.buffer.obs_dim, self.buffer.len(), self.config.batch_size);
        let (mut loss_sum, mut steps) = (0.0f64, 0usize);
        for _ in 0..self.config.n_critic_updates {
            shuffle(&mut self.indices, &mut self.minibatch_rng);
            for start in (0..total).step_by(b) {
                let idx = &self.indices[start..(start + b).min(total)];
                let m = idx.len();
                for (j, &i) in idx.iter().enumerate() {
                    self.mb_obs[j * d..(j + 1) * d].copy_from_slice(&self.buffer.obs[i * d..(i + 1) * d]);
                    self.mb_returns[j] = self.buffer.returns[i];
                }
                let value_net = &self.net.nets()[1];
                value_net
                    .forward(&self.mb_obs[..m * d], m, &mut self.value_ws, &mut self.mb_values[..m])
                    .map_err(nn)?;
                let mut loss = 0.0f64;
                let scale = 2.0 / m as f32;
                for ((g, v), r) in self.d_values[..m].iter_mut().zip(&self.mb_values[..m]).zip(&self.mb_returns[..m]) {
                    let err = v - r;
                    loss += f64::from(err * err);
                    *g = scale * err;
                }
                let loss = loss / m as f64;
                check_finite("the value loss", loss, self.step)?;
                value_net.backward(&mut self.value_ws, &self.d_values[..m], &mut self.value_grads, None).map_err(nn)?;
                let (adam, grads) = (&mut self.value_adam, &self.value_grads);
                self.net.for_each_param(|k, params, _| {
                    if k == 1 {
                        adam.step(params, grads).map_err(|e| HarnessError::algorithm("Adam step", e))
                    } else {
                        Ok(())
                    }
                })?;
                loss_sum += loss;
                steps += 1;
            }
        }
        Ok(if steps > 0 { loss_sum / steps as f64 } else { 0.0 })
    }

    fn reset_seed(&self) -> u64 {
        if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) }
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on copies of `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::new(config, env, seed))
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on environments made by `env_fn`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::from_factory(config, env_fn, seed))
    }

    fn load_with(dir: &Path, build: impl FnOnce(TrpoConfig, u64) -> Result<Self>) -> Result<Self> {
        let (config, extra, norm, step): (TrpoConfig, TrpoExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "trpo", "TRPO")?;
        let mut agent = build(config, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the TRPO weights", e))?;
        agent.restore_from_store(&store, extra.adam_steps)?;
        norm.restore(&mut agent.collector)?;
        agent.collector_started = false;
        agent.step = step;
        agent.action_rng = extra.action_rng.restore()?;
        agent.minibatch_rng = extra.minibatch_rng.restore()?;
        Ok(agent)
    }

    /// Weights and the critic's Adam moments in one store (the layout the checkpoint holds).
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let nn = |e| HarnessError::algorithm("building the TRPO checkpoint", e);
        let mut store = self.net.to_param_store()?;
        let (m, v) = self.value_adam.moments();
        store.insert_f64("critic_adam.m", &[m.len()], m.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
        store.insert_f64("critic_adam.v", &[v.len()], v.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
        Ok(store)
    }

    fn restore_from_store(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        let nn = |e| HarnessError::algorithm("restoring the TRPO checkpoint", e);
        self.net.load_param_store(store)?;
        let read = |name: &str| -> Result<Vec<f32>> {
            store.require(name).and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)
        };
        let (m, v) = (read("critic_adam.m")?, read("critic_adam.v")?);
        self.value_adam.restore(&m, &v, adam_steps).map_err(nn)
    }
}

impl Agent for Trpo {
    fn algo_name(&self) -> &'static str {
        "trpo"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<deeprl_core::Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "TRPO act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_scratch.len()
            )));
        }
        self.obs_scratch.copy_from_slice(obs);
        self.collector.normalize_obs(&mut self.obs_scratch);
        self.net.act_one(&self.obs_scratch, deterministic, &mut self.eval_rng, &mut self.action_scratch)?;
        flat_to_action(self.collector.action_space(), &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let per_rollout = self.buffer.len() as u64;
        let n_envs = self.buffer.num_envs as u64;
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                self.collector.reset(self.reset_seed())?;
                self.collector_started = true;
            }
            self.episodes.clear();
            self.collector.collect(&mut self.net, &mut self.action_rng, &mut self.buffer, &mut self.episodes)?;
            let start = self.step;
            self.step += per_rollout;
            for e in &self.episodes {
                ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
            }
            let stats = self.update()?;
            self.last_update = Some(stats);
            let step = self.step;
            let p = &stats.policy;
            for (key, value) in [
                ("policy/kl", p.kl),
                ("policy/surrogate_improvement", p.surrogate_improvement),
                ("policy/expected_improvement", p.expected_improvement),
                ("policy/line_search_steps", p.line_search_steps as f64),
                ("policy/accepted", if p.accepted { 1.0 } else { 0.0 }),
                ("policy/step_size", p.step_size),
                ("policy/step_fraction", p.step_fraction),
                ("policy/grad_norm", p.grad_norm),
                ("policy/cg_iterations", p.cg_iterations as f64),
                ("policy/entropy", p.entropy),
                ("value/loss", stats.value_loss),
                ("value/explained_variance", stats.explained_variance),
            ] {
                if value.is_finite() {
                    ctx.log(step, key, value)?;
                }
            }
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.collector.save_snapshot(out)?;
        out.rng(&self.eval_rng);
        out.usizes(&self.indices);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        self.indices = load_permutation(input, self.indices.len(), "minibatch permutation")?;
        self.collector_started = true;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("trpo", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let norm = NormalizationState::capture(&self.collector);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising TRPO state: {e}"));
        meta.normalization = serde_json::to_value(&norm).map_err(json)?;
        let extra = TrpoExtra {
            seed: self.seed,
            adam_steps: self.value_adam.steps(),
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(&self.minibatch_rng),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the TRPO checkpoint", e))
    }
}
