//! The actor-critic networks of the on-policy family (PPO, A2C, TRPO/NPG, the online
//! actor-critic, GAIL and GCL): policy and value MLPs on the fused fast path
//! ([`deeprl_nn::fast`]), their policy heads (categorical logits, or Gaussian means with a
//! state-independent log-std), and the loss gradients derived by hand in
//! [`actor_critic_gradients`] — the clipped surrogate (notes eq. 58), the value loss (eq. 59)
//! and the entropy bonus (eq. 60) — checked against candle autograd in the tests. On RL-sized
//! networks this avoids candle's per-op overhead, which dominates a PPO update.

use std::path::Path;

use deeprl_core::seeding::DeepRng;
use deeprl_nn::fast::{FastMlp, Workspace};
use deeprl_nn::read_checkpoint_meta;
use deeprl_nn::{MlpConfig, ParamStore};
use rand::RngExt;

use crate::common::rollout::{NormalizationState, RolloutPolicy};
use crate::harness::config::ConfigBuilder;
use crate::harness::{AlgoConfig, HarnessError, Result};

use crate::nets::actor_critic_loss::{LN_2PI, log_prob_of};
pub use crate::nets::actor_critic_loss::{
    LossCoefs, LossGrads, LossStats, MinibatchView, NetOutputs, NetSpec, PolicyHead, PolicyObjective,
    actor_critic_gradients, bc_gradients,
};
use crate::nets::critic::FrozenLayers;

/// A standard normal draw (Box–Muller) from our generator.
fn standard_normal(rng: &mut DeepRng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Policy and value networks on [`FastMlp`]s: two separate MLPs, or a shared trunk with a
/// linear policy head and a linear value head; plus the log-std of a Gaussian policy.
pub struct ActorCritic {
    head: PolicyHead,
    obs_dim: usize,
    shared: bool,
    /// Separate: `[policy, value]`; shared: `[trunk, policy head, value head]`.
    nets: Vec<FastMlp>,
    grads: Vec<Vec<f32>>,
    log_std: Vec<f32>,
    log_std_grad: Vec<f32>,
    act_ws: Vec<Workspace>,
    train_ws: Vec<Workspace>,
    act_batch: usize,
    train_batch: usize,
    head_out: Vec<f32>,
    value_out: Vec<f32>,
    d_head: Vec<f32>,
    d_value: Vec<f32>,
    d_trunk: [Vec<f32>; 2],
    probs: Vec<f32>,
    /// Workspaces and buffers of the imitation term (empty until [`ActorCritic::enable_bc`]).
    bc: BcScratch,
    /// Gradient ranges held at zero: frozen layers ([`ActorCritic::freeze`]).
    frozen: FrozenLayers,
}

/// Scratch of the imitation term's forward and backward passes through the policy, separate
/// from the training workspaces so it can run after the RL minibatch's backward pass.
#[derive(Default)]
struct BcScratch {
    ws: Vec<Workspace>,
    batch: usize,
    head_out: Vec<f32>,
    d_head: Vec<f32>,
    d_trunk: Vec<f32>,
    d_log_std: Vec<f32>,
}

impl ActorCritic {
    /// Networks for `obs_dim` observations and `head`, initialised from `rng`, with
    /// workspaces for acting on up to `act_batch` rows and training on up to `train_batch`.
    pub fn new(
        obs_dim: usize,
        head: PolicyHead,
        spec: &NetSpec,
        rng: &mut DeepRng,
        act_batch: usize,
        train_batch: usize,
    ) -> Result<Self> {
        let nn = |e| HarnessError::algorithm("building the actor-critic networks", e);
        let sqrt2 = std::f64::consts::SQRT_2;
        let with_init = |c: MlpConfig, out_gain: f64| {
            if spec.ortho_init { c.orthogonal(sqrt2, out_gain) } else { c.torch_default_init() }
        };
        let nets = if spec.shared {
            let Some(&width) = spec.hidden.last() else {
                return Err(HarnessError::InvalidArgument("a shared trunk needs at least one hidden layer".into()));
            };
            let trunk_hidden = &spec.hidden[..spec.hidden.len() - 1];
            let trunk = with_init(MlpConfig::new(obs_dim, trunk_hidden, width), sqrt2)
                .activation(spec.activation)
                .output_activation(spec.activation);
            let pi = with_init(MlpConfig::new(width, &[], head.out_dim()), 0.01);
            let vf = with_init(MlpConfig::new(width, &[], 1), 1.0);
            vec![
                FastMlp::new(&trunk, rng).map_err(nn)?,
                FastMlp::new(&pi, rng).map_err(nn)?,
                FastMlp::new(&vf, rng).map_err(nn)?,
            ]
        } else {
            let pi = with_init(MlpConfig::new(obs_dim, &spec.hidden, head.out_dim()), 0.01).activation(spec.activation);
            let vf = with_init(MlpConfig::new(obs_dim, &spec.hidden, 1), 1.0).activation(spec.activation);
            vec![FastMlp::new(&pi, rng).map_err(nn)?, FastMlp::new(&vf, rng).map_err(nn)?]
        };
        let workspaces = |batch: usize| -> Result<Vec<Workspace>> {
            nets.iter().map(|n| n.workspace(batch.max(1)).map_err(nn)).collect()
        };
        let (act_batch, train_batch) = (act_batch.max(1), train_batch.max(1));
        let act_ws = workspaces(act_batch)?;
        let train_ws = workspaces(train_batch)?;
        let log_std = match head {
            PolicyHead::Gaussian { dim } => vec![spec.log_std_init as f32; dim],
            PolicyHead::Categorical { .. } => Vec::new(),
        };
        let rows = act_batch.max(train_batch);
        let trunk_width = if spec.shared { spec.hidden.last().copied().unwrap_or(1) } else { 0 };
        Ok(Self {
            head,
            obs_dim,
            shared: spec.shared,
            grads: nets.iter().map(FastMlp::zero_grads).collect(),
            nets,
            log_std_grad: vec![0.0; log_std.len()],
            log_std,
            act_ws,
            train_ws,
            act_batch,
            train_batch,
            head_out: vec![0.0; rows * head.out_dim()],
            value_out: vec![0.0; rows],
            d_head: vec![0.0; rows * head.out_dim()],
            d_value: vec![0.0; rows],
            d_trunk: [vec![0.0; rows * trunk_width], vec![0.0; rows * trunk_width]],
            probs: vec![0.0; head.out_dim()],
            bc: BcScratch::default(),
            frozen: FrozenLayers::default(),
        })
    }

    /// Allocates the workspaces of [`accumulate_bc_grads`](Self::accumulate_bc_grads) for
    /// demonstration minibatches of up to `batch` rows.
    pub fn enable_bc(&mut self, batch: usize) -> Result<()> {
        let nn = |e| HarnessError::algorithm("building the imitation-loss workspaces", e);
        let batch = batch.max(1);
        let policy_nets = if self.shared { &self.nets[..2] } else { &self.nets[..1] };
        let ws = policy_nets.iter().map(|n| n.workspace(batch).map_err(nn)).collect::<Result<Vec<_>>>()?;
        let trunk_width = if self.shared { self.nets[0].output_dim() } else { 0 };
        let k = self.head.out_dim();
        self.bc = BcScratch {
            ws,
            batch,
            head_out: vec![0.0; batch * k],
            d_head: vec![0.0; batch * k],
            d_trunk: vec![0.0; batch * trunk_width],
            d_log_std: vec![0.0; self.log_std.len()],
        };
        Ok(())
    }

    /// Sets every gradient buffer (networks and log-std) to zero.
    pub fn zero_grads(&mut self) {
        for g in self.grads.iter_mut().chain(std::iter::once(&mut self.log_std_grad)) {
            g.fill(0.0);
        }
    }

    /// Adds the gradient of the imitation term `coef · (−mean log π(a|s))` on the demonstration
    /// pairs `obs [B × obs_dim]`, `actions [B × act_dim]` to the gradient buffers (on top of
    /// whatever [`loss_and_grads`](Self::loss_and_grads) left there); returns the mean negative
    /// log-likelihood. Needs [`enable_bc`](Self::enable_bc) with a capacity of at least B.
    pub fn accumulate_bc_grads(&mut self, obs: &[f32], actions: &[f32], coef: f32) -> Result<f64> {
        let nn = |e| HarnessError::algorithm("imitation-loss pass through the policy", e);
        let (d, a, k) = (self.obs_dim, self.head.act_dim(), self.head.out_dim());
        let n = actions.len() / a;
        if n == 0 || n > self.bc.batch || actions.len() != n * a || obs.len() != n * d {
            return Err(HarnessError::InvalidArgument(format!(
                "imitation minibatch of {} observation and {} action values for capacity {} (obs_dim {d}, act_dim {a}); \
                 call enable_bc first",
                obs.len(),
                actions.len(),
                self.bc.batch
            )));
        }
        let bc = &mut self.bc;
        let (head_out, d_head) = (&mut bc.head_out[..n * k], &mut bc.d_head[..n * k]);
        if self.shared {
            let (trunk_ws, pi_ws) = bc.ws.split_at_mut(1);
            let h = self.nets[0].forward_ws(obs, n, &mut trunk_ws[0]).map_err(nn)?;
            self.nets[1].forward(h, n, &mut pi_ws[0], head_out).map_err(nn)?;
        } else {
            self.nets[0].forward(obs, n, &mut bc.ws[0], head_out).map_err(nn)?;
        }
        let nll = bc_gradients(self.head, head_out, &self.log_std, actions, coef, d_head, &mut bc.d_log_std)?;
        if self.shared {
            let w = self.nets[0].output_dim();
            let d_trunk = &mut bc.d_trunk[..n * w];
            // backward_accumulate adds into the input gradient too: start it from zero.
            d_trunk.fill(0.0);
            let (trunk_ws, pi_ws) = bc.ws.split_at_mut(1);
            let (trunk_g, rest) = self.grads.split_at_mut(1);
            self.nets[1].backward_accumulate(&mut pi_ws[0], d_head, &mut rest[0], Some(d_trunk)).map_err(nn)?;
            self.nets[0].backward_accumulate(&mut trunk_ws[0], d_trunk, &mut trunk_g[0], None).map_err(nn)?;
        } else {
            self.nets[0].backward_accumulate(&mut bc.ws[0], d_head, &mut self.grads[0], None).map_err(nn)?;
        }
        for (g, extra) in self.log_std_grad.iter_mut().zip(&bc.d_log_std) {
            *g += extra;
        }
        self.zero_frozen();
        Ok(nll)
    }

    /// The policy head.
    pub fn head(&self) -> PolicyHead {
        self.head
    }

    /// The log-std of a Gaussian policy (empty for a categorical one).
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The networks: `[policy, value]`, or `[trunk, policy head, value head]` when shared.
    pub fn nets(&self) -> &[FastMlp] {
        &self.nets
    }

    /// Total number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.nets.iter().map(FastMlp::num_params).sum::<usize>() + self.log_std.len()
    }

    fn prefixes(&self) -> &'static [&'static str] {
        if self.shared { &["trunk", "pi_head", "vf_head"] } else { &["pi", "vf"] }
    }

    /// Forward pass of `n ≤ batch capacity` rows into `head_out` / `value_out`.
    fn forward(&mut self, obs: &[f32], n: usize, train: bool) -> Result<()> {
        self.forward_heads(obs, n, train, true)
    }

    /// The forward pass, of the value head too when `value` (else `value_out` is stale).
    fn forward_heads(&mut self, obs: &[f32], n: usize, train: bool, value: bool) -> Result<()> {
        let nn = |e| HarnessError::algorithm("actor-critic forward pass", e);
        let k = self.head.out_dim();
        let ws = if train { &mut self.train_ws } else { &mut self.act_ws };
        let (head_out, value_out) = (&mut self.head_out[..n * k], &mut self.value_out[..n]);
        if self.shared {
            let (trunk_ws, rest) = ws.split_at_mut(1);
            let (pi_ws, vf_ws) = rest.split_at_mut(1);
            let h = self.nets[0].forward_ws(obs, n, &mut trunk_ws[0]).map_err(nn)?;
            self.nets[1].forward(h, n, &mut pi_ws[0], head_out).map_err(nn)?;
            if value {
                self.nets[2].forward(h, n, &mut vf_ws[0], value_out).map_err(nn)?;
            }
        } else {
            let (pi_ws, vf_ws) = ws.split_at_mut(1);
            self.nets[0].forward(obs, n, &mut pi_ws[0], head_out).map_err(nn)?;
            if value {
                self.nets[1].forward(obs, n, &mut vf_ws[0], value_out).map_err(nn)?;
            }
        }
        Ok(())
    }

    /// Backward pass of the last training forward pass from `d_head` / `d_value` into `grads`.
    fn backward(&mut self, n: usize) -> Result<()> {
        let nn = |e| HarnessError::algorithm("actor-critic backward pass", e);
        let k = self.head.out_dim();
        let (d_head, d_value) = (&self.d_head[..n * k], &self.d_value[..n]);
        let ws = &mut self.train_ws;
        if self.shared {
            let w = self.nets[0].output_dim();
            let [d1, d2] = &mut self.d_trunk;
            let (trunk_g, rest) = self.grads.split_at_mut(1);
            let (pi_g, vf_g) = rest.split_at_mut(1);
            let (trunk_ws, rest_ws) = ws.split_at_mut(1);
            let (pi_ws, vf_ws) = rest_ws.split_at_mut(1);
            self.nets[1].backward(&mut pi_ws[0], d_head, &mut pi_g[0], Some(&mut d1[..n * w])).map_err(nn)?;
            self.nets[2].backward(&mut vf_ws[0], d_value, &mut vf_g[0], Some(&mut d2[..n * w])).map_err(nn)?;
            for (a, b) in d1[..n * w].iter_mut().zip(&d2[..n * w]) {
                *a += b;
            }
            self.nets[0].backward(&mut trunk_ws[0], &d1[..n * w], &mut trunk_g[0], None).map_err(nn)?;
        } else {
            let (pi_g, vf_g) = self.grads.split_at_mut(1);
            let (pi_ws, vf_ws) = ws.split_at_mut(1);
            self.nets[0].backward(&mut pi_ws[0], d_head, &mut pi_g[0], None).map_err(nn)?;
            self.nets[1].backward(&mut vf_ws[0], d_value, &mut vf_g[0], None).map_err(nn)?;
        }
        self.zero_frozen();
        Ok(())
    }

    /// Freezes the layers `names` (`pi.0`, `vf.1`, `trunk.0`, ... as the checkpoint names them,
    /// or a whole network `pi`): their gradients are zeroed after every backward pass, so Adam
    /// (whose moments then stay 0) never moves them — fine-tuning only the rest (notes §15.1).
    /// Errors list the layers there are.
    pub fn freeze(&mut self, names: &[String]) -> Result<()> {
        let named: Vec<(&str, &FastMlp)> = self.prefixes().iter().copied().zip(&self.nets).collect();
        self.frozen = FrozenLayers::new(names, &named)?;
        Ok(())
    }

    /// The frozen `(start, end)` parameter ranges of network `k` (in [`nets`](Self::nets)' order).
    pub fn frozen_ranges(&self, k: usize) -> &[(usize, usize)] {
        self.frozen.ranges(k)
    }

    fn zero_frozen(&mut self) {
        for (k, grads) in self.grads.iter_mut().enumerate() {
            self.frozen.zero(k, grads);
        }
    }

    /// Forward, loss gradients and backward on one minibatch (`obs [B × obs_dim]`, B at most
    /// the training capacity): afterwards the gradients are ready for [`clip_grad_norm`] and
    /// an optimiser step.
    ///
    /// [`clip_grad_norm`]: Self::clip_grad_norm
    pub fn loss_and_grads(
        &mut self,
        obs: &[f32],
        batch: &MinibatchView<'_>,
        objective: PolicyObjective,
        coefs: &LossCoefs,
    ) -> Result<LossStats> {
        let n = batch.old_log_probs.len();
        if n == 0 || n > self.train_batch || obs.len() != n * self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "actor-critic minibatch of {n} rows ({} observation values) for capacity {} and obs_dim {}",
                obs.len(),
                self.train_batch,
                self.obs_dim
            )));
        }
        self.forward(obs, n, true)?;
        let k = self.head.out_dim();
        let stats = actor_critic_gradients(
            self.head,
            NetOutputs { head: &self.head_out[..n * k], log_std: &self.log_std, values: &self.value_out[..n] },
            batch,
            objective,
            coefs,
            LossGrads {
                head: &mut self.d_head[..n * k],
                log_std: &mut self.log_std_grad,
                values: &mut self.d_value[..n],
            },
        )?;
        self.backward(n)?;
        Ok(stats)
    }

    /// Scales all gradients (networks and log-std together) to a global L2 norm of at most
    /// `max_norm`; returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let (norm, scale) = self.clip_scale(max_norm);
        if scale != 1.0 {
            for g in self.grads.iter_mut().chain(std::iter::once(&mut self.log_std_grad)) {
                g.iter_mut().for_each(|x| *x *= scale);
            }
        }
        norm
    }

    /// The global L2 norm of all gradients (networks and log-std) and the factor that clips it
    /// to at most `max_norm` (1 when it is already within, or not finite), without applying it:
    /// for an optimiser that scales as it reads ([`deeprl_nn::fast::Adam::step_scaled`]).
    pub fn clip_scale(&self, max_norm: f64) -> (f64, f32) {
        let sq: f64 = self
            .grads
            .iter()
            .chain(std::iter::once(&self.log_std_grad))
            .map(|g| deeprl_nn::fast::adam::sum_of_squares(g))
            .sum();
        let norm = sq.sqrt();
        let scale = if norm.is_finite() && norm > max_norm { (max_norm / norm) as f32 } else { 1.0 };
        (norm, scale)
    }

    /// Calls `f(k, params, grads)` for each parameter buffer `k` (networks in order, then the
    /// log-std if any): what an optimiser steps.
    pub fn for_each_param(&mut self, mut f: impl FnMut(usize, &mut [f32], &[f32]) -> Result<()>) -> Result<()> {
        for (k, (net, g)) in self.nets.iter_mut().zip(&self.grads).enumerate() {
            f(k, net.params_mut(), g)?;
        }
        if !self.log_std.is_empty() {
            f(self.nets.len(), &mut self.log_std, &self.log_std_grad)?;
        }
        Ok(())
    }

    /// Sizes of the parameter buffers in [`for_each_param`](Self::for_each_param) order.
    pub fn param_sizes(&self) -> Vec<usize> {
        let mut sizes: Vec<usize> = self.nets.iter().map(FastMlp::num_params).collect();
        if !self.log_std.is_empty() {
            sizes.push(self.log_std.len());
        }
        sizes
    }

    /// All parameters (networks in order, then the log-std) as one flat vector: what a
    /// distributed learner publishes to its actors.
    pub fn flat_params(&self, out: &mut Vec<f32>) {
        out.clear();
        for net in &self.nets {
            out.extend_from_slice(net.params());
        }
        out.extend_from_slice(&self.log_std);
    }

    /// The gradients of the last [`loss_and_grads`](Self::loss_and_grads) in the order of
    /// [`flat_params`](Self::flat_params): what an A3C worker sends.
    pub fn flat_grads(&self, out: &mut Vec<f32>) {
        out.clear();
        for g in &self.grads {
            out.extend_from_slice(g);
        }
        out.extend_from_slice(&self.log_std_grad);
    }

    /// Overwrites every parameter from a vector written by [`flat_params`](Self::flat_params)
    /// of networks of the same shape.
    pub fn set_flat_params(&mut self, flat: &[f32]) -> Result<()> {
        let total: usize = self.param_sizes().iter().sum();
        if flat.len() != total {
            return Err(HarnessError::InvalidArgument(format!(
                "actor-critic parameters: {} values given, the networks have {total}",
                flat.len()
            )));
        }
        let mut start = 0;
        for net in &mut self.nets {
            let dst = net.params_mut();
            dst.copy_from_slice(&flat[start..start + dst.len()]);
            start += dst.len();
        }
        self.log_std.copy_from_slice(&flat[start..]);
        Ok(())
    }

    /// Log-probabilities of `actions` for `obs` (n rows, any n), in training-sized chunks.
    pub fn log_probs(&mut self, obs: &[f32], actions: &[f32], out: &mut [f32]) -> Result<()> {
        let (d, a, k) = (self.obs_dim, self.head.act_dim(), self.head.out_dim());
        let n = out.len();
        let mut start = 0;
        while start < n {
            let m = (n - start).min(self.train_batch);
            self.forward(&obs[start * d..(start + m) * d], m, true)?;
            for i in 0..m {
                let row = &self.head_out[i * k..(i + 1) * k];
                let act = &actions[(start + i) * a..(start + i + 1) * a];
                out[start + i] = log_prob_of(self.head, &self.log_std, row, act);
            }
            start += m;
        }
        Ok(())
    }

    /// The action for one (normalised) observation: the mode if `deterministic`, else a sample.
    pub fn act_one(&mut self, obs: &[f32], deterministic: bool, rng: &mut DeepRng, action: &mut [f32]) -> Result<()> {
        if obs.len() != self.obs_dim || action.len() != self.head.act_dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "observation of {} values (expected {}), action buffer of {} (expected {})",
                obs.len(),
                self.obs_dim,
                action.len(),
                self.head.act_dim()
            )));
        }
        self.forward(obs, 1, false)?;
        self.pick_actions(1, deterministic, rng, action, None);
        Ok(())
    }

    /// Actions (and optionally their log-probabilities) for the `n` rows of the last forward pass.
    fn pick_actions(
        &mut self,
        n: usize,
        deterministic: bool,
        rng: &mut DeepRng,
        actions: &mut [f32],
        mut log_probs: Option<&mut [f32]>,
    ) {
        let k = self.head.out_dim();
        for i in 0..n {
            let row = &self.head_out[i * k..(i + 1) * k];
            match self.head {
                PolicyHead::Categorical { .. } => {
                    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let mut total = 0.0f32;
                    for (p, z) in self.probs.iter_mut().zip(row) {
                        *p = (z - max).exp();
                        total += *p;
                    }
                    let chosen = if deterministic {
                        row.iter().enumerate().fold(0, |best, (j, z)| if *z > row[best] { j } else { best })
                    } else {
                        let u = rng.random::<f32>() * total;
                        let mut acc = 0.0;
                        let mut chosen = k - 1;
                        for (j, p) in self.probs.iter().enumerate() {
                            acc += p;
                            if u < acc {
                                chosen = j;
                                break;
                            }
                        }
                        chosen
                    };
                    actions[i] = chosen as f32;
                    if let Some(lp) = log_probs.as_deref_mut() {
                        lp[i] = row[chosen] - max - total.ln();
                    }
                }
                PolicyHead::Gaussian { dim } => {
                    let out = &mut actions[i * dim..(i + 1) * dim];
                    let mut log_prob = 0.0;
                    for d in 0..dim {
                        let eps = if deterministic { 0.0 } else { standard_normal(rng) };
                        out[d] = row[d] + self.log_std[d].exp() * eps;
                        log_prob += -0.5 * eps * eps - self.log_std[d] - 0.5 * LN_2PI;
                    }
                    if let Some(lp) = log_probs.as_deref_mut() {
                        lp[i] = log_prob;
                    }
                }
            }
        }
    }

    /// All weights as a parameter store (`pi.*`/`vf.*` or `trunk.*`/`pi_head.*`/`vf_head.*`, and
    /// `log_std`), for checkpoints.
    pub fn to_param_store(&self) -> Result<ParamStore> {
        let nn = |e| HarnessError::algorithm("saving the actor-critic weights", e);
        let mut store = ParamStore::cpu();
        for (net, prefix) in self.nets.iter().zip(self.prefixes()) {
            store.extend(&net.to_param_store(prefix).map_err(nn)?).map_err(nn)?;
        }
        if !self.log_std.is_empty() {
            let values = self.log_std.iter().map(|&v| f64::from(v)).collect();
            store.insert_f64("log_std", &[self.log_std.len()], values).map_err(nn)?;
        }
        Ok(store)
    }

    /// Loads the weights from a store laid out as by [`to_param_store`](Self::to_param_store).
    pub fn load_param_store(&mut self, store: &ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("loading the actor-critic weights", e);
        for (net, prefix) in self.nets.iter_mut().zip(["trunk", "pi_head", "vf_head"].iter().zip(["pi", "vf", ""])) {
            let prefix = if self.shared { *prefix.0 } else { prefix.1 };
            net.load_from_store(store, prefix).map_err(nn)?;
        }
        if !self.log_std.is_empty() {
            let values: Vec<f32> =
                store.require("log_std").and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)?;
            if values.len() != self.log_std.len() {
                return Err(HarnessError::InvalidArgument(format!(
                    "checkpoint log_std has {} values, the policy {}",
                    values.len(),
                    self.log_std.len()
                )));
            }
            self.log_std.copy_from_slice(&values);
        }
        Ok(())
    }
}

impl ActorCritic {
    /// Acting takes at most the `act_batch` rows the networks' workspaces were built for.
    fn check_act_batch(&self, n: usize) -> Result<()> {
        if n > self.act_batch {
            return Err(HarnessError::InvalidArgument(format!(
                "acting on {n} observations, the networks were built for {}",
                self.act_batch
            )));
        }
        Ok(())
    }
}

impl RolloutPolicy for ActorCritic {
    fn act_and_value(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
        values: &mut [f32],
    ) -> Result<()> {
        self.check_act_batch(n)?;
        self.forward(obs, n, false)?;
        values.copy_from_slice(&self.value_out[..n]);
        self.pick_actions(n, false, rng, actions, Some(log_probs));
        Ok(())
    }

    fn act(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
    ) -> Result<()> {
        self.check_act_batch(n)?;
        self.forward_heads(obs, n, false, false)?;
        self.pick_actions(n, false, rng, actions, Some(log_probs));
        Ok(())
    }

    fn values(&mut self, obs: &[f32], n: usize, values: &mut [f32]) -> Result<()> {
        let mut start = 0;
        while start < n {
            let m = (n - start).min(self.act_batch);
            self.forward(&obs[start * self.obs_dim..(start + m) * self.obs_dim], m, false)?;
            values[start..start + m].copy_from_slice(&self.value_out[..m]);
            start += m;
        }
        Ok(())
    }
}

/// Fisher–Yates shuffle with our generator.
pub fn shuffle(indices: &mut [usize], rng: &mut DeepRng) {
    for i in (1..indices.len()).rev() {
        let j = rng.random_range(0..=i);
        indices.swap(i, j);
    }
}

/// Reads the metadata of an actor-critic checkpoint in `dir` saved by algorithm `algo`
/// (`label` names it in errors): its config, its algorithm state, its normalisation
/// statistics and its step. Shared by PPO and TRPO, whose checkpoints have the same layout.
pub fn read_actor_critic_checkpoint<C, E>(
    dir: &Path,
    algo: &str,
    label: &str,
) -> Result<(C, E, NormalizationState, u64)>
where
    C: AlgoConfig,
    E: serde::de::DeserializeOwned,
{
    let meta =
        read_checkpoint_meta(dir).map_err(|e| HarnessError::algorithm(format!("reading the {label} checkpoint"), e))?;
    if meta.algorithm != algo {
        return Err(HarnessError::InvalidArgument(format!(
            "{} holds a checkpoint of {}, not of {label}",
            dir.display(),
            meta.algorithm
        )));
    }
    let meta_path = dir.join("meta.json");
    let config: C = ConfigBuilder::new()?.toml_str(&meta.config, &meta_path.display().to_string())?.build()?;
    let extra: E = serde_json::from_value(meta.extra.clone())
        .map_err(|e| HarnessError::parse(&meta_path, format!("{label} state: {e}")))?;
    let norm: NormalizationState = serde_json::from_value(meta.normalization.clone())
        .map_err(|e| HarnessError::parse(&meta_path, format!("normalisation statistics: {e}")))?;
    Ok((config, extra, norm, meta.step))
}
