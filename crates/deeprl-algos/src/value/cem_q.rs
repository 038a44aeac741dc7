//! Q-learning for continuous actions with the max over actions found by search (notes §7.5,
//! "optimization methods"; QT-Opt, Kalashnikov et al. 2018): one network Q(s, a) and
//!
//! ```text
//! y = r + γ (1 − terminated) max_a' Q'(s', a'),
//! ```
//!
//! the max estimated by `argmax = "sampling"` (the best of N uniform actions in the box,
//! `max{Q(s, a₁), …, Q(s, a_N)}`) or `argmax = "cem"` (the cross-entropy method: sample a
//! population from a diagonal Gaussian that starts centred on the box, keep the best `elites`,
//! refit the Gaussian to them, repeat; the best action evaluated is the answer). The behaviour
//! policy is the same search on the online network plus Gaussian or Ornstein–Uhlenbeck noise,
//! after uniform warm-up actions.
//!
//! Everything else is DQN (notes §7.2–7.3): a replay buffer, a Polyak-averaged target network
//! and a Huber or squared loss. Actions live in the unit box (−1, 1)^A inside the agent and are
//! scaled to the env's bounds when stepping. The searches evaluate all candidates of all rows of
//! a minibatch in one forward pass of a [`FastMlp`].
//!
//! A deterministic action (`act(obs, true)`, used by evaluation) runs the search with a generator
//! re-seeded from the run seed at every call, so it is a function of the weights and the
//! observation, and evaluating does not shift the training streams.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};
use rand::{RngExt, SeedableRng};

pub use super::cem_q_config::{ArgmaxMethod, ArgmaxSettings, CemQConfig};
use super::naf::ExplorationNoise;
use crate::harness::Agent;
use crate::harness::callbacks::TrainContext;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::{HarnessError, Result};
use crate::nets::critic;
use crate::off_policy;
use crate::off_policy::collect::LossMeans;
use crate::off_policy::{OffPolicyAgent, OffPolicyCore};
use crate::value::dqn::{QLoss, huber, huber_grad};

// ---------------------------------------------------------------------------------------------
// The argmax search

/// Maximises a batch of objectives `f_r(a)` over the unit box (−1, 1)^A by uniform sampling or
/// CEM, with preallocated buffers for up to `max_rows` rows.
#[derive(Clone, Debug)]
pub struct ActionMaximizer {
    settings: ArgmaxSettings,
    act_dim: usize,
    max_rows: usize,
    /// `[rows × population × A]`, row r's candidate k at `(r · population + k) · A`.
    candidates: Vec<f32>,
    values: Vec<f32>,
    noise: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    order: Vec<usize>,
}

impl ActionMaximizer {
    /// A maximizer for `act_dim`-dimensional actions and batches of up to `max_rows` rows.
    pub fn new(settings: ArgmaxSettings, act_dim: usize, max_rows: usize) -> Result<Self> {
        settings.validate().map_err(HarnessError::InvalidConfig)?;
        let pop = settings.population();
        let n = max_rows * pop;
        Ok(Self {
            settings,
            act_dim,
            max_rows,
            candidates: vec![0.0; n * act_dim],
            values: vec![0.0; n],
            noise: vec![0.0; n * act_dim],
            mean: vec![0.0; max_rows * act_dim],
            std: vec![0.0; max_rows * act_dim],
            order: (0..pop).collect(),
        })
    }

    /// The settings.
    pub fn settings(&self) -> &ArgmaxSettings {
        &self.settings
    }

    /// Candidates per row and round (the batch `evaluate` sees is `rows ×` this).
    pub fn population(&self) -> usize {
        self.settings.population()
    }

    /// For each of `rows` rows, the best action found (`best_actions [rows × A]`) and its value
    /// (`best_values [rows]`). `evaluate(candidates, values)` fills `values [rows × population]`
    /// with `f_r` of the candidate rows `[rows × population × A]` (row r's candidates are
    /// contiguous). Errors if a row's best value is NaN.
    pub fn maximize<F>(
        &mut self,
        rows: usize,
        rng: &mut DeepRng,
        mut evaluate: F,
        best_actions: &mut [f32],
        best_values: &mut [f32],
    ) -> Result<()>
    where
        F: FnMut(&[f32], &mut [f32]) -> Result<()>,
    {
        let (ad, pop) = (self.act_dim, self.population());
        if rows == 0 || rows > self.max_rows || best_actions.len() != rows * ad || best_values.len() != rows {
            return Err(HarnessError::InvalidArgument(format!(
                "argmax search: {rows} rows (at most {}) with {} action and {} value slots (needs {} and {rows})",
                self.max_rows,
                best_actions.len(),
                best_values.len(),
                rows * ad
            )));
        }
        let n = rows * pop;
        self.mean[..rows * ad].fill(0.0);
        self.std[..rows * ad].fill(self.settings.cem_init_std as f32);
        let iterations = self.settings.iterations();
        for it in 0..iterations {
            let candidates = &mut self.candidates[..n * ad];
            match self.settings.method {
                ArgmaxMethod::Sampling => {
                    for c in candidates.iter_mut() {
                        *c = rng.random_range(-1.0f32..1.0);
                    }
                }
                ArgmaxMethod::Cem => {
                    // Samples of N(mean, diag(std²)) clipped to the box (notes §9.3's CEM, over actions).
                    let noise = &mut self.noise[..n * ad];
                    critic::fill_standard_normal(rng, noise);
                    for (r, (row, eps)) in
                        candidates.chunks_exact_mut(pop * ad).zip(noise.chunks_exact(pop * ad)).enumerate()
                    {
                        let (mean, std) = (&self.mean[r * ad..(r + 1) * ad], &self.std[r * ad..(r + 1) * ad]);
                        for (c, e) in row.chunks_exact_mut(ad).zip(eps.chunks_exact(ad)) {
                            for (((cj, &m), &sd), &ej) in c.iter_mut().zip(mean).zip(std).zip(e) {
                                *cj = (m + sd * ej).clamp(-1.0, 1.0);
                            }
                        }
                    }
                }
            }
            evaluate(&self.candidates[..n * ad], &mut self.values[..n])?;
            for r in 0..rows {
                let values = &self.values[r * pop..(r + 1) * pop];
                let cands = &self.candidates[r * pop * ad..(r + 1) * pop * ad];
                for (k, &v) in values.iter().enumerate() {
                    if (it == 0 && k == 0) || v > best_values[r] || best_values[r].is_nan() {
                        best_values[r] = v;
                        best_actions[r * ad..(r + 1) * ad].copy_from_slice(&cands[k * ad..(k + 1) * ad]);
                    }
                }
                if self.settings.method == ArgmaxMethod::Cem && it + 1 < iterations {
                    // Refit the Gaussian to the elites (the highest values; NaN sorts last).
                    let elites = self.settings.cem_elites;
                    let order = &mut self.order;
                    for (i, o) in order.iter_mut().enumerate() {
                        *o = i;
                    }
                    let key = |v: f32| if v.is_nan() { f32::NEG_INFINITY } else { v };
                    order.select_nth_unstable_by(elites - 1, |&a, &b| key(values[b]).total_cmp(&key(values[a])));
                    let floor = self.settings.cem_min_std as f32;
                    for j in 0..ad {
                        let mean = order[..elites].iter().map(|&k| cands[k * ad + j]).sum::<f32>() / elites as f32;
                        let var = order[..elites].iter().map(|&k| (cands[k * ad + j] - mean).powi(2)).sum::<f32>()
                            / elites as f32;
                        self.mean[r * ad + j] = mean;
                        self.std[r * ad + j] = var.sqrt().max(floor);
                    }
                }
            }
        }
        if let Some(r) = best_values[..rows].iter().position(|v| v.is_nan()) {
            return Err(HarnessError::InvalidArgument(format!("argmax search: every value of row {r} is NaN")));
        }
        Ok(())
    }
}

/// `max_a Q(s, a)` and its argmax for a batch of observations: an [`ActionMaximizer`] whose
/// objective is one forward pass of a Q-network over all `[obs | candidate]` rows.
#[derive(Clone, Debug)]
pub struct QArgmax {
    maximizer: ActionMaximizer,
    obs_dim: usize,
    act_dim: usize,
    input: Vec<f32>,
    ws: Workspace,
}

impl QArgmax {
    /// A search over `net` (input `obs_dim + act_dim`, one output) for up to `max_rows` states.
    pub fn new(
        settings: ArgmaxSettings,
        net: &FastMlp,
        obs_dim: usize,
        act_dim: usize,
        max_rows: usize,
    ) -> Result<Self> {
        if net.input_dim() != obs_dim + act_dim || net.output_dim() != 1 {
            return Err(HarnessError::InvalidArgument(format!(
                "argmax search: the Q-network maps {} inputs to {}, expected {} (obs {obs_dim} + action {act_dim}) to 1",
                net.input_dim(),
                net.output_dim(),
                obs_dim + act_dim
            )));
        }
        let maximizer = ActionMaximizer::new(settings, act_dim, max_rows)?;
        let n = max_rows * maximizer.population();
        Ok(Self {
            ws: critic::workspace(net, n, "Q argmax")?,
            input: vec![0.0; n * (obs_dim + act_dim)],
            maximizer,
            obs_dim,
            act_dim,
        })
    }

    /// For `rows` observations `obs [rows × obs_dim]`, the best action found (`best_actions
    /// [rows × A]`, unit box) and `Q(s, best action)` (`best_values [rows]`) under `net`.
    pub fn run(
        &mut self,
        net: &FastMlp,
        obs: &[f32],
        rows: usize,
        rng: &mut DeepRng,
        best_actions: &mut [f32],
        best_values: &mut [f32],
    ) -> Result<()> {
        let (od, ad, pop) = (self.obs_dim, self.act_dim, self.maximizer.population());
        if obs.len() != rows * od {
            return Err(HarnessError::InvalidArgument(format!(
                "argmax search: {} observation values for {rows} rows of {od}",
                obs.len()
            )));
        }
        let width = od + ad;
        let n = rows * pop;
        // The observation part of each candidate row is fixed across rounds: write it once.
        for (r, o) in obs.chunks_exact(od).enumerate() {
            for k in 0..pop {
                let start = (r * pop + k) * width;
                self.input[start..start + od].copy_from_slice(o);
            }
        }
        let Self { maximizer, input, ws, .. } = self;
        let evaluate = |cands: &[f32], values: &mut [f32]| -> Result<()> {
            for (row, c) in input[..n * width].chunks_exact_mut(width).zip(cands.chunks_exact(ad)) {
                row[od..].copy_from_slice(c);
            }
            let q = critic::forward(net, &input[..n * width], n, ws, "Q-network")?;
            values.copy_from_slice(q);
            Ok(())
        };
        maximizer.maximize(rows, rng, evaluate, best_actions, best_values)
    }
}

// ---------------------------------------------------------------------------------------------
// The agent

/// Preallocated minibatch buffers of one gradient step.
struct Scratch {
    critic_in: Vec<f32>,
    next_actions: Vec<f32>,
    next_values: Vec<f32>,
    target: Vec<f32>,
    q: Vec<f32>,
    grad_q: Vec<f32>,
    grads: Vec<f32>,
    /// The value of the acting action.
    act_value: Vec<f32>,
}

/// A Q-learning agent with a sampled or CEM argmax (registered as `cem_q`).
pub struct CemQ {
    config: CemQConfig,
    /// Environment, replay buffer, counters, schedule and generators: its `explore_rng` draws
    /// the warm-up actions, the behaviour policy's search and its noise, its `update_rng` the
    /// minibatch indices and the target's search; its `unit_action` is the acting action.
    core: OffPolicyCore,
    q_net: FastMlp,
    target_net: FastMlp,
    adam: fast::Adam,
    ws: Workspace,
    target_search: QArgmax,
    act_search: QArgmax,
    noise: ExplorationNoise,
    scratch: Scratch,
    /// Seed of the generator of deterministic actions (re-created at each call).
    greedy_seed: u64,
}

impl CemQ {
    /// An agent for `env` (a bounded `Box` action space), seeded by `seed`.
    pub fn new(config: CemQConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let seeds = SeedSequence::new(seed);
        let core = OffPolicyCore::new("cem_q", env, &seeds, &config.settings())?.with_bonus(
            &config.bonus_settings(),
            config.intrinsic_anneal_steps,
            &seeds,
        )?;
        let (obs_dim, act_dim) = (core.obs_dim, core.act_dim);
        let net_cfg = critic::relu_mlp(obs_dim + act_dim, &config.hidden, 1, Activation::Identity);
        let q_net = critic::build_net(&net_cfg, "Q", &mut seeds.rng("q-init"))?;
        let adam =
            fast::Adam::new(q_net.num_params(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })
                .map_err(|e| HarnessError::algorithm("creating the optimiser", e))?;
        let b = config.batch_size;
        let settings = config.argmax_settings();
        let scratch = Scratch {
            critic_in: vec![0.0; b * (obs_dim + act_dim)],
            next_actions: vec![0.0; b * act_dim],
            next_values: vec![0.0; b],
            target: vec![0.0; b],
            q: vec![0.0; b],
            grad_q: vec![0.0; b],
            grads: q_net.zero_grads(),
            act_value: vec![0.0; 1],
        };
        Ok(Self {
            ws: critic::workspace(&q_net, b, "Q")?,
            target_search: QArgmax::new(settings, &q_net, obs_dim, act_dim, b)?,
            act_search: QArgmax::new(settings, &q_net, obs_dim, act_dim, 1)?,
            noise: ExplorationNoise::new(config.noise, config.exploration_noise, config.ou_theta, act_dim),
            target_net: q_net.clone(),
            q_net,
            adam,
            scratch,
            greedy_seed: seeds.component_seed("greedy-search"),
            core,
            config,
        })
    }

    /// [`CemQ::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: CemQConfig, env_fn: &crate::common::EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`CemQ::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &crate::common::EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &CemQConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.core.step
    }

    /// Gradient updates so far.
    pub fn updates(&self) -> u64 {
        self.core.n_updates
    }

    /// The Q-network (input `[obs | unit-box action]`, one output).
    pub fn q_network(&self) -> &FastMlp {
        &self.q_net
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<CemQConfig>(dir, "cem_q")?;
        let mut agent = Self::new(config, env, seed)?;
        let meta = off_policy::load_q_weights(
            dir,
            "cem_q",
            "q",
            (&mut agent.q_net, &mut agent.target_net, &mut agent.adam),
            agent.core.bonus.as_mut(),
        )?;
        agent.core.restore(&meta)?;
        Ok(agent)
    }
}

impl OffPolicyAgent for CemQ {
    fn core(&mut self) -> &mut OffPolicyCore {
        &mut self.core
    }

    /// The searched argmax of the online Q plus the exploration noise.
    fn explore(&mut self) -> Result<()> {
        let OffPolicyCore { collector, explore_rng, unit_action, step, .. } = &mut self.core;
        let obs = collector.observation()?;
        let s = &mut self.scratch;
        self.act_search.run(&self.q_net, obs, 1, explore_rng, unit_action, &mut s.act_value)?;
        crate::harness::error::check_finite("Q of the behaviour action", f64::from(s.act_value[0]), *step)?;
        self.noise.perturb(explore_rng, unit_action);
        Ok(())
    }

    /// The Ornstein–Uhlenbeck state restarts from zero with each episode.
    fn after_env_step(&mut self, episode_ended: bool) {
        if episode_ended {
            self.noise.reset();
        }
    }

    /// One gradient step on a minibatch; logs the loss and the batch's mean Q(s, a).
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        let Self { config, core, scratch: s, q_net, target_net, adam, ws, target_search, .. } = self;
        let (b, od, ad) = (config.batch_size, core.obs_dim, core.act_dim);
        core.sample(b)?;
        let OffPolicyCore { batch, update_rng, step, n_updates, .. } = core;

        // y = r + γ (1 − terminated) max_a' Q'(s', a'), the max by sampling or CEM (notes §7.5).
        target_search.run(target_net, &batch.next_obs, b, update_rng, &mut s.next_actions, &mut s.next_values)?;
        critic::bellman_target(&batch.rewards, &batch.terminated, &s.next_values, config.gamma, &mut s.target);

        // Regression of Q(s, a) on y with y fixed (notes §7.2).
        critic::write_critic_input(&batch.obs, &batch.actions, od, ad, &mut s.critic_in);
        let q = critic::forward(q_net, &s.critic_in, b, ws, "Q")?;
        s.q.copy_from_slice(q);
        let delta_h = config.huber_delta as f32;
        let mut loss = 0.0f64;
        for ((g, &qv), &y) in s.grad_q.iter_mut().zip(&s.q).zip(&s.target) {
            let delta = qv - y;
            let (l, dl) = match config.loss {
                QLoss::Huber => (huber(delta, delta_h), huber_grad(delta, delta_h)),
                QLoss::Mse => (0.5 * delta * delta, delta),
            };
            loss += f64::from(l);
            *g = dl / b as f32;
        }
        let loss = loss / b as f64;
        crate::harness::error::check_finite("Q loss", loss, *step)?;
        critic::backward(q_net, ws, &s.grad_q, &mut s.grads, "Q")?;
        if config.max_grad_norm > 0.0 {
            fast::clip_grad_norm(&mut s.grads, config.max_grad_norm)
                .map_err(|e| HarnessError::algorithm("clipping the Q gradient", e))?;
        }
        critic::adam_step(adam, q_net, &s.grads, "Q")?;
        critic::polyak(target_net, q_net, config.tau)?;
        *n_updates += 1;
        let q_mean = s.q.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
        losses.add("train/loss", loss);
        losses.add("train/q_mean", q_mean);
        Ok(())
    }
}

impl Agent for CemQ {
    fn algo_name(&self) -> &'static str {
        "cem_q"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.core.check_obs(obs)?;
        let (unit_action, act_value) = (&mut self.core.unit_action, &mut self.scratch.act_value);
        if deterministic {
            let mut rng = DeepRng::seed_from_u64(self.greedy_seed);
            self.act_search.run(&self.q_net, obs, 1, &mut rng, unit_action, act_value)?;
        } else {
            self.act_search.run(&self.q_net, obs, 1, &mut self.core.explore_rng, unit_action, act_value)?;
            self.noise.perturb_independent(&mut self.core.explore_rng, unit_action);
        }
        Ok(self.core.env_action())
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let weights = off_policy::q_weight_set("q", &self.q_net, &self.target_net, &self.adam)?;
        let weights = self.core.bonus_weights(weights)?;
        self.core.save(dir, &weights, &config_to_toml(&self.config)?, off_policy::adam_steps_extra(&self.adam))
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.core.save_snapshot(out)?;
        self.noise.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.core.load_snapshot(input)?;
        self.noise.load_snapshot(input)
    }
}
