//! What GAIL and guided cost learning share (notes §14.6–14.7): the encoding of `(s, a)` pairs
//! as discriminator/reward inputs, and [`PolicyLearner`], the actor-critic with its PPO update
//! (notes §8.6: GAE eq. 51–52, clipped surrogate eq. 58, value loss eq. 59) on any
//! [`RolloutBuffer`] whose rewards the caller has replaced with learned ones.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};

use deeprl_core::Action;
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::space::Space;
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{AdamConfig, ParamStore};

use crate::common::rollout::RolloutBuffer;
use crate::harness::{HarnessError, Result};
use crate::nets::actor_critic::{ActorCritic, NetSpec, PolicyHead};
use crate::nets::ppo_update::PpoUpdater;
pub use crate::nets::ppo_update::{PolicyUpdateStats, PpoSettings};

/// Width of the action part of a discriminator/reward input for `space`: `n` for `Discrete(n)`
/// (one-hot), the dimension for a `Box`.
pub fn action_encoding_dim(space: &Space) -> Result<usize> {
    match space {
        Space::Discrete(n) if *n > 0 => Ok(*n),
        Space::Box(b) if b.dim() > 0 => Ok(b.dim()),
        other => Err(HarnessError::InvalidArgument(format!(
            "adversarial imitation supports Discrete and Box action spaces, not {other}"
        ))),
    }
}

/// Writes the encoding of the flat action `flat` of `space` into `out`
/// ([`action_encoding_dim`] values): a one-hot row for a discrete index, the action clipped to
/// the bounds for a `Box` (the policy's raw Gaussian sample may lie outside; the expert's cannot).
pub fn encode_action(space: &Space, flat: &[f32], out: &mut [f32]) -> Result<()> {
    match space {
        Space::Discrete(n) => {
            let index = flat.first().copied().unwrap_or(f32::NAN);
            if out.len() != *n || !(index >= 0.0 && (index as usize) < *n && index.fract() == 0.0) {
                return Err(HarnessError::InvalidArgument(format!(
                    "encoding action {index} of {space} into {} values",
                    out.len()
                )));
            }
            out.fill(0.0);
            out[index as usize] = 1.0;
        }
        Space::Box(b) => {
            if flat.len() != b.dim() || out.len() != b.dim() {
                return Err(HarnessError::InvalidArgument(format!(
                    "encoding a {}-value action of {space} into {} values",
                    flat.len(),
                    out.len()
                )));
            }
            out.copy_from_slice(flat);
            b.clip(out);
        }
        other => return Err(HarnessError::InvalidArgument(format!("cannot encode actions of {other}"))),
    }
    Ok(())
}

/// Rows `[obs, encode_action(action)]` for `n` observations `[n × obs_dim]` and flat actions
/// `[n × act_dim]`, written into `out [n × (obs_dim + action_encoding_dim)]`.
pub fn encode_pairs(space: &Space, obs: &[f32], actions: &[f32], obs_dim: usize, out: &mut [f32]) -> Result<()> {
    let enc = action_encoding_dim(space)?;
    let act_dim = space.flat_dim();
    let width = obs_dim + enc;
    let n = out.len().checked_div(width).unwrap_or(0);
    if obs.len() != n * obs_dim || actions.len() != n * act_dim || out.len() != n * width {
        return Err(HarnessError::InvalidArgument(format!(
            "encoding pairs: {} observation values, {} action values and {} output values do not make rows of \
             {obs_dim} + {act_dim} → {width}",
            obs.len(),
            actions.len(),
            out.len()
        )));
    }
    for i in 0..n {
        let row = &mut out[i * width..(i + 1) * width];
        row[..obs_dim].copy_from_slice(&obs[i * obs_dim..(i + 1) * obs_dim]);
        encode_action(space, &actions[i * act_dim..(i + 1) * act_dim], &mut row[obs_dim..])?;
    }
    Ok(())
}

/// Writes Adam's moments into `store` as `{prefix}.m` / `{prefix}.v`.
pub(crate) fn store_adam(store: &mut ParamStore, prefix: &str, opt: &FastAdam) -> Result<()> {
    let nn = |e| HarnessError::algorithm("saving optimiser moments", e);
    let (m, v) = opt.moments();
    store.insert_f64(&format!("{prefix}.m"), &[m.len()], m.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
    store.insert_f64(&format!("{prefix}.v"), &[v.len()], v.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
    Ok(())
}

/// Restores Adam's moments written by [`store_adam`].
pub(crate) fn restore_adam(store: &ParamStore, prefix: &str, opt: &mut FastAdam, steps: u64) -> Result<()> {
    let nn = |e| HarnessError::algorithm("restoring optimiser moments", e);
    let read = |name: String| -> Result<Vec<f32>> {
        store.require(&name).and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)
    };
    let (m, v) = (read(format!("{prefix}.m"))?, read(format!("{prefix}.v"))?);
    opt.restore(&m, &v, steps).map_err(nn)
}

/// An actor-critic ([`ActorCritic`], fused MLPs) with the shared PPO update ([`PpoUpdater`],
/// notes §8.6) on a filled [`RolloutBuffer`] whose advantages and returns are computed.
pub struct PolicyLearner {
    net: ActorCritic,
    updater: PpoUpdater,
}

impl PolicyLearner {
    /// Writes the minibatch permutation (shuffled in place each epoch, so it carries over).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        self.updater.save_snapshot(out);
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.updater.load_snapshot(input)
    }

    /// Networks for `obs_dim` observations and `head` (initialised from the `policy-init` stream
    /// of `seeds`; minibatches shuffled by its `minibatch` stream), able to act on `act_batch` rows
    /// at once, trained in minibatches of `batch_size`.
    pub fn new(
        obs_dim: usize,
        head: PolicyHead,
        spec: &NetSpec,
        seeds: &SeedSequence,
        act_batch: usize,
        batch_size: usize,
        adam: AdamConfig,
    ) -> Result<Self> {
        let minibatch_rng = seeds.rng("minibatch");
        let net = ActorCritic::new(obs_dim, head, spec, &mut seeds.rng("policy-init"), act_batch, batch_size)?;
        let updater = PpoUpdater::new(&net, obs_dim, adam, batch_size, 0, minibatch_rng)?;
        Ok(Self { net, updater })
    }

    /// The networks.
    pub fn net(&self) -> &ActorCritic {
        &self.net
    }

    /// The networks, mutably (for acting and collecting).
    pub fn net_mut(&mut self) -> &mut ActorCritic {
        &mut self.net
    }

    /// Adam steps taken.
    pub fn adam_steps(&self) -> u64 {
        self.updater.adam_steps()
    }

    /// The generator that shuffles minibatches.
    pub fn minibatch_rng(&self) -> &DeepRng {
        self.updater.minibatch_rng()
    }

    /// One PPO update on `buffer` ([`PpoUpdater::update`]).
    pub fn update(&mut self, buffer: &RolloutBuffer, s: &PpoSettings, step: u64) -> Result<PolicyUpdateStats> {
        self.updater.update(&mut self.net, buffer, s, step, |_| Ok(()))
    }

    /// Writes the weights (`pi.*`, `vf.*`, `log_std`) and Adam moments (`adam.K.m/v`) into `store`.
    pub fn write_store(&self, store: &mut ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("saving the policy", e);
        store.extend(&self.net.to_param_store()?).map_err(nn)?;
        self.updater.write_moments(store, "policy")
    }

    /// Restores what [`write_store`](Self::write_store) wrote, and the minibatch generator.
    pub fn restore(&mut self, store: &ParamStore, adam_steps: u64, minibatch_rng: DeepRng) -> Result<()> {
        self.net.load_param_store(store)?;
        self.updater.restore_moments(store, adam_steps, "policy")?;
        self.updater.set_minibatch_rng(minibatch_rng);
        Ok(())
    }
}

/// Converts a flat action of `space` (clipping continuous ones to the bounds).
pub(crate) fn flat_to_action(space: &Space, flat: &mut [f32]) -> Result<Action> {
    match space {
        Space::Discrete(_) => Ok(Action::Discrete(flat[0] as usize)),
        Space::Box(b) => {
            b.clip(flat);
            Ok(Action::Continuous(flat.to_vec()))
        }
        other => Err(HarnessError::InvalidArgument(format!("unsupported action space {other}"))),
    }
}
