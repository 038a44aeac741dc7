//! Pieces shared by DDPG, TD3 and SAC: action scaling, Q-network construction and input
//! layout, Bellman targets (plain, clipped double-Q, soft), losses and their gradients, the
//! environment-interaction loop, the training schedule, Gaussian noise and checkpoint helpers.
//!
//! The networks are [`FastMlp`]s (flat f32 parameters, hand-written backward pass): an update
//! is a handful of GEMMs with no autograd graph. The gradient of the actor's objective through
//! the critic (notes §7.5, ∂Q/∂θ = ∂μ/∂θ · ∂Q/∂a) is computed explicitly: [`input_gradient`]
//! back-propagates through the critic to its action inputs only (no weight gradients, so the
//! critic is untouched), and the actor's backward pass takes that as its output gradient.

use deeprl_core::Space;
use deeprl_core::seeding::DeepRng;
use deeprl_core::wrappers::RunningMeanStd;
use deeprl_nn::fast::gemm::{Mat, matmul};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, MlpConfig};
use rand::RngExt;

use crate::harness::error::{HarnessError, Result};

// ---------------------------------------------------------------------------------------------
// Actions

/// Maps actions between the policy's unit box (−1, 1)^A and the environment's bounded `Box`.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionScaler {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionScaler {
    /// The scaler for `space`, which must be a `Box` with finite bounds (`algo` and `env_id`
    /// name the error otherwise).
    pub fn from_space(space: &Space, algo: &str, env_id: &str) -> Result<Self> {
        let Some(b) = space.as_box() else {
            return Err(HarnessError::InvalidArgument(format!(
                "{algo} needs a continuous (Box) action space, but {env_id} has {space}"
            )));
        };
        if !b.is_bounded() {
            return Err(HarnessError::InvalidArgument(format!(
                "{algo} needs finite action bounds to scale its (-1, 1) outputs, but {env_id} has {space}"
            )));
        }
        if let Some(i) = b.low.iter().zip(&b.high).position(|(lo, hi)| lo >= hi) {
            return Err(HarnessError::InvalidArgument(format!(
                "{env_id}: action coordinate {i} has low {} >= high {}",
                b.low[i], b.high[i]
            )));
        }
        Ok(Self { low: b.low.clone(), high: b.high.clone() })
    }

    /// Action dimension.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// `out = low + (clip(u, −1, 1) + 1) / 2 · (high − low)`.
    pub fn to_env(&self, unit: &[f32], out: &mut [f32]) {
        for (((o, &u), &lo), &hi) in out.iter_mut().zip(unit).zip(&self.low).zip(&self.high) {
            *o = lo + 0.5 * (u.clamp(-1.0, 1.0) + 1.0) * (hi - lo);
        }
    }

    /// The inverse of [`to_env`](Self::to_env): `u = 2 (a − low) / (high − low) − 1`.
    pub fn to_unit(&self, env_action: &[f32], out: &mut [f32]) {
        for (((o, &a), &lo), &hi) in out.iter_mut().zip(env_action).zip(&self.low).zip(&self.high) {
            *o = 2.0 * (a - lo) / (hi - lo) - 1.0;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Networks

/// An `obs_dim → hidden… → out_dim` ReLU network with torch's default init (as SB3's
/// actor and critic MLPs), identity or tanh output.
pub fn relu_mlp(input_dim: usize, hidden: &[usize], output_dim: usize, output: Activation) -> MlpConfig {
    MlpConfig::new(input_dim, hidden, output_dim).activation(Activation::Relu).output_activation(output)
}

/// Builds a network, naming it in the error.
pub fn build_net(config: &MlpConfig, what: &str, rng: &mut DeepRng) -> Result<FastMlp> {
    FastMlp::new(config, rng).map_err(|e| HarnessError::algorithm(format!("building the {what} network"), e))
}

/// A workspace for `batch` rows, naming the network in the error.
pub fn workspace(net: &FastMlp, batch: usize, what: &str) -> Result<Workspace> {
    net.workspace(batch).map_err(|e| HarnessError::algorithm(format!("{what} workspace"), e))
}

/// Writes the critic input rows `[obs | action]` (`[batch × (obs_dim + act_dim)]`).
pub fn write_critic_input(obs: &[f32], actions: &[f32], obs_dim: usize, act_dim: usize, out: &mut [f32]) {
    let width = obs_dim + act_dim;
    for ((row, o), a) in out.chunks_exact_mut(width).zip(obs.chunks_exact(obs_dim)).zip(actions.chunks_exact(act_dim)) {
        row[..obs_dim].copy_from_slice(o);
        row[obs_dim..].copy_from_slice(a);
    }
}

/// Bound of the whitened inputs of the bonus models (RND's paper's).
pub const WHITENED_CLIP: f32 = 5.0;

/// Copies the rows of `obs` into `out` whitened by `stats` and clipped to ±[`WHITENED_CLIP`]
/// (the inputs of RND and EX2); returns the number of rows.
pub fn whiten_rows(stats: &RunningMeanStd, obs: &[f32], out: &mut [f32]) -> usize {
    let w = &mut out[..obs.len()];
    w.copy_from_slice(obs);
    for row in w.chunks_exact_mut(stats.dim()) {
        stats.normalize(row, 1e-8, Some(WHITENED_CLIP));
    }
    obs.len() / stats.dim()
}

/// Forward pass into `ws`, returning the output; errors name the network.
pub fn forward<'w>(net: &FastMlp, x: &[f32], batch: usize, ws: &'w mut Workspace, what: &str) -> Result<&'w [f32]> {
    net.forward_ws(x, batch, ws).map_err(|e| HarnessError::algorithm(format!("{what} forward pass"), e))
}

/// Backward pass of the last forward in `ws`, overwriting `grads`; errors name the network.
pub fn backward(net: &FastMlp, ws: &mut Workspace, grad_out: &[f32], grads: &mut [f32], what: &str) -> Result<()> {
    net.backward(ws, grad_out, grads, None).map_err(|e| HarnessError::algorithm(format!("{what} backward pass"), e))
}

/// Scratch buffers for [`input_gradient`].
#[derive(Clone, Debug, Default)]
pub struct InputGradScratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

/// ∂L/∂x of a ReLU network with identity output, given `grad_out = ∂L/∂y` for the last forward
/// pass held in `ws`: only the input gradient, no weight gradients (the actor's objective
/// differentiates through a critic that it must not change, notes §7.5).
pub fn input_gradient(
    net: &FastMlp,
    ws: &Workspace,
    grad_out: &[f32],
    grad_input: &mut [f32],
    scratch: &mut InputGradScratch,
) -> Result<()> {
    if net.activation() != Activation::Relu || net.output_activation() != Activation::Identity {
        return Err(HarnessError::InvalidArgument(format!(
            "input_gradient supports ReLU networks with a linear output, not {:?}/{:?}",
            net.activation(),
            net.output_activation()
        )));
    }
    let batch = ws.batch();
    if grad_out.len() != batch * net.output_dim() || grad_input.len() != batch * net.input_dim() {
        return Err(HarnessError::InvalidArgument(format!(
            "input_gradient: grad_out of {} and grad_input of {} values for a batch of {batch} ({} -> {})",
            grad_out.len(),
            grad_input.len(),
            net.input_dim(),
            net.output_dim()
        )));
    }
    let nn = |e| HarnessError::algorithm("critic input gradient", e);
    let widest = net.widths().iter().copied().max().unwrap_or(0) * batch;
    scratch.a.resize(widest, 0.0);
    scratch.b.resize(widest, 0.0);
    let layers = net.layers();
    let (mut dz, mut dh) = (&mut scratch.a, &mut scratch.b);
    dz[..grad_out.len()].copy_from_slice(grad_out);
    for l in (0..layers.len()).rev() {
        let layout = layers[l];
        let weight = Mat::new(&net.params()[layout.weight_offset..layout.bias_offset], layout.out_dim, layout.in_dim)
            .map_err(nn)?;
        let dz_mat = Mat::new(&dz[..batch * layout.out_dim], batch, layout.out_dim).map_err(nn)?;
        if l == 0 {
            return matmul(1.0, dz_mat, weight, 0.0, grad_input).map_err(nn);
        }
        let n_in = batch * layout.in_dim;
        matmul(1.0, dz_mat, weight, 0.0, &mut dh[..n_in]).map_err(nn)?;
        // Through the ReLU below: the derivative is 1 where its output was positive.
        let h = ws.layer_output(l - 1).ok_or_else(|| HarnessError::InvalidArgument("workspace layers".into()))?;
        for (g, &hv) in dh[..n_in].iter_mut().zip(h) {
            *g = if hv > 0.0 { *g } else { 0.0 };
        }
        std::mem::swap(&mut dz, &mut dh);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Targets and losses

/// Bellman target `y = r + γ (1 − terminated) v(s')` (notes §7.2): truncated transitions
/// bootstrap, terminated ones do not.
pub fn bellman_target(rewards: &[f32], terminated: &[f32], next_values: &[f32], gamma: f64, out: &mut [f32]) {
    let gamma = gamma as f32;
    for (((y, &r), &d), &v) in out.iter_mut().zip(rewards).zip(terminated).zip(next_values) {
        *y = r + gamma * (1.0 - d) * v;
    }
}

/// Clipped double-Q value `min(Q₁', Q₂')` of the next state (TD3, Fujimoto et al. 2018; the
/// two-network double Q-learning of notes §7.3), minus `alpha · log π(a'|s')` for SAC's soft
/// value (notes §13.7: V = E[Q − α log π]); pass empty `next_log_probs` (or α = 0) for TD3.
pub fn clipped_double_q(q1: &[f32], q2: &[f32], alpha: f32, next_log_probs: &[f32], out: &mut [f32]) {
    for (i, (o, (&a, &b))) in out.iter_mut().zip(q1.iter().zip(q2)).enumerate() {
        let entropy_term = next_log_probs.get(i).map_or(0.0, |lp| alpha * lp);
        *o = a.min(b) - entropy_term;
    }
}

/// Mean squared error `mean((q − y)²)` and its gradient `∂(scale·L)/∂q = scale · 2 (q − y) / B`
/// written into `grad` (pass `scale = 0.5` for the ½-MSE of SB3's SAC).
pub fn mse_and_grad(q: &[f32], y: &[f32], scale: f32, grad: &mut [f32]) -> f64 {
    squared_error_and_grad(q, y, scale, q.len(), grad) / f64::from(q.len().max(1) as f32)
}

/// The rows of a minibatch of `batch` rows that one core handles (a split gradient step):
/// writes `∂(scale·L)/∂q = scale · 2 (q − y) / batch` into `grad` — the mean of
/// [`mse_and_grad`] is over the whole minibatch, not these rows — and returns the sum
/// `Σ (q − y)²` over the rows, so that the lanes' sums over `batch` give the minibatch's loss.
/// With all `batch` rows the gradient is [`mse_and_grad`]'s, bit for bit.
pub fn squared_error_and_grad(q: &[f32], y: &[f32], scale: f32, batch: usize, grad: &mut [f32]) -> f64 {
    let n = batch.max(1) as f32;
    let mut sum = 0.0f64;
    for ((g, &qv), &yv) in grad.iter_mut().zip(q).zip(y) {
        let diff = qv - yv;
        sum += f64::from(diff) * f64::from(diff);
        *g = scale * 2.0 * diff / n;
    }
    sum
}

/// Fills `out` with independent N(0, 1) draws (Box–Muller in f64, both outputs used).
pub fn fill_standard_normal(rng: &mut DeepRng, out: &mut [f32]) {
    let mut chunks = out.chunks_mut(2);
    for pair in &mut chunks {
        // 1 − U lies in (0, 1], so the log is finite.
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        let radius = (-2.0 * u1.ln()).sqrt();
        let angle = std::f64::consts::TAU * u2;
        pair[0] = (radius * angle.cos()) as f32;
        if let Some(second) = pair.get_mut(1) {
            *second = (radius * angle.sin()) as f32;
        }
    }
}

/// Polyak averaging of a target network, θ' ← (1 − τ) θ' + τ θ (notes §7.2, with the notes'
/// τ written as 1 − τ here, as SB3 does); split over both cores with two threads.
pub fn polyak(target: &mut FastMlp, source: &FastMlp, tau: f64) -> Result<()> {
    fast::polyak_update(target, source, tau).map_err(|e| HarnessError::algorithm("target-network update", e))
}

/// Layers of a learner's networks that training leaves as they are (`frozen_layers`:
/// `actor.0`, `critic1.2`, or a whole network `actor`; notes §15.1, fine-tuning only the rest
/// of a transferred policy): their gradients are zeroed before each Adam step, so Adam, whose
/// moments then stay 0, never moves them.
#[derive(Clone, Debug, Default)]
pub struct FrozenLayers {
    /// `(start, end)` parameter ranges of each network, by its index in `new`'s list.
    ranges: Vec<Vec<(usize, usize)>>,
}

impl FrozenLayers {
    /// Resolves `names` against the networks `nets` (name, network); an unknown name is an
    /// error listing the layers there are.
    pub fn new(names: &[String], nets: &[(&str, &FastMlp)]) -> Result<Self> {
        let mut ranges = vec![Vec::new(); nets.len()];
        for name in names {
            let (net, layer) = match name.split_once('.') {
                Some((net, layer)) => (net, Some(layer)),
                None => (name.as_str(), None),
            };
            let found = nets.iter().position(|(n, _)| *n == net).and_then(|k| {
                let layers = nets[k].1.layers();
                match layer {
                    None => Some((k, 0, nets[k].1.num_params())),
                    Some(l) => {
                        l.parse::<usize>().ok().and_then(|i| layers.get(i)).map(|l| (k, l.weight_offset, l.end()))
                    }
                }
            });
            let Some((k, start, end)) = found else {
                let all: Vec<String> =
                    nets.iter().flat_map(|(p, n)| (0..n.layers().len()).map(move |i| format!("{p}.{i}"))).collect();
                let whole: Vec<&str> = nets.iter().map(|(p, _)| *p).collect();
                return Err(HarnessError::Config(format!(
                    "frozen_layers: no layer `{name}` (the layers: {}; or a whole network: {})",
                    all.join(", "),
                    whole.join(", ")
                )));
            };
            ranges[k].push((start, end));
        }
        Ok(Self { ranges })
    }

    /// The frozen `(start, end)` parameter ranges of network `net`.
    pub fn ranges(&self, net: usize) -> &[(usize, usize)] {
        self.ranges.get(net).map_or(&[][..], Vec::as_slice)
    }

    /// The frozen values of network `net`'s `params`, in range order (for
    /// [`restore`](Self::restore) after an optimiser step that moves them anyway: an L2 weight
    /// penalty inside Adam's gradient).
    pub fn save(&self, net: usize, params: &[f32]) -> Vec<f32> {
        self.ranges(net).iter().flat_map(|&(start, end)| params[start..end].iter().copied()).collect()
    }

    /// Writes back what [`save`](Self::save) took.
    pub fn restore(&self, net: usize, saved: &[f32], params: &mut [f32]) {
        let mut at = 0;
        for &(start, end) in self.ranges(net) {
            params[start..end].copy_from_slice(&saved[at..at + end - start]);
            at += end - start;
        }
    }

    /// Zeroes the frozen parts of network `net`'s gradient.
    pub fn zero(&self, net: usize, grads: &mut [f32]) {
        for &(start, end) in self.ranges.get(net).map_or(&[][..], Vec::as_slice) {
            grads[start..end].fill(0.0);
        }
    }
}

/// One Adam step on a network, naming it in the error.
pub fn adam_step(adam: &mut fast::Adam, net: &mut FastMlp, grads: &[f32], what: &str) -> Result<()> {
    adam.step(net.params_mut(), grads).map_err(|e| HarnessError::algorithm(format!("{what} Adam step"), e))
}

/// Runs `work(0, parts[0])` and `work(1, parts[1])` — the two critics' independent work of one
/// gradient step — and returns both results in that order. When the network layer may use two
/// threads (`deeprl_nn::set_num_threads(2)`, the CLI's `--threads 2`), critic 1 runs on a
/// second thread while critic 0 runs on this one, each keeping its matrix products on its own
/// thread (one hand-off per call, to a persistent helper thread: [`fast::parallel::join`],
/// instead of one per product); otherwise one after the other.
/// Each critic's arithmetic is the same either way, so results do not depend on the thread
/// count. A panic on the second thread is re-raised here.
pub fn for_both_critics<T: Send, R: Send>(
    parts: [T; 2],
    work: impl Fn(usize, T) -> Result<R> + Sync,
) -> Result<[R; 2]> {
    let [first, second] = parts;
    let work = &work;
    let (r0, r1) = fast::parallel::join(move || work(0, first), move || work(1, second));
    Ok([r0?, r1?])
}

/// `qs[i] = nets[i](input)` for each critic (one or two, each with its workspace): the two
/// side by side under [`for_both_critics`]'s rules, one alone on this thread.
pub fn forward_each(
    nets: &[FastMlp],
    wss: &mut [Workspace],
    qs: &mut [Vec<f32>],
    input: &[f32],
    batch: usize,
    what: &str,
) -> Result<()> {
    let work = |_, (net, ws, q): (&FastMlp, &mut Workspace, &mut Vec<f32>)| -> Result<()> {
        q.copy_from_slice(forward(net, input, batch, ws, what)?);
        Ok(())
    };
    match (nets, wss, qs) {
        ([n0, n1], [w0, w1], [q0, q1]) => for_both_critics([(n0, w0, q0), (n1, w1, q1)], work).map(|_| ()),
        (nets, wss, qs) => {
            for ((net, ws), q) in nets.iter().zip(wss.iter_mut()).zip(qs.iter_mut()) {
                work(0, (net, ws, q))?;
            }
            Ok(())
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Training schedule

// ---------------------------------------------------------------------------------------------
// Environment interaction

/// Draws a uniform action in (−1, 1)^A (the warm-up before `learning_starts`).
pub fn uniform_unit_action(rng: &mut DeepRng, out: &mut [f32]) {
    for v in out {
        *v = rng.random_range(-1.0f32..1.0);
    }
}

// ---------------------------------------------------------------------------------------------
// Demonstrations in the replay buffer (notes §17.4)

// ---------------------------------------------------------------------------------------------
// Checkpoint helpers
