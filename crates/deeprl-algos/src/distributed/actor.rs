//! An actor's side of IMPALA: fetch the learner's parameters, collect an unroll with them,
//! send it; the same loop in an in-process thread and in a `deeprl actor` process.

use std::time::Duration;

use deeprl_core::seeding::{SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};

use crate::common::EnvFn;
use crate::distributed::message::Params;
use crate::distributed::transport::{ActorTransport, ParamsPoll};
use crate::distributed::unroll::UnrollCollector;
use crate::harness::Result;
use crate::nets::actor_critic::{ActorCritic, NetSpec, PolicyHead};

/// Everything an actor needs to act for a learner: the shapes, environments, its identity.
pub struct ActorSetup {
    /// The policy's networks (the learner's shape).
    pub net: NetSpec,
    /// Environments the actor steps.
    pub n_envs: usize,
    /// Steps per environment in one unroll.
    pub unroll_length: usize,
    /// In-process: act with parameters this many learner updates old.
    pub policy_lag: usize,
    /// Makes the actor's environments.
    pub env_fn: EnvFn,
    /// This actor's id (its seeds derive from it and `seed`).
    pub actor: u64,
    /// Run seed.
    pub seed: u64,
    /// In-process: `(first version, unrolls per actor per update)`, to act exactly
    /// `policy_lag` updates behind; `None` for a remote actor, which takes the newest.
    pub lockstep: Option<(u64, usize)>,
}

/// An actor's loop: fetch parameters, collect an unroll, send it; until the learner closes
/// the transport or `max_unrolls` are sent.
pub fn run_actor(setup: &ActorSetup, transport: &mut dyn ActorTransport, max_unrolls: Option<u64>) -> Result<u64> {
    let c = setup;
    let seeds = SeedSequence::new(setup.seed).child(&format!("actor-{}", setup.actor));
    let venv = SyncVecEnv::from_fn(c.n_envs, |_| (setup.env_fn)())?;
    let head = PolicyHead::for_space(venv.action_space())?;
    let mut net = ActorCritic::new(venv.obs_dim(), head, &c.net, &mut seeds.rng("unused-init"), c.n_envs, c.n_envs)?;
    let n_params: usize = net.param_sizes().iter().sum();
    let mut collector = UnrollCollector::new(Box::new(venv), mix64(seeds.component_seed("envs")))?;
    let mut rng = seeds.rng("action");
    let mut have: Option<u64> = None;
    let mut sent = 0u64;
    while max_unrolls.is_none_or(|m| sent < m) {
        let at_least = match setup.lockstep {
            Some((first, per_update)) => first + (sent / per_update.max(1) as u64).saturating_sub(c.policy_lag as u64),
            None => 0,
        };
        while have.is_none_or(|h| h < at_least) {
            match transport.params(have, at_least, Duration::from_millis(200))? {
                ParamsPoll::New(version, bytes) => {
                    net.set_flat_params(&Params::decode(&bytes, n_params)?.values)?;
                    have = Some(version);
                }
                ParamsPoll::Unchanged => {}
                ParamsPoll::Closed => return Ok(sent),
            }
        }
        if setup.lockstep.is_none()
            && let ParamsPoll::New(version, bytes) = transport.params(have, 0, Duration::ZERO)?
        {
            net.set_flat_params(&Params::decode(&bytes, n_params)?.values)?;
            have = Some(version);
        }
        let version = have.unwrap_or(0);
        let unroll = collector.collect(&mut net, &mut rng, c.unroll_length, setup.actor, version)?;
        if !transport.send(unroll.encode())? {
            return Ok(sent);
        }
        sent += 1;
    }
    Ok(sent)
}
