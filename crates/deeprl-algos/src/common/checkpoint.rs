//! Checkpoint plumbing of the on-policy agents built on PPO's
//! [`ActorCritic`](crate::pg::ppo::ActorCritic) (A2C and the online actor-critic; they read
//! their checkpoints back with PPO's and TRPO's `read_actor_critic_checkpoint`): optimiser state
//! as flat vectors beside the weights, and the metadata (config, normalisation statistics,
//! algorithm state) written around them.

use std::path::Path;

use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{CheckpointMeta, ParamStore, save_checkpoint};
use serde::Serialize;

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
