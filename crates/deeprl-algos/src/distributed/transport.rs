//! How experience reaches the learner and parameters reach the actors: one small pair of
//! traits, with an in-process backend (channels, no server; the default) here and a Redis
//! backend in [`super::broker`].
//!
//! Messages are opaque bytes ([`super::message`] encodes and checks them). The learner
//! acknowledges a message only after the update that used it, so a broker can hand a dead
//! learner's unused messages to its successor.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, channel, sync_channel};
use std::time::Duration;

use crate::distributed::message::Params;
use crate::harness::{HarnessError, Result};

/// A message as the learner receives it, with the id to acknowledge it by.
#[derive(Clone, Debug, PartialEq)]
pub struct Delivery {
    /// Transport-specific id (a stream entry id for Redis).
    pub id: String,
    /// The message bytes.
    pub bytes: Vec<u8>,
}

/// What an actor's poll for parameters found.
#[derive(Clone, Debug, PartialEq)]
pub enum ParamsPoll {
    /// Parameters newer than those the actor has: their version and message bytes.
    New(u64, Arc<Vec<u8>>),
    /// Nothing newer (or, waiting, nothing at the version asked for before the timeout).
    Unchanged,
    /// The learner is gone for good (finished): the actor should stop.
    Closed,
}

/// The learner's end of a transport.
pub trait LearnerTransport: Send {
    /// Up to `max` messages, waiting at most `timeout` for them; fewer (or none) on timeout.
    fn receive(&mut self, max: usize, timeout: Duration) -> Result<Vec<Delivery>>;
    /// The messages with these ids were used (or dropped as malformed): forget them.
    fn acknowledge(&mut self, ids: &[String]) -> Result<()>;
    /// Publishes the parameters of `version` to every actor.
    fn publish(&mut self, version: u64, bytes: Vec<u8>) -> Result<()>;
    /// Tells the actors that training is over.
    fn close(&mut self) -> Result<()>;
    /// What the transport is, for logs (never with a password).
    fn describe(&self) -> String;
}

/// An actor's end of a transport.
pub trait ActorTransport: Send {
    /// Sends one message to the learners. Waits while the transport is full (backpressure);
    /// `Ok(false)` once the learner is gone for good.
    fn send(&mut self, bytes: Vec<u8>) -> Result<bool>;
    /// Parameters newer than `have` and at least `at_least`, waiting up to `timeout` while
    /// none at `at_least` exist. The in-process backend hands every version out in order (an
    /// actor asking for `at_least` gets exactly that version, so in-process runs are
    /// reproducible); a broker hands out the newest.
    fn params(&mut self, have: Option<u64>, at_least: u64, timeout: Duration) -> Result<ParamsPoll>;
}

/// Brings an actor's parameters up to date before its next message: with `newest` (a remote
/// actor) takes the newest published version; then waits until it has at least `at_least`
/// (in-process lockstep: exactly that version). `set` receives each new flat parameter
/// vector of `n_params` values. `Ok(false)`: the learner is gone for good.
pub fn refresh_params(
    transport: &mut dyn ActorTransport,
    have: &mut Option<u64>,
    at_least: u64,
    newest: bool,
    n_params: usize,
    mut set: impl FnMut(&[f32]) -> Result<()>,
) -> Result<bool> {
    if newest
        && have.is_some()
        && let ParamsPoll::New(version, bytes) = transport.params(*have, 0, Duration::ZERO)?
    {
        set(&Params::decode(&bytes, n_params)?.values)?;
        *have = Some(version);
    }
    while have.is_none_or(|h| h < at_least) {
        match transport.params(*have, at_least, Duration::from_millis(200))? {
            ParamsPoll::New(version, bytes) => {
                set(&Params::decode(&bytes, n_params)?.values)?;
                *have = Some(version);
            }
            ParamsPoll::Unchanged => {}
            ParamsPoll::Closed => return Ok(false),
        }
    }
    Ok(true)
}

/// A parameters message with its version, shared by every actor it is sent to.
type VersionedParams = (u64, Arc<Vec<u8>>);

/// Channels between one learner and `n` actors in this process. The learner reads the
/// actors' queues in turn (actor 0's next message, then actor 1's, ...), so the order it
/// sees experience in never depends on thread timing.
pub struct InProcessLearner {
    experience: Vec<Receiver<Vec<u8>>>,
    params: Vec<Option<Sender<VersionedParams>>>,
    next_actor: usize,
    next_id: u64,
    /// Messages taken from a queue by a receive that then timed out, kept in order.
    pending: VecDeque<Delivery>,
}

/// An actor's end of [`InProcessLearner`]'s channels.
pub struct InProcessActor {
    experience: Option<SyncSender<Vec<u8>>>,
    params: Receiver<VersionedParams>,
}

/// A learner end and `n_actors` actor ends; each actor may run `queue` messages ahead of
/// the learner before [`ActorTransport::send`] waits.
pub fn in_process(n_actors: usize, queue: usize) -> (InProcessLearner, Vec<InProcessActor>) {
    let mut experience = Vec::with_capacity(n_actors);
    let mut params = Vec::with_capacity(n_actors);
    let mut actors = Vec::with_capacity(n_actors);
    for _ in 0..n_actors {
        let (exp_tx, exp_rx) = sync_channel(queue.max(1));
        // Unbounded, yet never long: the learner can publish at most `queue` + 1 versions that
        // an actor has not taken, since each needs one of the actor's unrolls.
        let (par_tx, par_rx) = channel();
        experience.push(exp_rx);
        params.push(Some(par_tx));
        actors.push(InProcessActor { experience: Some(exp_tx), params: par_rx });
    }
    (InProcessLearner { experience, params, next_actor: 0, next_id: 0, pending: VecDeque::new() }, actors)
}

/// Runs `learn` against `n_actors` actor threads of this process, actor `i` running
/// `actor(i, its end)`: closes the channels when `learn` returns, joins the actors and reports
/// the first that failed (`who` names them in the error, e.g. "Ape-X actor").
pub fn with_in_process_actors<A>(
    n_actors: usize,
    queue: usize,
    who: &str,
    actor: A,
    learn: impl FnOnce(&mut InProcessLearner) -> Result<()>,
) -> Result<()>
where
    A: Fn(u64, &mut InProcessActor) -> Result<u64> + Sync,
{
    let (mut learner, actors) = in_process(n_actors, queue);
    std::thread::scope(|scope| {
        let actor = &actor;
        let handles: Vec<_> =
            actors.into_iter().enumerate().map(|(i, mut end)| scope.spawn(move || actor(i as u64, &mut end))).collect();
        let result = learn(&mut learner);
        learner.close()?;
        for (i, h) in handles.into_iter().enumerate() {
            match h.join() {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => return Err(HarnessError::Transport(format!("{who} {i} failed: {e}"))),
                Err(_) => return Err(HarnessError::Transport(format!("{who} {i} panicked"))),
            }
        }
        result
    })
}

impl LearnerTransport for InProcessLearner {
    fn receive(&mut self, max: usize, timeout: Duration) -> Result<Vec<Delivery>> {
        let mut out: Vec<Delivery> = Vec::with_capacity(max);
        while out.len() < max
            && let Some(d) = self.pending.pop_front()
        {
            out.push(d);
        }
        let deadline = std::time::Instant::now() + timeout;
        while out.len() < max && !self.experience.is_empty() {
            let wait = deadline.saturating_duration_since(std::time::Instant::now());
            match self.experience[self.next_actor].recv_timeout(wait) {
                Ok(bytes) => {
                    out.push(Delivery { id: self.next_id.to_string(), bytes });
                    self.next_id += 1;
                    self.next_actor = (self.next_actor + 1) % self.experience.len();
                }
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(HarnessError::Transport(format!(
                        "in-process actor {} stopped (its thread ended or failed)",
                        self.next_actor
                    )));
                }
            }
        }
        Ok(out)
    }

    fn acknowledge(&mut self, _ids: &[String]) -> Result<()> {
        Ok(())
    }

    fn publish(&mut self, version: u64, bytes: Vec<u8>) -> Result<()> {
        let bytes = Arc::new(bytes);
        for slot in &mut self.params {
            if let Some(tx) = slot
                && tx.send((version, Arc::clone(&bytes))).is_err()
            {
                // That actor ended; it needs no more versions.
                *slot = None;
            }
        }
        Ok(())
    }

    fn close(&mut self) -> Result<()> {
        self.params.iter_mut().for_each(|p| *p = None);
        self.experience.clear();
        Ok(())
    }

    fn describe(&self) -> String {
        format!("in-process channels ({} actors)", self.params.len())
    }
}

impl ActorTransport for InProcessActor {
    fn send(&mut self, bytes: Vec<u8>) -> Result<bool> {
        match &self.experience {
            Some(tx) => match tx.send(bytes) {
                Ok(()) => Ok(true),
                Err(_) => {
                    self.experience = None;
                    Ok(false)
                }
            },
            None => Ok(false),
        }
    }

    fn params(&mut self, have: Option<u64>, at_least: u64, timeout: Duration) -> Result<ParamsPoll> {
        if have.is_some_and(|h| h >= at_least) {
            return Ok(ParamsPoll::Unchanged);
        }
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let wait = deadline.saturating_duration_since(std::time::Instant::now());
            match self.params.recv_timeout(wait) {
                Ok((version, bytes)) if version >= at_least => return Ok(ParamsPoll::New(version, bytes)),
                Ok(_) => continue,
                Err(RecvTimeoutError::Timeout) => return Ok(ParamsPoll::Unchanged),
                Err(RecvTimeoutError::Disconnected) => return Ok(ParamsPoll::Closed),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learner_reads_actors_in_turn_and_actors_get_every_version_in_order() {
        let (mut learner, mut actors) = in_process(2, 4);
        // Actor 1 sends first; the learner still starts with actor 0.
        assert!(actors[1].send(b"b0".to_vec()).unwrap());
        assert!(actors[0].send(b"a0".to_vec()).unwrap());
        assert!(actors[0].send(b"a1".to_vec()).unwrap());
        assert!(actors[1].send(b"b1".to_vec()).unwrap());
        let got = learner.receive(4, Duration::from_secs(1)).unwrap();
        let bytes: Vec<&[u8]> = got.iter().map(|d| d.bytes.as_slice()).collect();
        assert_eq!(bytes, [b"a0", b"b0", b"a1", b"b1"]);
        // Nothing more: a short timeout returns empty.
        assert!(learner.receive(1, Duration::from_millis(5)).unwrap().is_empty());

        for v in 0..3 {
            learner.publish(v, vec![v as u8]).unwrap();
        }
        let p = actors[0].params(None, 1, Duration::from_secs(1)).unwrap();
        assert_eq!(p, ParamsPoll::New(1, Arc::new(vec![1])), "version 0 skipped, 1 is the first at least 1");
        assert_eq!(actors[0].params(Some(1), 1, Duration::ZERO).unwrap(), ParamsPoll::Unchanged);
        assert_eq!(actors[0].params(Some(1), 2, Duration::ZERO).unwrap(), ParamsPoll::New(2, Arc::new(vec![2])));
        assert_eq!(actors[0].params(Some(2), 3, Duration::from_millis(5)).unwrap(), ParamsPoll::Unchanged);

        learner.close().unwrap();
        assert_eq!(actors[1].params(None, 5, Duration::from_secs(1)).unwrap(), ParamsPoll::Closed);
        assert!(!actors[1].send(b"late".to_vec()).unwrap(), "sending after the learner closed says so");
    }

    #[test]
    fn a_dead_actor_is_a_transport_error_not_a_hang() {
        let (mut learner, actors) = in_process(1, 1);
        drop(actors);
        let err = learner.receive(1, Duration::from_secs(5)).unwrap_err();
        assert!(err.to_string().contains("in-process actor 0 stopped"), "{err}");
    }
}
