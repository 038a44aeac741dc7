//! Demonstration datasets: observations, actions, rewards and episode boundaries of expert
//! episodes (the 𝒟 = {o₁, a₁, …, o_N, a_N} of notes §2.2).
//!
//! # File format
//!
//! One safetensors file, written atomically (temporary file, fsync, rename). `N` is the number
//! of steps, `D` the flat observation width, `A` the flat action width
//! ([`Space::flat_dim`]: 1 for a discrete action, its index as a float):
//!
//! | tensor           | dtype | shape    | meaning                                           |
//! |------------------|-------|----------|---------------------------------------------------|
//! | `obs`            | F32   | `[N, D]` | observation the action was taken in               |
//! | `actions`        | F32   | `[N, A]` | flat action ([`Action::write_flat`])              |
//! | `rewards`        | F32   | `[N]`    | reward of the step                                |
//! | `episode_starts` | U8    | `[N]`    | 1 on the first step of an episode                 |
//! | `terminated`     | U8    | `[N]`    | 1 if the step reached a terminal state            |
//! | `truncated`      | U8    | `[N]`    | 1 if the episode was cut after the step (time limit) |
//!
//! The header metadata (string → string) holds `format` (`deeprl-demonstrations`), `version`
//! (`1`), `env_id`, `observation_space` and `action_space` (JSON, see [`space_to_json`]),
//! `num_episodes` and `source` (what produced the data, e.g. `expert:CartPoleExpert`).
//!
//! [`Demonstrations::load`] checks every field (presence, dtype, shape, 0/1 flags, actions in
//! the action space, the episode count) and [`Demonstrations::check_env`] the spaces against an
//! environment; errors name the file, the field, what was expected and what was found.

use std::collections::HashMap;
use std::path::Path;

use deeprl_core::{Action, Env, Space};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde_json::{Value, json};

use crate::common::expert::ExpertPolicy;
use crate::harness::evaluate::DEFAULT_MAX_EPISODE_STEPS;
use crate::harness::run_dir::write_atomic;
use crate::harness::{Agent, HarnessError, Result};

/// The `format` value in the header metadata.
pub const FORMAT: &str = "deeprl-demonstrations";
/// The `version` value in the header metadata.
pub const VERSION: &str = "1";

/// A demonstration dataset (see the module docs for the file format).
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstrations {
    env_id: String,
    observation_space: Space,
    action_space: Space,
    source: String,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    episode_starts: Vec<u8>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
}

/// One step to append to a [`Demonstrations`].
#[derive(Clone, Copy, Debug)]
pub struct DemoStep<'a> {
    /// The observation the action was taken in (`D` values).
    pub obs: &'a [f32],
    /// The action.
    pub action: &'a Action,
    /// The reward received.
    pub reward: f64,
    /// Whether this is the first step of an episode.
    pub episode_start: bool,
    /// Whether the step reached a terminal state.
    pub terminated: bool,
    /// Whether the episode was cut after this step.
    pub truncated: bool,
}

impl Demonstrations {
    /// An empty dataset for `env_id` with the given spaces; `source` says what produced it.
    pub fn new(env_id: &str, observation_space: &Space, action_space: &Space, source: &str) -> Self {
        Self {
            env_id: env_id.to_string(),
            observation_space: observation_space.clone(),
            action_space: action_space.clone(),
            source: source.to_string(),
            obs_dim: observation_space.flat_dim(),
            act_dim: action_space.flat_dim(),
            obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            episode_starts: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
        }
    }

    /// An empty dataset with `env`'s id and spaces.
    pub fn for_env(env: &dyn Env, source: &str) -> Self {
        Self::new(&env.spec().id, env.observation_space(), env.action_space(), source)
    }

    /// Appends one step; errors if the observation or action does not fit the spaces.
    pub fn push(&mut self, step: DemoStep<'_>) -> Result<()> {
        if step.obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "demonstrations for {}: observation of {} values, the observation space {} has {}",
                self.env_id,
                step.obs.len(),
                self.observation_space,
                self.obs_dim
            )));
        }
        self.action_space.check(step.action).map_err(|reason| {
            HarnessError::InvalidArgument(format!(
                "demonstrations for {}: action {} does not fit the action space {}: {reason}",
                self.env_id, step.action, self.action_space
            ))
        })?;
        if self.is_empty() && !step.episode_start {
            return Err(HarnessError::InvalidArgument(format!(
                "demonstrations for {}: the first step must start an episode",
                self.env_id
            )));
        }
        self.obs.extend_from_slice(step.obs);
        let start = self.actions.len();
        self.actions.resize(start + self.act_dim, 0.0);
        step.action.write_flat(&mut self.actions[start..]);
        self.rewards.push(step.reward as f32);
        self.episode_starts.push(u8::from(step.episode_start));
        self.terminated.push(u8::from(step.terminated));
        self.truncated.push(u8::from(step.truncated));
        Ok(())
    }

    /// Appends every step of `other` (dataset aggregation 𝒟 ← 𝒟 ∪ 𝒟_π, notes §2.2 step 4).
    /// Errors if the spaces differ.
    pub fn extend(&mut self, other: &Demonstrations) -> Result<()> {
        if other.observation_space != self.observation_space || other.action_space != self.action_space {
            return Err(HarnessError::InvalidArgument(format!(
                "cannot aggregate demonstrations with spaces {} / {} into a dataset with {} / {}",
                other.observation_space, other.action_space, self.observation_space, self.action_space
            )));
        }
        self.obs.extend_from_slice(&other.obs);
        self.actions.extend_from_slice(&other.actions);
        self.rewards.extend_from_slice(&other.rewards);
        self.episode_starts.extend_from_slice(&other.episode_starts);
        self.terminated.extend_from_slice(&other.terminated);
        self.truncated.extend_from_slice(&other.truncated);
        Ok(())
    }

    /// Number of steps `N`.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the dataset has no steps.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Number of episodes (steps flagged as episode starts).
    pub fn num_episodes(&self) -> usize {
        self.episode_starts.iter().filter(|s| **s == 1).count()
    }

    /// The environment id.
    pub fn env_id(&self) -> &str {
        &self.env_id
    }

    /// What produced the data.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The observation space.
    pub fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    /// The action space.
    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    /// Flat observation width `D`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Flat action width `A`.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Observations `[N × D]`, row-major.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Flat actions `[N × A]`, row-major.
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }

    /// Rewards `[N]`.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// Episode-start flags `[N]` (0 or 1).
    pub fn episode_starts(&self) -> &[u8] {
        &self.episode_starts
    }

    /// Terminated flags `[N]` (0 or 1).
    pub fn terminated(&self) -> &[u8] {
        &self.terminated
    }

    /// Truncated flags `[N]` (0 or 1).
    pub fn truncated(&self) -> &[u8] {
        &self.truncated
    }

    /// The returns of the episodes, in order (an episode runs from one start to the next).
    pub fn episode_returns(&self) -> Vec<f64> {
        let mut returns = Vec::new();
        for (r, start) in self.rewards.iter().zip(&self.episode_starts) {
            if *start == 1 {
                returns.push(0.0);
            }
            if let Some(last) = returns.last_mut() {
                *last += f64::from(*r);
            }
        }
        returns
    }

    /// The same episodes with each observation replaced by the last `k` observations of its
    /// episode, oldest first, padded at the start with the episode's first observation: exactly
    /// what [`FrameStack::new(env, k)`](deeprl_core::wrappers::FrameStack) shows a policy, so a
    /// policy cloned from the result acts on the wrapped env (history for non-Markovian experts,
    /// notes §2.3.1). The observation space becomes the stacked Box.
    pub fn stack_frames(&self, k: usize) -> Result<Demonstrations> {
        let inner = self.observation_space.as_box().ok_or_else(|| {
            HarnessError::InvalidArgument(format!(
                "stack_frames needs a Box observation space, the dataset has {}",
                self.observation_space
            ))
        })?;
        if k == 0 {
            return Err(HarnessError::InvalidArgument("stack_frames needs at least one frame".into()));
        }
        let mut shape = vec![k];
        shape.extend_from_slice(&inner.shape);
        let space = Space::Box(deeprl_core::BoxSpace { low: inner.low.repeat(k), high: inner.high.repeat(k), shape });
        let d = self.obs_dim;
        let mut obs = Vec::with_capacity(self.obs.len() * k);
        let mut episode_first = 0;
        for t in 0..self.len() {
            if self.episode_starts[t] == 1 {
                episode_first = t;
            }
            for lag in (0..k).rev() {
                // Frames before the episode's first step repeat the first one (reset padding).
                let src = t.saturating_sub(lag).max(episode_first);
                obs.extend_from_slice(&self.obs[src * d..(src + 1) * d]);
            }
        }
        Ok(Demonstrations { observation_space: space, obs_dim: d * k, obs, ..self.clone() })
    }

    /// Checks that the dataset fits `env`: same id, observation space and action space.
    pub fn check_env(&self, env: &dyn Env) -> std::result::Result<(), String> {
        self.check_spaces(&env.spec().id, env.observation_space(), env.action_space())
    }

    /// Checks that the dataset fits an environment `env_id` with these spaces (for callers that
    /// hold a vector env rather than an [`Env`]); the error lists every mismatch.
    pub fn check_spaces(
        &self,
        env_id: &str,
        observation_space: &Space,
        action_space: &Space,
    ) -> std::result::Result<(), String> {
        let mut problems = Vec::new();
        if env_id != self.env_id {
            problems.push(format!("env_id: expected {env_id:?} (the environment), found {:?}", self.env_id));
        }
        if observation_space != &self.observation_space {
            problems.push(format!(
                "observation_space: expected {observation_space} (the environment), found {}",
                self.observation_space
            ));
        }
        if action_space != &self.action_space {
            problems
                .push(format!("action_space: expected {action_space} (the environment), found {}", self.action_space));
        }
        if problems.is_empty() { Ok(()) } else { Err(problems.join("; ")) }
    }

    /// The safetensors bytes of the dataset (see the module docs).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let n = self.len();
        let f32_bytes = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let obs = f32_bytes(&self.obs);
        let actions = f32_bytes(&self.actions);
        let rewards = f32_bytes(&self.rewards);
        let tensors = vec![
            ("obs", view(Dtype::F32, vec![n, self.obs_dim], &obs)?),
            ("actions", view(Dtype::F32, vec![n, self.act_dim], &actions)?),
            ("rewards", view(Dtype::F32, vec![n], &rewards)?),
            ("episode_starts", view(Dtype::U8, vec![n], &self.episode_starts)?),
            ("terminated", view(Dtype::U8, vec![n], &self.terminated)?),
            ("truncated", view(Dtype::U8, vec![n], &self.truncated)?),
        ];
        let metadata: HashMap<String, String> = [
            ("format", FORMAT.to_string()),
            ("version", VERSION.to_string()),
            ("env_id", self.env_id.clone()),
            ("observation_space", space_to_json(&self.observation_space).to_string()),
            ("action_space", space_to_json(&self.action_space).to_string()),
            ("num_episodes", self.num_episodes().to_string()),
            ("source", self.source.clone()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        safetensors::tensor::serialize(tensors, Some(metadata))
            .map_err(|e| HarnessError::InvalidArgument(format!("demonstrations: safetensors serialisation: {e}")))
    }

    /// Writes the dataset to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes()?)
    }

    /// Reads and validates a dataset written by [`save`](Self::save).
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| HarnessError::io(path, e))?;
        Self::from_bytes(&bytes).map_err(|reason| HarnessError::parse(path, reason))
    }

    /// [`load`](Self::load), then [`check_env`](Self::check_env) against `env`.
    pub fn load_for_env(path: &Path, env: &dyn Env) -> Result<Self> {
        let data = Self::load(path)?;
        data.check_env(env)
            .map_err(|reason| HarnessError::parse(path, format!("does not fit the environment: {reason}")))?;
        Ok(data)
    }

    /// Every file of a comma-separated list, each checked as [`load_for_spaces`](Self::load_for_spaces)
    /// does, pooled in order into one dataset: several experts' demonstrations distilled into one
    /// student (notes §15.2, policy distillation).
    pub fn load_list_for_spaces(
        paths: &str,
        env_id: &str,
        observation_space: &Space,
        action_space: &Space,
    ) -> Result<Self> {
        let mut files = paths.split(',').map(str::trim).filter(|p| !p.is_empty());
        let first = files.next().ok_or_else(|| HarnessError::InvalidArgument("no demonstrations file named".into()))?;
        let mut data = Self::load_for_spaces(Path::new(first), env_id, observation_space, action_space)?;
        for path in files {
            data.extend(&Self::load_for_spaces(Path::new(path), env_id, observation_space, action_space)?)?;
        }
        Ok(data)
    }

    /// [`load`](Self::load), then [`check_spaces`](Self::check_spaces); also rejects an empty
    /// dataset. The error names the file and each mismatch.
    pub fn load_for_spaces(path: &Path, env_id: &str, observation_space: &Space, action_space: &Space) -> Result<Self> {
        let data = Self::load(path)?;
        data.check_spaces(env_id, observation_space, action_space)
            .map_err(|reason| HarnessError::parse(path, format!("does not fit the environment: {reason}")))?;
        if data.is_empty() {
            return Err(HarnessError::parse(path, "the demonstrations hold no steps"));
        }
        Ok(data)
    }

    /// Parses and validates safetensors bytes; the error says which field is wrong and how.
    pub fn from_bytes(bytes: &[u8]) -> std::result::Result<Self, String> {
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| format!("not a valid safetensors file (corrupt or truncated): {e}"))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let field = |key: &str| -> std::result::Result<&String, String> {
            meta.get(key).ok_or_else(|| format!("metadata field `{key}` is missing"))
        };
        let format = field("format")?;
        if format != FORMAT {
            return Err(format!("metadata field `format`: expected {FORMAT:?}, found {format:?}"));
        }
        let version = field("version")?;
        if version != VERSION {
            return Err(format!("metadata field `version`: expected {VERSION:?}, found {version:?}"));
        }
        let space_field = |key: &str| -> std::result::Result<Space, String> {
            let text = field(key)?;
            let value: Value =
                serde_json::from_str(text).map_err(|e| format!("metadata field `{key}`: not JSON ({e}): {text}"))?;
            space_from_json(&value).map_err(|e| format!("metadata field `{key}`: {e}"))
        };
        let observation_space = space_field("observation_space")?;
        let action_space = space_field("action_space")?;
        let declared_episodes: usize =
            field("num_episodes")?.parse().map_err(|e| format!("metadata field `num_episodes`: not a count ({e})"))?;
        let mut data = Self::new(field("env_id")?, &observation_space, &action_space, field("source")?);

        let st = SafeTensors::deserialize(bytes).map_err(|e| format!("not a valid safetensors file: {e}"))?;
        let n = st.tensor("rewards").map(|v| v.shape().first().copied().unwrap_or(0)).unwrap_or(0);
        let (d, a) = (data.obs_dim, data.act_dim);
        let get = |name: &str, dtype: Dtype, shape: &[usize]| -> std::result::Result<&[u8], String> {
            let view = st.tensor(name).map_err(|_| format!("tensor `{name}` is missing"))?;
            if view.dtype() != dtype {
                return Err(format!("tensor `{name}`: expected dtype {dtype:?}, found {:?}", view.dtype()));
            }
            if view.shape() != shape {
                return Err(format!("tensor `{name}`: expected shape {shape:?}, found {:?}", view.shape()));
            }
            Ok(view.data())
        };
        let f32s = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        };
        data.obs = f32s(get("obs", Dtype::F32, &[n, d])?);
        data.actions = f32s(get("actions", Dtype::F32, &[n, a])?);
        data.rewards = f32s(get("rewards", Dtype::F32, &[n])?);
        let flags = |name: &str| -> std::result::Result<Vec<u8>, String> {
            let v = get(name, Dtype::U8, &[n])?.to_vec();
            match v.iter().position(|x| *x > 1) {
                Some(i) => Err(format!("tensor `{name}`: expected 0 or 1, found {} at row {i}", v[i])),
                None => Ok(v),
            }
        };
        data.episode_starts = flags("episode_starts")?;
        data.terminated = flags("terminated")?;
        data.truncated = flags("truncated")?;
        if n > 0 && data.episode_starts[0] != 1 {
            return Err(
                "tensor `episode_starts`: expected 1 at row 0 (the first step starts an episode), found 0".into()
            );
        }
        if data.num_episodes() != declared_episodes {
            return Err(format!(
                "metadata field `num_episodes`: {declared_episodes}, but `episode_starts` marks {} episodes",
                data.num_episodes()
            ));
        }
        if let Some(i) = data.obs.iter().position(|x| !x.is_finite()) {
            return Err(format!("tensor `obs`: value {} at row {} is not finite", data.obs[i], i / d.max(1)));
        }
        for (row, flat) in data.actions.chunks_exact(a.max(1)).enumerate() {
            let action = action_space.action_from_flat(flat).map_err(|e| format!("tensor `actions` row {row}: {e}"))?;
            action_space
                .check(&action)
                .map_err(|e| format!("tensor `actions` row {row}: {e} (action space {action_space})"))?;
        }
        Ok(data)
    }
}

/// Records `episodes` episodes of `policy` on `env`. Episode `i` starts with
/// `reset(Some(seed + i))` (as [`evaluate`](crate::harness::evaluate())); an episode ends when
/// the env terminates or truncates it, or after `max_episode_steps` (else
/// [`DEFAULT_MAX_EPISODE_STEPS`]) steps, which is then flagged as truncated.
pub fn record_episodes(
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
    source: &str,
    policy: &mut dyn FnMut(&[f32]) -> Result<Action>,
) -> Result<Demonstrations> {
    record_episodes_with_start(env, episodes, seed, source, &mut || {}, policy)
}

/// As [`record_episodes`], calling `start_episode` before each episode's first action (for
/// policies with memory).
pub fn record_episodes_with_start(
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
    source: &str,
    start_episode: &mut dyn FnMut(),
    policy: &mut dyn FnMut(&[f32]) -> Result<Action>,
) -> Result<Demonstrations> {
    if episodes == 0 {
        return Err(HarnessError::InvalidArgument("recording needs at least one episode".into()));
    }
    let limit = env.spec().max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS);
    let mut data = Demonstrations::for_env(env, source);
    let mut obs = vec![0.0f32; data.obs_dim];
    let mut next = vec![0.0f32; data.obs_dim];
    for i in 0..episodes {
        env.reset_into(Some(seed.wrapping_add(i as u64)), &mut obs)?;
        start_episode();
        for t in 0..limit {
            let action = policy(&obs)?;
            let outcome = env.step_into(&action, &mut next)?;
            let cut = !outcome.terminated && (outcome.truncated || t + 1 == limit);
            data.push(DemoStep {
                obs: &obs,
                action: &action,
                reward: outcome.reward,
                episode_start: t == 0,
                terminated: outcome.terminated,
                truncated: cut,
            })?;
            if outcome.terminated || cut {
                break;
            }
            std::mem::swap(&mut obs, &mut next);
        }
    }
    Ok(data)
}

/// Records `episodes` episodes of an expert oracle (source `expert:NAME`).
pub fn record_from_expert(
    expert: &mut dyn ExpertPolicy,
    name: &str,
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
) -> Result<Demonstrations> {
    record_episodes(env, episodes, seed, &format!("expert:{name}"), &mut |obs| expert.label(obs))
}

/// Records `episodes` episodes of `agent`'s deterministic policy on `env` (source
/// `agent:ALGO`) and writes them to `out` atomically (the `deeprl record` command).
pub fn record_from_agent(
    agent: &mut dyn Agent,
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
    out: &Path,
) -> Result<Demonstrations> {
    let source = format!("agent:{}", agent.algo_name());
    let agent = std::cell::RefCell::new(agent);
    let data = record_episodes_with_start(
        env,
        episodes,
        seed,
        &source,
        &mut || agent.borrow_mut().start_episode(),
        &mut |obs| agent.borrow_mut().act(obs, true),
    )?;
    data.save(out)?;
    Ok(data)
}

fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>> {
    TensorView::new(dtype, shape, data)
        .map_err(|e| HarnessError::InvalidArgument(format!("demonstrations: building a tensor: {e}")))
}

/// A JSON form of a space that keeps infinite bounds (`"inf"`, `"-inf"`), which plain JSON
/// numbers cannot: `{"Discrete": n}`, `{"Box": {"low": [...], "high": [...], "shape": [...]}}`,
/// `{"MultiDiscrete": [...]}`, `{"MultiBinary": n}`.
pub fn space_to_json(space: &Space) -> Value {
    let bound = |v: &[f32]| -> Value {
        Value::Array(
            v.iter()
                .map(|x| {
                    if x.is_finite() {
                        json!(x)
                    } else if *x > 0.0 {
                        json!("inf")
                    } else if *x < 0.0 {
                        json!("-inf")
                    } else {
                        json!("nan")
                    }
                })
                .collect(),
        )
    };
    match space {
        Space::Discrete(n) => json!({ "Discrete": n }),
        Space::Box(b) => json!({ "Box": { "low": bound(&b.low), "high": bound(&b.high), "shape": b.shape } }),
        Space::MultiDiscrete(nvec) => json!({ "MultiDiscrete": nvec }),
        Space::MultiBinary(n) => json!({ "MultiBinary": n }),
    }
}

/// Parses the JSON form written by [`space_to_json`].
pub fn space_from_json(value: &Value) -> std::result::Result<Space, String> {
    let count = |v: &Value, what: &str| -> std::result::Result<usize, String> {
        v.as_u64().map(|n| n as usize).ok_or_else(|| format!("{what}: expected a count, found {v}"))
    };
    let counts = |v: &Value, what: &str| -> std::result::Result<Vec<usize>, String> {
        v.as_array()
            .ok_or_else(|| format!("{what}: expected an array of counts, found {v}"))?
            .iter()
            .map(|x| count(x, what))
            .collect()
    };
    let bounds = |v: &Value, what: &str| -> std::result::Result<Vec<f32>, String> {
        v.as_array()
            .ok_or_else(|| format!("Box {what}: expected an array, found {v}"))?
            .iter()
            .map(|x| match (x.as_f64(), x.as_str()) {
                (Some(f), _) => Ok(f as f32),
                (None, Some("inf")) => Ok(f32::INFINITY),
                (None, Some("-inf")) => Ok(f32::NEG_INFINITY),
                (None, Some("nan")) => Ok(f32::NAN),
                _ => Err(format!("Box {what}: expected a number, \"inf\" or \"-inf\", found {x}")),
            })
            .collect()
    };
    let obj = value.as_object().filter(|o| o.len() == 1).ok_or_else(|| format!("expected a space, found {value}"))?;
    let (kind, body) = obj.iter().next().ok_or_else(|| format!("expected a space, found {value}"))?;
    match kind.as_str() {
        "Discrete" => Ok(Space::Discrete(count(body, "Discrete")?)),
        "MultiDiscrete" => Ok(Space::MultiDiscrete(counts(body, "MultiDiscrete")?)),
        "MultiBinary" => Ok(Space::MultiBinary(count(body, "MultiBinary")?)),
        "Box" => {
            let low = bounds(&body["low"], "low")?;
            let high = bounds(&body["high"], "high")?;
            let shape = counts(&body["shape"], "Box shape")?;
            if low.len() != high.len() || shape.iter().product::<usize>() != low.len() {
                return Err(format!(
                    "Box: {} low and {} high bounds do not fit shape {shape:?}",
                    low.len(),
                    high.len()
                ));
            }
            Ok(Space::Box(deeprl_core::BoxSpace { low, high, shape }))
        }
        other => Err(format!("unknown space kind {other:?} (expected Discrete, Box, MultiDiscrete or MultiBinary)")),
    }
}
