//! Ape-X's experience: an actor turns its unroll into n-step transitions (notes §7.4) with
//! initial priorities `|δ|` computed from its own copy of the Q-network, and sends them as one
//! checked [`Transitions`] message to the central prioritized replay.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};

use crate::distributed::message::{
    MessageKind, Unroll, UnrollEpisode, bad, frame, read_episodes, unframe, write_episodes,
};
use crate::harness::Result;

/// A batch of n-step transitions from one actor, with the priorities it computed.
#[derive(Clone, Debug, PartialEq)]
pub struct Transitions {
    /// The actor that collected them.
    pub actor: u64,
    /// The actor's running count of messages.
    pub sequence: u64,
    /// Version of the parameters the actor acted with.
    pub params_version: u64,
    /// Environment steps behind the batch.
    pub frames: u64,
    /// Environments the actor stepped side by side (episode rows count their steps).
    pub num_envs: usize,
    /// Observation values `d`.
    pub obs_dim: usize,
    /// The exploration rate the actor acted with.
    pub epsilon: f64,
    /// Observations acted on, `[B][d]`.
    pub obs: Vec<f32>,
    /// Actions taken, `[B]`.
    pub actions: Vec<usize>,
    /// Discounted reward sums `Σ_{j<k} γ^j r_{t+j}`, `[B]`.
    pub returns: Vec<f32>,
    /// Bootstrap discounts `γ^k` for the `k` steps summed, `[B]`.
    pub discounts: Vec<f32>,
    /// The window ended in a terminal state (no bootstrap), `[B]`.
    pub terminated: Vec<bool>,
    /// The observations `k` steps later, `[B][d]`.
    pub next_obs: Vec<f32>,
    /// Initial priorities `|δ|`, `[B]`.
    pub priorities: Vec<f32>,
    /// Episodes that ended in the unroll (rows are unroll steps).
    pub episodes: Vec<UnrollEpisode>,
}

impl Transitions {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// The message bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new();
        w.section("transitions");
        for v in [self.actor, self.sequence, self.params_version, self.frames] {
            w.u64(v);
        }
        w.usize(self.num_envs);
        w.usize(self.obs_dim);
        w.f64(self.epsilon);
        w.f32s(&self.obs);
        w.usizes(&self.actions);
        w.f32s(&self.returns);
        w.f32s(&self.discounts);
        w.bools(&self.terminated);
        w.f32s(&self.next_obs);
        w.f32s(&self.priorities);
        write_episodes(&mut w, &self.episodes);
        frame(MessageKind::Transitions, w.into_bytes())
    }

    /// Decodes a message and checks it against the learner's networks: observations of
    /// `obs_dim` values, actions below `n_actions`, discounts in `[0, 1]`, priorities and every
    /// other number finite, every length right.
    pub fn decode(bytes: &[u8], obs_dim: usize, n_actions: usize) -> Result<Self> {
        let payload = unframe(bytes, MessageKind::Transitions)?;
        let mut r = SnapshotReader::new(payload);
        let read = |r: &mut SnapshotReader<'_>| -> deeprl_core::Result<Self> {
            r.section("transitions")?;
            let (actor, sequence, params_version, frames) = (r.u64()?, r.u64()?, r.u64()?, r.u64()?);
            let (num_envs, obs_dim, epsilon) = (r.usize()?, r.usize()?, r.f64()?);
            let (obs, actions, returns, discounts) = (r.f32s()?, r.usizes()?, r.f32s()?, r.f32s()?);
            let (terminated, next_obs, priorities) = (r.bools()?, r.f32s()?, r.f32s()?);
            let episodes = read_episodes(r)?;
            r.finish()?;
            Ok(Self {
                actor,
                sequence,
                params_version,
                frames,
                num_envs,
                obs_dim,
                epsilon,
                obs,
                actions,
                returns,
                discounts,
                terminated,
                next_obs,
                priorities,
                episodes,
            })
        };
        let t = read(&mut r).map_err(|e| bad(format!("transitions payload: {e}")))?;
        t.check(obs_dim, n_actions)?;
        Ok(t)
    }

    fn check(&self, obs_dim: usize, n_actions: usize) -> Result<()> {
        if self.obs_dim != obs_dim {
            return Err(bad(format!(
                "transitions of observations of {} values, the learner's env has {obs_dim}",
                self.obs_dim
            )));
        }
        let b = self.len();
        if b == 0 || b > 1 << 24 || self.frames == 0 || self.num_envs == 0 || self.num_envs > b {
            return Err(bad(format!("{b} transitions from {} frames of {} envs", self.frames, self.num_envs)));
        }
        let lengths = [
            ("obs", self.obs.len(), b * obs_dim),
            ("returns", self.returns.len(), b),
            ("discounts", self.discounts.len(), b),
            ("terminated", self.terminated.len(), b),
            ("next_obs", self.next_obs.len(), b * obs_dim),
            ("priorities", self.priorities.len(), b),
        ];
        for (what, found, expected) in lengths {
            if found != expected {
                return Err(bad(format!("transitions {what}: {found} values, expected {expected}")));
            }
        }
        let finite = [
            ("obs", &self.obs),
            ("returns", &self.returns),
            ("next_obs", &self.next_obs),
            ("priorities", &self.priorities),
        ];
        for (what, values) in finite {
            if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("transitions {what}[{i}] = {} is not finite", values[i])));
            }
        }
        if let Some(i) = self.discounts.iter().position(|d| !(0.0..=1.0).contains(d)) {
            return Err(bad(format!("transitions discounts[{i}] = {} is not in [0, 1]", self.discounts[i])));
        }
        if let Some(i) = self.actions.iter().position(|&a| a >= n_actions) {
            return Err(bad(format!(
                "transitions actions[{i}] = {} is not an action of Discrete({n_actions})",
                self.actions[i]
            )));
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(bad(format!("transitions epsilon {} is not in [0, 1]", self.epsilon)));
        }
        if let Some(e) = self.episodes.iter().find(|e| !e.episode_return.is_finite()) {
            return Err(bad(format!("transitions: episode return {}", e.episode_return)));
        }
        Ok(())
    }
}

/// The n-step windows of an unroll (time-major `[T][N]`): for the step at row `t·N + i`, the
/// rewards from `t` up to `n` steps on, stopping early at the end of an episode or of the
/// unroll. Returns per row `(last step's row, discounted reward sum, γ^k)`.
pub fn n_step_windows(unroll: &Unroll, gamma: f32, n: usize) -> Vec<(usize, f32, f32)> {
    let (t_len, envs) = (unroll.n_steps, unroll.num_envs);
    let mut out = Vec::with_capacity(t_len * envs);
    for t in 0..t_len {
        for i in 0..envs {
            let (mut sum, mut discount, mut last) = (0.0f32, 1.0f32, t * envs + i);
            for s in t..(t + n.max(1)).min(t_len) {
                last = s * envs + i;
                sum += discount * unroll.rewards[last];
                discount *= gamma;
                if unroll.terminated[last] || unroll.truncated[last] {
                    break;
                }
            }
            out.push((last, sum, discount));
        }
    }
    out
}

/// The real observation after each step of an unroll, `[T][N][d]`: the next row's
/// observation, the final observation of a truncated episode, or the unroll's bootstrap
/// state after its last step (after a termination it is the reset state, never used).
pub fn successor_observations(unroll: &Unroll) -> Vec<f32> {
    let (t_len, envs, d) = (unroll.n_steps, unroll.num_envs, unroll.obs_dim);
    let mut succ = Vec::with_capacity(t_len * envs * d);
    succ.extend_from_slice(&unroll.obs[envs * d..]);
    succ.extend_from_slice(&unroll.next_obs);
    for (k, &row) in unroll.final_index.iter().enumerate() {
        succ[row * d..(row + 1) * d].copy_from_slice(&unroll.final_obs[k * d..(k + 1) * d]);
    }
    succ
}

/// Packs an unroll as n-step transitions with priorities
/// `|Q(s_t, a_t) − (R_t^{(k)} + γ^k (1 − done) max_a Q(s_{t+k}, a))|` (the actor's own Q,
/// as in Horgan et al., 2018): `q_obs` and `q_succ` are `Q` of every row's observation and of
/// its successor ([`successor_observations`]), `[T·N][A]`.
pub fn pack_transitions(
    unroll: &Unroll,
    gamma: f32,
    n: usize,
    epsilon: f64,
    q_obs: &[f32],
    q_succ: &[f32],
    n_actions: usize,
) -> Transitions {
    let d = unroll.obs_dim;
    let succ = successor_observations(unroll);
    let windows = n_step_windows(unroll, gamma, n);
    let rows = windows.len();
    let mut t = Transitions {
        actor: unroll.actor,
        sequence: unroll.sequence,
        params_version: unroll.params_version,
        frames: unroll.frames() as u64,
        num_envs: unroll.num_envs,
        obs_dim: d,
        epsilon,
        obs: unroll.obs.clone(),
        actions: unroll.actions.iter().map(|&a| a as usize).collect(),
        returns: Vec::with_capacity(rows),
        discounts: Vec::with_capacity(rows),
        terminated: Vec::with_capacity(rows),
        next_obs: Vec::with_capacity(rows * d),
        priorities: Vec::with_capacity(rows),
        episodes: unroll.episodes.clone(),
    };
    for (row, &(last, sum, discount)) in windows.iter().enumerate() {
        let done = unroll.terminated[last];
        let next = &q_succ[last * n_actions..(last + 1) * n_actions];
        let bootstrap = if done { 0.0 } else { next.iter().copied().fold(f32::NEG_INFINITY, f32::max) };
        let q_taken = q_obs[row * n_actions + t.actions[row]];
        t.returns.push(sum);
        t.discounts.push(discount);
        t.terminated.push(done);
        t.next_obs.extend_from_slice(&succ[last * d..(last + 1) * d]);
        t.priorities.push((q_taken - (sum + discount * bootstrap)).abs());
    }
    t
}
