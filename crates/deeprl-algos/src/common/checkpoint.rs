//! The checkpoint state every algorithm writes beside its weights, by one code path: generator
//! states ([`RngState`]), named weight and optimiser vectors ([`WeightSet`], and the Adam
//! moments), the metadata (config, normalisation statistics, algorithm state), and
//! the algorithm check on reading.

use std::path::Path;

use deeprl_core::seeding::DeepRng;
use deeprl_nn::fast::{self, Adam as FastAdam, FastMlp};
use deeprl_nn::{CheckpointMeta, ParamStore, save_checkpoint};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::common::rollout::{NormalizationState, RolloutCollector};
use crate::harness::{HarnessError, Result};

/// Adds `values` to `store` as the flat vector `name` (`label` names the algorithm in errors).
pub(crate) fn put_vector(store: &mut ParamStore, name: &str, values: &[f32], label: &str) -> Result<()> {
    store
        .insert_f64(name, &[values.len()], values.iter().map(|&x| f64::from(x)).collect())
        .map(|_| ())
        .map_err(|e| HarnessError::algorithm(format!("building the {label} checkpoint"), e))
}

/// The flat vector `name` of `store`, as [`put_vector`] wrote it (`label` names the algorithm in
/// errors).
pub(crate) fn read_vector(store: &ParamStore, name: &str, label: &str) -> Result<Vec<f32>> {
    store
        .require(name)
        .and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?))
        .map_err(|e| HarnessError::algorithm(format!("restoring the {label} optimiser"), e))
}

/// Adds the moments of each Adam of `slots` (one per parameter buffer) to `store` as
/// `adam.{k}.m` and `adam.{k}.v`.
pub(crate) fn put_adam_moments(store: &mut ParamStore, slots: &[FastAdam], label: &str) -> Result<()> {
    for (k, slot) in slots.iter().enumerate() {
        let (m, v) = slot.moments();
        put_vector(store, &format!("adam.{k}.m"), m, label)?;
        put_vector(store, &format!("adam.{k}.v"), v, label)?;
    }
    Ok(())
}

/// Restores the moments [`put_adam_moments`] wrote into each Adam of `slots`, with `steps`
/// steps taken.
pub(crate) fn restore_adam_moments(store: &ParamStore, slots: &mut [FastAdam], steps: u64, label: &str) -> Result<()> {
    for (k, slot) in slots.iter_mut().enumerate() {
        let (m, v) =
            (read_vector(store, &format!("adam.{k}.m"), label)?, read_vector(store, &format!("adam.{k}.v"), label)?);
        slot.restore(&m, &v, steps)
            .map_err(|e| HarnessError::algorithm(format!("restoring the {label} optimiser"), e))?;
    }
    Ok(())
}

/// The steps taken by the Adams of `slots` (they step together), 0 without any.
pub(crate) fn adam_steps(slots: &[FastAdam]) -> u64 {
    slots.first().map(FastAdam::steps).unwrap_or(0)
}

/// Saves `store` into checkpoint folder `dir` with `meta`, completed by the collector's
/// normalisation statistics and the algorithm's state `extra` (`label` names the algorithm in
/// errors).
pub(crate) fn save_actor_critic_checkpoint<E: Serialize>(
    dir: &Path,
    store: &ParamStore,
    mut meta: CheckpointMeta,
    label: &str,
    collector: &RolloutCollector,
    extra: &E,
) -> Result<()> {
    let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising {label} state: {e}"));
    meta.normalization = serde_json::to_value(NormalizationState::capture(collector)).map_err(json)?;
    meta.extra = serde_json::to_value(extra).map_err(json)?;
    save_checkpoint(dir, store, &meta).map_err(|e| HarnessError::algorithm(format!("saving the {label} checkpoint"), e))
}

/// A generator's full state (seed, stream, position), for resuming bit for bit.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte key, hex (checkpoints of the on-policy learners before 0.2 wrote a list of
    /// bytes; both read).
    #[serde(deserialize_with = "hex_or_bytes")]
    pub seed: String,
    /// The stream id (behaviour-cloning checkpoints before 0.2 wrote none: stream 0).
    #[serde(default)]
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

    /// A set over the tensors of `store` (a loaded checkpoint), to read networks from.
    pub fn from_store(store: ParamStore) -> Self {
        Self { store }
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

/// [`read_meta`] for an agent about to be rebuilt on `env`: also refuses a checkpoint of
/// another environment, and returns the saved config parsed (unknown keys refused).
pub fn read_meta_and_config<
    C: crate::harness::config::AlgoConfig + serde::de::DeserializeOwned + serde::Serialize + Default,
>(
    dir: &std::path::Path,
    algo: &str,
    env: &dyn deeprl_core::Env,
) -> Result<(deeprl_nn::CheckpointMeta, C)> {
    let meta = read_meta(dir, algo)?;
    if meta.env_id != env.spec().id {
        return Err(HarnessError::InvalidArgument(format!(
            "{} holds a {algo} agent for {}, not {}",
            dir.display(),
            meta.env_id,
            env.spec().id
        )));
    }
    let config = crate::harness::config::ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
    Ok((meta, config))
}

/// A field of a checkpoint's `extra` JSON, deserialised, or an error naming it.
pub fn extra_field<T: serde::de::DeserializeOwned>(extra: &serde_json::Value, key: &str) -> Result<T> {
    let value =
        extra.get(key).ok_or_else(|| HarnessError::InvalidArgument(format!("checkpoint metadata lacks `{key}`")))?;
    serde_json::from_value(value.clone())
        .map_err(|e| HarnessError::InvalidArgument(format!("checkpoint metadata `{key}`: {e}")))
}

/// A generator key written as a hex string, or as a list of bytes (the older on-policy form).
fn hex_or_bytes<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<String, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Key {
        Hex(String),
        Bytes(Vec<u8>),
    }
    Ok(match Key::deserialize(d)? {
        Key::Hex(hex) => hex,
        Key::Bytes(bytes) => bytes.iter().map(|b| format!("{b:02x}")).collect(),
    })
}

/// Reads a minibatch permutation saved with `out.usizes(&indices)`: epochs shuffle the previous
/// permutation in place, so it is part of the run's state. Errors unless it permutes `0..len`
/// (`len` 0 accepts any length: a permutation sized on first use).
pub fn load_permutation(
    input: &mut deeprl_core::snapshot::SnapshotReader<'_>,
    len: usize,
    what: &str,
) -> Result<Vec<usize>> {
    let indices = input.usizes()?;
    let n = if len == 0 { indices.len() } else { len };
    input.check_len(indices.len(), n, what)?;
    let mut seen = vec![false; n];
    for &i in &indices {
        if i >= n || std::mem::replace(&mut seen[i], true) {
            return Err(HarnessError::InvalidArgument(format!("{what}: not a permutation of 0..{n}")));
        }
    }
    Ok(indices)
}

/// Writes a single-environment learner's episode in progress (the off-policy collector, soft
/// Q-learning, PETS): the environment, the observation it holds, the return and length so far,
/// and whether (and with which seed) the next step resets first.
pub fn save_single_env(
    out: &mut deeprl_core::snapshot::SnapshotWriter,
    env: &dyn deeprl_core::Env,
    obs: &[f32],
    episode: (f64, usize),
    needs_reset: bool,
    next_reset_seed: Option<u64>,
) -> Result<()> {
    out.section("SingleEnv");
    env.save_snapshot(out)?;
    out.f32s(obs);
    out.f64(episode.0);
    out.usize(episode.1);
    out.bool(needs_reset);
    out.opt_u64(next_reset_seed);
    Ok(())
}

/// Reads what [`save_single_env`] wrote into the same fields.
pub fn load_single_env(
    input: &mut deeprl_core::snapshot::SnapshotReader<'_>,
    env: &mut dyn deeprl_core::Env,
    obs: &mut [f32],
    episode: (&mut f64, &mut usize),
    needs_reset: &mut bool,
    next_reset_seed: &mut Option<u64>,
) -> Result<()> {
    input.section("SingleEnv")?;
    env.load_snapshot(input)?;
    input.f32s_into(obs, "the current observation")?;
    *episode.0 = input.f64()?;
    *episode.1 = input.usize()?;
    *needs_reset = input.bool()?;
    *next_reset_seed = input.opt_u64()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;
    use rand::RngExt;

    #[test]
    fn generator_states_round_trip_in_both_key_forms() {
        let mut rng = rng_from_seed(3);
        let _: u64 = rng.random();
        let state = RngState::capture(&rng);
        let json = serde_json::to_value(&state).unwrap();
        let back: RngState = serde_json::from_value(json.clone()).unwrap();
        let (mut a, mut b) = (rng.clone(), back.restore().unwrap());
        assert_eq!(a.random::<u64>(), b.random::<u64>());
        // The older form: the key as a list of bytes.
        let bytes: Vec<u8> = rng.get_seed().to_vec();
        let old = serde_json::json!({"seed": bytes, "stream": json["stream"], "word_pos": json["word_pos"]});
        let old: RngState = serde_json::from_value(old).unwrap();
        assert_eq!(old, state);
        // A torn key is an error, not a panic.
        let bad = RngState { seed: "abc".into(), ..state };
        assert!(bad.restore().is_err());
    }
}
