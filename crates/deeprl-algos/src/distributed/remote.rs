//! A remote actor (`deeprl actor`): joins a run on a broker and works for its learner, as
//! the learner's published spec says (an IMPALA actor sending unrolls, or an A3C worker
//! sending gradients, an Ape-X actor sending prioritized transitions, or an R2D2 actor
//! sending prioritized sequences).

use std::sync::Arc;
use std::time::Duration;

use deeprl_envs::registry::EnvOptions;

use crate::common::EnvFn;
use crate::distributed::a3c::{A3cConfig, run_worker};
use crate::distributed::apex::{ApexConfig, run_apex_actor};
use crate::distributed::broker::BrokerSettings;
use crate::distributed::impala::ImpalaConfig;
use crate::distributed::impala_actor::run_actor;
use crate::distributed::r2d2::{R2d2Config, run_r2d2_actor};
use crate::distributed::redis_actor::RedisActor;
use crate::harness::config::ConfigBuilder;
use crate::harness::{HarnessError, Result};

/// Joins the run `broker.run` (waiting up to `wait` for its learner), builds environments and
/// networks from the learner's spec, and sends unrolls or gradients until the learner
/// finishes (or `max_messages` are sent). Returns the number sent.
pub fn run_remote_actor(
    broker: &BrokerSettings,
    actor: u64,
    seed: u64,
    max_messages: Option<u64>,
    wait: Duration,
) -> Result<u64> {
    let (mut transport, spec) = RedisActor::connect(broker, wait)?;
    let env_id = spec.env_id.clone();
    let options = EnvOptions::from_pairs(&spec.env_options)?;
    let env_fn: EnvFn = Arc::new(move || deeprl_envs::registry::make_with_options(&env_id, &options));
    let options_text: Vec<String> = spec.env_options.iter().map(|(k, v)| format!("{k}={v}")).collect();
    if !options_text.is_empty() {
        eprintln!("actor {actor}: environment options {}", options_text.join(" "));
    }
    let source = "the learner's config";
    match spec.algo.as_str() {
        "impala" => {
            let config: ImpalaConfig = ConfigBuilder::new()?.toml_str(&spec.config, source)?.build()?;
            eprintln!(
                "actor {actor}: IMPALA run `{}` on {}, {} envs × {} steps an unroll",
                broker.run, spec.env_id, config.n_envs, config.unroll_length
            );
            run_actor(&config.actor_setup(env_fn, actor, seed, None), &mut transport, max_messages)
        }
        "a3c" => {
            let config: A3cConfig = ConfigBuilder::new()?.toml_str(&spec.config, source)?.build()?;
            eprintln!(
                "actor {actor}: A3C run `{}` on {}, {} envs × {} steps a gradient",
                broker.run, spec.env_id, config.n_envs, config.n_steps
            );
            run_worker(&config, &env_fn, actor, seed, None, &mut transport, max_messages)
        }
        "apex" => {
            let config: ApexConfig = ConfigBuilder::new()?.toml_str(&spec.config, source)?.build()?;
            eprintln!(
                "actor {actor}: Ape-X run `{}` on {}, {} envs × {} steps a message, ε = {:.4}",
                broker.run,
                spec.env_id,
                config.n_envs,
                config.unroll_length,
                config.actor_epsilon(actor)
            );
            run_apex_actor(&config, &env_fn, actor, seed, None, &mut transport, max_messages)
        }
        "r2d2" => {
            let config: R2d2Config = ConfigBuilder::new()?.toml_str(&spec.config, source)?.build()?;
            eprintln!(
                "actor {actor}: R2D2 run `{}` on {}, {} envs × {} steps a message, sequences of {}, ε = {:.4}",
                broker.run,
                spec.env_id,
                config.n_envs,
                config.unroll_length,
                config.sequence_length(),
                config.actor_epsilon(actor)
            );
            run_r2d2_actor(&config, &env_fn, actor, seed, None, &mut transport, max_messages)
        }
        other => Err(HarnessError::InvalidArgument(format!(
            "run `{}` trains `{other}`, which has no remote actors (impala, a3c, apex and r2d2 do)",
            broker.run
        ))),
    }
}
