//! `deeprl tabular`: dynamic programming and tabular TD control on a tabular environment.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use deeprl_algos::harness::config::ConfigBuilder;
use deeprl_algos::tabular::{TabularOptions, run_tabular_with};
use deeprl_algos::value::fqi::{FittedMethod, FqiConfig, run_fitted_tabular};

use crate::cmd_env::parse_options;

/// Arguments of `deeprl tabular`.
#[derive(Args)]
pub struct TabularArgs {
    /// Algorithm: policy-iteration, value-iteration, soft-value-iteration, q-learning, sarsa, dyna-q,
    /// maxent-irl (a reward learned from `episodes` demonstrations of the optimal policy),
    /// fitted-q-iteration or fitted-value-iteration (fqi / fvi: a neural Q or V on one-hot states,
    /// `--set iterations=N --set hidden_sizes=[64]`, scored against value iteration), or
    /// empowerment (each state's n-step empowerment, `--set horizon=N`: exact by Blahut–Arimoto and
    /// by the variational bound learned from samples).
    algorithm: String,
    /// A tabular environment: FrozenLake-v1, CliffWalking-v1, Taxi-v4, GridWorld-v0, the bandits.
    #[arg(long)]
    env: String,
    /// Environment option, e.g. --option map_name=8x8 --option is_slippery=false. Repeatable.
    #[arg(long = "option", short = 'o', value_name = "KEY=VALUE")]
    options: Vec<String>,
    /// Algorithm option, e.g. --set gamma=0.95 --set episodes=2000
    /// --set exploration=epsilon:linear:1:0.05:1000 --set planning-steps=20. Repeatable.
    #[arg(long = "set", short = 's', value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print the whole report (values, policy, learning curve) as JSON.
    #[arg(long)]
    json: bool,
}

pub fn tabular(args: &TabularArgs) -> Result<ExitCode> {
    let env_options = parse_options(&args.options)?;
    if args.algorithm == "empowerment" {
        return empowerment(args, &env_options);
    }
    if let Some(method) = FittedMethod::from_name(&args.algorithm) {
        return fitted(args, method, &env_options);
    }
    let mut options = TabularOptions::default();
    for pair in &args.set {
        let (key, value) = pair.split_once('=').with_context(|| format!("--set {pair}: expected KEY=VALUE"))?;
        options.set(key, value)?;
    }
    let report = run_tabular_with(&args.algorithm, &args.env, &env_options, &options)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.summary());
        let policy: Vec<String> = report.policy.iter().map(ToString::to_string).collect();
        if policy.len() <= 100 {
            println!("greedy policy (action per state): {}", policy.join(" "));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `deeprl tabular fitted-q-iteration` / `fitted-value-iteration` (notes §6.3): `--set` takes
/// the keys of [`FqiConfig`] and `seed`, `samples-per-pair` (outcome draws of a random
/// transition, FQI) and `eval-episodes`.
fn fitted(
    args: &TabularArgs,
    method: FittedMethod,
    env_options: &deeprl_envs::options::EnvOptions,
) -> Result<ExitCode> {
    let (mut seed, mut samples, mut eval_episodes) = (0u64, 300usize, 10usize);
    let mut builder = ConfigBuilder::<FqiConfig>::new()?;
    for pair in &args.set {
        let (key, value) = pair.split_once('=').with_context(|| format!("--set {pair}: expected KEY=VALUE"))?;
        let count = || value.trim().parse::<usize>().with_context(|| format!("--set {pair}: expected a whole number"));
        match key.trim().replace('_', "-").as_str() {
            "seed" => seed = count()? as u64,
            "samples-per-pair" => samples = count()?,
            "eval-episodes" => eval_episodes = count()?,
            _ => builder = builder.set(pair)?,
        }
    }
    let config = builder.build()?;
    let mut env = deeprl_envs::registry::make_with_options(&args.env, env_options)?;
    let report = run_fitted_tabular(method, env.as_mut(), &config, samples, eval_episodes, seed)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.summary());
        if report.policy.len() <= 100 {
            let policy: Vec<String> = report.policy.iter().map(ToString::to_string).collect();
            println!("greedy policy (action per state): {}", policy.join(" "));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `deeprl tabular empowerment`: every state's `horizon`-step empowerment (notes §19.1), exact
/// and by the variational bound.
fn empowerment(args: &TabularArgs, env_options: &deeprl_envs::options::EnvOptions) -> Result<ExitCode> {
    use deeprl_algos::exploration::information::{channel_capacity, sequence_channel, variational_empowerment};
    use rand::SeedableRng;
    let (mut horizon, mut seed) = (1usize, 0u64);
    for pair in &args.set {
        let (key, value) = pair.split_once('=').with_context(|| format!("--set {pair}: expected KEY=VALUE"))?;
        let parsed = value.parse().with_context(|| format!("--set {key}={value}: expected a whole number"))?;
        match key {
            "horizon" => horizon = parsed as usize,
            "seed" => seed = parsed,
            _ => anyhow::bail!("--set {key}: empowerment takes horizon and seed"),
        }
    }
    let env = deeprl_envs::registry::make_with_options(&args.env, env_options)?;
    let mdp =
        env.mdp().with_context(|| format!("{} has no transition table (a tabular environment is needed)", args.env))?;
    let mut rng = deeprl_core::seeding::DeepRng::seed_from_u64(seed);
    let mut rows = Vec::with_capacity(mdp.n_states);
    for state in 0..mdp.n_states {
        let channel = sequence_channel(mdp, state, horizon)?;
        let (exact, _) = channel_capacity(&channel, 1e-9)?;
        let bound = variational_empowerment(&channel, (2000, 64, 4000), 0.5, &mut rng)?;
        rows.push(serde_json::json!({"state": state, "empowerment": exact, "variational_bound": bound.bound}));
        if !args.json {
            println!(
                "state {state:>4}: empowerment {exact:.4} nats, variational bound {:.4} ± {:.4}",
                bound.bound, bound.std_error
            );
        }
    }
    if args.json {
        println!("{}", serde_json::json!({"env": args.env, "horizon": horizon, "states": rows}));
    }
    Ok(ExitCode::SUCCESS)
}
