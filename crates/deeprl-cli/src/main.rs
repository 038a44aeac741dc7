//! `deeprl`: the command-line tool of the deeprl toolkit.

mod cmd_env;
mod gif_writer;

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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Envs(args) => cmd_env::envs(&args),
        Command::Env(args) => cmd_env::env(&args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
