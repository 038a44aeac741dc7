//! `deeprl bandit`: bandit exploration strategies (notes §17.1) compared by their regret.

use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Args;
use deeprl_algos::exploration::{BanditAgent, BanditReport, BanditStrategy, RewardModel, arm_means, run_bandit};
use deeprl_algos::harness::evaluate::mean_std;
use deeprl_core::seeding::SeedSequence;
use deeprl_envs::registry::make_with_options;
use indicatif::{ProgressBar, ProgressStyle};

use crate::cmd_env::parse_options;

/// Arguments of `deeprl bandit`.
#[derive(Args)]
pub struct BanditArgs {
    /// A bandit environment: BernoulliBandit-v0 or GaussianBandit-v0.
    #[arg(long, default_value = "BernoulliBandit-v0")]
    env: String,
    /// Environment option, e.g. --option k=5 --option seed=3 (the instance). Repeatable.
    #[arg(long = "option", short = 'o', value_name = "KEY=VALUE")]
    options: Vec<String>,
    /// Strategies to compare, comma-separated: epsilon-greedy, ucb, thompson, ids, or all.
    #[arg(long, default_value = "all", value_delimiter = ',')]
    strategy: Vec<String>,
    /// Pulls per run.
    #[arg(long, default_value_t = 10_000)]
    pulls: usize,
    /// Runs per strategy (seeds 0..N of the agent and of the rewards).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// ε of epsilon-greedy.
    #[arg(long, default_value_t = 0.1)]
    epsilon: f64,
    /// Width c of UCB's confidence bonus c·√(2 ln t / N).
    #[arg(long, default_value_t = 1.0)]
    c: f64,
    /// Posterior draws per step of information-directed sampling.
    #[arg(long, default_value_t = 256)]
    samples: usize,
    /// Reward noise assumed by the Gaussian posterior (Gaussian bandits).
    #[arg(long, default_value_t = 1.0)]
    noise_std: f64,
    /// Prior standard deviation of an arm's mean (Gaussian bandits).
    #[arg(long, default_value_t = 1.0)]
    prior_std: f64,
    /// Print one JSON line per strategy instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn bandit(args: &BanditArgs) -> Result<ExitCode> {
    if args.seeds == 0 || args.pulls == 0 {
        bail!("--seeds and --pulls must be at least 1");
    }
    let options = parse_options(&args.options)?;
    let probe = make_with_options(&args.env, &options)?;
    let means = arm_means(probe.as_ref())?;
    // Rewards of 0 or 1 only: a Beta posterior fits; otherwise a Normal one.
    let binary =
        probe.mdp().is_some_and(|mdp| mdp.transitions[0].iter().flatten().all(|t| t.reward == 0.0 || t.reward == 1.0));
    let model = if binary {
        RewardModel::Bernoulli
    } else {
        RewardModel::Gaussian { noise_std: args.noise_std, prior_std: args.prior_std }
    };
    let strategies = strategies(args)?;

    if !args.json {
        let arms: Vec<String> = means.iter().map(|m| format!("{m:.3}")).collect();
        println!(
            "{}: {} arms, means [{}]; {} pulls × {} seeds",
            args.env,
            means.len(),
            arms.join(", "),
            args.pulls,
            args.seeds
        );
        println!("{:<16} {:>22} {:>12} {:>10}", "strategy", "pseudo-regret (±sd)", "best arm", "time");
    }
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(strategies.len() as u64 * args.seeds);
        bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} runs  {msg}")?);
        bar
    };
    for strategy in strategies {
        let started = std::time::Instant::now();
        let mut reports: Vec<BanditReport> = Vec::new();
        for seed in 0..args.seeds {
            bar.set_message(strategy.name());
            let mut env = make_with_options(&args.env, &options)?;
            let seeds = SeedSequence::new(seed);
            let mut agent = BanditAgent::new(means.len(), strategy, model, seeds.component_seed("agent"))?;
            reports.push(run_bandit(env.as_mut(), &mut agent, args.pulls, seeds.env_seed(0))?);
            bar.inc(1);
        }
        let regrets: Vec<f64> = reports.iter().map(BanditReport::final_pseudo_regret).collect();
        let (mean, sd) = mean_std(&regrets);
        let best = reports.iter().map(BanditReport::optimal_fraction).sum::<f64>() / reports.len() as f64;
        let seconds = started.elapsed().as_secs_f64();
        if args.json {
            let line = serde_json::json!({
                "env": args.env, "strategy": strategy.name(), "pulls": args.pulls, "seeds": args.seeds,
                "pseudo_regret_mean": mean, "pseudo_regret_sd": sd, "pseudo_regrets": regrets,
                "best_arm_fraction": best, "seconds": seconds,
            });
            println!("{line}");
        } else {
            bar.suspend(|| {
                println!(
                    "{:<16} {:>22} {:>11.1}% {:>9.2}s",
                    strategy.name(),
                    format!("{mean:.1} ± {sd:.1}"),
                    100.0 * best,
                    seconds
                )
            });
        }
    }
    bar.finish_and_clear();
    Ok(ExitCode::SUCCESS)
}

fn strategies(args: &BanditArgs) -> Result<Vec<BanditStrategy>> {
    let names: Vec<&str> = if args.strategy.iter().any(|s| s == "all") {
        BanditStrategy::NAMES.to_vec()
    } else {
        args.strategy.iter().map(String::as_str).collect()
    };
    names
        .into_iter()
        .map(|name| {
            Ok(match BanditStrategy::parse(name.trim())? {
                BanditStrategy::EpsilonGreedy { .. } => BanditStrategy::EpsilonGreedy { epsilon: args.epsilon },
                BanditStrategy::Ucb { .. } => BanditStrategy::Ucb { c: args.c },
                BanditStrategy::InformationDirected { .. } => {
                    BanditStrategy::InformationDirected { samples: args.samples }
                }
                thompson => thompson,
            })
        })
        .collect()
}
