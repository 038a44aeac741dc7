//! The messages actors and learners exchange, as versioned, checksummed bytes.
//!
//! Layout: `b"DRLM"`, format version (u16 LE), kind (u8), a reserved zero byte, payload length
//! (u64 LE), CRC-32C of the payload (u32 LE), then the payload in the
//! [`deeprl_core::snapshot`] encoding (named sections of typed values). Decoding checks every
//! one of these and then the shapes and values against what the learner expects, so a
//! truncated, corrupted, foreign, wrong-version or wrong-shape message is an error naming what
//! is wrong, never a panic or a poisoned update.

use deeprl_core::Space;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};

use crate::harness::{HarnessError, Result};

/// The first bytes of every message.
pub const MAGIC: &[u8; 4] = b"DRLM";
/// The message format this build writes and reads.
pub const FORMAT_VERSION: u16 = 1;
const HEADER_LEN: usize = 4 + 2 + 1 + 1 + 8 + 4;

/// What a message carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageKind {
    /// An actor's unroll of experience ([`Unroll`]).
    Unroll = 1,
    /// A learner's parameters ([`Params`]).
    Params = 2,
    /// A worker's gradient ([`Gradients`]).
    Gradients = 3,
    /// An Ape-X actor's prioritized transitions ([`super::transitions::Transitions`]).
    Transitions = 4,
    /// An R2D2 actor's prioritized sequences ([`super::sequences::Sequences`]).
    Sequences = 5,
}

pub(super) fn bad(what: impl Into<String>) -> HarnessError {
    HarnessError::Message(what.into())
}

/// Frames `payload` as a message of `kind`.
pub(super) fn frame(kind: MessageKind, payload: Vec<u8>) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.push(kind as u8);
    out.push(0);
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32c::crc32c(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    out
}

/// Checks the frame of `bytes` and returns the payload of a message of `kind`.
pub(super) fn unframe(bytes: &[u8], kind: MessageKind) -> Result<&[u8]> {
    if bytes.len() < HEADER_LEN {
        return Err(bad(format!("{} bytes, shorter than the {HEADER_LEN}-byte header", bytes.len())));
    }
    if &bytes[..4] != MAGIC {
        return Err(bad(format!("does not start with {MAGIC:?} (starts with {:?})", &bytes[..4])));
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != FORMAT_VERSION {
        return Err(bad(format!("format version {version}, this build reads {FORMAT_VERSION}")));
    }
    if bytes[6] != kind as u8 {
        return Err(bad(format!("message kind {}, expected {} ({kind:?})", bytes[6], kind as u8)));
    }
    let mut len8 = [0u8; 8];
    len8.copy_from_slice(&bytes[8..16]);
    let len = u64::from_le_bytes(len8);
    let payload = &bytes[HEADER_LEN..];
    if payload.len() as u64 != len {
        return Err(bad(format!("payload of {} bytes, the header says {len} (truncated or padded)", payload.len())));
    }
    let crc = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    if crc32c::crc32c(payload) != crc {
        return Err(bad("checksum mismatch (corrupted in transit)"));
    }
    Ok(payload)
}

/// An episode that ended inside an unroll.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnrollEpisode {
    /// Step of the unroll at which it ended (0-based).
    pub row: usize,
    /// Undiscounted return.
    pub episode_return: f64,
    /// Length in steps.
    pub length: usize,
}

/// Writes a list of finished episodes into a message payload.
pub(super) fn write_episodes(w: &mut SnapshotWriter, episodes: &[UnrollEpisode]) {
    w.usize(episodes.len());
    for e in episodes {
        w.usize(e.row);
        w.f64(e.episode_return);
        w.usize(e.length);
    }
}

/// Reads what [`write_episodes`] wrote.
pub(super) fn read_episodes(r: &mut SnapshotReader<'_>) -> deeprl_core::Result<Vec<UnrollEpisode>> {
    let count = r.usize()?;
    let mut episodes = Vec::with_capacity(count.min(1 << 16));
    for _ in 0..count {
        episodes.push(UnrollEpisode { row: r.usize()?, episode_return: r.f64()?, length: r.usize()? });
    }
    Ok(episodes)
}

/// `n_steps` steps of `num_envs` environments collected by one actor with one version of the
/// parameters, time-major (`[T][N]`), as V-trace and n-step learners need them.
#[derive(Clone, Debug, PartialEq)]
pub struct Unroll {
    /// The actor that collected it.
    pub actor: u64,
    /// The actor's running count of unrolls.
    pub sequence: u64,
    /// Version of the parameters the behaviour policy used.
    pub params_version: u64,
    /// Steps per environment `T`.
    pub n_steps: usize,
    /// Environments `N`.
    pub num_envs: usize,
    /// Observation values `d`.
    pub obs_dim: usize,
    /// Flat action values.
    pub act_dim: usize,
    /// Observations acted on, `[T][N][d]`.
    pub obs: Vec<f32>,
    /// The observations after the last step, `[N][d]` (the bootstrap states).
    pub next_obs: Vec<f32>,
    /// Actions taken, `[T][N][act_dim]` (a discrete action is its index).
    pub actions: Vec<f32>,
    /// Log-probability of each action under the behaviour policy μ, `[T][N]`.
    pub behaviour_log_probs: Vec<f32>,
    /// Rewards, `[T][N]`.
    pub rewards: Vec<f32>,
    /// Terminal steps, `[T][N]`.
    pub terminated: Vec<bool>,
    /// Truncated (not terminal) steps, `[T][N]`.
    pub truncated: Vec<bool>,
    /// Index `t·N + i` of each truncated step, in order.
    pub final_index: Vec<usize>,
    /// The real final observation of each truncated step, `[len(final_index)][d]`.
    pub final_obs: Vec<f32>,
    /// Episodes that ended in the unroll.
    pub episodes: Vec<UnrollEpisode>,
}

impl Unroll {
    /// Environment steps in the unroll.
    pub fn frames(&self) -> usize {
        self.n_steps * self.num_envs
    }

    /// The message bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new();
        w.section("unroll");
        for v in [self.actor, self.sequence, self.params_version] {
            w.u64(v);
        }
        for v in [self.n_steps, self.num_envs, self.obs_dim, self.act_dim] {
            w.usize(v);
        }
        for v in [&self.obs, &self.next_obs, &self.actions, &self.behaviour_log_probs, &self.rewards] {
            w.f32s(v);
        }
        w.bools(&self.terminated);
        w.bools(&self.truncated);
        w.usizes(&self.final_index);
        w.f32s(&self.final_obs);
        write_episodes(&mut w, &self.episodes);
        frame(MessageKind::Unroll, w.into_bytes())
    }

    /// Decodes a message and checks it against the learner's spaces: `obs_dim` values per
    /// observation, actions valid in `action_space`, every number finite, every length right.
    pub fn decode(bytes: &[u8], obs_dim: usize, action_space: &Space) -> Result<Self> {
        let payload = unframe(bytes, MessageKind::Unroll)?;
        let mut r = SnapshotReader::new(payload);
        let unroll = Self::read(&mut r).map_err(|e| bad(format!("unroll payload: {e}")))?;
        unroll.check(obs_dim, action_space)?;
        Ok(unroll)
    }

    fn read(r: &mut SnapshotReader<'_>) -> deeprl_core::Result<Self> {
        r.section("unroll")?;
        let (actor, sequence, params_version) = (r.u64()?, r.u64()?, r.u64()?);
        let (n_steps, num_envs, obs_dim, act_dim) = (r.usize()?, r.usize()?, r.usize()?, r.usize()?);
        let (obs, next_obs, actions) = (r.f32s()?, r.f32s()?, r.f32s()?);
        let (behaviour_log_probs, rewards) = (r.f32s()?, r.f32s()?);
        let (terminated, truncated) = (r.bools()?, r.bools()?);
        let final_index = r.usizes()?;
        let final_obs = r.f32s()?;
        let episodes = read_episodes(r)?;
        r.finish()?;
        Ok(Self {
            actor,
            sequence,
            params_version,
            n_steps,
            num_envs,
            obs_dim,
            act_dim,
            obs,
            next_obs,
            actions,
            behaviour_log_probs,
            rewards,
            terminated,
            truncated,
            final_index,
            final_obs,
            episodes,
        })
    }

    fn check(&self, obs_dim: usize, action_space: &Space) -> Result<()> {
        let act_dim = action_space.flat_dim();
        if self.obs_dim != obs_dim || self.act_dim != act_dim {
            return Err(bad(format!(
                "unroll of observations of {} values and actions of {}, the learner's env has {obs_dim} and {act_dim}",
                self.obs_dim, self.act_dim
            )));
        }
        if self.n_steps == 0 || self.num_envs == 0 || self.n_steps.saturating_mul(self.num_envs) > 1 << 24 {
            return Err(bad(format!("unroll of {} steps × {} envs", self.n_steps, self.num_envs)));
        }
        let len = self.frames();
        let lengths = [
            ("obs", self.obs.len(), len * obs_dim),
            ("next_obs", self.next_obs.len(), self.num_envs * obs_dim),
            ("actions", self.actions.len(), len * act_dim),
            ("behaviour_log_probs", self.behaviour_log_probs.len(), len),
            ("rewards", self.rewards.len(), len),
            ("terminated", self.terminated.len(), len),
            ("truncated", self.truncated.len(), len),
            ("final_obs", self.final_obs.len(), self.final_index.len() * obs_dim),
        ];
        for (what, found, expected) in lengths {
            if found != expected {
                return Err(bad(format!("unroll {what}: {found} values, expected {expected}")));
            }
        }
        let finite = [
            ("obs", &self.obs),
            ("next_obs", &self.next_obs),
            ("actions", &self.actions),
            ("rewards", &self.rewards),
            ("final_obs", &self.final_obs),
        ];
        for (what, values) in finite {
            if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("unroll {what}[{i}] = {} is not finite", values[i])));
            }
        }
        // A log-probability may be −inf only for an action the policy cannot take: not sent.
        if let Some(i) = self.behaviour_log_probs.iter().position(|x| !x.is_finite() || *x > 1e-3) {
            return Err(bad(format!(
                "unroll behaviour_log_probs[{i}] = {} is not a finite log-probability",
                self.behaviour_log_probs[i]
            )));
        }
        if let Space::Discrete(n) = action_space
            && let Some(i) = self.actions.iter().position(|&a| a < 0.0 || a.fract() != 0.0 || a as usize >= *n)
        {
            return Err(bad(format!("unroll actions[{i}] = {} is not an action of Discrete({n})", self.actions[i])));
        }
        if let Some(w) = self.final_index.windows(2).find(|w| w[0] >= w[1]) {
            return Err(bad(format!("unroll final_index not increasing ({} then {})", w[0], w[1])));
        }
        if let Some(&i) = self.final_index.iter().find(|&&i| i >= len || !self.truncated[i]) {
            return Err(bad(format!("unroll final_index {i} is not a truncated step")));
        }
        if self.truncated.iter().filter(|&&t| t).count() != self.final_index.len() {
            return Err(bad("unroll: a truncated step without its final observation"));
        }
        if let Some(e) = self.episodes.iter().find(|e| e.row >= self.n_steps || !e.episode_return.is_finite()) {
            return Err(bad(format!("unroll episode ending at row {} with return {}", e.row, e.episode_return)));
        }
        Ok(())
    }
}

/// A learner's parameters, as one flat vector with its version.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// Number of learner updates behind these parameters.
    pub version: u64,
    /// The flat parameter vector.
    pub values: Vec<f32>,
}

impl Params {
    /// The message bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new();
        w.section("params");
        w.u64(self.version);
        w.f32s(&self.values);
        frame(MessageKind::Params, w.into_bytes())
    }

    /// Decodes a message of `expected_len` finite parameters.
    pub fn decode(bytes: &[u8], expected_len: usize) -> Result<Self> {
        let payload = unframe(bytes, MessageKind::Params)?;
        let mut r = SnapshotReader::new(payload);
        let read = |r: &mut SnapshotReader<'_>| -> deeprl_core::Result<Self> {
            r.section("params")?;
            let params = Self { version: r.u64()?, values: r.f32s()? };
            r.finish()?;
            Ok(params)
        };
        let params = read(&mut r).map_err(|e| bad(format!("params payload: {e}")))?;
        if params.values.len() != expected_len {
            return Err(bad(format!("{} parameters, the networks have {expected_len}", params.values.len())));
        }
        if let Some(i) = params.values.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("parameter {i} = {} is not finite", params.values[i])));
        }
        Ok(params)
    }
}

/// A worker's gradient (A3C): what it computed with which parameters, on how many frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Gradients {
    /// The worker that computed it.
    pub worker: u64,
    /// The worker's running count of gradients.
    pub sequence: u64,
    /// Version of the parameters it was computed with.
    pub params_version: u64,
    /// Environment steps behind it.
    pub frames: u64,
    /// The flat gradient (the learner's parameter order).
    pub values: Vec<f32>,
    /// Policy loss, value loss, entropy and gradient norm of the worker's rollout.
    pub losses: Vec<f64>,
    /// Episodes that ended in the worker's rollout.
    pub episodes: Vec<UnrollEpisode>,
}

impl Gradients {
    /// The message bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new();
        w.section("gradients");
        for v in [self.worker, self.sequence, self.params_version, self.frames] {
            w.u64(v);
        }
        w.f32s(&self.values);
        w.f64s(&self.losses);
        write_episodes(&mut w, &self.episodes);
        frame(MessageKind::Gradients, w.into_bytes())
    }

    /// Decodes a message of a gradient of `expected_len` finite values.
    pub fn decode(bytes: &[u8], expected_len: usize) -> Result<Self> {
        let payload = unframe(bytes, MessageKind::Gradients)?;
        let mut r = SnapshotReader::new(payload);
        let read = |r: &mut SnapshotReader<'_>| -> deeprl_core::Result<Self> {
            r.section("gradients")?;
            let (worker, sequence, params_version, frames) = (r.u64()?, r.u64()?, r.u64()?, r.u64()?);
            let (values, losses) = (r.f32s()?, r.f64s()?);
            let episodes = read_episodes(r)?;
            r.finish()?;
            Ok(Self { worker, sequence, params_version, frames, values, losses, episodes })
        };
        let g = read(&mut r).map_err(|e| bad(format!("gradients payload: {e}")))?;
        if g.values.len() != expected_len {
            return Err(bad(format!("gradient of {} values, the networks have {expected_len}", g.values.len())));
        }
        if let Some(i) = g.values.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("gradient value {i} = {} is not finite", g.values[i])));
        }
        if g.frames == 0 || g.losses.len() != 4 || g.losses.iter().any(|x| !x.is_finite()) {
            return Err(bad(format!("gradients of {} frames with losses {:?}", g.frames, g.losses)));
        }
        if let Some(e) = g.episodes.iter().find(|e| !e.episode_return.is_finite()) {
            return Err(bad(format!("gradients: episode return {}", e.episode_return)));
        }
        Ok(g)
    }
}
