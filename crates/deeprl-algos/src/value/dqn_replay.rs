//! DQN's storage layer: its three replay buffers (uniform §7.1, n-step §7.4, prioritized)
//! behind one interface, and the encoding of environment observations as network inputs
//! (copied boxes, one-hot discrete observations).

use deeprl_core::Space;
use deeprl_core::buffers::{
    Batch, NStepConfig, NStepReplayBuffer, PrioritizedConfig, PrioritizedReplayBuffer, ReplayBuffer, Transition,
};
use deeprl_core::seeding::DeepRng;

use crate::harness::{HarnessError, Result};
use crate::value::dqn_config::DqnConfig;

/// The three replay buffers behind one interface.
#[derive(Debug)]
pub(super) enum Replay {
    Uniform(ReplayBuffer),
    NStep(NStepReplayBuffer),
    Prioritized(PrioritizedReplayBuffer),
}

impl Replay {
    pub(super) fn new(config: &DqnConfig, obs_dim: usize) -> Result<Self> {
        let capacity = config.buffer_size;
        let n_step = NStepConfig { n: config.n_steps, gamma: config.gamma as f32, num_envs: 1 };
        Ok(if config.prioritized_replay {
            let per = PrioritizedConfig {
                alpha: config.prioritized_alpha,
                beta: config.prioritized_beta0,
                epsilon: config.prioritized_eps,
            };
            if config.n_steps > 1 {
                Replay::Prioritized(PrioritizedReplayBuffer::with_n_step(capacity, obs_dim, 1, per, n_step)?)
            } else {
                Replay::Prioritized(PrioritizedReplayBuffer::new(capacity, obs_dim, 1, per)?)
            }
        } else if config.n_steps > 1 {
            Replay::NStep(NStepReplayBuffer::new(capacity, obs_dim, 1, n_step)?)
        } else {
            Replay::Uniform(ReplayBuffer::new(capacity, obs_dim, 1)?)
        })
    }

    pub(super) fn add(&mut self, t: &Transition<'_>) -> Result<()> {
        match self {
            Replay::Uniform(b) => b.add(t).map(|_| ()),
            Replay::NStep(b) => b.add(0, t),
            Replay::Prioritized(b) => b.add(0, t),
        }
        .map_err(HarnessError::from)
    }

    pub(super) fn storage(&self) -> &ReplayBuffer {
        match self {
            Replay::Uniform(b) => b,
            Replay::NStep(b) => b.storage(),
            Replay::Prioritized(b) => b.storage(),
        }
    }

    pub(super) fn len(&self) -> usize {
        match self {
            Replay::Uniform(b) => b.len(),
            Replay::NStep(b) => b.len(),
            Replay::Prioritized(b) => b.len(),
        }
    }

    pub(super) fn sample_into(&self, batch_size: usize, rng: &mut DeepRng, batch: &mut Batch) -> Result<()> {
        match self {
            Replay::Uniform(b) => b.sample_into(batch_size, rng, batch),
            Replay::NStep(b) => b.sample_into(batch_size, rng, batch),
            Replay::Prioritized(b) => b.sample_into(batch_size, rng, batch),
        }
        .map_err(HarnessError::from)
    }
}

/// How environment observations become network inputs: a copy for boxes, one-hot for
/// discrete observations (tabular environments).
#[derive(Clone, Debug, PartialEq)]
pub(super) enum ObsEncoding {
    Flat { shape: Vec<usize> },
    OneHot { n: usize },
}

impl ObsEncoding {
    pub(super) fn for_space(space: &Space, env_id: &str) -> Result<Self> {
        match space {
            Space::Box(b) => Ok(ObsEncoding::Flat { shape: b.shape.clone() }),
            Space::Discrete(n) => Ok(ObsEncoding::OneHot { n: *n }),
            other => Err(HarnessError::InvalidArgument(format!(
                "DQN on {env_id}: observation space {other} is not supported (a Box or Discrete space is)"
            ))),
        }
    }

    /// The space of the encoded observations, given the environment's `raw` one (what an
    /// exploration bonus sees).
    pub(super) fn encoded_space(&self, raw: &Space) -> Space {
        match self {
            ObsEncoding::Flat { .. } => raw.clone(),
            ObsEncoding::OneHot { n } => Space::Box(deeprl_core::space::BoxSpace::uniform(0.0, 1.0, &[*n])),
        }
    }

    pub(super) fn shape(&self) -> Vec<usize> {
        match self {
            ObsEncoding::Flat { shape } => shape.clone(),
            ObsEncoding::OneHot { n } => vec![*n],
        }
    }

    pub(super) fn dim(&self) -> usize {
        self.shape().iter().product()
    }

    pub(super) fn raw_dim(&self) -> usize {
        match self {
            ObsEncoding::Flat { shape } => shape.iter().product(),
            ObsEncoding::OneHot { .. } => 1,
        }
    }

    pub(super) fn encode(&self, raw: &[f32], out: &mut [f32]) -> Result<()> {
        match self {
            ObsEncoding::Flat { .. } => {
                if raw.len() != out.len() {
                    return Err(HarnessError::InvalidArgument(format!(
                        "DQN: observation of {} values, the network takes {}",
                        raw.len(),
                        out.len()
                    )));
                }
                out.copy_from_slice(raw);
            }
            ObsEncoding::OneHot { n } => {
                let index = raw.first().copied().unwrap_or(-1.0);
                if raw.len() != 1 || !(index >= 0.0 && (index as usize) < *n && index.fract() == 0.0) {
                    return Err(HarnessError::InvalidArgument(format!(
                        "DQN: discrete observation {raw:?} is not an index in 0..{n}"
                    )));
                }
                out.fill(0.0);
                out[index as usize] = 1.0;
            }
        }
        Ok(())
    }
}
