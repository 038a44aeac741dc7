//! Behaviour cloning (notes §2): supervised learning of π_θ(a|o) on expert pairs (o, a) by
//! maximum likelihood, θ ← argmax Σ log π_θ(a_i|o_i).
//!
//! The policy family follows the action space and [`BcLoss`]:
//!
//! - `Discrete` actions: softmax logits, Categorical cross-entropy (multimodality is free, §2.3.2);
//! - `Box` actions: a Gaussian with a state-independent log-std (negative log-likelihood), or
//!   its mean alone fitted by mean-squared error, or a mixture of `K` Gaussians whose weights,
//!   means and log-stds all depend on the observation ([`GaussianMixture`], for multimodal
//!   experts, §2.3.2), which a single Gaussian would average into a mode of its own.
//!
//! History for non-Markovian experts (§2.3.1), two ways:
//!
//! - clone on [`Demonstrations::stack_frames`] and act on the env wrapped in
//!   [`FrameStack`](deeprl_core::wrappers::FrameStack) with the same `k`;
//! - or `policy = "gru"`: a [`GruEncoder`] reads the episode's observations and the policy head
//!   reads its hidden state. Training is truncated backpropagation through time: the episodes
//!   (shuffled each pass) are laid end to end into `sequences_per_batch` parallel streams, each
//!   minibatch is the next `sequence_length` steps of every stream, the hidden state carries
//!   from one chunk to the next without gradient and is zeroed at each episode start. Acting
//!   carries the hidden state from call to call: call [`Bc::reset_memory`] at every episode start.
//!
//! [`Bc::fit`] trains on a dataset in memory; as an [`Agent`], [`Agent::learn`] trains on the
//! dataset of [`Bc::set_dataset`] (or the file named by `dataset` in the config) and counts
//! *gradient updates* as its steps, since BC takes no environment steps.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env, Space};
use deeprl_nn::candle_core::{D, Device, Tensor};
use deeprl_nn::distributions::Distribution;
use deeprl_nn::{
    Adam, AdamConfig, CheckpointMeta, GaussianMixture, GruEncoder, Mlp, MlpConfig, MlpInit, Optimizer, ParamStore,
    clip_grad_norm,
};
use rand::RngExt;
use serde_json::json;

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::demonstrations::{Demonstrations, space_from_json, space_to_json};
use crate::common::expert::ExpertLogProb;
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::error::with_context as nn;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::policy::{PolicyNet, PolicySnapshot};

pub use crate::imitation::bc_config::{BcConfig, BcLoss, BcPolicy};

/// Bounds of the mixture's log-stds: keeps the likelihood finite on repeated actions.
const MIXTURE_LOG_STD_RANGE: (f64, f64) = (-5.0, 2.0);

/// The network behind a [`Bc`] policy.
enum BcNet {
    /// Categorical or Gaussian head (the shared [`PolicyNet`]).
    Policy { net: PolicyNet, snapshot: Option<Box<PolicySnapshot>> },
    /// An MLP emitting `[logits K | means K·A | log-stds K·A]`.
    Mixture { mlp: Mlp, k: usize, a: usize },
    /// A GRU over the observations and a [`PolicyNet`] head on its hidden state; `hidden` is the
    /// acting state `[1, H]` (`None`: zero, at an episode start).
    Recurrent { gru: GruEncoder, head: PolicyNet, hidden: Option<Tensor> },
}

/// Truncated-BPTT layout of a dataset: episodes laid end to end into parallel streams.
struct SequenceStreams {
    /// Length of the dataset the layout was built for.
    data_len: usize,
    /// Dataset rows of each stream, in order.
    rows: Vec<Vec<usize>>,
    /// Offset of the next chunk.
    position: usize,
    /// Hidden state `[S, H]` carried from the last chunk (no gradient).
    hidden: Option<Tensor>,
}

/// A behaviour-cloning agent.
pub struct Bc {
    config: BcConfig,
    loss: BcLoss,
    env_id: String,
    observation_space: Space,
    action_space: Space,
    obs_dim: usize,
    act_dim: usize,
    store: ParamStore,
    net: BcNet,
    optimizer: Adam,
    device: Device,
    /// Minibatch draws.
    batch_rng: DeepRng,
    /// Stochastic actions.
    act_rng: DeepRng,
    updates: u64,
    dataset: Option<Demonstrations>,
    batch_obs: Vec<f32>,
    batch_actions: Vec<f32>,
    /// The GRU's stream layout (built on the first update of a pass).
    streams: Option<SequenceStreams>,
}

impl Bc {
    /// A freshly initialised policy for `observation_space` (any space with a flat encoding) and
    /// `action_space` (`Discrete` or `Box`), seeded by `seed`.
    pub fn new(config: BcConfig, observation_space: &Space, action_space: &Space, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let loss = match (config.loss, action_space) {
            (BcLoss::Auto, Space::Discrete(_)) => BcLoss::CrossEntropy,
            (BcLoss::Auto, Space::Box(_)) => BcLoss::GaussianNll,
            (BcLoss::CrossEntropy, Space::Discrete(_)) => BcLoss::CrossEntropy,
            (l @ (BcLoss::GaussianNll | BcLoss::Mse | BcLoss::Mixture), Space::Box(_)) => l,
            (l, space) => {
                return Err(HarnessError::InvalidConfig(format!(
                    "loss {l:?} does not apply to the action space {space} (cross_entropy takes Discrete; \
                     gaussian_nll, mse and mixture take Box)"
                )));
            }
        };
        let obs_dim = observation_space.flat_dim();
        let act_dim = action_space.flat_dim();
        let seeds = SeedSequence::new(seed);
        let mut init_rng = seeds.rng("bc-init");
        let mut store = ParamStore::cpu();
        let net = match loss {
            _ if config.policy == BcPolicy::Gru => {
                let h = config.gru_hidden_size;
                let gru = nn("building the GRU", GruEncoder::new(&mut store, "gru", obs_dim, h, &mut init_rng))?;
                let init = MlpInit::Orthogonal { hidden_gain: std::f64::consts::SQRT_2, output_gain: 0.01 };
                let head = PolicyNet::new(
                    &mut store,
                    "pi",
                    h,
                    action_space,
                    &config.hidden_sizes,
                    config.activation,
                    init,
                    &mut init_rng,
                )?;
                BcNet::Recurrent { gru, head, hidden: None }
            }
            BcLoss::Mixture => {
                let k = config.mixture_components;
                let mlp_config = MlpConfig::new(obs_dim, &config.hidden_sizes, k + 2 * k * act_dim)
                    .activation(config.activation)
                    .orthogonal(std::f64::consts::SQRT_2, 0.01);
                let mlp = nn("building the mixture policy", Mlp::new(&mut store, "pi", &mlp_config, &mut init_rng))?;
                spread_mixture_means(&mlp, k, act_dim, action_space)?;
                BcNet::Mixture { mlp, k, a: act_dim }
            }
            _ => {
                let init = MlpInit::Orthogonal { hidden_gain: std::f64::consts::SQRT_2, output_gain: 0.01 };
                let net = PolicyNet::new(
                    &mut store,
                    "pi",
                    obs_dim,
                    action_space,
                    &config.hidden_sizes,
                    config.activation,
                    init,
                    &mut init_rng,
                )?;
                BcNet::Policy { net, snapshot: None }
            }
        };
        let adam = AdamConfig { lr: config.learning_rate, weight_decay: config.weight_decay, ..AdamConfig::default() };
        let optimizer = nn("building the optimiser", Adam::new(&store, adam))?;
        let device = store.device().clone();
        Ok(Self {
            loss,
            env_id: String::new(),
            observation_space: observation_space.clone(),
            action_space: action_space.clone(),
            obs_dim,
            act_dim,
            store,
            net,
            optimizer,
            device,
            batch_rng: seeds.rng("bc-minibatch"),
            act_rng: seeds.rng("bc-act"),
            updates: 0,
            dataset: None,
            batch_obs: vec![0.0; config.batch_size * obs_dim],
            batch_actions: vec![0.0; config.batch_size * act_dim],
            streams: None,
            config,
        })
    }

    /// [`new`](Self::new) with `env`'s spaces; loads `config.dataset` if it names a file.
    pub fn for_env(config: BcConfig, env: &dyn Env, seed: u64) -> Result<Self> {
        let path = config.dataset.clone();
        let mut agent = Self::new(config, env.observation_space(), env.action_space(), seed)?;
        agent.env_id = env.spec().id.clone();
        if !path.is_empty() {
            let spaces = (env.observation_space(), env.action_space());
            agent.set_dataset(Demonstrations::load_list_for_spaces(&path, &env.spec().id, spaces.0, spaces.1)?)?;
        }
        Ok(agent)
    }

    /// [`for_env`](Self::for_env) with an environment from `env_fn` (the registry's constructor).
    pub fn from_factory(config: BcConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        let env = env_fn()?;
        Self::for_env(config, env.as_ref(), seed)
    }

    /// [`load`](Self::load), ignoring the factory (BC needs no environment; the registry's loader).
    pub fn load_from_factory(dir: &Path, _env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir)
    }

    /// The config.
    pub fn config(&self) -> &BcConfig {
        &self.config
    }

    /// The loss in use (`Auto` resolved).
    pub fn loss(&self) -> BcLoss {
        self.loss
    }

    /// Gradient updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The parameters.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// Sets the dataset [`Agent::learn`] trains on (checked against the policy's spaces).
    pub fn set_dataset(&mut self, data: Demonstrations) -> Result<()> {
        self.check_data(&data)?;
        if self.env_id.is_empty() {
            self.env_id = data.env_id().to_string();
        }
        self.dataset = Some(data);
        Ok(())
    }

    fn check_data(&self, data: &Demonstrations) -> Result<()> {
        if data.obs_dim() != self.obs_dim || data.action_space() != &self.action_space {
            return Err(HarnessError::InvalidArgument(format!(
                "BC policy for observations of {} values and actions in {} cannot train on demonstrations with \
                 observations of {} values ({}) and actions in {}",
                self.obs_dim,
                self.action_space,
                data.obs_dim(),
                data.observation_space(),
                data.action_space()
            )));
        }
        if data.is_empty() {
            return Err(HarnessError::InvalidArgument("BC: the demonstrations are empty".into()));
        }
        Ok(())
    }

    /// `config.gradient_steps` updates on `data`; returns the mean loss of the last 100.
    pub fn fit_config(&mut self, data: &Demonstrations) -> Result<f64> {
        self.fit(data, self.config.gradient_steps)
    }

    /// `gradient_steps` minibatch updates of the negative log-likelihood (or MSE) on `data`;
    /// returns the mean loss over the last (up to) 100 updates.
    pub fn fit(&mut self, data: &Demonstrations, gradient_steps: usize) -> Result<f64> {
        self.check_data(data)?;
        let mut recent = std::collections::VecDeque::with_capacity(100);
        for _ in 0..gradient_steps {
            let loss = self.update(data)?;
            if recent.len() == 100 {
                recent.pop_front();
            }
            recent.push_back(loss);
        }
        Ok(if recent.is_empty() { f64::NAN } else { recent.iter().sum::<f64>() / recent.len() as f64 })
    }

    /// One gradient update on a minibatch of `data`; returns the loss.
    fn update(&mut self, data: &Demonstrations) -> Result<f64> {
        if matches!(self.net, BcNet::Recurrent { .. }) {
            let loss = self.sequence_loss(data)?;
            return self.apply_loss(loss);
        }
        let b = self.config.batch_size;
        let (d, a) = (self.obs_dim, self.act_dim);
        for i in 0..b {
            let row = self.batch_rng.random_range(0..data.len());
            self.batch_obs[i * d..(i + 1) * d].copy_from_slice(&data.obs()[row * d..(row + 1) * d]);
            self.batch_actions[i * a..(i + 1) * a].copy_from_slice(&data.actions()[row * a..(row + 1) * a]);
        }
        let obs = nn("observation batch", Tensor::from_slice(&self.batch_obs, (b, d), &self.device))?;
        let loss = self.loss_tensor(&obs, &self.batch_actions, b)?;
        self.apply_loss(loss)
    }

    /// Checks the loss, backpropagates it and steps the optimiser; returns its value.
    fn apply_loss(&mut self, loss: Tensor) -> Result<f64> {
        let value = f64::from(nn("reading the loss", loss.to_scalar::<f32>())?);
        crate::harness::check_finite("the behaviour-cloning loss", value, self.updates)?;
        let mut grads = nn("bc backward pass", loss.backward())?;
        if self.config.max_grad_norm > 0.0 {
            nn("gradient clipping", clip_grad_norm(&mut grads, &self.store, self.config.max_grad_norm))?;
        }
        nn("bc optimiser step", self.optimizer.step(&grads))?;
        if let BcNet::Policy { snapshot, .. } = &mut self.net {
            *snapshot = None;
        }
        self.updates += 1;
        Ok(value)
    }

    /// Lays the episodes of `data` (shuffled) end to end into `sequences_per_batch` streams,
    /// each episode going to the currently shortest stream.
    fn build_streams(&mut self, data: &Demonstrations) -> SequenceStreams {
        let starts = data.episode_starts();
        let mut episodes: Vec<(usize, usize)> = Vec::new();
        for (t, &s) in starts.iter().enumerate() {
            if s == 1 || t == 0 {
                episodes.push((t, t + 1));
            } else if let Some(last) = episodes.last_mut() {
                last.1 = t + 1;
            }
        }
        for i in (1..episodes.len()).rev() {
            let j = self.batch_rng.random_range(0..=i);
            episodes.swap(i, j);
        }
        let mut rows: Vec<Vec<usize>> = vec![Vec::new(); self.config.sequences_per_batch];
        for (start, end) in episodes {
            if let Some(stream) = rows.iter_mut().min_by_key(|r| r.len()) {
                stream.extend(start..end);
            }
        }
        SequenceStreams { data_len: data.len(), rows, position: 0, hidden: None }
    }

    /// The masked negative log-likelihood (or MSE) of the next truncated-BPTT chunk of every
    /// stream (notes §2.3.1: the policy conditions on the observation history).
    fn sequence_loss(&mut self, data: &Demonstrations) -> Result<Tensor> {
        let stale = self
            .streams
            .as_ref()
            .is_none_or(|s| s.data_len != data.len() || s.rows.iter().all(|r| s.position >= r.len()));
        if stale {
            self.streams = Some(self.build_streams(data));
        }
        let (l, d, a) = (self.config.sequence_length, self.obs_dim, self.act_dim);
        let BcNet::Recurrent { gru, head, .. } = &self.net else {
            return Err(HarnessError::InvalidArgument("not a recurrent policy".into()));
        };
        let Some(streams) = self.streams.as_mut() else {
            return Err(HarnessError::InvalidArgument("BC: no sequence layout".into()));
        };
        let s = streams.rows.len();
        // Time-major [L, S]: row t·S + j is step t of stream j; past a stream's end, masked padding.
        let mut obs = vec![0.0f32; l * s * d];
        let mut actions = vec![0.0f32; l * s * a];
        let mut episode_starts = vec![1.0f32; l * s];
        let mut mask = vec![0.0f32; l * s];
        for t in 0..l {
            for (j, stream) in streams.rows.iter().enumerate() {
                if let Some(&row) = stream.get(streams.position + t) {
                    let k = t * s + j;
                    obs[k * d..(k + 1) * d].copy_from_slice(&data.obs()[row * d..(row + 1) * d]);
                    actions[k * a..(k + 1) * a].copy_from_slice(&data.actions()[row * a..(row + 1) * a]);
                    episode_starts[k] = f32::from(data.episode_starts()[row]);
                    mask[k] = 1.0;
                }
            }
        }
        streams.position += l;
        let dev = &self.device;
        let xs = nn("sequence observations", Tensor::from_vec(obs, (l, s, d), dev))?;
        let starts = nn("sequence episode starts", Tensor::from_vec(episode_starts, (l, s), dev))?;
        let h0 = match &streams.hidden {
            Some(h) => h.clone(),
            None => nn("zero hidden state", gru.zero_state(s))?,
        };
        let hs = nn("GRU forward pass", gru.forward(&xs, Some(&h0), Some(&starts)))?;
        let h = gru.hidden_dim();
        streams.hidden = Some(nn("carrying the hidden state", hs.get(l - 1).map(|x| x.detach()))?);
        let features = nn("GRU features", hs.reshape((l * s, h)))?;
        let per_step = if self.loss == BcLoss::Mse {
            let target = nn("action batch", Tensor::from_slice(&actions, (l * s, a), dev))?;
            let mean = head.forward(&features)?;
            nn("mse per step", (mean - target).and_then(|e| e.sqr()).and_then(|e| e.mean(D::Minus1)))?
        } else {
            let acts = head.actions_tensor(&actions, l * s)?;
            nn("nll per step", head.log_prob(&features, &acts)?.neg())?
        };
        let count = mask.iter().sum::<f32>().max(1.0);
        let mask = nn("loss mask", Tensor::from_vec(mask, l * s, dev))?;
        nn("masked loss", (per_step * mask).and_then(|x| x.sum_all()).and_then(|x| x / f64::from(count)))
    }

    /// Forgets the recurrent policy's hidden state: call at every episode start (a no-op for
    /// Markovian policies).
    pub fn reset_memory(&mut self) {
        if let BcNet::Recurrent { hidden, .. } = &mut self.net {
            *hidden = None;
        }
    }

    /// The scalar loss of a batch (notes §2: maximum likelihood on expert pairs).
    fn loss_tensor(&self, obs: &Tensor, actions: &[f32], b: usize) -> Result<Tensor> {
        match &self.net {
            BcNet::Policy { net, .. } => {
                if self.loss == BcLoss::Mse {
                    let target = nn("action batch", Tensor::from_slice(actions, (b, self.act_dim), &self.device))?;
                    let mean = net.forward(obs)?;
                    return nn("mse loss", (mean - target).and_then(|e| e.sqr()).and_then(|e| e.mean_all()));
                }
                let actions = net.actions_tensor(actions, b)?;
                let log_prob = net.log_prob(obs, &actions)?;
                nn("nll loss", log_prob.mean_all().and_then(|m| m.neg()))
            }
            BcNet::Mixture { .. } => {
                let target = nn("action batch", Tensor::from_slice(actions, (b, self.act_dim), &self.device))?;
                let log_prob = nn("mixture log-probability", self.mixture(obs)?.log_prob(&target))?;
                nn("mixture nll loss", log_prob.mean_all().and_then(|m| m.neg()))
            }
            BcNet::Recurrent { .. } => Err(HarnessError::InvalidArgument(
                "a recurrent BC policy trains on sequences, not on single rows".into(),
            )),
        }
    }

    /// The mixture distribution for `obs [B, D]` (mixture policies only).
    fn mixture(&self, obs: &Tensor) -> Result<GaussianMixture> {
        let BcNet::Mixture { mlp, k, a } = &self.net else {
            return Err(HarnessError::InvalidArgument("not a mixture policy".into()));
        };
        let (k, a) = (*k, *a);
        let out = nn("mixture forward pass", mlp.forward(obs))?;
        let b = out.dims()[0];
        let split = || -> deeprl_nn::candle_core::Result<(Tensor, Tensor, Tensor)> {
            let logits = out.narrow(D::Minus1, 0, k)?;
            let means = out.narrow(D::Minus1, k, k * a)?.reshape((b, k, a))?;
            let (lo, hi) = MIXTURE_LOG_STD_RANGE;
            let log_stds = out.narrow(D::Minus1, k + k * a, k * a)?.reshape((b, k, a))?.clamp(lo, hi)?;
            Ok((logits, means, log_stds))
        };
        let (logits, means, log_stds) = nn("splitting the mixture outputs", split())?;
        nn("mixture distribution", GaussianMixture::new(&logits, &means, &log_stds))
    }

    /// log π_θ(a|s) for `n` observations `obs [n × D]` and flat actions `actions [n × A]`.
    /// (An `mse` policy reports the Gaussian with its untrained unit σ around the mean.) A
    /// recurrent policy reads the rows as one episode, in order, from a zero hidden state.
    pub fn log_prob(&self, obs: &[f32], actions: &[f32], n: usize) -> Result<Vec<f32>> {
        if obs.len() != n * self.obs_dim || actions.len() != n * self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "BC log_prob: {} observation and {} action values for {n} rows of {} and {}",
                obs.len(),
                actions.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        let obs_t = nn("observation tensor", Tensor::from_slice(obs, (n, self.obs_dim), &self.device))?;
        let lp = match &self.net {
            BcNet::Policy { net, .. } => net.log_prob(&obs_t, &net.actions_tensor(actions, n)?)?,
            BcNet::Mixture { .. } => {
                let target = nn("action tensor", Tensor::from_slice(actions, (n, self.act_dim), &self.device))?;
                nn("mixture log-probability", self.mixture(&obs_t)?.log_prob(&target))?
            }
            BcNet::Recurrent { gru, head, .. } => {
                let xs = nn("sequence observations", obs_t.reshape((n, 1, self.obs_dim)))?;
                let hs = nn("GRU forward pass", gru.forward(&xs, None, None))?;
                let features = nn("GRU features", hs.reshape((n, gru.hidden_dim())))?;
                head.log_prob(&features, &head.actions_tensor(actions, n)?)?
            }
        };
        nn("reading log-probabilities", lp.to_vec1::<f32>())
    }

    /// The action for `obs`: the mode if `deterministic` (argmax, the mean, or the mean of the
    /// most likely mixture component), else a sample from the agent's generator.
    pub fn predict(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "BC act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_dim
            )));
        }
        let deterministic = deterministic || self.loss == BcLoss::Mse;
        match &mut self.net {
            BcNet::Policy { net, snapshot } => {
                if snapshot.is_none() {
                    *snapshot = Some(Box::new(net.snapshot(1)?));
                }
                match snapshot {
                    Some(s) => s.act(obs, deterministic, &mut self.act_rng),
                    None => Err(HarnessError::InvalidArgument("BC: no policy snapshot".into())),
                }
            }
            BcNet::Mixture { .. } => {
                let obs_t = nn("observation tensor", Tensor::from_slice(obs, (1, self.obs_dim), &self.device))?;
                let dist = self.mixture(&obs_t)?;
                let action = if deterministic {
                    nn("mixture mode", dist.mode())?
                } else {
                    nn("mixture sample", dist.sample(&mut self.act_rng))?
                };
                let values = nn("reading the action", action.flatten_all().and_then(|t| t.to_vec1::<f32>()))?;
                Ok(Action::Continuous(values))
            }
            BcNet::Recurrent { gru, head, hidden } => {
                let x = nn("observation tensor", Tensor::from_slice(obs, (1, self.obs_dim), &self.device))?;
                let h = match hidden.take() {
                    Some(h) => h,
                    None => nn("zero hidden state", gru.zero_state(1))?,
                };
                let h = nn("GRU step", gru.step(&x, &h))?;
                let features = nn("reading the GRU state", h.flatten_all().and_then(|t| t.to_vec1::<f32>()))?;
                *hidden = Some(h);
                head.act(&features, deterministic, &mut self.act_rng)
            }
        }
    }

    /// Writes the checkpoint under `algorithm`'s name with `extra` added to its metadata (how
    /// DAgger saves its learner with its own state beside it); [`load`](Self::load) reads either.
    pub fn save_as(
        &self,
        dir: &Path,
        algorithm: &str,
        extra: serde_json::Map<String, serde_json::Value>,
    ) -> Result<()> {
        let mut meta = CheckpointMeta::new(algorithm, &self.env_id, self.updates, &config_to_toml(&self.config)?);
        let mut fields = json!({
            "observation_space": space_to_json(&self.observation_space),
            "action_space": space_to_json(&self.action_space),
            "rng": { "batch": RngState::capture(&self.batch_rng), "act": RngState::capture(&self.act_rng) },
        });
        if let Some(map) = fields.as_object_mut() {
            map.extend(extra);
        }
        meta.extra = fields;
        nn("saving the BC checkpoint", deeprl_nn::save_checkpoint(dir, &self.store, &meta))
    }

    /// Restores an agent written by [`Agent::save`] (or [`save_as`](Self::save_as)).
    pub fn load(dir: &Path) -> Result<Self> {
        let meta = nn("reading the BC checkpoint", deeprl_nn::read_checkpoint_meta(dir))?;
        let config: BcConfig = ConfigBuilder::new()?.toml_str(&meta.config, "the checkpoint's config")?.build()?;
        let extra = &meta.extra;
        let space = |key: &str| -> Result<Space> {
            space_from_json(&extra[key])
                .map_err(|e| HarnessError::parse(dir.join("meta.json"), format!("extra.{key}: {e}")))
        };
        let (observation_space, action_space) = (space("observation_space")?, space("action_space")?);
        let mut agent = Self::new(config, &observation_space, &action_space, 0)?;
        nn("loading the BC checkpoint", deeprl_nn::load_checkpoint(dir, &agent.store))?;
        agent.updates = meta.step;
        agent.env_id = meta.env_id.clone();
        let rng_state = |key: &str| -> Result<DeepRng> {
            serde_json::from_value::<RngState>(extra["rng"][key].clone())
                .map_err(|e| HarnessError::parse(dir.join("meta.json"), format!("extra.rng.{key}: {e}")))?
                .restore()
        };
        agent.batch_rng = rng_state("batch")?;
        agent.act_rng = rng_state("act")?;
        Ok(agent)
    }
}

/// Starts the mixture's component means at evenly spaced points of the action range (the middle
/// of K equal slices of each bounded coordinate, else of [−1, 1]): with equal means the
/// components receive equal gradients and never separate.
fn spread_mixture_means(mlp: &Mlp, k: usize, a: usize, action_space: &Space) -> Result<()> {
    let Some(bias) = mlp.layers().last().and_then(|l| l.bias()) else {
        return Err(HarnessError::InvalidArgument("mixture policy: the output layer has no bias".into()));
    };
    let mut values: Vec<f32> = nn("reading the output bias", bias.as_tensor().to_vec1())?;
    for j in 0..k {
        for i in 0..a {
            let (lo, hi) = match action_space.as_box() {
                Some(b) if b.low[i].is_finite() && b.high[i].is_finite() => (b.low[i], b.high[i]),
                _ => (-1.0, 1.0),
            };
            values[k + j * a + i] = lo + (hi - lo) * (j as f32 + 0.5) / k as f32;
        }
    }
    let t = nn("output bias tensor", Tensor::from_vec(values, bias.as_tensor().shape(), bias.device()))?;
    nn("setting the output bias", bias.set(&t))
}

impl Agent for Bc {
    fn algo_name(&self) -> &'static str {
        "bc"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.predict(obs, deterministic)
    }

    fn start_episode(&mut self) {
        self.reset_memory();
    }

    /// Trains on the dataset until `total_steps` gradient updates, logging `train/loss` and
    /// calling `ctx.on_step` every 100 updates.
    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        // A checkpoint keeps the file's name, not its contents: a resumed run reads it again.
        if self.dataset.is_none() && !self.config.dataset.is_empty() {
            let (paths, spaces) = (&self.config.dataset, (&self.observation_space, &self.action_space));
            let data = Demonstrations::load_list_for_spaces(paths, &self.env_id, spaces.0, spaces.1)?;
            self.set_dataset(data)?;
        }
        let data = self.dataset.take().ok_or_else(|| {
            HarnessError::InvalidArgument("BC needs demonstrations: set `dataset` in the config to a file".into())
        })?;
        let result = (|| {
            while self.updates < total_steps && !ctx.should_stop() {
                let chunk = (total_steps - self.updates).min(100) as usize;
                let loss = self.fit(&data, chunk)?;
                let step = self.updates;
                ctx.log(step, "train/loss", loss)?;
                if ctx.on_step(self, step)?.is_break() {
                    break;
                }
            }
            Ok(())
        })();
        self.dataset = Some(data);
        result
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        nn("saving BC's Adam state", self.optimizer.save_snapshot(out))?;
        // The GRU's truncated-BPTT streams: their layout, position and carried hidden state.
        out.bool(self.streams.is_some());
        if let Some(s) = &self.streams {
            out.usize(s.data_len);
            out.usize(s.rows.len());
            for rows in &s.rows {
                out.usizes(rows);
            }
            out.usize(s.position);
            let hidden = match &s.hidden {
                Some(h) => Some((
                    h.dims().to_vec(),
                    nn("reading the GRU state", h.flatten_all().and_then(|t| t.to_vec1::<f32>()))?,
                )),
                None => None,
            };
            out.bool(hidden.is_some());
            if let Some((dims, values)) = hidden {
                out.usizes(&dims);
                out.f32s(&values);
            }
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        nn("restoring BC's Adam state", self.optimizer.load_snapshot(input))?;
        self.streams = if input.bool()? {
            let data_len = input.usize()?;
            let rows = (0..input.usize()?).map(|_| input.usizes()).collect::<deeprl_core::Result<Vec<_>>>()?;
            let position = input.usize()?;
            let hidden = if input.bool()? {
                let dims = input.usizes()?;
                let values = input.f32s()?;
                Some(nn("restoring the GRU state", Tensor::from_vec(values, dims, &self.device))?)
            } else {
                None
            };
            Some(SequenceStreams { data_len, rows, position, hidden })
        } else {
            None
        };
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.save_as(dir, "bc", serde_json::Map::new())
    }
}

impl ExpertLogProb for Bc {
    fn log_prob(&mut self, obs: &[f32], action: &Action) -> Result<f64> {
        let mut flat = vec![0.0f32; action.flat_len()];
        action.write_flat(&mut flat);
        let lp = Bc::log_prob(self, obs, &flat, 1)?;
        Ok(f64::from(lp[0]))
    }
}
