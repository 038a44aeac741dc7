//! Pieces shared by DDPG, TD3 and SAC: action scaling, Q-network construction and input
//! layout, Bellman targets (plain, clipped double-Q, soft), losses and their gradients, the
//! environment-interaction loop, the training schedule, Gaussian noise and checkpoint helpers.
//!
//! The networks are [`FastMlp`]s (flat f32 parameters, hand-written backward pass): an update
//! is a handful of GEMMs with no autograd graph. The gradient of the actor's objective through
//! the critic (notes §7.5, ∂Q/∂θ = ∂μ/∂θ · ∂Q/∂a) is computed explicitly: [`input_gradient`]
//! back-propagates through the critic to its action inputs only (no weight gradients, so the
//! critic is untouched), and the actor's backward pass takes that as its output gradient.

use std::collections::BTreeMap;

use std::path::Path;

use deeprl_core::buffers::{Batch, ReplayBuffer, Transition};
use deeprl_core::seeding::DeepRng;
use deeprl_core::{Action, Env, Space};
use deeprl_nn::fast::gemm::{Mat, matmul};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, MlpConfig, ParamStore};
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::harness::callbacks::TrainContext;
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

/// An error unless `value` is finite: a diverged loss is reported, never trained on.
pub fn check_finite(what: &str, value: f64, step: u64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(HarnessError::InvalidArgument(format!("{what} is {value} at step {step}: training diverged")))
    }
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

/// What [`TrainSchedule::every`] counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainFreqUnit {
    /// Environment steps.
    #[default]
    Step,
    /// Finished episodes.
    Episode,
}

/// When to train and how many gradient steps (SB3's `train_freq` and `gradient_steps`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainSchedule {
    /// Train every this many steps or episodes.
    pub every: u64,
    /// What `every` counts.
    pub unit: TrainFreqUnit,
    /// Gradient steps per training round; −1 means one per environment step since the last
    /// round.
    pub gradient_steps: i64,
}

/// Progress towards the next training round.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScheduleState {
    /// Environment steps since the last round.
    pub steps: u64,
    /// Episodes finished since the last round.
    pub episodes: u64,
}

impl TrainSchedule {
    /// Checks the fields, naming the config keys.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.every == 0 {
            return Err("train_freq must be at least 1".into());
        }
        if self.gradient_steps == 0 || self.gradient_steps < -1 {
            return Err(format!("gradient_steps must be -1 or at least 1, got {}", self.gradient_steps));
        }
        Ok(())
    }

    /// Records one environment step (and whether it ended an episode); returns the number of
    /// gradient steps to take now (0 if this is not a training round).
    pub fn on_env_step(&self, state: &mut ScheduleState, episode_ended: bool) -> u64 {
        state.steps += 1;
        state.episodes += u64::from(episode_ended);
        let due = match self.unit {
            TrainFreqUnit::Step => state.steps >= self.every,
            TrainFreqUnit::Episode => state.episodes >= self.every,
        };
        if !due {
            return 0;
        }
        let n = if self.gradient_steps < 0 { state.steps } else { self.gradient_steps as u64 };
        *state = ScheduleState::default();
        n
    }
}

// ---------------------------------------------------------------------------------------------
// Environment interaction

/// The training environment with its current observation and episode accounting; stores
/// each transition in the replay buffer with the action in unit-box coordinates.
pub struct Collector {
    env: Box<dyn Env>,
    scaler: ActionScaler,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Action,
    /// The last action in unit-box coordinates, clipped (what the buffer stores).
    unit_action: Vec<f32>,
    episode_return: f64,
    episode_length: usize,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
}

impl Collector {
    /// Wraps `env`; the first reset uses `reset_seed`, later ones continue the env's stream.
    pub fn new(env: Box<dyn Env>, algo: &str, reset_seed: u64) -> Result<Self> {
        let scaler = ActionScaler::from_space(env.action_space(), algo, &env.spec().id)?;
        let obs_dim = env.observation_space().flat_dim();
        Ok(Self {
            action: Action::Continuous(vec![0.0; scaler.dim()]),
            unit_action: vec![0.0; scaler.dim()],
            scaler,
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            env,
            episode_return: 0.0,
            episode_length: 0,
            needs_reset: true,
            next_reset_seed: Some(reset_seed),
        })
    }

    /// The environment.
    pub fn env(&self) -> &dyn Env {
        self.env.as_ref()
    }

    /// The action scaling.
    pub fn scaler(&self) -> &ActionScaler {
        &self.scaler
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }

    /// The current observation (resetting the env first if an episode just ended).
    pub fn observation(&mut self) -> Result<&[f32]> {
        if self.needs_reset {
            self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
            self.needs_reset = false;
            self.episode_return = 0.0;
            self.episode_length = 0;
        }
        Ok(&self.obs)
    }

    /// Takes `unit_action` (in (−1, 1)^A, clipped), stores the transition (with the real final
    /// observation, and `terminated`/`truncated` kept apart), records a finished episode in
    /// `ctx` at `step` (the step count after this one), and returns whether the episode ended.
    pub fn step(
        &mut self,
        unit_action: &[f32],
        buffer: &mut ReplayBuffer,
        ctx: &mut TrainContext,
        step: u64,
    ) -> Result<bool> {
        self.observation()?;
        if let Action::Continuous(values) = &mut self.action {
            self.scaler.to_env(unit_action, values);
        }
        let outcome = self.env.step_into(&self.action, &mut self.next_obs)?;
        for (c, &u) in self.unit_action.iter_mut().zip(unit_action) {
            *c = u.clamp(-1.0, 1.0);
        }
        buffer.add(&Transition {
            obs: &self.obs,
            action: &self.unit_action,
            reward: outcome.reward as f32,
            next_obs: &self.next_obs,
            terminated: outcome.terminated,
            truncated: outcome.truncated,
        })?;
        self.episode_return += outcome.reward;
        self.episode_length += 1;
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        if outcome.done() {
            ctx.record_episode(step, self.episode_return, self.episode_length)?;
            self.needs_reset = true;
        }
        Ok(outcome.done())
    }

    /// Forces a reset with `seed` before the next step (used on resume).
    pub fn reset_with(&mut self, seed: u64) {
        self.needs_reset = true;
        self.next_reset_seed = Some(seed);
    }
}

/// Draws a uniform action in (−1, 1)^A (the warm-up before `learning_starts`).
pub fn uniform_unit_action(rng: &mut DeepRng, out: &mut [f32]) {
    for v in out {
        *v = rng.random_range(-1.0f32..1.0);
    }
}

// ---------------------------------------------------------------------------------------------
// Demonstrations in the replay buffer (notes §17.4)

/// A demonstration file's transitions, kept permanently apart from the agent's replay buffer
/// and mixed into every minibatch.
pub struct DemoBuffer {
    buffer: ReplayBuffer,
    batch: Batch,
}

impl DemoBuffer {
    /// Reads the demonstrations at `path` (the format of [`crate::imitation::dataset`]),
    /// checks them against `env` (id, observation and action spaces) and stores each step as
    /// a transition with its action in `scaler`'s unit box. The successor of a step is the
    /// next step's observation; a terminated step needs none (it does not bootstrap), and a
    /// truncated step, whose final observation the file does not keep, is left out.
    pub fn load(path: &Path, env: &dyn Env, scaler: &ActionScaler) -> Result<Self> {
        let demos = crate::imitation::dataset::Demonstrations::load_for_env(path, env)?;
        Self::from_demonstrations(&demos, scaler)
            .map_err(|e| HarnessError::InvalidArgument(format!("demonstrations {}: {e}", path.display())))
    }

    /// The transitions of `demos` (see [`load`](Self::load)), not checked against an env.
    pub fn from_demonstrations(
        demos: &crate::imitation::dataset::Demonstrations,
        scaler: &ActionScaler,
    ) -> Result<Self> {
        Ok(Self { buffer: Self::transitions(demos, scaler)?, batch: Batch::new() })
    }

    /// The transitions of `demos` (see [`load`](Self::load)) in a buffer of their own.
    pub fn transitions(
        demos: &crate::imitation::dataset::Demonstrations,
        scaler: &ActionScaler,
    ) -> Result<ReplayBuffer> {
        let (n, od, ad) = (demos.len(), demos.obs_dim(), demos.act_dim());
        if ad != scaler.dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "demonstrations have {ad} action values per step, the environment {}",
                scaler.dim()
            )));
        }
        let usable = |i: usize| demos.terminated()[i] == 1 || (demos.truncated()[i] == 0 && i + 1 < n);
        let count = (0..n).filter(|&i| usable(i)).count();
        if count == 0 {
            return Err(HarnessError::InvalidArgument(
                "demonstrations hold no usable transition (every step is the truncated end of an episode)".into(),
            ));
        }
        let mut buffer = ReplayBuffer::new(count, od, ad)?;
        let mut unit = vec![0.0f32; ad];
        for i in (0..n).filter(|&i| usable(i)) {
            let obs = &demos.obs()[i * od..(i + 1) * od];
            let terminated = demos.terminated()[i] == 1;
            // A terminated step's successor is never read (no bootstrap): its own row stands in.
            let next = if terminated { obs } else { &demos.obs()[(i + 1) * od..(i + 2) * od] };
            scaler.to_unit(&demos.actions()[i * ad..(i + 1) * ad], &mut unit);
            for u in &mut unit {
                *u = u.clamp(-1.0, 1.0);
            }
            buffer.add(&Transition {
                obs,
                action: &unit,
                reward: demos.rewards()[i],
                next_obs: next,
                terminated,
                truncated: false,
            })?;
        }
        Ok(buffer)
    }

    /// The stored transitions.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.buffer.len()
    }

    /// Whether no transition is stored (never true for a loaded buffer).
    pub fn is_empty(&self) -> bool {
        self.buffer.is_empty()
    }

    /// Samples `rows` demonstration transitions uniformly and appends them to `batch` (which
    /// must have the same widths), so the last `rows` rows of `batch` are demonstrations.
    pub fn append_sample(&mut self, rows: usize, rng: &mut DeepRng, batch: &mut Batch) -> Result<()> {
        if rows == 0 {
            return Ok(());
        }
        self.buffer.sample_into(rows, rng, &mut self.batch)?;
        let d = &self.batch;
        batch.obs.extend_from_slice(&d.obs);
        batch.actions.extend_from_slice(&d.actions);
        batch.rewards.extend_from_slice(&d.rewards);
        batch.next_obs.extend_from_slice(&d.next_obs);
        batch.terminated.extend_from_slice(&d.terminated);
        batch.truncated.extend_from_slice(&d.truncated);
        batch.weights.extend_from_slice(&d.weights);
        batch.indices.extend_from_slice(&d.indices);
        Ok(())
    }
}

/// Rows of a minibatch of `batch_size` drawn from the demonstrations: round(ratio · B),
/// at most B − 1 so the agent's own data always takes part.
pub fn demo_rows(batch_size: usize, ratio: f64) -> usize {
    ((batch_size as f64 * ratio).round() as usize).min(batch_size.saturating_sub(1))
}

// ---------------------------------------------------------------------------------------------
// Checkpoint helpers

/// A generator's full state (seed, stream, position), for resuming bit for bit.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte key, hex.
    pub seed: String,
    /// The stream id.
    pub stream: u64,
    /// The position in the stream (in 32-bit words), decimal (a `u128`).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`.
    pub fn capture(rng: &DeepRng) -> Self {
        let seed = rng.get_seed().iter().map(|b| format!("{b:02x}")).collect();
        Self { seed, stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    /// A generator in the captured state.
    pub fn restore(&self) -> Result<DeepRng> {
        let bad = || HarnessError::InvalidArgument(format!("corrupt generator state {self:?} in the checkpoint"));
        if self.seed.len() != 64 {
            return Err(bad());
        }
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
        }
        let word_pos: u128 = self.word_pos.parse().map_err(|_| bad())?;
        let mut rng = DeepRng::from_seed(key);
        rng.set_stream(self.stream);
        rng.set_word_pos(word_pos);
        Ok(rng)
    }
}

/// Collects networks and flat vectors (optimiser moments, scalars) under names, into one
/// [`ParamStore`] for `save_checkpoint`, and reads them back.
#[derive(Default)]
pub struct WeightSet {
    store: ParamStore,
}

impl WeightSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `net` as `{prefix}.{i}.weight` / `.bias`.
    pub fn net(mut self, prefix: &str, net: &FastMlp) -> Result<Self> {
        let tensors = net.to_tensors(prefix).map_err(|e| HarnessError::algorithm("saving weights", e))?;
        for (name, t) in tensors {
            self.store.insert(&name, &t).map_err(|e| HarnessError::algorithm("saving weights", e))?;
        }
        Ok(self)
    }

    /// Adds a network's Adam moments as `{prefix}.adam_m` / `.adam_v`.
    pub fn adam(self, prefix: &str, adam: &fast::Adam) -> Result<Self> {
        let (m, v) = adam.moments();
        self.vector(&format!("{prefix}.adam_m"), m)?.vector(&format!("{prefix}.adam_v"), v)
    }

    /// Adds a flat vector.
    pub fn vector(mut self, name: &str, values: &[f32]) -> Result<Self> {
        let t = deeprl_nn::candle_core::Tensor::from_slice(values, values.len(), &deeprl_nn::candle_core::Device::Cpu)
            .map_err(|e| HarnessError::algorithm(format!("saving {name}"), e))?;
        self.store.insert(name, &t).map_err(|e| HarnessError::algorithm("saving weights", e))?;
        Ok(self)
    }

    /// The store.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// Loads the network `prefix` from the store into `net`.
    pub fn load_net(&self, prefix: &str, net: &mut FastMlp) -> Result<()> {
        net.load_from_store(&self.store, prefix).map_err(|e| HarnessError::algorithm(format!("loading {prefix}"), e))
    }

    /// The flat vector `name`.
    pub fn load_vector(&self, name: &str) -> Result<Vec<f32>> {
        let var = self.store.require(name).map_err(|e| HarnessError::algorithm(format!("loading {name}"), e))?;
        var.as_tensor().to_vec1::<f32>().map_err(|e| HarnessError::algorithm(format!("loading {name}"), e))
    }

    /// Restores Adam moments saved by [`adam`](Self::adam) with `steps` steps taken.
    pub fn load_adam(&self, prefix: &str, adam: &mut fast::Adam, steps: u64) -> Result<()> {
        let m = self.load_vector(&format!("{prefix}.adam_m"))?;
        let v = self.load_vector(&format!("{prefix}.adam_v"))?;
        adam.restore(&m, &v, steps).map_err(|e| HarnessError::algorithm(format!("restoring {prefix} Adam"), e))
    }
}

/// Saves `weights` and the resolved config and extra state into checkpoint folder `dir`.
pub fn save_weights(
    dir: &std::path::Path,
    weights: &WeightSet,
    algo: &str,
    env_id: &str,
    step: u64,
    config_toml: &str,
    extra: serde_json::Value,
) -> Result<()> {
    let mut meta = deeprl_nn::CheckpointMeta::new(algo, env_id, step, config_toml);
    meta.extra = extra;
    deeprl_nn::save_checkpoint(dir, weights.store(), &meta).map_err(|e| HarnessError::algorithm("saving checkpoint", e))
}

/// Loads the checkpoint in `dir` into `weights` (which must have the saved layout, i.e. come
/// from an agent built with the saved config) and returns its metadata; errors if it was
/// written by another algorithm.
pub fn load_weights(dir: &std::path::Path, weights: &WeightSet, algo: &str) -> Result<deeprl_nn::CheckpointMeta> {
    let meta = deeprl_nn::load_checkpoint(dir, weights.store())
        .map_err(|e| HarnessError::algorithm(format!("loading the {algo} checkpoint"), e))?;
    if meta.algorithm != algo {
        return Err(HarnessError::InvalidArgument(format!(
            "{} holds a {} checkpoint, not {algo}",
            dir.display(),
            meta.algorithm
        )));
    }
    Ok(meta)
}

/// Reads the metadata of the checkpoint in `dir` (to rebuild the agent from its config
/// before loading the weights), checking the algorithm.
pub fn read_meta(dir: &std::path::Path, algo: &str) -> Result<deeprl_nn::CheckpointMeta> {
    let meta = deeprl_nn::read_checkpoint_meta(dir)
        .map_err(|e| HarnessError::algorithm(format!("reading the {algo} checkpoint"), e))?;
    if meta.algorithm != algo {
        return Err(HarnessError::InvalidArgument(format!(
            "{} holds a {} checkpoint, not {algo}",
            dir.display(),
            meta.algorithm
        )));
    }
    Ok(meta)
}

/// A field of a checkpoint's `extra` JSON, deserialised, or an error naming it.
pub fn extra_field<T: serde::de::DeserializeOwned>(extra: &serde_json::Value, key: &str) -> Result<T> {
    let value =
        extra.get(key).ok_or_else(|| HarnessError::InvalidArgument(format!("checkpoint metadata lacks `{key}`")))?;
    serde_json::from_value(value.clone())
        .map_err(|e| HarnessError::InvalidArgument(format!("checkpoint metadata `{key}`: {e}")))
}

/// Means of the losses logged over one training round, by key.
#[derive(Default)]
pub struct LossMeans {
    sums: BTreeMap<&'static str, (f64, u64)>,
}

impl LossMeans {
    /// Adds one value of `key`.
    pub fn add(&mut self, key: &'static str, value: f64) {
        let e = self.sums.entry(key).or_insert((0.0, 0));
        e.0 += value;
        e.1 += 1;
    }

    /// Logs each mean at `step` and clears.
    pub fn flush(&mut self, ctx: &mut TrainContext, step: u64) -> Result<()> {
        for (key, (sum, n)) in std::mem::take(&mut self.sums) {
            if n > 0 {
                ctx.log(step, key, sum / n as f64)?;
            }
        }
        Ok(())
    }
}
