//! MAML for reinforcement learning (Finn et al. 2017, §5.3; notes §15 item 3b, §18) on the 2-D
//! navigation tasks: one policy-gradient step on 20 episodes of a new goal should take the
//! point there.
//!
//! The policy is Gaussian, `a ~ N(μ_θ(s), σ²I)` with a fixed σ, so the policy-gradient surrogate
//! of a batch is a weighted squared error of the mean network:
//!
//! ```text
//! L(θ) = −mean_i Â_i log π_θ(a_i|s_i) = mean_i (Â_i / 2σ²) ‖μ_θ(s_i) − a_i‖² + const
//! ```
//!
//! with `Â` the rewards-to-go minus a per-time-step mean over the batch's episodes, normalised to
//! mean 0 and standard deviation 1 (rllab's VPG, which MAML's experiments used). Per task: sample
//! `D_tr` with θ, adapt `θ' = θ − α ∇L_tr(θ)`, sample `D_te` with θ', and follow
//!
//! ```text
//! MAML:        g = (I − α ∇²L_tr(θ)) ∇L_te(θ')     (the surrogate's exact Hessian, HvpMlp)
//! first-order: g = ∇L_te(θ')
//! pretrained:  g = ∇L_tr(θ)                         (multi-task policy gradient, the baseline)
//! ```
//!
//! averaged over the meta-batch, with Adam on θ (the paper used TRPO for the outer step). Like
//! the paper's MAML-RL, the gradient through the pre-update sampling distribution is left out.
//!
//! Unsupervised meta-RL (§19.4, Gupta et al. 2018): with `tasks = "skills"` the meta-training
//! tasks are proposed by a DIAYN run on the reward-free point (`skills_run`), task `z` paying
//! `r_z(s') = log q_φ(z | s') − log p(z)` ([`SkillDiscriminator`]); the evaluation is on goals
//! all the same, so the learned initialisation is judged on tasks it never saw.

use std::time::Instant;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use deeprl_envs::navigation::Navigation2D;
use deeprl_nn::fast::Adam;
use deeprl_nn::{AdamConfig, HvpActivation, HvpMlp};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::maml::{MetaMethod, split_map};
use crate::common::skills::SkillDiscriminator;
use crate::harness::{AlgoConfig, HarnessError, Result};

/// Where the meta-training tasks come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskSource {
    /// Goals uniform in the unit square, reward −distance (MAML's tasks).
    Goals,
    /// The skills of the DIAYN run `skills_run`, reward `log q(z | s') + ln K` (§19.4).
    Skills,
}

/// One task: a goal, or a skill of the discriminator.
#[derive(Clone, Copy, Debug)]
enum Task {
    Goal((f64, f64)),
    Skill(usize),
}

/// Settings of [`meta_train_navigation`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MamlRlConfig {
    /// The meta-gradient: maml, first_order or pretrained.
    pub method: MetaMethod,
    /// Hidden layer widths of the mean network.
    pub hidden_sizes: Vec<usize>,
    /// σ of the Gaussian policy.
    pub action_std: f64,
    /// Episodes per adaptation batch.
    pub episodes: usize,
    /// Discount of the rewards-to-go.
    pub gamma: f64,
    /// α: the inner policy-gradient step.
    pub inner_lr: f64,
    /// Tasks (goals) per meta-update.
    pub meta_batch: usize,
    /// β: Adam's step size for θ.
    pub meta_lr: f64,
    /// Meta-updates.
    pub iterations: usize,
    /// Goals of the final evaluation.
    pub eval_tasks: usize,
    /// Adaptation steps the evaluation reports (0 through this).
    pub eval_steps: usize,
    /// Meta-training tasks: goals, or skills (unsupervised meta-RL); evaluation is on goals.
    pub tasks: TaskSource,
    /// With `tasks = "skills"`: the DIAYN run on `Navigation2D-v0` (reward_free) whose skills
    /// are the tasks.
    pub skills_run: String,
    /// Walls at `[−arena, arena]²` for every episode (0: the open plane, MAML's setting).
    pub arena: f64,
}

impl Default for MamlRlConfig {
    fn default() -> Self {
        Self {
            method: MetaMethod::Maml,
            hidden_sizes: vec![64, 64],
            action_std: 0.1,
            episodes: 20,
            gamma: 0.99,
            inner_lr: 0.01,
            meta_batch: 10,
            meta_lr: 1e-3,
            iterations: 200,
            eval_tasks: 40,
            eval_steps: 3,
            tasks: TaskSource::Goals,
            skills_run: String::new(),
            arena: 0.0,
        }
    }
}

impl AlgoConfig for MamlRlConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.method == MetaMethod::Reptile {
            return Err("method: reptile is for regression here; maml, first_order or pretrained".into());
        }
        for (name, v) in [("episodes", self.episodes), ("meta_batch", self.meta_batch), ("eval_tasks", self.eval_tasks)]
        {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.episodes < 2 {
            return Err("episodes must be at least 2 (the baseline is a mean over episodes)".into());
        }
        for (name, v) in [("action_std", self.action_std), ("inner_lr", self.inner_lr), ("meta_lr", self.meta_lr)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if self.hidden_sizes.contains(&0) {
            return Err("hidden_sizes must all be positive".into());
        }
        if !(self.arena == 0.0 || self.arena >= 0.5) {
            return Err(format!("arena must be 0 (none) or at least 0.5, got {}", self.arena));
        }
        if self.tasks == TaskSource::Skills && self.skills_run.is_empty() {
            return Err("tasks = \"skills\" needs skills_run, a DIAYN run on Navigation2D-v0 (reward_free)".into());
        }
        Ok(())
    }
}

/// One step of an episode: observation, action, reward.
type Transition = ([f32; 2], [f32; 2], f64);

/// A batch of episodes on one goal, as the surrogate's regression data.
struct Batch {
    obs: Vec<f32>,
    actions: Vec<f32>,
    weights: Vec<f32>,
    mean_return: f64,
}

/// The point for `task`: its goal, or reward-free for a skill; inside the config's walls.
fn task_env(config: &MamlRlConfig, task: Task) -> Result<Navigation2D> {
    let env = match task {
        Task::Goal(goal) => Navigation2D::new(goal)?,
        Task::Skill(_) => Navigation2D::new((0.0, 0.0))?.reward_free(),
    };
    Ok(if config.arena > 0.0 { env.with_arena(config.arena)? } else { env })
}

/// Samples `config.episodes` episodes on `task` with mean network `params` and turns them into
/// the surrogate's data (see the module docs); a skill's rewards come from `skills`.
fn sample(
    net: &HvpMlp,
    params: &[f32],
    config: &MamlRlConfig,
    task: Task,
    skills: Option<&SkillDiscriminator>,
    rng: &mut DeepRng,
) -> Result<Batch> {
    let n = config.episodes;
    let mut envs: Vec<Navigation2D> = (0..n).map(|_| task_env(config, task)).collect::<Result<_>>()?;
    let horizon = envs[0].spec().max_episode_steps.unwrap_or(100);
    let mut obs = vec![0.0f32; 2 * n];
    for (env, o) in envs.iter_mut().zip(obs.chunks_mut(2)) {
        env.reset_into(None, o)?;
    }
    // Per episode, each step taken.
    let mut steps: Vec<Vec<Transition>> = vec![Vec::with_capacity(horizon); n];
    let mut alive = vec![true; n];
    let mut mean = vec![0.0f32; 2 * n];
    for _ in 0..horizon {
        net.forward(params, &obs, n, &mut mean).map_err(|e| HarnessError::algorithm("the policy's forward pass", e))?;
        for i in 0..n {
            if !alive[i] {
                continue;
            }
            let a: [f32; 2] = std::array::from_fn(|k| mean[2 * i + k] + (config.action_std * gaussian(rng)) as f32);
            let before = [obs[2 * i], obs[2 * i + 1]];
            let outcome = envs[i].step_into(&Action::Continuous(a.to_vec()), &mut obs[2 * i..2 * i + 2])?;
            steps[i].push((before, a, outcome.reward));
            alive[i] = !outcome.terminated;
        }
        if !alive.iter().any(|&a| a) {
            break;
        }
    }
    if let Task::Skill(z) = task {
        skill_rewards(&mut steps, &obs, z, skills)?;
    }
    // Rewards-to-go, minus the mean over the episodes still running at each time step (§4's baseline).
    let rtg: Vec<Vec<f64>> = steps
        .iter()
        .map(|ep| {
            let mut g = 0.0;
            let mut out: Vec<f64> = ep
                .iter()
                .rev()
                .map(|s| {
                    g = s.2 + config.gamma * g;
                    g
                })
                .collect();
            out.reverse();
            out
        })
        .collect();
    let mut baseline = vec![(0.0, 0usize); horizon];
    for ep in &rtg {
        for (t, g) in ep.iter().enumerate() {
            baseline[t].0 += g;
            baseline[t].1 += 1;
        }
    }
    let mut adv: Vec<f64> = Vec::new();
    let (mut batch_obs, mut batch_actions) = (Vec::new(), Vec::new());
    for (ep, g) in steps.iter().zip(&rtg) {
        for (t, (s, a, _)) in ep.iter().enumerate() {
            adv.push(g[t] - baseline[t].0 / baseline[t].1 as f64);
            batch_obs.extend_from_slice(s);
            batch_actions.extend_from_slice(a);
        }
    }
    let m = adv.iter().sum::<f64>() / adv.len() as f64;
    let sd = (adv.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / adv.len() as f64).sqrt().max(1e-8);
    let scale = 1.0 / (2.0 * config.action_std * config.action_std);
    let weights = adv.iter().map(|a| ((a - m) / sd * scale) as f32).collect();
    let mean_return = steps.iter().map(|ep| ep.iter().map(|s| s.2).sum::<f64>()).sum::<f64>() / n as f64;
    Ok(Batch { obs: batch_obs, actions: batch_actions, weights, mean_return })
}

/// Replaces each step's reward by skill `z`'s, `r_z(s')` of the state the step reached (the next
/// step's observation, or `last` after an episode's final step).
fn skill_rewards(
    steps: &mut [Vec<Transition>],
    last: &[f32],
    z: usize,
    skills: Option<&SkillDiscriminator>,
) -> Result<()> {
    let Some(skills) = skills else {
        return Err(HarnessError::InvalidArgument("a skill task without its discriminator".into()));
    };
    let mut reached: Vec<f32> = Vec::new();
    for (i, ep) in steps.iter().enumerate() {
        for t in 0..ep.len() {
            reached.extend_from_slice(ep.get(t + 1).map_or(&last[2 * i..2 * i + 2], |next| &next.0[..]));
        }
    }
    let mut rewards = vec![0.0; reached.len() / 2];
    skills.rewards(&reached, z, &mut rewards)?;
    for (step, r) in steps.iter_mut().flatten().zip(rewards) {
        step.2 = r;
    }
    Ok(())
}

/// A standard normal draw (Box–Muller).
fn gaussian(rng: &mut DeepRng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The surrogate's gradient on `batch` at `params` into `grad`; with `v`, also `∇²L v` into `hv`.
fn surrogate(
    net: &HvpMlp,
    params: &[f32],
    batch: &Batch,
    v: Option<&[f32]>,
    grad: &mut [f32],
    hv: &mut [f32],
) -> Result<()> {
    let rows = batch.weights.len();
    net.weighted_grad_hvp(params, &batch.obs, &batch.actions, &batch.weights, rows, v, grad, hv)
        .map(|_| ())
        .map_err(|e| HarnessError::algorithm("the policy-gradient surrogate", e))
}

/// A random goal in the unit square.
fn goal(rng: &mut DeepRng) -> (f64, f64) {
    (rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5))
}

/// Returns before and after each adaptation step, averaged over goals.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReturnCurve {
    /// `returns[s]`: the mean episode return after `s` policy-gradient steps.
    pub returns: Vec<f64>,
}

/// What [`meta_train_navigation`] produced.
#[derive(Clone, Debug, Serialize)]
pub struct MetaRlOutcome {
    /// The learned initialisation of the mean network.
    pub params: Vec<f32>,
    /// The evaluation from it on fresh goals.
    pub curve: ReturnCurve,
    /// Mean post-adaptation return of the meta-batch every 1% of the iterations.
    pub training_returns: Vec<(usize, f64)>,
    /// Wall time of meta-training in seconds.
    pub seconds: f64,
}

/// The return curve of `params` over `config.eval_tasks` goals drawn from `rng`.
pub fn evaluate_navigation(
    net: &HvpMlp,
    config: &MamlRlConfig,
    params: &[f32],
    rng: &mut DeepRng,
) -> Result<ReturnCurve> {
    let mut returns = vec![0.0; config.eval_steps + 1];
    let mut grad = vec![0.0f32; params.len()];
    for _ in 0..config.eval_tasks {
        let g = goal(rng);
        let mut theta = params.to_vec();
        for (s, slot) in returns.iter_mut().enumerate() {
            let batch = sample(net, &theta, config, Task::Goal(g), None, rng)?;
            *slot += batch.mean_return / config.eval_tasks as f64;
            if s < config.eval_steps {
                surrogate(net, &theta, &batch, None, &mut grad, &mut [])?;
                theta.iter_mut().zip(&grad).for_each(|(p, g)| *p -= (config.inner_lr * f64::from(*g)) as f32);
            }
        }
    }
    Ok(ReturnCurve { returns })
}

/// One goal's meta-gradient (see the module docs) and the return it is measured by: after the
/// inner step (before it, for the multi-task baseline).
fn task_meta_gradient(
    net: &HvpMlp,
    config: &MamlRlConfig,
    params: &[f32],
    task: Task,
    skills: Option<&SkillDiscriminator>,
    seed: u64,
) -> Result<(Vec<f32>, f64)> {
    use rand::SeedableRng;
    let mut rng = DeepRng::seed_from_u64(seed);
    let n = params.len();
    let (mut g_tr, mut v, mut hv, mut scratch) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
    let train = sample(net, params, config, task, skills, &mut rng)?;
    surrogate(net, params, &train, None, &mut g_tr, &mut [])?;
    if config.method == MetaMethod::Pretrained {
        return Ok((g_tr, train.mean_return));
    }
    let adapted: Vec<f32> =
        params.iter().zip(&g_tr).map(|(p, g)| p - (config.inner_lr * f64::from(*g)) as f32).collect();
    let test = sample(net, &adapted, config, task, skills, &mut rng)?;
    surrogate(net, &adapted, &test, None, &mut v, &mut [])?;
    if config.method == MetaMethod::Maml {
        // (I − α ∇²L_tr(θ)) v, the chain rule through the inner step.
        surrogate(net, params, &train, Some(&v), &mut scratch, &mut hv)?;
        v.iter_mut().zip(&hv).for_each(|(v, h)| *v -= (config.inner_lr * f64::from(*h)) as f32);
    }
    Ok((v, test.mean_return))
}

/// Meta-trains the mean network on random goals and evaluates it on fresh ones;
/// `progress(iteration, return)` is called every 1% of the iterations.
pub fn meta_train_navigation(
    config: &MamlRlConfig,
    seed: u64,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<MetaRlOutcome> {
    config.validate().map_err(HarnessError::Config)?;
    let mut sizes = vec![2];
    sizes.extend(&config.hidden_sizes);
    sizes.push(2);
    let net =
        HvpMlp::new(&sizes, HvpActivation::Relu).map_err(|e| HarnessError::algorithm("building the policy", e))?;
    let skills = match config.tasks {
        TaskSource::Goals => None,
        TaskSource::Skills => {
            let d = SkillDiscriminator::from_run(std::path::Path::new(&config.skills_run), 2)?;
            if d.env_id != "Navigation2D-v0" {
                return Err(HarnessError::InvalidArgument(format!(
                    "skills_run {}: skills of {}, not of Navigation2D-v0",
                    config.skills_run, d.env_id
                )));
            }
            Some(d)
        }
    };
    let seeds = SeedSequence::new(seed);
    let mut params = net.init(&mut seeds.rng("meta.init"));
    // A small output layer, so the first episodes move little whatever the goal.
    let out_start = params.len() - (config.hidden_sizes.last().copied().unwrap_or(2) * 2 + 2);
    params[out_start..].iter_mut().for_each(|p| *p *= 0.01);
    let mut rng = seeds.rng("meta.tasks");
    let adam_config = AdamConfig { lr: config.meta_lr, ..AdamConfig::default() };
    let mut adam =
        Adam::new(params.len(), adam_config).map_err(|e| HarnessError::algorithm("the meta-optimiser", e))?;
    let mut meta_grad = vec![0.0f32; params.len()];
    let report_every = (config.iterations / 100).max(1);
    let (mut return_sum, mut training_returns) = (0.0, Vec::new());
    let start = Instant::now();
    for iteration in 1..=config.iterations {
        meta_grad.iter_mut().for_each(|g| *g = 0.0);
        // Each task samples with a generator of its own, so the tasks can run on both cores
        // (--threads 2) and be summed in task order: the same bits either way.
        let tasks: Vec<(Task, u64)> = (0..config.meta_batch)
            .map(|_| {
                let task = match &skills {
                    Some(d) => Task::Skill(rng.random_range(0..d.skills())),
                    None => Task::Goal(goal(&mut rng)),
                };
                (task, rng.random())
            })
            .collect();
        let one = |&(task, seed): &(Task, u64)| task_meta_gradient(&net, config, &params, task, skills.as_ref(), seed);
        for (g, ret) in split_map(&tasks, one)? {
            return_sum += ret;
            meta_grad.iter_mut().zip(&g).for_each(|(m, g)| *m += g / config.meta_batch as f32);
        }
        adam.step(&mut params, &meta_grad).map_err(|e| HarnessError::algorithm("the meta-optimiser step", e))?;
        if iteration % report_every == 0 {
            let mean = return_sum / (report_every * config.meta_batch) as f64;
            if !mean.is_finite() || params.iter().any(|p| !p.is_finite()) {
                return Err(HarnessError::InvalidArgument(format!(
                    "meta-training diverged at iteration {iteration}; lower meta_lr or inner_lr"
                )));
            }
            training_returns.push((iteration, mean));
            progress(iteration, mean);
            return_sum = 0.0;
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let curve = evaluate_navigation(&net, config, &params, &mut seeds.rng("meta.eval"))?;
    Ok(MetaRlOutcome { params, curve, training_returns, seconds })
}
