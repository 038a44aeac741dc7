//! `deeprl tabular`: dynamic programming and tabular TD control on a tabular environment.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use deeprl_algos::tabular::{TabularOptions, run_tabular_with};

use crate::cmd_env::parse_options;

/// Arguments of `deeprl tabular`.
#[derive(Args)]
pub struct TabularArgs {
    /// Algorithm: policy-iteration, value-iteration, soft-value-iteration, q-learning, sarsa, dyna-q
    /// or maxent-irl (a reward learned from `episodes` demonstrations of the optimal policy).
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
