//! REINFORCE's sampled batch and the per-environment traces it is gathered in ([`super::reinforce`]).

/// One sampled batch, flattened over environments (each environment's steps in order).
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Observations `[B × obs_dim]`.
    pub obs: Vec<f32>,
    /// Flat actions `[B × action_dim]`.
    pub actions: Vec<f32>,
    /// log π_old(a|s) of the behaviour policy `[B]`.
    pub log_probs: Vec<f32>,
    /// Rewards `[B]`.
    pub rewards: Vec<f32>,
    /// Whether the episode ends after the step (terminated, truncated or cut by the batch end).
    pub ends: Vec<bool>,
    /// The value added after an end: 0 at a terminal state, V(s') after a cut when bootstrapping.
    pub bootstrap: Vec<f32>,
    /// Discounted rewards-to-go `[B]` (the value targets).
    pub returns: Vec<f32>,
    /// Weights of the log-likelihoods before the baseline: rewards-to-go or episode returns.
    pub weights: Vec<f32>,
    /// Advantages after baseline and normalisation `[B]`.
    pub advantages: Vec<f32>,
    /// The observations after each environment's last step in the batch, one row per
    /// environment with steps (the exploration bonus's successors of the last steps).
    pub last_obs: Vec<f32>,
    /// Steps of each environment with any, in order (batches of whole episodes).
    pub segments: Vec<usize>,
}

impl Batch {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Empties every field (keeping the allocations).
    pub(crate) fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.log_probs.clear();
        self.rewards.clear();
        self.ends.clear();
        self.bootstrap.clear();
        self.returns.clear();
        self.weights.clear();
        self.advantages.clear();
        self.last_obs.clear();
        self.segments.clear();
    }
}

/// Per-environment storage while sampling, so each environment's steps stay contiguous.
#[derive(Default)]
pub(crate) struct EnvTrace {
    pub(crate) obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) log_probs: Vec<f32>,
    pub(crate) rewards: Vec<f32>,
    pub(crate) ends: Vec<bool>,
    /// (position, observation to bootstrap from) for truncated or cut episodes.
    pub(crate) bootstrap_at: Vec<(usize, Vec<f32>)>,
    /// The observation the environment held after its last step of the batch (batches of
    /// whole episodes; a batch of steps keeps them in [`Batch::last_obs`] directly).
    pub(crate) successor: Vec<f32>,
}

impl EnvTrace {
    /// Empties every field (keeping the allocations).
    pub(crate) fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.log_probs.clear();
        self.rewards.clear();
        self.ends.clear();
        self.bootstrap_at.clear();
        self.successor.clear();
    }
}
