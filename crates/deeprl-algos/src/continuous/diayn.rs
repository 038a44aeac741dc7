//! DIAYN, "diversity is all you need" (Eysenbach et al., 2019; notes §19.3): skills learned
//! without any reward. Each episode draws a skill `z` from the uniform prior `p(z)` over
//! `skills` values; SAC learns `π(a | s, z)` on the reward
//!
//! `r(s, z) = log q_φ(z | s) − log p(z)` (§19.3, `r(s, z) = log p(z | s)` with the learned
//! discriminator `q_φ` standing in for `p(z | s)` and the prior's constant added),
//!
//! while `q_φ` — an MLP classifier of the state — is trained by cross-entropy on the replayed
//! `(s', z)` pairs. Together they maximise `I(z; s) = H(z) − H(z | s)`: every skill is pushed
//! towards states from which the discriminator can tell it apart. The environment's own reward
//! is ignored.
//!
//! The skill's one-hot code is appended to the observation ([`SkillConditioned`]); on the
//! plain environment (evaluation, `deeprl eval`) the agent acts as skill `eval_skill`, or the
//! skill set with [`Diayn::set_skill`]. Logged: `train/discriminator_accuracy` and
//! `train/skill_reward` (the mean of `r` over the minibatch; `ln K` is its maximum). At the
//! end of a run, `skills.png` (every skill's visited states) and `skills.json` (end points,
//! cells covered, the discriminator's confidence; [`Diayn::skill_reports`]) go into the run
//! directory.

use std::path::Path;

use deeprl_core::seeding::SeedSequence;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::wrappers::SkillConditioned;
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig, MlpInit};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::continuous::sac::Sac;
use crate::continuous::sac_config::SacConfig;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::with_context as nn;
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::off_policy::collect::LossMeans;
use crate::off_policy::{self, OffPolicyAgent, OffPolicyCore};

/// DIAYN's settings: the skills, the discriminator, and the SAC learner (`--set sac.KEY=...`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiaynConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Number of skills `K` (the prior is uniform over them).
    pub skills: usize,
    /// Hidden widths of the discriminator `q_φ(z | s)`.
    pub discriminator_hidden: Vec<usize>,
    /// Adam learning rate of the discriminator.
    pub discriminator_learning_rate: f64,
    /// The skill the agent acts as on the plain environment (evaluation).
    pub eval_skill: usize,
    /// The SAC learner of `π(a | s, z)` (its `total_steps` is unused).
    pub sac: SacConfig,
}

impl Default for DiaynConfig {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            skills: 4,
            discriminator_hidden: vec![64, 64],
            discriminator_learning_rate: 3e-4,
            eval_skill: 0,
            sac: SacConfig {
                learning_starts: 1000,
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                ..SacConfig::default()
            },
        }
    }
}

impl AlgoConfig for DiaynConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.skills < 2 {
            return Err(format!("skills must be at least 2, got {}", self.skills));
        }
        if self.eval_skill >= self.skills {
            return Err(format!("eval_skill {} must be below skills {}", self.eval_skill, self.skills));
        }
        if !(self.discriminator_learning_rate.is_finite() && self.discriminator_learning_rate > 0.0) {
            return Err(format!("discriminator_learning_rate must be > 0, got {}", self.discriminator_learning_rate));
        }
        if self.discriminator_hidden.contains(&0) {
            return Err(format!("discriminator_hidden must be positive, got {:?}", self.discriminator_hidden));
        }
        self.sac.validate().map_err(|e| format!("sac: {e}"))
    }
}

/// A DIAYN agent: SAC on skill-conditioned observations and the skill discriminator.
pub struct Diayn {
    config: DiaynConfig,
    config_toml: String,
    sac: Sac,
    discriminator: FastMlp,
    adam: fast::Adam,
    ws: Workspace,
    /// The plain state's width (the observation without the skill code).
    state_dim: usize,
    /// The skill the agent acts as on plain observations.
    skill: usize,
    /// A copy of the plain environment for the skill map (none if it cannot be cloned).
    plain_env: Option<Box<dyn Env>>,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    states: Vec<f32>,
    skills: Vec<usize>,
    /// One row's `q_φ(· | s)`.
    probs: Vec<f32>,
    grad_out: Vec<f32>,
    grads: Vec<f32>,
    conditioned: Vec<f32>,
}

impl Diayn {
    /// A DIAYN agent on `env` (`Box` observations and actions), seeded by `seed`.
    pub fn new(config: DiaynConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let state_dim = env.observation_space().flat_dim();
        let seeds = SeedSequence::new(seed);
        let plain_env = env.boxed_clone();
        let wrapped = SkillConditioned::new(env, config.skills, seeds.component_seed("skill-prior"))?;
        let sac = Sac::named("diayn", config.sac.clone(), Box::new(wrapped), seed)?;
        let shape = MlpConfig {
            input_dim: state_dim,
            hidden: config.discriminator_hidden.clone(),
            output_dim: config.skills,
            activation: Activation::Relu,
            output_activation: Activation::Identity,
            init: MlpInit::TorchDefault,
        };
        let discriminator =
            nn("building the discriminator", FastMlp::new(&shape, &mut seeds.rng("discriminator-init")))?;
        let adam_config = AdamConfig { lr: config.discriminator_learning_rate, ..AdamConfig::default() };
        let adam = nn("the discriminator's Adam", fast::Adam::new(discriminator.num_params(), adam_config))?;
        let ws = nn("the discriminator's workspace", discriminator.workspace(config.sac.batch_size.max(1)))?;
        let skill = config.eval_skill;
        Ok(Self {
            config,
            config_toml,
            sac,
            discriminator,
            adam,
            ws,
            state_dim,
            skill,
            plain_env,
            scratch: Scratch::default(),
        })
    }

    /// [`Diayn::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: DiaynConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Diayn::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<DiaynConfig>(dir, "diayn")?;
        let mut agent = Self::new(config, env, seed)?;
        let weights = agent.sac.weight_set()?.net("discriminator", &agent.discriminator)?;
        let weights = weights.adam("discriminator_adam", &agent.adam)?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "diayn")?;
        agent.sac.restore_weights(&weights, &meta, dir)?;
        weights.load_net("discriminator", &mut agent.discriminator)?;
        let steps = crate::common::checkpoint::extra_field(&meta.extra, "discriminator_adam_steps")?;
        weights.load_adam("discriminator_adam", &mut agent.adam, steps)?;
        Ok(agent)
    }

    /// The config.
    pub fn config(&self) -> &DiaynConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.sac.steps()
    }

    /// Acts as skill `skill` on plain observations from now on.
    pub fn set_skill(&mut self, skill: usize) -> Result<()> {
        if skill >= self.config.skills {
            return Err(HarnessError::InvalidArgument(format!("skill {skill} is not below {}", self.config.skills)));
        }
        self.skill = skill;
        Ok(())
    }

    /// `q_φ(· | s)` for each row of `states` (`[n × state_dim]`): probabilities `[n × skills]`.
    pub fn discriminate(&mut self, states: &[f32]) -> Result<Vec<f32>> {
        const CHUNK_ROWS: usize = 256;
        let (d, k) = (self.state_dim, self.config.skills);
        let rows = states.len() / d.max(1);
        let mut out = vec![0.0; rows * k];
        let mut ws = nn("a workspace", self.discriminator.workspace(CHUNK_ROWS.min(rows).max(1)))?;
        for (chunk, probs) in states[..rows * d].chunks(CHUNK_ROWS * d).zip(out.chunks_mut(CHUNK_ROWS * k)) {
            let logits = nn("the discriminator", self.discriminator.forward_ws(chunk, chunk.len() / d, &mut ws))?;
            for (row, p) in logits.chunks_exact(k).zip(probs.chunks_exact_mut(k)) {
                softmax_into(row, p);
            }
        }
        Ok(out)
    }

    /// Relabels the minibatch's rewards with `log q_φ(z | s') − log p(z)` and takes one
    /// cross-entropy step of the discriminator on the same `(s', z)` pairs; returns the mean
    /// reward and the discriminator's accuracy.
    fn relabel_and_fit(&mut self) -> Result<(f64, f64)> {
        let (d, k) = (self.state_dim, self.config.skills);
        let Self { sac, discriminator, adam, ws, scratch: s, .. } = self;
        let batch = &mut OffPolicyAgent::core(sac).batch;
        let width = d + k;
        let n = batch.next_obs.len() / width;
        s.states.clear();
        s.skills.clear();
        for row in batch.next_obs.chunks_exact(width) {
            s.states.extend_from_slice(&row[..d]);
            s.skills.push(argmax(&row[d..]));
        }
        let logits = nn("the discriminator", discriminator.forward_ws(&s.states, n, ws))?;
        s.grad_out.resize(n * k, 0.0);
        let (mut reward_sum, mut correct) = (0.0, 0usize);
        let log_prior = -(k as f64).ln();
        s.probs.resize(k, 0.0);
        for i in 0..n {
            let probs = &mut s.probs;
            softmax_into(&logits[i * k..(i + 1) * k], probs);
            let z = s.skills[i];
            let log_q = f64::from(probs[z].max(1e-12)).ln();
            let reward = log_q - log_prior; // §19.3: r(s, z) = log q(z | s) − log p(z)
            batch.rewards[i] = reward as f32;
            reward_sum += reward;
            correct += usize::from(argmax(probs) == z);
            // ∂/∂logits of the mean cross-entropy −log q(z | s'): softmax − one-hot, over n.
            for (j, g) in s.grad_out[i * k..(i + 1) * k].iter_mut().enumerate() {
                *g = (probs[j] - f32::from(u8::from(j == z))) / n as f32;
            }
        }
        s.grads.resize(discriminator.num_params(), 0.0);
        nn("the discriminator's gradient", discriminator.backward(ws, &s.grad_out, &mut s.grads, None))?;
        nn("the discriminator's step", adam.step(discriminator.params_mut(), &s.grads))?;
        Ok((reward_sum / n as f64, correct as f64 / n as f64))
    }
}

/// What each skill does on the plain environment: deterministic rollouts from fixed starts.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SkillReport {
    /// The skill.
    pub skill: usize,
    /// Mean of the episodes' last observations.
    pub mean_end: Vec<f32>,
    /// Distinct unit cells (of observation coordinates 0 and 1) the rollouts visited.
    pub cells: usize,
    /// Mean `q_φ(z | s)` of this skill over the states it visited.
    pub discriminator_confidence: f32,
    /// The visited states (`[n × state_dim]`).
    #[serde(skip)]
    pub states: Vec<f32>,
}

impl Diayn {
    /// Rolls every skill out deterministically for `episodes` episodes on `env` (the plain
    /// environment; episode `e` starts from `reset(Some(1000 + e))`), restoring the acting skill.
    pub fn skill_reports(&mut self, env: &mut dyn Env, episodes: u64) -> Result<Vec<SkillReport>> {
        let (d, k) = (self.state_dim, self.config.skills);
        let acting = self.skill;
        let mut reports = Vec::with_capacity(k);
        for z in 0..k {
            self.skill = z;
            let (mut states, mut end_sum) = (Vec::new(), vec![0.0f32; d]);
            let mut obs = vec![0.0; d];
            for e in 0..episodes {
                env.reset_into(Some(1000 + e), &mut obs)?;
                loop {
                    let action = self.act(&obs, true)?;
                    let outcome = env.step_into(&action, &mut obs)?;
                    states.extend_from_slice(&obs);
                    if outcome.terminated || outcome.truncated {
                        break;
                    }
                }
                end_sum.iter_mut().zip(&obs).for_each(|(s, o)| *s += o);
            }
            let probs = self.discriminate(&states)?;
            let rows = (probs.len() / k).max(1);
            let confidence = probs.chunks_exact(k).map(|p| p[z]).sum::<f32>() / rows as f32;
            let cells: std::collections::BTreeSet<(i64, i64)> = states
                .chunks_exact(d)
                .map(|s| (s[0].floor() as i64, s.get(1).copied().unwrap_or(0.0).floor() as i64))
                .collect();
            reports.push(SkillReport {
                skill: z,
                mean_end: end_sum.iter().map(|s| s / episodes.max(1) as f32).collect(),
                cells: cells.len(),
                discriminator_confidence: confidence,
                states,
            });
        }
        self.skill = acting;
        Ok(reports)
    }

    /// Writes `skills.json` and `skills.png` (each skill's visited states, coordinates 0 and 1)
    /// into the run directory.
    fn write_skill_map(&mut self, dir: &Path) -> Result<()> {
        let Some(mut env) = self.plain_env.as_ref().and_then(|e| e.boxed_clone()) else { return Ok(()) };
        let reports = self.skill_reports(env.as_mut(), 3)?;
        let series: Vec<(String, Vec<(f64, f64)>)> = reports
            .iter()
            .map(|r| {
                let points = r
                    .states
                    .chunks_exact(self.state_dim)
                    .map(|s| (f64::from(s[0]), f64::from(s.get(1).copied().unwrap_or(0.0))));
                (format!("skill {}", r.skill), points.collect())
            })
            .collect();
        crate::harness::plot::plot_scatter(
            &series,
            "DIAYN skills (deterministic rollouts)",
            ("observation 0", "observation 1"),
            &dir.join("skills.png"),
        )?;
        crate::harness::run_dir::write_json_atomic(&dir.join("skills.json"), &reports)
    }
}

/// `out = softmax(logits)`, max-shifted.
fn softmax_into(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for (o, l) in out.iter_mut().zip(logits) {
        *o = (l - max).exp();
    }
    let total: f32 = out.iter().sum();
    out.iter_mut().for_each(|o| *o /= total);
}

fn argmax(values: &[f32]) -> usize {
    (0..values.len()).fold(0, |best, i| if values[i] > values[best] { i } else { best })
}

impl OffPolicyAgent for Diayn {
    fn core(&mut self) -> &mut OffPolicyCore {
        OffPolicyAgent::core(&mut self.sac)
    }

    fn explore(&mut self) -> Result<()> {
        self.sac.explore()
    }

    /// One SAC update on a replayed minibatch whose rewards are the skill rewards.
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        OffPolicyAgent::core(&mut self.sac).sample(self.config.sac.batch_size)?;
        let (reward, accuracy) = self.relabel_and_fit()?;
        losses.add("train/skill_reward", reward);
        losses.add("train/discriminator_accuracy", accuracy);
        self.sac.update_on_batch(0, losses)
    }
}

impl Agent for Diayn {
    fn algo_name(&self) -> &'static str {
        "diayn"
    }

    /// On a skill-conditioned observation as it is; on a plain one as the current skill.
    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.state_dim {
            return self.sac.act(obs, deterministic);
        }
        let s = &mut self.scratch.conditioned;
        s.clear();
        s.extend_from_slice(obs);
        s.extend((0..self.config.skills).map(|j| f32::from(u8::from(j == self.skill))));
        let conditioned = std::mem::take(s);
        let action = self.sac.act(&conditioned, deterministic);
        self.scratch.conditioned = conditioned;
        action
    }

    /// Trains, then writes the skill map (`skills.png`, `skills.json`) into the run directory.
    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)?;
        match ctx.run_dir().map(|r| r.path().to_path_buf()) {
            Some(dir) => self.write_skill_map(&dir),
            None => Ok(()),
        }
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut own = self.sac.checkpoint_own();
        own.insert("discriminator_adam_steps".into(), self.adam.steps().into());
        let weights =
            self.sac.weight_set()?.net("discriminator", &self.discriminator)?.adam("discriminator_adam", &self.adam)?;
        self.sac.off_policy_core().save(dir, &weights, &self.config_toml, own)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.sac.save_resume_state(out)
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.sac.load_resume_state(input)
    }
}
