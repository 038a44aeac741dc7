//! R2D2's experience (Kapturowski et al., 2019): each actor cuts every environment's stream of
//! steps into overlapping fixed-length sequences, each with the recurrent state the actor's
//! network had before its first step (the *stored state*), and sends them with initial
//! priorities as one checked [`Sequences`] message. [`sequence_targets`] is the n-step
//! double-Q target with value rescaling both the actors' priorities and the learner use.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};

use crate::distributed::message::{MessageKind, UnrollEpisode, bad, frame, read_episodes, unframe, write_episodes};
use crate::harness::Result;
use crate::nets::q_loss::{value_rescale, value_rescale_inv};

/// Sequences of `length` steps from one actor, with the priorities it computed.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequences {
    /// The actor that collected them.
    pub actor: u64,
    /// The actor's running count of messages.
    pub sequence: u64,
    /// Version of the parameters the actor acted with.
    pub params_version: u64,
    /// New environment steps behind the message (sequences overlap, so not `B·length`).
    pub frames: u64,
    /// Environments the actor stepped side by side (episode rows count their steps).
    pub num_envs: usize,
    /// Observation values `d`.
    pub obs_dim: usize,
    /// Width `H` of the recurrent state.
    pub hidden_dim: usize,
    /// Steps `L` per sequence.
    pub length: usize,
    /// The exploration rate the actor acted with.
    pub epsilon: f64,
    /// Observations, `[B][L + 1][d]`: those of the `L` steps and the one after the last.
    pub obs: Vec<f32>,
    /// The recurrent state before each sequence's first step, `[B][H]`.
    pub states: Vec<f32>,
    /// Actions, `[B][L]`.
    pub actions: Vec<usize>,
    /// Rewards, `[B][L]`.
    pub rewards: Vec<f32>,
    /// Terminal steps, `[B][L]`.
    pub terminated: Vec<bool>,
    /// Truncated (not terminal) steps, `[B][L]`.
    pub truncated: Vec<bool>,
    /// Initial priorities, `[B]`.
    pub priorities: Vec<f32>,
    /// Episodes that ended in the actor's unroll (rows are unroll steps).
    pub episodes: Vec<UnrollEpisode>,
}

impl Sequences {
    /// Number of sequences `B` (0 while the actor's streams are shorter than a sequence).
    pub fn len(&self) -> usize {
        self.priorities.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.priorities.is_empty()
    }

    /// The message bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new();
        w.section("sequences");
        for v in [self.actor, self.sequence, self.params_version, self.frames] {
            w.u64(v);
        }
        for v in [self.num_envs, self.obs_dim, self.hidden_dim, self.length] {
            w.usize(v);
        }
        w.f64(self.epsilon);
        w.f32s(&self.obs);
        w.f32s(&self.states);
        w.usizes(&self.actions);
        w.f32s(&self.rewards);
        w.bools(&self.terminated);
        w.bools(&self.truncated);
        w.f32s(&self.priorities);
        write_episodes(&mut w, &self.episodes);
        frame(MessageKind::Sequences, w.into_bytes())
    }

    /// Decodes a message and checks it against the learner: observations of `obs_dim`
    /// values, states of `hidden_dim`, sequences of `length` steps, actions below
    /// `n_actions`, every number finite and every length right.
    pub fn decode(bytes: &[u8], obs_dim: usize, hidden_dim: usize, length: usize, n_actions: usize) -> Result<Self> {
        let payload = unframe(bytes, MessageKind::Sequences)?;
        let mut r = SnapshotReader::new(payload);
        let read = |r: &mut SnapshotReader<'_>| -> deeprl_core::Result<Self> {
            r.section("sequences")?;
            let (actor, sequence, params_version, frames) = (r.u64()?, r.u64()?, r.u64()?, r.u64()?);
            let (num_envs, obs_dim, hidden_dim, length) = (r.usize()?, r.usize()?, r.usize()?, r.usize()?);
            let epsilon = r.f64()?;
            let (obs, states, actions, rewards) = (r.f32s()?, r.f32s()?, r.usizes()?, r.f32s()?);
            let (terminated, truncated, priorities) = (r.bools()?, r.bools()?, r.f32s()?);
            let episodes = read_episodes(r)?;
            r.finish()?;
            Ok(Self {
                actor,
                sequence,
                params_version,
                frames,
                num_envs,
                obs_dim,
                hidden_dim,
                length,
                epsilon,
                obs,
                states,
                actions,
                rewards,
                terminated,
                truncated,
                priorities,
                episodes,
            })
        };
        let s = read(&mut r).map_err(|e| bad(format!("sequences payload: {e}")))?;
        s.check(obs_dim, hidden_dim, length, n_actions)?;
        Ok(s)
    }

    fn check(&self, obs_dim: usize, hidden_dim: usize, length: usize, n_actions: usize) -> Result<()> {
        let shape = [("obs_dim", self.obs_dim, obs_dim), ("hidden_dim", self.hidden_dim, hidden_dim)];
        for (what, found, expected) in shape.into_iter().chain([("length", self.length, length)]) {
            if found != expected {
                return Err(bad(format!("sequences of {what} {found}, the learner's is {expected}")));
            }
        }
        let b = self.len();
        if b > 1 << 20 || self.frames == 0 || self.frames > 1 << 24 || self.num_envs == 0 {
            return Err(bad(format!("{b} sequences from {} frames of {} envs", self.frames, self.num_envs)));
        }
        let l = length;
        let lengths = [
            ("obs", self.obs.len(), b * (l + 1) * obs_dim),
            ("states", self.states.len(), b * hidden_dim),
            ("actions", self.actions.len(), b * l),
            ("rewards", self.rewards.len(), b * l),
            ("terminated", self.terminated.len(), b * l),
            ("truncated", self.truncated.len(), b * l),
        ];
        for (what, found, expected) in lengths {
            if found != expected {
                return Err(bad(format!("sequences {what}: {found} values, expected {expected}")));
            }
        }
        let finite = [
            ("obs", &self.obs),
            ("states", &self.states),
            ("rewards", &self.rewards),
            ("priorities", &self.priorities),
        ];
        for (what, values) in finite {
            if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("sequences {what}[{i}] = {} is not finite", values[i])));
            }
        }
        if let Some(i) = self.actions.iter().position(|&a| a >= n_actions) {
            return Err(bad(format!(
                "sequences actions[{i}] = {} is not an action of Discrete({n_actions})",
                self.actions[i]
            )));
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(bad(format!("sequences epsilon {} is not in [0, 1]", self.epsilon)));
        }
        if let Some(e) = self.episodes.iter().find(|e| !e.episode_return.is_finite()) {
            return Err(bad(format!("sequences: episode return {}", e.episode_return)));
        }
        Ok(())
    }
}

/// The settings of [`sequence_targets`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetSettings {
    /// Leading steps that only warm the recurrent state up (no loss).
    pub burn_in: usize,
    /// Steps `n` of the n-step returns.
    pub n_steps: usize,
    /// Discount γ.
    pub gamma: f32,
    /// ε of the value rescaling (`None`: no rescaling).
    pub rescale: Option<f32>,
}

/// The targets of a sequence's trained steps `j ∈ [burn_in, L)`, into `targets[j − burn_in]`:
/// `y_j = h(Σ_{i<k} γ^i r_{j+i} + γ^k h⁻¹(bootstrap(j + k)))`, the window stopping after `n`
/// steps, at the sequence's end or at a terminal step (then no bootstrap). `bootstrap(p)` is
/// the network's value of position `p ∈ (burn_in, L]` (R2D2: the target network's value of
/// the online network's greedy action, notes §7.3). A window that reaches a truncated step
/// has no valid successor in the sequence: `valid[j − burn_in]` is false and the step is not
/// trained on.
pub fn sequence_targets(
    rewards: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    settings: TargetSettings,
    mut bootstrap: impl FnMut(usize) -> f32,
    targets: &mut [f32],
    valid: &mut [bool],
) {
    let l = rewards.len();
    let h = |x: f32| settings.rescale.map_or(x, |e| value_rescale(x, e));
    let h_inv = |x: f32| settings.rescale.map_or(x, |e| value_rescale_inv(x, e));
    for j in settings.burn_in..l {
        let (mut sum, mut discount, mut ok, mut done) = (0.0f32, 1.0f32, true, false);
        let mut k = j;
        while k < l && k < j + settings.n_steps.max(1) {
            sum += discount * rewards[k];
            discount *= settings.gamma;
            k += 1;
            if terminated[k - 1] {
                done = true;
                break;
            }
            if truncated[k - 1] {
                ok = false;
                break;
            }
        }
        let u = j - settings.burn_in;
        valid[u] = ok;
        targets[u] = if !ok {
            0.0
        } else if done {
            h(sum)
        } else {
            h(sum + discount * h_inv(bootstrap(k)))
        };
    }
}

/// R2D2's sequence priority `η·max_j |δ_j| + (1 − η)·mean_j |δ_j|` over the valid steps (0
/// when there are none).
pub fn sequence_priority(td_errors: &[f32], valid: &[bool], eta: f32) -> f32 {
    let (mut max, mut sum, mut count) = (0.0f32, 0.0f32, 0usize);
    for (&d, _) in td_errors.iter().zip(valid).filter(|(_, v)| **v) {
        max = max.max(d.abs());
        sum += d.abs();
        count += 1;
    }
    if count == 0 { 0.0 } else { eta * max + (1.0 - eta) * sum / count as f32 }
}
