//! `deeprl`: the command-line tool of the deeprl toolkit.

mod cmd_bandit;
mod cmd_bench;
mod cmd_env;
mod cmd_meta;
mod cmd_plan;
mod cmd_record;
mod cmd_tabular;
mod cmd_train;
mod cmd_vae;
mod gif_writer;
mod gym_env;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Deep reinforcement learning toolkit: environments, planners and agents.
#[derive(Parser)]
#[command(name = "deeprl", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List every registered environment with its spaces, time limit and reward threshold.
    Envs(cmd_env::EnvsArgs),
    /// Run an environment with a random policy, or replay a recording against it.
    Env(cmd_env::EnvArgs),
    /// Control an environment with a planner that uses a copy of the simulator as its model.
    Plan(cmd_plan::PlanArgs),
    /// Train an agent (`deeprl train reinforce --env CartPole-v1`), or resume a run.
    Train(cmd_train::TrainArgs),
    /// Learn from actors that join over Redis (`deeprl learner impala --env CartPole-v1 --redis URL`).
    Learner(cmd_train::LearnerArgs),
    /// Act for a learner over Redis: collect experience with its newest policy, until it finishes.
    Actor(cmd_train::ActorArgs),
    /// Evaluate a trained run's deterministic policy.
    Eval(cmd_train::EvalArgs),
    /// Record a trained run's episodes as an animated GIF.
    Render(cmd_train::RenderArgs),
    /// Plot the learning curves of runs into one PNG.
    Plot(cmd_train::PlotArgs),
    /// List the algorithms and their tuned presets.
    Zoo(cmd_train::ZooArgs),
    /// Record a trained run's episodes as a demonstrations file for imitation learning.
    Record(cmd_record::RecordArgs),
    /// Solve or learn a tabular environment: policy/value iteration, soft VI, Q-learning, SARSA, Dyna-Q.
    Tabular(cmd_tabular::TabularArgs),
    /// Compare bandit exploration strategies (ε-greedy, UCB, Thompson, IDS) by their regret.
    Bandit(cmd_bandit::BanditArgs),
    /// Meta-learn an initialisation that adapts in a few gradient steps (MAML, first-order MAML, Reptile).
    Meta(cmd_meta::MetaArgs),
    /// Train a variational autoencoder of an environment's observations or frames, or a
    /// conditional VAE of its dynamics (notes §12).
    Vae(cmd_vae::VaeArgs),
    /// Run a benchmark suite (envs, pg, value, model-based, distributed, mujoco, all) against the Python references.
    Bench(cmd_bench::BenchArgs),
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so `deeprl envs | head` would panic in `println!` once the reader
    // has gone; with the default disposition the process ends quietly, as other Unix tools do.
    #[cfg(unix)]
    // SAFETY: called first thing in `main`, before any other thread exists; SIG_DFL is a
    // valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    deeprl_nn::retain_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Envs(args) => cmd_env::envs(&args),
        Command::Env(args) => cmd_env::env(&args),
        Command::Plan(args) => cmd_plan::plan(&args),
        Command::Train(args) => cmd_train::train(&args),
        Command::Learner(args) => cmd_train::learner(&args),
        Command::Actor(args) => cmd_train::actor(&args),
        Command::Eval(args) => cmd_train::eval(&args),
        Command::Render(args) => cmd_train::render(&args),
        Command::Plot(args) => cmd_train::plot(&args),
        Command::Zoo(args) => cmd_train::zoo(&args),
        Command::Record(args) => cmd_record::record(&args),
        Command::Tabular(args) => cmd_tabular::tabular(&args),
        Command::Bandit(args) => cmd_bandit::bandit(&args),
        Command::Bench(args) => cmd_bench::bench(&args),
        Command::Meta(args) => cmd_meta::meta(&args),
        Command::Vae(args) => cmd_vae::vae(&args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {}", error_chain(&err));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes, each said once: the library's errors already end with their cause,
/// so a cause whose text is in the message so far is not repeated.
fn error_chain(err: &anyhow::Error) -> String {
    let mut text = err.to_string();
    for cause in err.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
    }
    text
}
