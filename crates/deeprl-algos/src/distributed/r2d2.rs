//! R2D2 (Kapturowski et al., 2019; notes §16 with §7): Ape-X's actors and central prioritized
//! replay, with a recurrent Q-network trained on stored sequences. For each sampled sequence
//! the learner starts both networks from the *stored state*, runs the first `burn_in` steps
//! without a gradient to warm the state up, and regresses the remaining steps onto n-step
//! double-Q targets with value rescaling:
//!
//! `y_t = h(Σ_{i<k} γ^i r_{t+i} + γ^k h⁻¹(Q_φ'(s_{t+k}, argmax_a Q_φ(s_{t+k}, a))))` (notes
//! §7.3–7.4), loss `Σ_b w_b Σ_t ½(Q_φ(s_t, a_t) − y_t)² / (B·T)` with importance weights `w_b`
//! (§7.6); the sequence's priority becomes `η max_t |δ_t| + (1 − η) mean_t |δ_t|`.
//!
//! In-process (`deeprl train r2d2`) the actors are threads in lockstep as in [`super::apex`],
//! so a run is reproducible bit for bit; over Redis (`deeprl learner r2d2`, `deeprl actor`)
//! actors join and leave and act with the newest parameters.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use deeprl_core::Action;
use deeprl_core::buffers::{PrioritizedConfig, SequenceReplayBuffer};
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::snapshot::SnapshotWriter;
use deeprl_nn::candle_core::{D, Device, Tensor};
use deeprl_nn::{
    Adam, AdamConfig, CheckpointMeta, Optimizer, ParamStore, clip_grad_norm, grad_norm, load_checkpoint,
    save_checkpoint,
};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::read_meta;
use crate::distributed::apex_actor::discrete_actions;
use crate::distributed::broker::{BrokerSettings, connect_learner};
use crate::distributed::message::Params;
pub use crate::distributed::r2d2_actor::{R2d2Config, run_r2d2_actor};
use crate::distributed::replay_learner::{LoopSettings, Progress, ReplayLearner, StepStats, Stored, learn_from_replay};
use crate::distributed::sequences::{Sequences, sequence_priority, sequence_targets};
use crate::distributed::transport::{LearnerTransport, with_in_process_actors};
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::error::check_finite;
use crate::harness::error::with_context as nn;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::qnet::argmax;
use crate::nets::recurrent_q::RecurrentQNet;

/// Where each field of a sequence lives in a replay record.
#[derive(Clone, Copy, Debug)]
struct Layout {
    obs_dim: usize,
    hidden_dim: usize,
    length: usize,
}

impl Layout {
    fn obs(&self) -> std::ops::Range<usize> {
        0..(self.length + 1) * self.obs_dim
    }
    fn state(&self) -> std::ops::Range<usize> {
        let s = self.obs().end;
        s..s + self.hidden_dim
    }
    fn field(&self, k: usize) -> std::ops::Range<usize> {
        // k: 0 actions, 1 rewards, 2 terminated, 3 truncated
        let s = self.state().end + k * self.length;
        s..s + self.length
    }
    fn record_len(&self) -> usize {
        self.field(3).end
    }
}

/// The R2D2 learner: central sequence replay, online and target recurrent Q-networks.
pub struct R2d2 {
    config: R2d2Config,
    seed: u64,
    env_id: String,
    env_fn: EnvFn,
    n_actions: usize,
    layout: Layout,
    q: RecurrentQNet,
    q_target: RecurrentQNet,
    optimizer: Adam,
    replay: SequenceReplayBuffer,
    rng: DeepRng,
    record: Vec<f32>,
    /// The greedy policy's GRU state while acting ([`Agent::act`]).
    acting_state: Vec<f32>,
    progress: Progress,
    remote: Option<Box<dyn LearnerTransport>>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct R2d2Extra {
    seed: u64,
    updates: u64,
    rounds: u64,
}

impl R2d2 {
    /// A learner for environments made by `env_fn`; the actors use the same factory.
    pub fn from_factory(config: R2d2Config, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let probe = env_fn()?;
        let n_actions = discrete_actions(probe.action_space(), &probe.spec().id)?;
        let obs_dim = probe.observation_space().flat_dim();
        let seeds = SeedSequence::new(seed);
        let spec = config.q_spec(obs_dim, n_actions);
        let q = nn("building the recurrent Q-network", RecurrentQNet::new(&spec, &mut seeds.rng("q-init")))?;
        let q_target = nn("building the target network", RecurrentQNet::new(&spec, &mut seeds.rng("q-init")))?;
        nn("copying the target network", q_target.copy_from(&q))?;
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let optimizer = nn("building Adam", Adam::new(q.store(), adam))?;
        let layout = Layout { obs_dim, hidden_dim: config.hidden_dim, length: config.sequence_length() };
        let per = PrioritizedConfig {
            alpha: config.prioritized_alpha,
            beta: config.prioritized_beta0,
            epsilon: config.prioritized_eps,
        };
        let replay = SequenceReplayBuffer::new(config.buffer_size, layout.record_len(), per)?;
        Ok(Self {
            env_id: probe.spec().id.clone(),
            env_fn: Arc::clone(env_fn),
            seed,
            n_actions,
            layout,
            q,
            q_target,
            optimizer,
            replay,
            rng: seeds.rng("replay"),
            record: Vec::new(),
            acting_state: vec![0.0; config.hidden_dim],
            progress: Progress::default(),
            remote: None,
            config,
        })
    }

    /// Connects to `broker` as the run's learner and learns from actors that join there
    /// (`deeprl actor`) instead of in-process ones; `fresh`: a new run.
    pub fn connect_broker(
        mut self,
        broker: &BrokerSettings,
        fresh: bool,
        env_options: &[(String, String)],
    ) -> Result<Self> {
        self.remote = Some(connect_learner(broker, "r2d2", &self.env_id, &self.config, env_options, fresh)?);
        Ok(self)
    }

    /// The online network's parameters as a [`Params`] message of the current round.
    pub fn params_message(&self) -> Result<Vec<u8>> {
        let mut values = Vec::new();
        nn("reading the parameters", self.q.flat_params(&mut values))?;
        Ok(Params { version: self.progress.rounds, values }.encode())
    }

    /// Gradient steps so far.
    pub fn updates(&self) -> u64 {
        self.progress.updates
    }

    /// Sequences in the replay.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// One gradient step on a prioritized batch of sequences (see the module docs).
    fn gradient_step(&mut self) -> Result<StepStats> {
        let (c, ly, a) = (&self.config, self.layout, self.n_actions);
        let (b, l, d, hd, burn) = (c.batch_size, ly.length, ly.obs_dim, ly.hidden_dim, c.burn_in);
        let t_len = l - burn;
        let (mut indices, mut weights) = (Vec::with_capacity(b), Vec::with_capacity(b));
        self.replay.sample_into(b, &mut self.rng, &mut indices, &mut weights)?;
        // Time-major inputs: obs [L+1][B][d], starts [L+1][B] (1 after a step that ended an
        // episode: the GRU state restarts there), actions [T][B], stored states [B][H].
        let (mut obs, mut starts) = (vec![0.0f32; (l + 1) * b * d], vec![0.0f32; (l + 1) * b]);
        let (mut actions, mut h0) = (vec![0u32; t_len * b], vec![0.0f32; b * hd]);
        let records: Vec<&[f32]> = indices.iter().map(|&i| self.replay.record(i).unwrap_or(&[])).collect();
        for (i, r) in records.iter().enumerate() {
            let (o, f) = (&r[ly.obs()], |k: usize| &r[ly.field(k)]);
            for t in 0..=l {
                obs[(t * b + i) * d..(t * b + i + 1) * d].copy_from_slice(&o[t * d..(t + 1) * d]);
                if t > 0 && (f(2)[t - 1] > 0.5 || f(3)[t - 1] > 0.5) {
                    starts[t * b + i] = 1.0;
                }
            }
            for u in 0..t_len {
                actions[u * b + i] = f(0)[burn + u] as u32;
            }
            h0[i * hd..(i + 1) * hd].copy_from_slice(&r[ly.state()]);
        }
        let dev = Device::Cpu;
        let forward = || -> deeprl_nn::Result<(Tensor, Tensor)> {
            let obs = Tensor::from_slice(&obs, (l + 1, b, d), &dev)?;
            let starts = Tensor::from_slice(&starts, (l + 1, b), &dev)?;
            let h0 = Tensor::from_slice(&h0, (b, hd), &dev)?;
            // Burn-in: warm the online state up from the stored one, without a gradient.
            let h_burn = if burn > 0 {
                let s = self.q.states(&obs.narrow(0, 0, burn)?, &h0, &starts.narrow(0, 0, burn)?)?;
                s.get(burn - 1)?.detach()
            } else {
                h0.clone()
            };
            let rest = (obs.narrow(0, burn, t_len + 1)?, starts.narrow(0, burn, t_len + 1)?);
            let q_online = self.q.q_of_states(&self.q.states(&rest.0, &h_burn, &rest.1)?)?;
            let q_target = self.q_target.q_of_states(&self.q_target.states(&obs, &h0, &starts)?)?;
            Ok((q_online, q_target.narrow(0, burn, t_len + 1)?.detach()))
        };
        let (q_online, q_target) = nn("the R2D2 forward pass", forward())?;
        let qo = nn("reading Q", q_online.detach().flatten_all().and_then(|t| t.to_vec1::<f32>()))?;
        let qt = nn("reading target Q", q_target.flatten_all().and_then(|t| t.to_vec1::<f32>()))?;
        // Targets per sequence: the online network picks, the target evaluates (notes §7.3).
        let (mut targets, mut mask) = (vec![0.0f32; t_len * b], vec![0.0f32; t_len * b]);
        let (mut y, mut valid) = (vec![0.0f32; t_len], vec![false; t_len]);
        let settings = c.target_settings();
        let mut priorities = Vec::with_capacity(b);
        let mut q_sum = 0.0f64;
        for (i, r) in records.iter().enumerate() {
            let f = |k: usize| &r[ly.field(k)];
            let rewards = f(1);
            let (terminated, truncated): (Vec<bool>, Vec<bool>) =
                (f(2).iter().map(|&v| v > 0.5).collect(), f(3).iter().map(|&v| v > 0.5).collect());
            let bootstrap = |p: usize| {
                let row = ((p - burn) * b + i) * a;
                qt[row + argmax(&qo[row..row + a])]
            };
            sequence_targets(rewards, &terminated, &truncated, settings, bootstrap, &mut y, &mut valid);
            let mut errors = vec![0.0f32; t_len];
            for u in 0..t_len {
                let q_taken = qo[(u * b + i) * a + actions[u * b + i] as usize];
                q_sum += f64::from(q_taken);
                errors[u] = q_taken - y[u];
                targets[u * b + i] = y[u];
                mask[u * b + i] = if valid[u] { weights[i] / (b * t_len) as f32 } else { 0.0 };
            }
            priorities.push(sequence_priority(&errors, &valid, c.priority_eta as f32));
        }
        let loss_of = || -> deeprl_nn::Result<Tensor> {
            let idx = Tensor::from_slice(&actions, (t_len, b, 1), &dev)?;
            let q_taken = q_online.narrow(0, 0, t_len)?.gather(&idx, D::Minus1)?.squeeze(D::Minus1)?;
            let y = Tensor::from_slice(&targets, (t_len, b), &dev)?;
            let w = Tensor::from_slice(&mask, (t_len, b), &dev)?;
            Ok((((q_taken - y)?.sqr()? * w)?.sum_all()? * 0.5)?)
        };
        let loss = nn("the R2D2 loss", loss_of())?;
        let loss_value = f64::from(nn("reading the loss", loss.to_scalar::<f32>())?);
        check_finite(&format!("R2D2's TD loss (update {})", self.progress.updates), loss_value, self.progress.step)?;
        let mut grads = nn("backpropagating the R2D2 loss", loss.backward())?;
        let norm = if c.max_grad_norm > 0.0 {
            nn("clipping gradients", clip_grad_norm(&mut grads, self.q.store(), c.max_grad_norm))?
        } else {
            nn("the gradient norm", grad_norm(&grads, self.q.store()))?
        };
        nn("the Adam step", self.optimizer.step(&grads))?;
        self.replay.update_priorities(&indices, &priorities)?;
        self.progress.updates += 1;
        if self.progress.updates.is_multiple_of(c.target_update_interval) {
            nn("updating the target network", self.q_target.copy_from(&self.q))?;
        }
        Ok(StepStats { loss: loss_value, grad_norm: norm, q_taken: q_sum / (b * t_len) as f64 })
    }

    fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = self.q.tensors("q");
        out.extend(self.q_target.tensors("q_target"));
        out
    }

    /// Loads a learner saved by [`Agent::save`] (its replay starts empty again and Adam's
    /// moments restart).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let meta = read_meta(dir, "r2d2")?;
        let config: R2d2Config = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
        let extra: R2d2Extra = serde_json::from_value(meta.extra.clone())
            .map_err(|e| HarnessError::parse(dir, format!("R2D2 checkpoint state: {e}")))?;
        let mut agent = Self::from_factory(config, env_fn, extra.seed)?;
        if agent.env_id != meta.env_id {
            return Err(HarnessError::InvalidArgument(format!(
                "the checkpoint was trained on {}, not {}",
                meta.env_id, agent.env_id
            )));
        }
        let mut template = ParamStore::cpu();
        for (name, t) in agent.named_tensors() {
            template.insert(&name, &t).map_err(|e| HarnessError::algorithm("preparing the R2D2 template", e))?;
        }
        load_checkpoint(dir, &template).map_err(|e| HarnessError::algorithm("loading the R2D2 weights", e))?;
        let map: BTreeMap<String, Tensor> = template.tensors().into_iter().collect();
        nn("loading the online network", agent.q.load_tensors("q", &map))?;
        nn("loading the target network", agent.q_target.load_tensors("q_target", &map))?;
        agent.progress.step = meta.step;
        agent.progress.updates = extra.updates;
        agent.progress.rounds = extra.rounds;
        Ok(agent)
    }
}

impl Agent for R2d2 {
    fn algo_name(&self) -> &'static str {
        "r2d2"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        if obs.len() != self.layout.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "R2D2 act: observation of {} values, the Q-network takes {}",
                obs.len(),
                self.layout.obs_dim
            )));
        }
        // Greedy in Q, carrying the GRU state through the episode (reset by `start_episode`).
        let q = nn("the recurrent Q step", self.q.step(obs, 1, &mut self.acting_state))?;
        Ok(Action::Discrete(argmax(&q)))
    }

    fn start_episode(&mut self) {
        self.acting_state.fill(0.0);
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if let Some(mut transport) = self.remote.take() {
            let result = learn_from_replay(self, transport.as_mut(), total_steps, ctx);
            let closed = if result.is_ok() { transport.close() } else { Ok(()) };
            self.remote = Some(transport);
            return result.and(closed);
        }
        let c = self.config.clone();
        let rounds = self.progress.rounds;
        let (first, env_fn, seed) = (rounds, Arc::clone(&self.env_fn), mix64(self.seed ^ mix64(rounds)));
        with_in_process_actors(
            c.n_actors,
            c.policy_lag + 1,
            "R2D2 actor",
            |i, end| run_r2d2_actor(&c, &env_fn, i, seed, Some(first), end, None),
            |learner| learn_from_replay(self, learner, total_steps, ctx),
        )
    }

    fn save_resume_state(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(HarnessError::InvalidArgument(
            "R2D2's actors hold the environments and GRU states in their threads and its replay is refilled by \
             them; a resume restarts from the learner's networks and frame count"
                .into(),
        ))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut store = ParamStore::cpu();
        for (name, t) in self.named_tensors() {
            store.insert(&name, &t).map_err(|e| HarnessError::algorithm("collecting the R2D2 weights", e))?;
        }
        let p = self.progress;
        let mut meta = CheckpointMeta::new("r2d2", &self.env_id, p.step, &config_to_toml(&self.config)?);
        let extra = R2d2Extra { seed: self.seed, updates: p.updates, rounds: p.rounds };
        meta.extra = serde_json::to_value(extra)
            .map_err(|e| HarnessError::InvalidArgument(format!("serialising R2D2 state: {e}")))?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the R2D2 checkpoint", e))
    }
}

impl ReplayLearner for R2d2 {
    type Message = Sequences;

    fn name(&self) -> &'static str {
        "r2d2"
    }

    fn progress(&mut self) -> &mut Progress {
        &mut self.progress
    }

    fn loop_settings(&self) -> LoopSettings {
        let c = &self.config;
        LoopSettings { n_actors: c.n_actors, updates_per_message: c.updates_per_message, beta0: c.prioritized_beta0 }
    }

    fn decode(&self, bytes: &[u8]) -> Result<Sequences> {
        let ly = self.layout;
        Sequences::decode(bytes, ly.obs_dim, ly.hidden_dim, ly.length, self.n_actions)
    }

    /// Stores a message's sequences with the actor's priorities.
    fn store(&mut self, s: Sequences) -> Result<Stored> {
        let (ly, l) = (self.layout, self.layout.length);
        for k in 0..s.len() {
            self.record.clear();
            self.record.extend_from_slice(&s.obs[k * (l + 1) * ly.obs_dim..(k + 1) * (l + 1) * ly.obs_dim]);
            self.record.extend_from_slice(&s.states[k * ly.hidden_dim..(k + 1) * ly.hidden_dim]);
            self.record.extend(s.actions[k * l..(k + 1) * l].iter().map(|&a| a as f32));
            self.record.extend_from_slice(&s.rewards[k * l..(k + 1) * l]);
            for flags in [&s.terminated, &s.truncated] {
                self.record.extend(flags[k * l..(k + 1) * l].iter().map(|&f| f32::from(u8::from(f))));
            }
            self.replay.add(&self.record, s.priorities[k])?;
        }
        Ok(Stored { frames: s.frames, num_envs: s.num_envs, params_version: s.params_version, episodes: s.episodes })
    }

    fn ready(&self) -> bool {
        self.replay.len() >= self.config.learning_starts.max(1)
    }

    fn set_beta(&mut self, beta: f64) -> Result<()> {
        Ok(self.replay.set_beta(beta)?)
    }

    fn gradient_step(&mut self) -> Result<StepStats> {
        R2d2::gradient_step(self)
    }

    fn params_message(&self) -> Result<Vec<u8>> {
        R2d2::params_message(self)
    }

    fn replay_metric(&self) -> (&'static str, f64) {
        ("train/replay_sequences", self.replay.len() as f64)
    }
}
