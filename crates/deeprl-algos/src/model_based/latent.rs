//! The pieces PlaNet ([`super::planet`]) plans and learns with: the episodes it collected,
//! sampled as fixed-length sequence windows, and the latent model behind the planners'
//! [`DynamicsModel`] trait.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Space};
use rand::RngExt;

use crate::common::checkpoint::WeightSet;
use crate::harness::{HarnessError, Result};
use crate::nets::rssm::Rssm;
use crate::planning::dynamics::{DynamicsModel, Transition};

/// Every frame the agent decided on, with the action held after it and the reward that earned;
/// an episode's last frame has a zero action and reward. Episodes are contiguous runs of frames.
#[derive(Clone, Debug, Default)]
pub struct EpisodeSequences {
    obs_dim: usize,
    act_dim: usize,
    frames: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    /// First frame of each episode; the last one may still be open.
    starts: Vec<usize>,
    /// Whether the last episode has its final frame.
    last_closed: bool,
}

/// One sampled batch of windows, time-major (what [`crate::nets::rssm::SequenceBatch`] takes).
#[derive(Clone, Debug, Default)]
pub struct WindowBatch {
    /// `[T, B, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[T, B, act_dim]`.
    pub actions: Vec<f32>,
    /// `[T, B]`.
    pub rewards: Vec<f32>,
    /// `[T, B]`: 1 where the window has not run past its episode's last frame.
    pub mask: Vec<f32>,
}

impl EpisodeSequences {
    /// An empty store.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim, last_closed: true, ..Self::default() }
    }

    /// Frames stored.
    pub fn frames(&self) -> usize {
        self.rewards.len()
    }

    /// Finished episodes.
    pub fn closed_episodes(&self) -> usize {
        self.starts.len() - usize::from(!self.last_closed)
    }

    /// Episodes, the open one included.
    pub fn episodes(&self) -> usize {
        self.starts.len()
    }

    /// Marks the last episode open again (a checkpoint taken mid-episode, for its resume state
    /// to continue).
    pub fn reopen_last(&mut self) {
        if !self.starts.is_empty() {
            self.last_closed = false;
        }
    }

    /// Appends a frame with the action decided on it and the reward that action earned;
    /// `last` closes the episode (its action and reward are ignored and stored as zeros).
    pub fn push(&mut self, frame: &[f32], action: &[f32], reward: f32, last: bool) -> Result<()> {
        if frame.len() != self.obs_dim || action.len() != self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "planet data: a frame of {} and an action of {} values, expected {} and {}",
                frame.len(),
                action.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        if self.last_closed {
            self.starts.push(self.rewards.len());
            self.last_closed = false;
        }
        self.frames.extend_from_slice(frame);
        if last {
            self.actions.extend(std::iter::repeat_n(0.0, self.act_dim));
            self.rewards.push(0.0);
            self.last_closed = true;
        } else {
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
        }
        Ok(())
    }

    /// Drops an open episode's frames (a resumed run starts a fresh episode).
    pub fn drop_open_episode(&mut self) {
        if let (false, Some(&start)) = (self.last_closed, self.starts.last()) {
            self.frames.truncate(start * self.obs_dim);
            self.actions.truncate(start * self.act_dim);
            self.rewards.truncate(start);
            self.starts.pop();
            self.last_closed = true;
        }
    }

    /// `batch` windows of `steps` frames: an episode drawn uniformly among the closed ones, a
    /// start uniform among those that fit (0 for shorter episodes, whose windows are masked).
    pub fn sample(&self, steps: usize, batch: usize, rng: &mut DeepRng, out: &mut WindowBatch) -> Result<()> {
        let episodes = self.closed_episodes();
        if episodes == 0 {
            return Err(HarnessError::InvalidArgument("planet: no finished episode to learn from".into()));
        }
        let (od, ad) = (self.obs_dim, self.act_dim);
        out.obs.clear();
        out.obs.resize(steps * batch * od, 0.0);
        out.actions.clear();
        out.actions.resize(steps * batch * ad, 0.0);
        out.rewards.clear();
        out.rewards.resize(steps * batch, 0.0);
        out.mask.clear();
        out.mask.resize(steps * batch, 0.0);
        for b in 0..batch {
            let e = rng.random_range(0..episodes);
            let (first, end) = (self.starts[e], self.starts.get(e + 1).copied().unwrap_or(self.rewards.len()));
            let len = end - first;
            let start = first + if len > steps { rng.random_range(0..=len - steps) } else { 0 };
            for t in 0..steps.min(end - start) {
                let (f, row) = (start + t, t * batch + b);
                out.obs[row * od..(row + 1) * od].copy_from_slice(&self.frames[f * od..(f + 1) * od]);
                out.actions[row * ad..(row + 1) * ad].copy_from_slice(&self.actions[f * ad..(f + 1) * ad]);
                out.rewards[row] = self.rewards[f];
                out.mask[row] = 1.0;
            }
        }
        Ok(())
    }

    /// The frames and the actions held after them of the last finished episode.
    pub fn last_closed_episode(&self) -> Option<(&[f32], &[f32])> {
        let e = self.closed_episodes().checked_sub(1)?;
        let (first, end) = (self.starts[e], self.starts.get(e + 1).copied().unwrap_or(self.rewards.len()));
        Some((
            &self.frames[first * self.obs_dim..end * self.obs_dim],
            &self.actions[first * self.act_dim..end * self.act_dim],
        ))
    }

    /// Adds the store to `weights` under `prefix` (its lengths go in the checkpoint's extra).
    pub fn save_into(&self, weights: WeightSet, prefix: &str) -> Result<WeightSet> {
        let starts: Vec<f32> = self.starts.iter().map(|&s| s as f32).collect();
        weights
            .vector(&format!("{prefix}.frames"), &self.frames)?
            .vector(&format!("{prefix}.actions"), &self.actions)?
            .vector(&format!("{prefix}.rewards"), &self.rewards)?
            .vector(&format!("{prefix}.starts"), &starts)
    }

    /// Zeros of the saved lengths (`frames` frames in `episodes` episodes) for the loader to fill.
    pub fn layout_into(&self, weights: WeightSet, prefix: &str, frames: usize, episodes: usize) -> Result<WeightSet> {
        weights
            .vector(&format!("{prefix}.frames"), &vec![0.0; frames * self.obs_dim])?
            .vector(&format!("{prefix}.actions"), &vec![0.0; frames * self.act_dim])?
            .vector(&format!("{prefix}.rewards"), &vec![0.0; frames])?
            .vector(&format!("{prefix}.starts"), &vec![0.0; episodes])
    }

    /// Reads a store saved by [`save_into`](Self::save_into); every episode counts as closed.
    pub fn load_from(&mut self, weights: &WeightSet, prefix: &str) -> Result<()> {
        self.frames = weights.load_vector(&format!("{prefix}.frames"))?;
        self.actions = weights.load_vector(&format!("{prefix}.actions"))?;
        self.rewards = weights.load_vector(&format!("{prefix}.rewards"))?;
        self.starts = weights.load_vector(&format!("{prefix}.starts"))?.into_iter().map(|s| s as usize).collect();
        let n = self.rewards.len();
        let sorted = self.starts.windows(2).all(|w| w[0] < w[1]) && self.starts.first().is_none_or(|&s| s == 0);
        if self.frames.len() != n * self.obs_dim
            || self.actions.len() != n * self.act_dim
            || !sorted
            || self.starts.last().is_some_and(|&s| s >= n)
        {
            return Err(HarnessError::InvalidArgument("planet checkpoint: inconsistent episode data".into()));
        }
        self.last_closed = true;
        Ok(())
    }
}

/// An open-loop prediction (the picture PlaNet's paper shows of its model): the true frames
/// of an episode and the model's, reconstructions while it filters, predictions after.
#[derive(Clone, Debug, serde::Serialize)]
pub struct OpenLoop {
    /// Frames filtered before predicting.
    pub context: usize,
    /// The episode's frames, `[T, obs_dim]`.
    #[serde(skip)]
    pub truth: Vec<f32>,
    /// The decoded beliefs, `[T, obs_dim]`: posterior beliefs for the first `context`, the
    /// prior's alone under the actions taken after that.
    #[serde(skip)]
    pub decoded: Vec<f32>,
    /// Mean squared error per frame of `decoded` against `truth`.
    pub squared_error: Vec<f64>,
}

/// [`OpenLoop`] over the first `context + horizon` frames of an episode (`frames`, `actions`
/// as [`EpisodeSequences::last_closed_episode`] gives them): the belief filtered with the
/// encoder for `context` frames, then carried by the prior alone, latents drawn from `rng`.
pub fn open_loop(
    model: &Rssm,
    (frames, actions): (&[f32], &[f32]),
    context: usize,
    horizon: usize,
    rng: &mut DeepRng,
) -> Result<OpenLoop> {
    let spec = model.spec();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let len = (context + horizon).min(frames.len() / od.max(1)).min(actions.len() / ad.max(1));
    let context = context.clamp(1, len.max(1));
    if len == 0 {
        return Err(HarnessError::InvalidArgument("open-loop prediction: an empty episode".into()));
    }
    let nn = |e| HarnessError::algorithm("PlaNet open-loop prediction", e);
    let mut beliefs = Vec::with_capacity(len * model.state_dim());
    let mut belief = model.observe(None, &vec![0.0; ad], &frames[..od], rng).map_err(nn)?;
    beliefs.extend_from_slice(&belief);
    for t in 1..len {
        let action = &actions[(t - 1) * ad..t * ad];
        belief = if t < context {
            model.observe(Some(&belief), action, &frames[t * od..(t + 1) * od], rng).map_err(nn)?
        } else {
            model.imagine(&belief, action, rng).map_err(nn)?.0
        };
        beliefs.extend_from_slice(&belief);
    }
    let decoded = model.decode(&beliefs).map_err(nn)?;
    let truth = frames[..len * od].to_vec();
    let squared_error = decoded
        .chunks_exact(od)
        .zip(truth.chunks_exact(od))
        .map(|(d, t)| d.iter().zip(t).map(|(d, t)| f64::from(d - t).powi(2)).sum::<f64>() / od as f64)
        .collect();
    Ok(OpenLoop { context, truth, decoded, squared_error })
}

/// The latent model as a planning model: a state is `[h, z]`, a step imagines one decision
/// ahead with the prior (z sampled) and earns the predicted reward; nothing terminates.
pub struct LatentModel<'a> {
    rssm: &'a Rssm,
    action_space: &'a Space,
    rng: &'a mut DeepRng,
    states: Vec<f32>,
    actions: Vec<f32>,
}

impl<'a> LatentModel<'a> {
    /// Plans over `action_space` in `rssm`, drawing the latent samples from `rng`.
    pub fn new(rssm: &'a Rssm, action_space: &'a Space, rng: &'a mut DeepRng) -> Self {
        Self { rssm, action_space, rng, states: Vec::new(), actions: Vec::new() }
    }
}

impl DynamicsModel for LatentModel<'_> {
    fn state_dim(&self) -> usize {
        self.rssm.state_dim()
    }

    fn action_space(&self) -> &Space {
        self.action_space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> deeprl_core::Result<Transition> {
        let mut t = [Transition::default()];
        self.step_batch(state, action, next_state, &mut t)?;
        Ok(t[0])
    }

    fn step_batch(
        &mut self,
        states: &[f64],
        actions: &[f64],
        next_states: &mut [f64],
        transitions: &mut [Transition],
    ) -> deeprl_core::Result<()> {
        self.states.clear();
        self.states.extend(states.iter().map(|&v| v as f32));
        self.actions.clear();
        self.actions.extend(actions.iter().map(|&v| v as f32));
        let (next, rewards) = self
            .rssm
            .imagine(&self.states, &self.actions, self.rng)
            .map_err(|e| CoreError::InvalidArgument(format!("imagining in the latent model: {e}")))?;
        if next.len() != next_states.len() || rewards.len() != transitions.len() {
            return Err(CoreError::Shape(format!(
                "latent model: {} states for {} transitions",
                next.len(),
                transitions.len()
            )));
        }
        for (o, v) in next_states.iter_mut().zip(next) {
            *o = f64::from(v);
        }
        for (t, r) in transitions.iter_mut().zip(rewards) {
            *t = Transition { reward: f64::from(r), done: false };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::SeedSequence;

    #[test]
    fn windows_stay_inside_one_episode_and_mask_what_runs_past_its_end() {
        let mut data = EpisodeSequences::new(1, 1);
        // Episode 0: frames 0..=3 (3 decisions); episode 1: frames 10, 11 (1 decision).
        for (v, last) in [(0.0, false), (1.0, false), (2.0, false), (3.0, true), (10.0, false), (11.0, true)] {
            data.push(&[v], &[v + 0.5], v + 0.25, last).unwrap();
        }
        data.push(&[20.0], &[0.0], 0.0, false).unwrap(); // an open episode is never sampled
        assert_eq!(data.closed_episodes(), 2);
        let mut rng = SeedSequence::new(0).rng("windows");
        let mut out = WindowBatch::default();
        let mut seen_short = false;
        for _ in 0..50 {
            data.sample(3, 4, &mut rng, &mut out).unwrap();
            for b in 0..4 {
                let col: Vec<f32> = (0..3).map(|t| out.obs[t * 4 + b]).collect();
                let mask: Vec<f32> = (0..3).map(|t| out.mask[t * 4 + b]).collect();
                if col[0] >= 10.0 {
                    // The short episode: its two frames, then padding.
                    assert_eq!((col, mask), (vec![10.0, 11.0, 0.0], vec![1.0, 1.0, 0.0]));
                    // The last frame carries no action or reward.
                    assert_eq!((out.actions[4 + b], out.rewards[4 + b]), (0.0, 0.0));
                    seen_short = true;
                } else {
                    assert!(col == [0.0, 1.0, 2.0] || col == [1.0, 2.0, 3.0], "{col:?}");
                    assert_eq!(mask, [1.0; 3]);
                    assert_eq!(out.actions[b], col[0] + 0.5);
                }
            }
        }
        assert!(seen_short);
        data.drop_open_episode();
        assert_eq!((data.frames(), data.closed_episodes()), (6, 2));
    }
}
