//! PEARL (Rakelly et al. 2019; notes §18, off-policy meta-RL with probabilistic context
//! variables) on the 2-D navigation goals: an encoder infers the task from a few transitions,
//! and a SAC agent conditioned on the inferred latent acts on it.
//!
//! Each context transition `c_n = (s, a, r)` gives a Gaussian factor `Ψ(z | c_n) = N(μ_n, σ²_n)`
//! (the encoder's output, `σ²_n = softplus(·)`); the posterior is their product (amortised
//! inference, notes §12.4):
//!
//! ```text
//! q_φ(z | c_1:N) ∝ Π_n N(μ_n, σ²_n):   1/σ² = Σ_n 1/σ²_n,   μ = σ² Σ_n μ_n / σ²_n
//! ```
//!
//! A gradient step samples `z = μ + σ ε` per goal (the reparameterisation trick) and minimises
//!
//! ```text
//! critics + encoder:  Σ_i ½ mean (Q_i(s, a, z) − y)² + β Σ_goals KL(q_φ(z | c) ‖ N(0, I))
//! y = scale·r + γ (1 − done) (min_i Q̄_i(s', a', z̄) − α log π(a' | s', z̄)),  a' ~ π(· | s', z̄)
//! actor:              mean (α log π(a | s, z̄) − min_i Q_i(s, a, z̄))          (notes §13.7–13.8)
//! ```
//!
//! with z̄ the sample held fixed: only the critics' loss trains the encoder, as in the paper.
//! Exploration is posterior sampling: a new goal's first episode acts on z from the prior, each
//! later one on z from the posterior given the episodes so far. The temperature is tuned as in
//! [`crate::continuous::sac`].

use std::time::Instant;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use deeprl_envs::navigation::{MAX_VELOCITY, Navigation2D};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};
use rand::RngExt;
use serde::Serialize;

pub use super::pearl_config::{GoalFamily, PearlConfig};
use crate::harness::error::check_finite;
use crate::harness::{AlgoConfig, HarnessError, Result};
use crate::nets::critic::{self, InputGradScratch};
use crate::nets::product_of_gaussians::{kl_to_prior, product_of_gaussians, product_of_gaussians_backward};
use crate::nets::squashed_gaussian::{
    SquashedSample, actor_output_grad, squashed_gaussian_sample, temperature_loss_and_grad,
};

const OBS: usize = 2;
const ACT: usize = 2;
/// A context row `(s, a, r)`: the paper's default, without s'.
const CTX: usize = OBS + ACT + 1;
/// A stored transition `(s, a, r, s', terminated)`, the action in the actor's [−1, 1] units.
const ROW: usize = CTX + OBS + 1;

/// Transitions, the oldest dropped first once `capacity` are held.
struct Ring {
    rows: Vec<[f32; ROW]>,
    next: usize,
    capacity: usize,
}

impl Ring {
    fn new(capacity: usize) -> Self {
        Self { rows: Vec::new(), next: 0, capacity }
    }

    fn push(&mut self, row: [f32; ROW]) {
        if self.rows.len() < self.capacity {
            self.rows.push(row);
        } else {
            self.rows[self.next] = row;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// A uniform draw.
    fn any(&self, rng: &mut DeepRng) -> &[f32; ROW] {
        &self.rows[rng.random_range(0..self.rows.len())]
    }
}

/// One goal's data: every transition (the critics' and the actor's batches), and the latest
/// prior-z episodes, which the context is drawn from (the paper's encoder buffer: at test
/// time the first context also comes from a prior-z episode).
struct TaskBuffer {
    goal: (f64, f64),
    transitions: Ring,
    context: Ring,
}

/// The encoder, the actor, the twin critics and their targets, their optimisers and log α.
struct Learner {
    latent: usize,
    encoder: FastMlp,
    actor: FastMlp,
    critics: [FastMlp; 2],
    targets: [FastMlp; 2],
    encoder_adam: fast::Adam,
    actor_adam: fast::Adam,
    critic_adams: [fast::Adam; 2],
    alpha_adam: fast::Adam,
    log_alpha: [f32; 1],
    encoder_ws: Workspace,
    actor_ws: Workspace,
    critic_ws: [Workspace; 2],
    target_ws: Workspace,
    /// One row, for acting.
    act_ws: Workspace,
    input_grad: InputGradScratch,
}

/// The losses of one gradient step.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct PearlLosses {
    /// Mean over both critics of ½ mean (Q − y)².
    pub critic: f64,
    /// The actor's loss.
    pub actor: f64,
    /// Mean over the meta-batch of KL(q_φ(z | c) ‖ N(0, I)).
    pub kl: f64,
    /// The temperature α.
    pub alpha: f64,
}

impl Learner {
    fn new(config: &PearlConfig, rng: &mut DeepRng) -> Result<Self> {
        let l = config.latent_dim;
        let rows = config.meta_batch * config.batch_size;
        let mlp = |input, hidden: &[usize], output| critic::relu_mlp(input, hidden, output, Activation::Identity);
        let encoder = critic::build_net(&mlp(CTX, &config.encoder_hidden, 2 * l), "context encoder", rng)?;
        let actor = critic::build_net(&mlp(OBS + l, &config.hidden_sizes, 2 * ACT), "actor", rng)?;
        let critic_config = mlp(OBS + ACT + l, &config.hidden_sizes, 1);
        let critics =
            [critic::build_net(&critic_config, "critic", rng)?, critic::build_net(&critic_config, "critic", rng)?];
        let targets = critics.clone();
        let adam_config = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let adam = |n| fast::Adam::new(n, adam_config).map_err(|e| HarnessError::algorithm("Adam", e));
        let (encoder_adam, actor_adam) = (adam(encoder.num_params())?, adam(actor.num_params())?);
        let critic_adams = [adam(critics[0].num_params())?, adam(critics[1].num_params())?];
        let context_rows = config.meta_batch * config.context_size;
        Ok(Self {
            latent: l,
            encoder_ws: critic::workspace(&encoder, context_rows.max(config.context_window * 4), "encoder")?,
            actor_ws: critic::workspace(&actor, rows, "actor")?,
            critic_ws: [
                critic::workspace(&critics[0], rows, "critic")?,
                critic::workspace(&critics[1], rows, "critic")?,
            ],
            target_ws: critic::workspace(&targets[0], rows, "target critic")?,
            act_ws: critic::workspace(&actor, 1, "actor")?,
            input_grad: InputGradScratch::default(),
            encoder,
            actor,
            critics,
            targets,
            encoder_adam,
            actor_adam,
            critic_adams,
            alpha_adam: adam(1)?,
            log_alpha: [0.0],
        })
    }

    /// The posterior given context rows `[n × CTX]`: `(mean, variance)`; the prior for none.
    fn posterior(&mut self, context: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let (mut mean, mut variance) = (vec![0.0; self.latent], vec![1.0; self.latent]);
        let n = context.len() / CTX;
        if n > 0 {
            if n > self.encoder_ws.max_batch() {
                self.encoder_ws = critic::workspace(&self.encoder, n, "encoder")?;
            }
            let factors = critic::forward(&self.encoder, context, n, &mut self.encoder_ws, "encoder")?;
            product_of_gaussians(factors, self.latent, &mut mean, &mut variance);
        }
        Ok((mean, variance))
    }

    /// Plays one episode on `goal` acting on `z` (sampled actions, or the mean action with
    /// `stochastic` false), appending its transitions to `out`; returns its return.
    fn episode(
        &mut self,
        goal: (f64, f64),
        z: &[f32],
        stochastic: bool,
        rng: &mut DeepRng,
        out: &mut Vec<[f32; ROW]>,
    ) -> Result<f64> {
        let mut env = Navigation2D::new(goal)?;
        let horizon = env.spec().max_episode_steps.unwrap_or(100);
        let (mut obs, mut next) = ([0.0f32; OBS], [0.0f32; OBS]);
        env.reset_into(None, &mut obs)?;
        let mut input = vec![0.0f32; OBS + self.latent];
        input[OBS..].copy_from_slice(z);
        let mut total = 0.0;
        for _ in 0..horizon {
            input[..OBS].copy_from_slice(&obs);
            let head = critic::forward(&self.actor, &input, 1, &mut self.act_ws, "actor")?;
            let mut eps = [0.0f32; ACT];
            if stochastic {
                critic::fill_standard_normal(rng, &mut eps);
            }
            let (mut unit, mut std, mut log_prob) = ([0.0f32; ACT], [0.0f32; ACT], [0.0f32]);
            squashed_gaussian_sample(head, &eps, ACT, &mut unit, &mut std, &mut log_prob);
            let velocity = unit.iter().map(|&u| u * MAX_VELOCITY as f32).collect();
            let outcome = env.step_into(&Action::Continuous(velocity), &mut next)?;
            total += outcome.reward;
            let mut row = [0.0f32; ROW];
            row[..OBS].copy_from_slice(&obs);
            row[OBS..OBS + ACT].copy_from_slice(&unit);
            row[OBS + ACT] = outcome.reward as f32;
            row[CTX..CTX + OBS].copy_from_slice(&next);
            row[ROW - 1] = if outcome.terminated { 1.0 } else { 0.0 };
            out.push(row);
            if outcome.terminated {
                break;
            }
            obs = next;
        }
        Ok(total)
    }

    /// One gradient step of the encoder, the critics, the actor and α on `meta_batch` goals.
    fn gradient_step(
        &mut self,
        config: &PearlConfig,
        buffers: &[TaskBuffer],
        rng: &mut DeepRng,
        step: u64,
    ) -> Result<PearlLosses> {
        let (l, m, b, c) = (self.latent, config.meta_batch, config.batch_size, config.context_size);
        let n = m * b;
        let tasks: Vec<usize> = (0..m).map(|_| rng.random_range(0..buffers.len())).collect();
        // Context and transitions of each sampled goal.
        let mut context = Vec::with_capacity(m * c * CTX);
        let mut batch = Vec::with_capacity(n);
        for &t in &tasks {
            for _ in 0..c {
                context.extend_from_slice(&buffers[t].context.any(rng)[..CTX]);
            }
            for _ in 0..b {
                batch.push(*buffers[t].transitions.any(rng));
            }
        }
        let factors = critic::forward(&self.encoder, &context, m * c, &mut self.encoder_ws, "encoder")?.to_vec();
        let (mut mean, mut variance) = (vec![0.0f32; m * l], vec![0.0f32; m * l]);
        for g in 0..m {
            let rows = &factors[g * c * 2 * l..(g + 1) * c * 2 * l];
            product_of_gaussians(rows, l, &mut mean[g * l..(g + 1) * l], &mut variance[g * l..(g + 1) * l]);
        }
        let mut eps_z = vec![0.0f32; m * l];
        critic::fill_standard_normal(rng, &mut eps_z);
        let z: Vec<f32> = (0..m * l).map(|k| mean[k] + variance[k].sqrt() * eps_z[k]).collect();
        let z_of = |r: usize| &z[(r / b) * l..(r / b + 1) * l];
        let alpha = self.log_alpha[0].exp();

        // Soft Bellman target through the target critics, z held fixed.
        let (mut eps, mut actions, mut stds, mut log_probs) =
            (vec![0.0f32; n * ACT], vec![0.0f32; n * ACT], vec![0.0f32; n * ACT], vec![0.0f32; n]);
        let mut actor_in = Vec::with_capacity(n * (OBS + l));
        for (r, row) in batch.iter().enumerate() {
            actor_in.extend_from_slice(&row[CTX..CTX + OBS]);
            actor_in.extend_from_slice(z_of(r));
        }
        critic::fill_standard_normal(rng, &mut eps);
        let head = critic::forward(&self.actor, &actor_in, n, &mut self.actor_ws, "actor")?;
        squashed_gaussian_sample(head, &eps, ACT, &mut actions, &mut stds, &mut log_probs);
        let critic_input = |obs_at: usize, acts: &[f32]| -> Vec<f32> {
            let mut x = Vec::with_capacity(n * (OBS + ACT + l));
            for (r, row) in batch.iter().enumerate() {
                x.extend_from_slice(&row[obs_at..obs_at + OBS]);
                x.extend_from_slice(&acts[r * ACT..(r + 1) * ACT]);
                x.extend_from_slice(z_of(r));
            }
            x
        };
        let next_in = critic_input(CTX, &actions);
        let q0 = critic::forward(&self.targets[0], &next_in, n, &mut self.target_ws, "target critic")?.to_vec();
        let q1 = critic::forward(&self.targets[1], &next_in, n, &mut self.target_ws, "target critic")?;
        let mut target = vec![0.0f32; n];
        for r in 0..n {
            let v = q0[r].min(q1[r]) - alpha * log_probs[r];
            let row = &batch[r];
            target[r] = config.reward_scale as f32 * row[OBS + ACT] + (config.gamma as f32) * (1.0 - row[ROW - 1]) * v;
        }

        // Critics, and ∂(critic loss)/∂z for the encoder (§12.4: reparameterised z).
        let stored: Vec<f32> = batch.iter().flat_map(|row| row[OBS..OBS + ACT].to_vec()).collect();
        let critic_in = critic_input(0, &stored);
        let (mut critic_loss, mut grad_z) = (0.0, vec![0.0f32; m * l]);
        let mut grad_in = vec![0.0f32; n * (OBS + ACT + l)];
        for i in 0..2 {
            let q = critic::forward(&self.critics[i], &critic_in, n, &mut self.critic_ws[i], "critic")?;
            let mut grad_q = vec![0.0f32; n];
            critic_loss += 0.25 * critic::mse_and_grad(q, &target, 0.5, &mut grad_q);
            let mut grads = self.critics[i].zero_grads();
            self.critics[i]
                .backward(&mut self.critic_ws[i], &grad_q, &mut grads, Some(&mut grad_in))
                .map_err(|e| HarnessError::algorithm("critic backward pass", e))?;
            critic::adam_step(&mut self.critic_adams[i], &mut self.critics[i], &grads, "critic")?;
            for (r, row) in grad_in.chunks_exact(OBS + ACT + l).enumerate() {
                let g = &mut grad_z[(r / b) * l..(r / b + 1) * l];
                g.iter_mut().zip(&row[OBS + ACT..]).for_each(|(g, x)| *g += x);
            }
        }
        check_finite("critic loss", critic_loss, step)?;

        // Encoder: the critics' gradient through z = μ + σε, plus β Σ_goals KL.
        let beta = config.kl_weight as f32;
        let mut kl = 0.0;
        let mut grad_factors = vec![0.0f32; factors.len()];
        for g in 0..m {
            let s = g * l..(g + 1) * l;
            kl += kl_to_prior(&mean[s.clone()], &variance[s.clone()]) / m as f64;
            let sigma: Vec<f32> = variance[s.clone()].iter().map(|v| v.sqrt()).collect();
            let g_mean: Vec<f32> = (0..l).map(|d| grad_z[g * l + d] + beta * mean[g * l + d]).collect();
            let g_std: Vec<f32> =
                (0..l).map(|d| grad_z[g * l + d] * eps_z[g * l + d] + beta * (sigma[d] - 1.0 / sigma[d])).collect();
            let rows = g * c * 2 * l..(g + 1) * c * 2 * l;
            let parts = (&mean[s.clone()], &variance[s]);
            product_of_gaussians_backward(&factors[rows.clone()], l, parts, (&g_mean, &g_std), &mut grad_factors[rows]);
        }
        let mut grads = self.encoder.zero_grads();
        critic::backward(&self.encoder, &mut self.encoder_ws, &grad_factors, &mut grads, "encoder")?;
        critic::adam_step(&mut self.encoder_adam, &mut self.encoder, &grads, "encoder")?;

        // Actor: mean(α log π(a|s, z̄) − min_i Q_i(s, a, z̄)) through the updated critics.
        for (r, row) in batch.iter().enumerate() {
            actor_in[r * (OBS + l)..r * (OBS + l) + OBS].copy_from_slice(&row[..OBS]);
        }
        critic::fill_standard_normal(rng, &mut eps);
        let head = critic::forward(&self.actor, &actor_in, n, &mut self.actor_ws, "actor")?;
        squashed_gaussian_sample(head, &eps, ACT, &mut actions, &mut stds, &mut log_probs);
        let pi_in = critic_input(0, &actions);
        let mut qs = [vec![0.0f32; n], vec![0.0f32; n]];
        for ((q, net), ws) in qs.iter_mut().zip(&self.critics).zip(&mut self.critic_ws) {
            q.copy_from_slice(critic::forward(net, &pi_in, n, ws, "critic")?);
        }
        let mut actor_loss = 0.0;
        let mut dq_da = vec![0.0f32; n * ACT];
        for i in 0..2 {
            // Only the smaller critic receives the gradient of the minimum.
            let pick: Vec<f32> = (0..n).map(|r| if (qs[0][r] <= qs[1][r]) == (i == 0) { 1.0 } else { 0.0 }).collect();
            critic::input_gradient(&self.critics[i], &self.critic_ws[i], &pick, &mut grad_in, &mut self.input_grad)?;
            for (g, row) in dq_da.chunks_exact_mut(ACT).zip(grad_in.chunks_exact(OBS + ACT + l)) {
                g.iter_mut().zip(&row[OBS..OBS + ACT]).for_each(|(g, x)| *g += x);
            }
        }
        for r in 0..n {
            actor_loss += f64::from(alpha * log_probs[r] - qs[0][r].min(qs[1][r])) / n as f64;
        }
        check_finite("actor loss", actor_loss, step)?;
        let mut grad_head = vec![0.0f32; n * 2 * ACT];
        let sample = SquashedSample { actor_out: self.actor_ws.output(), eps: &eps, actions: &actions, stds: &stds };
        actor_output_grad(&sample, &dq_da, alpha, ACT, &mut grad_head);
        let mut grads = self.actor.zero_grads();
        critic::backward(&self.actor, &mut self.actor_ws, &grad_head, &mut grads, "actor")?;
        critic::adam_step(&mut self.actor_adam, &mut self.actor, &grads, "actor")?;

        // Temperature towards the target entropy −|A|, then the target critics.
        let (_, grad_alpha) = temperature_loss_and_grad(self.log_alpha[0], &log_probs, -(ACT as f32));
        self.alpha_adam
            .step(&mut self.log_alpha, &[grad_alpha])
            .map_err(|e| HarnessError::algorithm("temperature Adam step", e))?;
        for i in 0..2 {
            critic::polyak(&mut self.targets[i], &self.critics[i], config.tau)?;
        }
        Ok(PearlLosses { critic: critic_loss, actor: actor_loss, kl, alpha: f64::from(alpha) })
    }

    /// Episodes on `goal`: the first on z from the prior, each later one on z from the posterior
    /// given all the episodes before it. Returns each episode's return, the transitions, and how
    /// many of them the first (prior-z) episode made.
    fn adapt(
        &mut self,
        goal: (f64, f64),
        episodes: usize,
        stochastic: bool,
        rng: &mut DeepRng,
    ) -> Result<(Vec<f64>, Vec<[f32; ROW]>, usize)> {
        let (mut returns, mut seen, mut first) = (Vec::with_capacity(episodes), Vec::new(), 0);
        for k in 0..episodes {
            let context: Vec<f32> = seen.iter().flat_map(|row: &[f32; ROW]| row[..CTX].to_vec()).collect();
            let (mean, variance) = self.posterior(&context)?;
            let mut z = vec![0.0f32; self.latent];
            critic::fill_standard_normal(rng, &mut z);
            z.iter_mut().zip(mean.iter().zip(&variance)).for_each(|(z, (m, v))| *z = m + v.sqrt() * *z);
            returns.push(self.episode(goal, &z, stochastic, rng, &mut seen)?);
            if k == 0 {
                first = seen.len();
            }
        }
        Ok((returns, seen, first))
    }
}

/// A random goal of the family: uniform in the unit square (MAML's tasks), or uniform on the
/// upper half of the circle of radius 0.5 (the paper's point robot, scaled to the square).
fn goal(family: GoalFamily, rng: &mut DeepRng) -> (f64, f64) {
    match family {
        GoalFamily::Square => (rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)),
        GoalFamily::Semicircle => {
            let angle: f64 = rng.random_range(0.0..std::f64::consts::PI);
            (0.5 * angle.cos(), 0.5 * angle.sin())
        }
    }
}

/// What [`meta_train_pearl`] produced.
#[derive(Clone, Debug, Serialize)]
pub struct PearlOutcome {
    /// `returns[k]`: the mean return on fresh goals of the episode played after `k` episodes of
    /// context (0: z from the prior), with the mean action.
    pub returns: Vec<f64>,
    /// Per round: `(round, mean return of its prior episodes, of its posterior episodes)`.
    pub training_returns: Vec<(usize, f64, f64)>,
    /// The losses of the last gradient step.
    pub losses: PearlLosses,
    /// Wall time of meta-training in seconds.
    pub seconds: f64,
}

/// Meta-trains PEARL on `config.train_tasks` random goals and evaluates it on fresh ones;
/// `progress(round, posterior return)` is called after every round.
pub fn meta_train_pearl(config: &PearlConfig, seed: u64, progress: &mut dyn FnMut(usize, f64)) -> Result<PearlOutcome> {
    config.validate().map_err(HarnessError::Config)?;
    let seeds = SeedSequence::new(seed);
    let mut learner = Learner::new(config, &mut seeds.rng("pearl.init"))?;
    let (mut task_rng, mut rng) = (seeds.rng("pearl.tasks"), seeds.rng("pearl.train"));
    let mut buffers: Vec<TaskBuffer> = (0..config.train_tasks)
        .map(|_| TaskBuffer {
            goal: goal(config.goals, &mut task_rng),
            transitions: Ring::new(config.buffer_size),
            context: Ring::new(config.context_window),
        })
        .collect();
    let start = Instant::now();
    let collect = |learner: &mut Learner, buffer: &mut TaskBuffer, episodes: usize, rng: &mut DeepRng| {
        let (returns, rows, first) = learner.adapt(buffer.goal, episodes, true, rng)?;
        rows[..first].iter().for_each(|row| buffer.context.push(*row));
        rows.into_iter().for_each(|row| buffer.transitions.push(row));
        Ok::<_, HarnessError>(returns)
    };
    for buffer in &mut buffers {
        for _ in 0..config.initial_episodes {
            collect(&mut learner, buffer, 1, &mut rng)?;
        }
    }
    let (mut training_returns, mut losses, mut step) = (Vec::new(), PearlLosses::default(), 0u64);
    for round in 1..=config.iterations {
        let (mut prior, mut posterior) = (0.0, 0.0);
        for _ in 0..config.tasks_per_iteration {
            let t = rng.random_range(0..buffers.len());
            let returns = collect(&mut learner, &mut buffers[t], 2, &mut rng)?;
            prior += returns[0] / config.tasks_per_iteration as f64;
            posterior += returns[1] / config.tasks_per_iteration as f64;
        }
        for _ in 0..config.gradient_steps {
            step += 1;
            losses = learner.gradient_step(config, &buffers, &mut rng, step)?;
        }
        training_returns.push((round, prior, posterior));
        progress(round, posterior);
    }
    let seconds = start.elapsed().as_secs_f64();
    let mut eval_rng = seeds.rng("pearl.eval");
    let mut returns = vec![0.0; config.eval_episodes];
    for _ in 0..config.eval_tasks {
        let g = goal(config.goals, &mut eval_rng);
        let (r, _, _) = learner.adapt(g, config.eval_episodes, false, &mut eval_rng)?;
        returns.iter_mut().zip(r).for_each(|(sum, r)| *sum += r / config.eval_tasks as f64);
    }
    Ok(PearlOutcome { returns, training_returns, losses, seconds })
}
