//! `deeprl record`: a trained run's episodes as a demonstrations file for imitation learning
//! (the format of `deeprl_algos::common::demonstrations`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use deeprl_algos::harness::run_dir::CheckpointKind;
use deeprl_algos::imitation::record_from_agent;
use deeprl_algos::registry::{eval_seed, load_agent};

use crate::cmd_train::WhichCheckpoint;

/// Arguments of `deeprl record`.
#[derive(Args)]
pub struct RecordArgs {
    /// A run directory (or a checkpoint folder inside one).
    run: PathBuf,
    /// Episodes to record.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// The demonstrations file to write (safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the first episode (episode i is reset with seed + i). Default: the run's
    /// evaluation seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Which checkpoint of the run.
    #[arg(long, value_enum, default_value_t = WhichCheckpoint::Final)]
    checkpoint: WhichCheckpoint,
    /// Threads for the neural-network layer.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

/// `deeprl record`: runs the agent's deterministic policy and writes what it did.
pub fn record(args: &RecordArgs) -> Result<ExitCode> {
    // SAFETY: called at the start of the command, before this process starts any thread.
    unsafe { deeprl_nn::set_num_threads(args.threads) }.context("--threads")?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let kind = match args.checkpoint {
        WhichCheckpoint::Final => CheckpointKind::Final,
        WhichCheckpoint::Best => CheckpointKind::Best,
    };
    let mut loaded = load_agent(&args.run, kind, crate::gym_env::recorded_env_fn(&args.run)?)?;
    for note in &loaded.notes {
        eprintln!("note: {note}");
    }
    let seed = args.seed.unwrap_or_else(|| eval_seed(loaded.info.as_ref().map_or(0, |i| i.seed)));
    let mut env = (loaded.env_fn)()?;
    let data = record_from_agent(loaded.agent.as_mut(), env.as_mut(), args.episodes, seed, &args.out)?;
    let returns = data.episode_returns();
    let mean = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
    println!(
        "recorded {} episodes ({} steps, mean return {mean:.2}) of {} on {} into {}",
        data.num_episodes(),
        data.len(),
        data.source(),
        data.env_id(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
