//! The natural-gradient machinery of TRPO and NPG (notes §8.4.2, §8.5) on an
//! [`crate::nets::ActorCritic`]'s policy: Fisher-vector products from the distribution's analytic Fisher
//! (`F = E[Jᵀ M J]`; `J v` by a forward-mode pass of the MLP, `Jᵀ u` by its backward pass),
//! conjugate gradient on the damped Fisher, and the trust-region step (the largest step whose
//! quadratic KL model equals ε, then a backtracking line search or the plain NPG step).

use deeprl_nn::Activation;
use deeprl_nn::fast::gemm::{Mat, matmul};
use deeprl_nn::fast::{FastMlp, Workspace};
use serde::{Deserialize, Serialize};

use crate::harness::{HarnessError, Result};
use crate::nets::actor_critic::PolicyHead;

/// Conjugate gradient stops once the squared residual norm falls below this.
const CG_RESIDUAL_TOL: f64 = 1e-10;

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
    /// Parameter ranges the step leaves as they are (frozen layers).
    frozen: Vec<(usize, usize)>,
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
            frozen: Vec::new(),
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

    /// Holds the flat parameter ranges `ranges` fixed: the step is solved in the subspace of
    /// the other parameters (their gradient, and each Fisher-vector product, projected onto
    /// it), so the frozen layers keep their values exactly.
    pub fn freeze(&mut self, ranges: &[(usize, usize)]) -> Result<()> {
        if let Some(&(start, end)) = ranges.iter().find(|&&(s, e)| s > e || e > self.theta_old.len()) {
            return Err(HarnessError::InvalidArgument(format!(
                "frozen range {start}..{end} outside the {} policy parameters",
                self.theta_old.len()
            )));
        }
        self.frozen = ranges.to_vec();
        Ok(())
    }

    fn project(frozen: &[(usize, usize)], v: &mut [f32]) {
        for &(start, end) in frozen {
            v[start..end].fill(0.0);
        }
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
            Self::project(&self.frozen, &mut grad);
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
                |v, out| {
                    self.fisher_vector_product(v, damping, out)?;
                    Self::project(&self.frozen, out);
                    Ok(())
                },
                &grad,
                options.cg_iters,
                CG_RESIDUAL_TOL,
                &mut direction,
            )?;
            self.fisher_vector_product(&direction, damping, &mut fisher_direction)?;
            let s_f_s = dot(&direction, &fisher_direction);
            let g_s = dot(&grad, &direction);
            if s_f_s == 0.0 && g_s == 0.0 {
                // The gradient is within CG's residual tolerance of 0 (advantages of ~0 on every
                // state): the solve stops at s = 0 and there is nothing to step along.
                return Ok(());
            }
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
