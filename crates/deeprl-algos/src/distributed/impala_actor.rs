//! IMPALA's hyperparameters and its actors' side: fetch the learner's parameters, collect an
//! unroll with them, send it; the same loop in an in-process thread and in a `deeprl actor`
//! process. The learner is [`super::impala`].

use deeprl_core::seeding::{SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::schedule::{ScheduleKind, check_schedule};
use crate::distributed::transport::{ActorTransport, refresh_params};
use crate::distributed::unroll::UnrollCollector;
use crate::harness::{AlgoConfig, Result};
use crate::nets::actor_critic::{ActorCritic, NetSpec, PolicyHead};

/// IMPALA's hyperparameters. The defaults (γ 0.98, Adam 1e-3 decaying linearly to 0, 2 actors
/// × 8 envs × 16 steps, one update behind) solve CartPole-v1 in 300k frames on 8 of 8 seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImpalaConfig {
    /// Frame budget when the command line gives none.
    pub total_steps: u64,
    /// Actor threads of an in-process run (a Redis learner starts none; actors join).
    pub n_actors: usize,
    /// Environments each actor steps.
    pub n_envs: usize,
    /// Steps per environment in one unroll (V-trace's n).
    pub unroll_length: usize,
    /// Unrolls in one learner batch (in-process: a multiple of `n_actors`).
    pub batch_unrolls: usize,
    /// In-process: actors act with the parameters this many learner updates old (0: the
    /// learner's current ones, on-policy).
    pub policy_lag: usize,
    /// Discount γ.
    pub gamma: f64,
    /// V-trace ρ̄ (truncation of the importance weights of the TD errors and the policy gradient).
    pub rho_bar: f64,
    /// V-trace c̄ (truncation of the trace coefficients).
    pub c_bar: f64,
    /// Adam learning rate at the start of training.
    pub learning_rate: f64,
    /// `"constant"`, `"linear"` or `"cosine"` from `learning_rate` to `learning_rate_end`.
    pub learning_rate_schedule: ScheduleKind,
    /// Learning rate at the end of training (for a varying schedule).
    pub learning_rate_end: f64,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Hidden widths.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Share one trunk between policy and value.
    pub shared_trunk: bool,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
}

impl Default for ImpalaConfig {
    fn default() -> Self {
        Self {
            total_steps: 300_000,
            n_actors: 2,
            n_envs: 8,
            unroll_length: 16,
            batch_unrolls: 2,
            policy_lag: 1,
            gamma: 0.98,
            rho_bar: 1.0,
            c_bar: 1.0,
            learning_rate: 1e-3,
            learning_rate_schedule: ScheduleKind::Linear,
            learning_rate_end: 0.0,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            shared_trunk: false,
            log_std_init: 0.0,
        }
    }
}

impl AlgoConfig for ImpalaConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_envs == 0 || self.unroll_length == 0 || self.batch_unrolls == 0 {
            return Err("n_envs, unroll_length and batch_unrolls must be at least 1".into());
        }
        if self.n_actors > 64 {
            return Err(format!("n_actors {} is more than 64 threads", self.n_actors));
        }
        if self.n_actors > 0 && !self.batch_unrolls.is_multiple_of(self.n_actors) {
            return Err(format!(
                "batch_unrolls {} must be a multiple of n_actors {} (the learner takes the same number from each)",
                self.batch_unrolls, self.n_actors
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma {} must lie in [0, 1]", self.gamma));
        }
        check_schedule("learning_rate", self.learning_rate, self.learning_rate_end)?;
        for (name, v) in [("rho_bar", self.rho_bar), ("c_bar", self.c_bar)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive and finite, got {v}"));
            }
        }
        for (name, v) in [("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef), ("max_grad_norm", self.max_grad_norm)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.hidden_sizes.contains(&0) || (self.shared_trunk && self.hidden_sizes.is_empty()) {
            return Err(format!("hidden_sizes {:?} must be positive (non-empty with shared_trunk)", self.hidden_sizes));
        }
        Ok(())
    }
}

impl ImpalaConfig {
    /// What an actor of this config needs (`lockstep` as in [`ActorSetup`]).
    pub fn actor_setup(&self, env_fn: EnvFn, actor: u64, seed: u64, lockstep: Option<(u64, usize)>) -> ActorSetup {
        ActorSetup {
            net: self.net_spec(),
            n_envs: self.n_envs,
            unroll_length: self.unroll_length,
            policy_lag: self.policy_lag,
            env_fn,
            actor,
            seed,
            lockstep,
        }
    }

    pub(super) fn net_spec(&self) -> NetSpec {
        NetSpec {
            hidden: self.hidden_sizes.clone(),
            activation: self.activation,
            ortho_init: true,
            log_std_init: self.log_std_init,
            shared: self.shared_trunk,
        }
    }
}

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
        let newest = setup.lockstep.is_none();
        if !refresh_params(transport, &mut have, at_least, newest, n_params, |p| net.set_flat_params(p))? {
            return Ok(sent);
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
