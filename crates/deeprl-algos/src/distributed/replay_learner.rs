//! The learner loop of the replay-based distributed algorithms (Ape-X, R2D2): read the actors'
//! messages, store them with their priorities in the central replay, acknowledge them once
//! stored, take `updates_per_message` gradient steps per message with the importance
//! exponent β annealed linearly to 1, and publish the parameters after every round of one
//! message per actor. A message that does not decode is counted, reported once and dropped.

use std::time::Duration;

use crate::distributed::message::UnrollEpisode;
use crate::distributed::transport::LearnerTransport;
use crate::harness::{Agent, Result, TrainContext};

/// Training figures of one gradient step.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepStats {
    /// The TD loss.
    pub loss: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Mean `Q(s, a)` of the batch.
    pub q_taken: f64,
}

/// The counters a replay learner keeps (and checkpoints).
#[derive(Clone, Copy, Debug, Default)]
pub struct Progress {
    /// Environment frames received.
    pub step: u64,
    /// Gradient steps taken.
    pub updates: u64,
    /// Parameter publications (rounds of one message per actor).
    pub rounds: u64,
    /// Messages received this session.
    pub received: u64,
    /// Messages dropped because they did not decode.
    pub dropped: u64,
}

/// What the loop needs of a stored message.
#[derive(Clone, Debug)]
pub struct Stored {
    /// New environment frames behind it.
    pub frames: u64,
    /// Environments the actor stepped side by side.
    pub num_envs: usize,
    /// Parameter version the actor acted with.
    pub params_version: u64,
    /// Episodes that ended in it.
    pub episodes: Vec<UnrollEpisode>,
}

/// The schedule of the loop, from the algorithm's config.
#[derive(Clone, Copy, Debug)]
pub struct LoopSettings {
    /// Messages per round (the actors expected).
    pub n_actors: usize,
    /// Gradient steps per message once training has started.
    pub updates_per_message: usize,
    /// β at the start of the budget.
    pub beta0: f64,
}

/// An algorithm the loop drives.
pub trait ReplayLearner: Agent {
    /// The message its actors send.
    type Message;

    /// Short name for log lines ("apex").
    fn name(&self) -> &'static str;
    /// Its counters.
    fn progress(&mut self) -> &mut Progress;
    /// Its schedule.
    fn loop_settings(&self) -> LoopSettings;
    /// Decodes and checks a message (an error drops it).
    fn decode(&self, bytes: &[u8]) -> Result<Self::Message>;
    /// Stores a decoded message in the replay.
    fn store(&mut self, message: Self::Message) -> Result<Stored>;
    /// Whether the replay holds enough to train.
    fn ready(&self) -> bool;
    /// Sets the replay's importance exponent.
    fn set_beta(&mut self, beta: f64) -> Result<()>;
    /// One gradient step.
    fn gradient_step(&mut self) -> Result<StepStats>;
    /// The current parameters as a message.
    fn params_message(&self) -> Result<Vec<u8>>;
    /// The replay's size as a metric (name, value).
    fn replay_metric(&self) -> (&'static str, f64);
}

/// Learns from `transport` until `total_steps` frames have arrived or `ctx` stops it.
pub fn learn_from_replay<L: ReplayLearner>(
    agent: &mut L,
    transport: &mut dyn LearnerTransport,
    total_steps: u64,
    ctx: &mut TrainContext,
) -> Result<()> {
    let s = agent.loop_settings();
    let per_round = s.n_actors as u64;
    transport.publish(agent.progress().rounds, agent.params_message()?)?;
    let mut stats = StepStats::default();
    while agent.progress().step < total_steps && !ctx.should_stop() {
        for delivery in transport.receive(1, Duration::from_millis(500))? {
            let message = match agent.decode(&delivery.bytes) {
                Ok(m) => m,
                Err(e) => {
                    agent.progress().dropped += 1;
                    if agent.progress().dropped == 1 {
                        ctx.println(&format!("{}: dropped a message ({e}); later ones are only counted", agent.name()));
                    }
                    transport.acknowledge(&[delivery.id])?;
                    continue;
                }
            };
            let stored = agent.store(message)?;
            // In the replay now: the broker may forget it.
            transport.acknowledge(&[delivery.id])?;
            let start = agent.progress().step;
            agent.progress().step += stored.frames;
            for e in &stored.episodes {
                let at = start + (e.row as u64 + 1) * stored.num_envs as u64;
                ctx.record_episode(at, e.episode_return, e.length)?;
            }
            if agent.ready() {
                let step = agent.progress().step;
                let beta = s.beta0 + (1.0 - s.beta0) * (step as f64 / total_steps.max(1) as f64);
                agent.set_beta(beta.min(1.0))?;
                for _ in 0..s.updates_per_message {
                    stats = agent.gradient_step()?;
                }
            }
            let p = agent.progress();
            p.received += 1;
            if p.received.is_multiple_of(per_round) {
                p.rounds += 1;
                let rounds = p.rounds;
                transport.publish(rounds, agent.params_message()?)?;
            }
            let p = *agent.progress();
            if p.received.is_multiple_of(20) && p.updates > 0 {
                let lag = p.rounds.saturating_sub(stored.params_version) as f64;
                let (replay_key, replay_len) = agent.replay_metric();
                for (key, value) in [
                    ("train/loss", stats.loss),
                    ("train/grad_norm", stats.grad_norm),
                    ("train/q_taken", stats.q_taken),
                    (replay_key, replay_len),
                    ("train/policy_lag", lag),
                    ("train/dropped_messages", p.dropped as f64),
                ] {
                    ctx.log(p.step, key, value)?;
                }
            }
            if ctx.on_step(agent, p.step)?.is_break() {
                return Ok(());
            }
        }
    }
    Ok(())
}
