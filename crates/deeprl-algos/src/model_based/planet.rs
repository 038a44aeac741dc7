//! PlaNet: planning in a learned latent space from pixels (notes §10.4.1; Hafner et al., 2019).
//!
//! The notes' procedure for image observations, with a recurrent state-space model as the
//! latent model ([`Rssm`]):
//!
//! 1. act uniformly at random for `seed_episodes` episodes, storing every `action_repeat`-th
//!    frame, the action held and the summed reward;
//! 2. after each episode, take `updates_per_episode` gradient steps on the sequence ELBO
//!    (eqs. 68–70: reconstruct the frames, predict the rewards, keep the posterior near the
//!    latent dynamics) over windows of `sequence_length` decisions;
//! 3. while acting, filter the belief `s_t = [h_t, z_t]` with the encoder after every decision
//!    and plan from it with CEM (§9.3) over `horizon` decisions imagined by the prior alone,
//!    each candidate scored by its predicted rewards; execute the first action (MPC, step 4 of
//!    §10.4.1), with Gaussian exploration noise while collecting data.
//!
//! The observations must be images: `--option pixels=32` turns any rendering env into grey
//! 32×32 frames. A run ends by writing `open_loop.png` and `open_loop.json` into its directory:
//! the last episode's frames above the model's (5 reconstructions, then 15 frames the prior
//! imagines alone under the actions taken) and each one's squared error. §10.4.2's alternative, predicting the frames themselves with `p(o' | o, a)`,
//! is PETS on the same observations (`deeprl train pets --option pixels=16 --option frame_stack=2`):
//! its ensemble then predicts 512 values per step, and it plans at about one step per second
//! here, the "much larger models" cost the notes warn of.

use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env, Space};
use deeprl_nn::{Adam, AdamConfig, Optimizer, clip_grad_norm, grad_norm};
use rand::RngExt;

use super::latent::{EpisodeSequences, LatentModel, OpenLoop, WindowBatch};
pub use super::planet_config::PlanetConfig;
use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet, extra_field, load_single_env, save_single_env};
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::{check_finite, with_context};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::rssm::{Rssm, SequenceBatch};
use crate::off_policy::collect::LossMeans;
use crate::planning::{Cem, CemOptions, Mpc};

/// A PlaNet agent on one environment with image observations and bounded `Box` actions.
pub struct Planet {
    config: PlanetConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    action_space: Space,
    low: Vec<f32>,
    high: Vec<f32>,
    model: Rssm,
    optimizer: Adam,
    data: EpisodeSequences,
    window: WindowBatch,
    train_planner: Mpc<Cem>,
    act_planner: Mpc<Cem>,
    /// Random seed-episode actions and exploration noise.
    explore_rng: DeepRng,
    /// Windows and posterior samples of the model updates.
    fit_rng: DeepRng,
    /// Beliefs and imagined latents while training.
    model_rng: DeepRng,
    /// The same in `act`.
    act_rng: DeepRng,
    seed: u64,
    step: u64,
    updates: u64,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    /// The training episode's belief `[h, z]` after its latest frame.
    belief: Vec<f32>,
    episode_return: f64,
    episode_length: usize,
    /// `act`'s belief, held action and decisions still to hold it for.
    act_belief: Option<Vec<f32>>,
    act_action: Vec<f32>,
    act_hold: usize,
    means: LossMeans,
}

impl std::fmt::Debug for Planet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Planet").field("env_id", &self.env_id).field("step", &self.step).finish_non_exhaustive()
    }
}

impl Planet {
    /// A fresh agent on `env`, all randomness derived from `seed`.
    pub fn new(config: PlanetConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let env_id = env.spec().id.clone();
        let action_space = env.action_space().clone();
        let Some((low, high)) =
            action_space.as_box().filter(|b| b.is_bounded()).map(|b| (b.low.clone(), b.high.clone()))
        else {
            return Err(HarnessError::InvalidArgument(format!(
                "planet plans over bounded Box actions; {env_id} has {action_space}"
            )));
        };
        let obs_space = env.observation_space();
        if obs_space.as_box().is_none_or(|b| b.shape.len() < 2) {
            return Err(HarnessError::InvalidArgument(format!(
                "planet learns from images; {env_id} observes {obs_space}: add `--option pixels=32` for its grey 32×32 renders"
            )));
        }
        let (obs_dim, act_dim) = (obs_space.flat_dim(), action_space.flat_dim());
        let seeds = SeedSequence::new(seed);
        let model = Rssm::new(&config.rssm_spec(obs_dim, act_dim), &mut seeds.rng("model-init"))?;
        let optimizer =
            Adam::new(model.store(), AdamConfig { lr: config.learning_rate, eps: 1e-4, ..Default::default() })?;
        let planner = |name: &str| -> Result<Mpc<Cem>> {
            let options = CemOptions {
                horizon: config.horizon,
                population: config.population,
                elite_fraction: config.elite_fraction,
                iterations: config.cem_iterations,
                smoothing: config.cem_smoothing,
                initial_std: config.cem_initial_std,
                min_std: 0.0,
                seed: seeds.component_seed(name),
            };
            Ok(Mpc::new(Cem::new(&action_space, options)?))
        };
        Ok(Self {
            config_toml: config_to_toml(&config)?,
            train_planner: planner("train-planner")?,
            act_planner: planner("act-planner")?,
            belief: vec![0.0; model.state_dim()],
            model,
            optimizer,
            data: EpisodeSequences::new(obs_dim, act_dim),
            window: WindowBatch::default(),
            explore_rng: seeds.rng("exploration"),
            fit_rng: seeds.rng("model-fit"),
            model_rng: seeds.rng("model-samples"),
            act_rng: seeds.rng("act-model-samples"),
            next_reset_seed: Some(seeds.env_seed(0)),
            env,
            env_id,
            action_space,
            seed,
            step: 0,
            updates: 0,
            needs_reset: true,
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            action: vec![0.0; act_dim],
            act_action: vec![0.0; act_dim],
            episode_return: 0.0,
            episode_length: 0,
            act_belief: None,
            act_hold: 0,
            means: LossMeans::default(),
            low,
            high,
            config,
        })
    }

    /// [`Planet::new`] on an environment made by `env_fn` (the registry's form).
    pub fn from_factory(config: PlanetConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Planet::load`] on an environment made by `env_fn` (the registry's form).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Model updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The latent model.
    pub fn model(&self) -> &Rssm {
        &self.model
    }

    /// The first action of a CEM plan from the training belief or `act`'s (step 3 of the
    /// module docs).
    fn plan(&mut self, training: bool) -> Result<Vec<f32>> {
        let (belief, planner, rng) = if training {
            (Some(&self.belief), &mut self.train_planner, &mut self.model_rng)
        } else {
            (self.act_belief.as_ref(), &mut self.act_planner, &mut self.act_rng)
        };
        let belief = belief.ok_or_else(|| HarnessError::InvalidArgument("planet: planning before any frame".into()))?;
        let start: Vec<f64> = belief.iter().map(|&v| f64::from(v)).collect();
        let mut model = LatentModel::new(&self.model, &self.action_space, rng);
        let first = planner.act(&mut model, &start)?;
        Ok(first.iter().map(|&v| v as f32).collect())
    }

    /// Step 2: gradient steps on the sequence ELBO.
    fn train_model(&mut self, ctx: &mut TrainContext) -> Result<()> {
        let c = &self.config;
        for _ in 0..c.updates_per_episode {
            self.data.sample(c.sequence_length, c.batch_size, &mut self.fit_rng, &mut self.window)?;
            let w = &self.window;
            let batch = SequenceBatch {
                steps: c.sequence_length,
                batch: c.batch_size,
                obs: &w.obs,
                actions: &w.actions,
                rewards: &w.rewards,
                mask: &w.mask,
            };
            let (loss, terms) = self.model.loss(&batch, c.free_nats, c.reward_weight, &mut self.fit_rng)?;
            check_finite(&format!("PlaNet's ELBO loss (update {})", self.updates), terms.total, self.step)?;
            let mut grads = with_context("backpropagating the ELBO", loss.backward())?;
            let norm = if c.max_grad_norm > 0.0 {
                clip_grad_norm(&mut grads, self.model.store(), c.max_grad_norm)?
            } else {
                grad_norm(&grads, self.model.store())?
            };
            self.optimizer.step(&grads)?;
            self.updates += 1;
            self.means.add("train/loss", terms.total);
            self.means.add("train/reconstruction", terms.reconstruction);
            self.means.add("train/reward_loss", terms.reward);
            self.means.add("train/kl", terms.kl);
            self.means.add("train/grad_norm", norm);
        }
        ctx.log(self.step, "train/model_updates", self.updates as f64)?;
        self.means.flush(ctx, self.step)
    }

    /// The model's open-loop prediction of the last finished episode: 5 frames filtered, then
    /// 15 imagined by the prior alone under the actions taken ([`super::latent::open_loop`]);
    /// `None` before the first episode ends.
    pub fn open_loop(&self) -> Result<Option<OpenLoop>> {
        let Some(episode) = self.data.last_closed_episode() else { return Ok(None) };
        // Its own generator: the picture never moves the training streams.
        let mut rng = SeedSequence::new(self.seed).rng("planet-open-loop");
        Ok(Some(super::latent::open_loop(&self.model, episode, 5, 15, &mut rng)?))
    }

    /// Writes `open_loop.png` (the true frames above the model's, when the frames are square
    /// grey images) and `open_loop.json` (the squared error of each) into `dir`; returns
    /// whether it wrote them. Training writes them into the run directory at its end.
    pub fn write_open_loop(&self, dir: &Path) -> Result<bool> {
        let od = self.model.spec().obs_dim;
        let size = (od as f64).sqrt().round() as usize;
        let Some(prediction) = self.open_loop()?.filter(|_| size * size == od) else { return Ok(false) };
        crate::harness::plot::plot_grey_frames(
            &[&prediction.truth, &prediction.decoded],
            size,
            &dir.join("open_loop.png"),
        )?;
        crate::harness::run_dir::write_json_atomic(&dir.join("open_loop.json"), &prediction)?;
        Ok(true)
    }

    fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() != self.obs.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "planet: an observation of {} values, the agent expects {} ({})",
                obs.len(),
                self.obs.len(),
                self.env_id
            )));
        }
        Ok(())
    }

    /// Loads an agent saved by [`Agent::save`] in `dir`, to act or to resume training on `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (meta, config): (_, PlanetConfig) =
            crate::common::checkpoint::read_meta_and_config(dir, "planet", env.as_ref())?;
        let mut agent = Self::new(config, env, extra_field(&meta.extra, "seed")?)?;
        let (frames, episodes): (usize, usize) =
            (extra_field(&meta.extra, "frames")?, extra_field(&meta.extra, "episodes")?);
        let weights = WeightSet::from_store(agent.model.store().deep_clone()?);
        let weights = agent.data.layout_into(weights, "data", frames, episodes)?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "planet")?;
        for (name, var) in agent.model.store().iter() {
            with_context("loading the PlaNet model", var.set(weights.store().require(name)?.as_tensor()))?;
        }
        agent.data.load_from(&weights, "data")?;
        if !extra_field::<bool>(&meta.extra, "last_closed")? {
            // Kept for a resume snapshot to continue; a plain load drops it at the next reset.
            agent.data.reopen_last();
        }
        agent.step = meta.step;
        agent.updates = extra_field(&meta.extra, "updates")?;
        for (rng, key) in [
            (&mut agent.explore_rng, "explore_rng"),
            (&mut agent.fit_rng, "fit_rng"),
            (&mut agent.model_rng, "model_rng"),
        ] {
            *rng = extra_field::<RngState>(&meta.extra, key)?.restore()?;
        }
        agent.next_reset_seed = Some(deeprl_core::seeding::mix64(agent.seed ^ agent.step));
        Ok(agent)
    }
}

impl Agent for Planet {
    fn algo_name(&self) -> &'static str {
        "planet"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        self.check_obs(obs)?;
        if self.updates == 0 {
            // No model yet: the middle of the action box.
            let mid = self.low.iter().zip(&self.high).map(|(l, h)| 0.5 * (l + h)).collect();
            return Ok(Action::Continuous(mid));
        }
        if self.act_hold == 0 {
            let belief = self.model.observe(self.act_belief.as_deref(), &self.act_action, obs, &mut self.act_rng)?;
            self.act_belief = Some(belief);
            self.act_action = self.plan(false)?;
            self.act_hold = self.config.action_repeat;
        }
        self.act_hold -= 1;
        Ok(Action::Continuous(self.act_action.clone()))
    }

    fn start_episode(&mut self) {
        self.act_planner.reset();
        self.act_belief = None;
        self.act_action.iter_mut().for_each(|a| *a = 0.0);
        self.act_hold = 0;
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        while self.step < total_steps && !ctx.should_stop() {
            if self.needs_reset {
                self.data.drop_open_episode();
                self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
                self.train_planner.reset();
                self.needs_reset = false;
                (self.episode_return, self.episode_length) = (0.0, 0);
                let zeros = vec![0.0; self.action.len()];
                self.belief = self.model.observe(None, &zeros, &self.obs, &mut self.model_rng)?;
            }
            if self.data.closed_episodes() < self.config.seed_episodes || self.updates == 0 {
                for ((a, &lo), &hi) in self.action.iter_mut().zip(&self.low).zip(&self.high) {
                    *a = self.explore_rng.random_range(lo..=hi);
                }
            } else {
                self.action = self.plan(true)?;
                self.means.add("train/predicted_return", self.train_planner.last_predicted_return());
                let noise = deeprl_nn::vae::normals(&mut self.explore_rng, self.action.len());
                for (((a, n), &lo), &hi) in self.action.iter_mut().zip(noise).zip(&self.low).zip(&self.high) {
                    *a = (*a + n * self.config.exploration_noise as f32 * 0.5 * (hi - lo)).clamp(lo, hi);
                }
            }
            let (mut reward, mut done) = (0.0, false);
            let held = Action::Continuous(self.action.clone());
            for _ in 0..self.config.action_repeat {
                let outcome = self.env.step_into(&held, &mut self.next_obs)?;
                reward += outcome.reward;
                self.step += 1;
                self.episode_return += outcome.reward;
                self.episode_length += 1;
                if outcome.done() {
                    done = true;
                    break;
                }
            }
            self.data.push(&self.obs, &self.action, reward as f32, false)?;
            std::mem::swap(&mut self.obs, &mut self.next_obs);
            if done {
                self.data.push(&self.obs, &self.action, 0.0, true)?;
                ctx.record_episode(self.step, self.episode_return, self.episode_length)?;
                self.needs_reset = true;
                if self.data.closed_episodes() >= self.config.seed_episodes {
                    self.train_model(ctx)?;
                }
            } else {
                self.belief = self.model.observe(Some(&self.belief), &self.action, &self.obs, &mut self.model_rng)?;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        match ctx.run_dir().map(|r| r.path().to_path_buf()) {
            Some(dir) => self.write_open_loop(&dir).map(|_| ()),
            None => Ok(()),
        }
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        let episode = (self.episode_return, self.episode_length);
        save_single_env(out, self.env.as_ref(), &self.obs, episode, self.needs_reset, self.next_reset_seed)?;
        out.f32s(&self.belief);
        self.train_planner.save_snapshot(out)?;
        self.act_planner.save_snapshot(out)?;
        out.rng(&self.act_rng);
        self.optimizer.save_snapshot(out)?;
        self.means.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode_return, &mut self.episode_length);
        let (obs, needs_reset, seed) = (&mut self.obs, &mut self.needs_reset, &mut self.next_reset_seed);
        load_single_env(input, self.env.as_mut(), obs, episode, needs_reset, seed)?;
        input.f32s_into(&mut self.belief, "PlaNet's belief")?;
        self.train_planner.load_snapshot(input)?;
        self.act_planner.load_snapshot(input)?;
        self.act_rng = input.rng()?;
        self.optimizer.load_snapshot(input)?;
        self.means.load_snapshot(input)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let extra = serde_json::json!({
            "seed": self.seed,
            "updates": self.updates,
            "frames": self.data.frames(),
            "episodes": self.data.episodes(),
            "last_closed": self.data.closed_episodes() == self.data.episodes(),
            "explore_rng": RngState::capture(&self.explore_rng),
            "fit_rng": RngState::capture(&self.fit_rng),
            "model_rng": RngState::capture(&self.model_rng),
        });
        let weights = self.data.save_into(WeightSet::from_store(self.model.store().deep_clone()?), "data")?;
        crate::common::checkpoint::save_weights(
            dir,
            &weights,
            "planet",
            &self.env_id,
            self.step,
            &self.config_toml,
            extra,
        )
    }
}
