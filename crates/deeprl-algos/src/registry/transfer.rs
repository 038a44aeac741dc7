//! `deeprl train ALGO --env TARGET --init-from RUN`: forward transfer (notes §15.1).
//!
//! The source run's policy is first scored on the target as it is (0-shot, when its networks fit
//! the target's spaces), then a fresh agent for the target takes every layer of the source that
//! fits (`common::transfer`: by name and shape, heads of another shape and `--reinit` layers
//! stay fresh, optimiser state starts anew) and fine-tunes from there. The source's resolved
//! config is the new run's default config (under `--config` and `--set`), since layers only
//! transfer between networks of the same widths. What happened is written to `transfer.json`.
//!
//! Domain randomisation (§15.1c, `--randomize NAME=LOW:HIGH`) wraps a run's environments in
//! deeprl-core's `DomainRandomization`; the ranges go into `train.json` so evaluation, resume
//! and rendering rebuild the same distribution, and each training episode's parameters go into
//! `randomization.csv`.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::common::EnvFn;
use crate::common::transfer::{WeightTransfer, transfer_weights};
use crate::harness::evaluate::{EvalReport, evaluate_agent};
use crate::harness::run_dir::{CheckpointKind, resolve_checkpoint, write_atomic, write_json_atomic};
use crate::harness::{Agent, HarnessError, Result};
use deeprl_core::Env;
use deeprl_core::wrappers::{DomainRandomization, ParameterRange, SharedParameterLog};

/// File in a run directory recording what `--init-from` transferred.
pub const TRANSFER_FILE: &str = "transfer.json";

/// The run (or checkpoint) weights are transferred from.
#[derive(Clone, Debug)]
pub struct TransferSource {
    /// Its checkpoint folder (`best` of a run, else `final`, else the newest).
    pub checkpoint: PathBuf,
    /// Which checkpoint was taken instead of `best`, when it was.
    pub note: Option<String>,
    /// The environment it was trained on.
    pub env_id: String,
    /// Its resolved config.
    pub config: toml::Table,
}

impl TransferSource {
    /// The checkpoint `path` names (a run directory or a checkpoint folder), checked to hold an
    /// `algo` agent.
    pub fn open(path: &Path, algo: &str) -> Result<Self> {
        let resolved = resolve_checkpoint(path, CheckpointKind::Best)?;
        if resolved.meta.algo != algo {
            return Err(HarnessError::InvalidArgument(format!(
                "--init-from {}: a {} run; weights transfer between runs of one algorithm (deeprl train {} --init-from ...)",
                path.display(),
                resolved.meta.algo,
                resolved.meta.algo
            )));
        }
        let meta = deeprl_nn::read_checkpoint_meta(&resolved.checkpoint)
            .map_err(|e| HarnessError::algorithm("reading the --init-from checkpoint", e))?;
        let config: toml::Table = meta.config.parse().map_err(|e: toml::de::Error| {
            HarnessError::parse(resolved.checkpoint.join(deeprl_nn::checkpoint::META_FILE), e.to_string())
        })?;
        Ok(Self { checkpoint: resolved.checkpoint, note: resolved.note, env_id: meta.env_id, config })
    }
}

/// What `transfer.json` records.
#[derive(Clone, Debug, Serialize)]
pub struct TransferRecord {
    /// The source checkpoint folder.
    pub source: String,
    /// The environment the source was trained on.
    pub source_env: String,
    /// The source policy on the target before any fine-tuning, when its networks fit.
    pub zero_shot: Option<EvalReport>,
    /// Why there is no 0-shot score, when there is none.
    pub zero_shot_skipped: Option<String>,
    /// The layers copied and left fresh.
    pub weights: WeightTransfer,
}

/// How the transferred agent is built and scored.
pub struct TransferPlan<'a> {
    /// The source.
    pub source: &'a TransferSource,
    /// Layers (or tensors) to leave freshly initialised.
    pub reinit: &'a [String],
    /// Makes the target's training environments.
    pub env_fn: &'a EnvFn,
    /// Makes the target's evaluation environment.
    pub eval_env_fn: &'a EnvFn,
    /// Episodes of the 0-shot evaluation, and the seed of the first.
    pub episodes: usize,
    /// Seed of the first 0-shot episode.
    pub seed: u64,
    /// A folder that does not exist yet, for the scratch checkpoint (removed after).
    pub scratch: PathBuf,
}

/// Why an agent of `own`'s spaces cannot act on `other` as it is, if it cannot: the kinds or sizes
/// of the spaces differ.
pub fn space_mismatch(own: &dyn Env, other: &dyn Env) -> Option<String> {
    let (o, a) = (own.observation_space(), own.action_space());
    let (p, b) = (other.observation_space(), other.action_space());
    // Bounds may differ (a policy scales its actions to the env's bounds); kinds and sizes not.
    let layout = |s: &deeprl_core::Space| (std::mem::discriminant(s), s.flat_dim(), s.one_hot_dim());
    (layout(o) != layout(p) || layout(a) != layout(b)).then(|| {
        format!(
            "trained on {} (observations {o}, actions {a}), but {} has observations {p}, actions {b}",
            own.spec().id,
            other.spec().id
        )
    })
}

/// Scores the source on the target (with `load_source`, which checks the spaces), then rebuilds
/// `fresh` with the source's fitting layers (through `load`, the algorithm's own loader). Runs
/// before the new run directory exists, so a refused transfer leaves nothing behind.
pub fn initialise_from<A: Agent>(
    plan: &TransferPlan<'_>,
    fresh: A,
    load: impl FnOnce(&Path, &EnvFn) -> Result<A>,
    load_source: impl FnOnce(&Path, &EnvFn) -> Result<Box<dyn Agent>>,
) -> Result<(A, TransferRecord)> {
    let (zero_shot, zero_shot_skipped) = match load_source(&plan.source.checkpoint, plan.eval_env_fn) {
        Ok(mut source_agent) => {
            let mut env = (plan.eval_env_fn)()?;
            (Some(evaluate_agent(env.as_mut(), source_agent.as_mut(), plan.episodes, plan.seed)?), None)
        }
        Err(e) => (None, Some(e.to_string())),
    };
    let scratch = &plan.scratch;
    let _ = std::fs::remove_dir_all(scratch);
    let rebuilt = fresh.save(scratch).and_then(|()| {
        drop(fresh);
        let weights = transfer_weights(&plan.source.checkpoint, scratch, plan.reinit)?;
        Ok((load(scratch, plan.env_fn)?, weights))
    });
    let _ = std::fs::remove_dir_all(scratch);
    let (agent, weights) = rebuilt?;
    let record = TransferRecord {
        source: plan.source.checkpoint.display().to_string(),
        source_env: plan.source.env_id.clone(),
        zero_shot,
        zero_shot_skipped,
        weights,
    };
    Ok((agent, record))
}

impl TransferRecord {
    /// Writes `transfer.json` into the run directory `run`.
    pub fn write(&self, run: &Path) -> Result<()> {
        write_json_atomic(&run.join(TRANSFER_FILE), self)
    }

    /// One line for the user: what came over and the 0-shot score.
    pub fn summary(&self) -> String {
        let fresh: Vec<&str> = self.weights.fresh.iter().map(|(n, _)| n.as_str()).collect();
        let fresh = if fresh.is_empty() { String::new() } else { format!(", fresh: {}", fresh.join(", ")) };
        let zero = match &self.zero_shot {
            Some(r) => format!("0-shot on {}: {:.2} ± {:.2}", r.env_id, r.mean, r.std),
            None => "no 0-shot score (the spaces differ)".to_string(),
        };
        format!(
            "init from {} ({}): {} tensors copied{fresh}; {zero}",
            self.source,
            self.source_env,
            self.weights.copied.len()
        )
    }
}

/// File in a run directory with each training episode's randomised parameters.
pub const RANDOMIZATION_FILE: &str = "randomization.csv";

/// `env_fn`'s environments with `ranges` resampled every episode (`env_fn` itself without
/// ranges), with the draw appended to each observation when `context` (a contextual policy,
/// notes §15.2) and to `log` when given.
pub fn randomized_env_fn(
    env_fn: &EnvFn,
    ranges: &[ParameterRange],
    context: bool,
    log: Option<SharedParameterLog>,
) -> EnvFn {
    if ranges.is_empty() {
        return env_fn.clone();
    }
    let (inner, ranges) = (env_fn.clone(), ranges.to_vec());
    std::sync::Arc::new(move || {
        let env = DomainRandomization::new(inner()?, ranges.clone())?;
        let env = if context { env.with_context()? } else { env };
        Ok(Box::new(match &log {
            Some(log) => env.with_log(log.clone()),
            None => env,
        }) as Box<dyn Env>)
    })
}

/// Parses `NAME=LOW:HIGH` (or `NAME=VALUE`) specifications.
pub fn parse_ranges(specs: &[String]) -> Result<Vec<ParameterRange>> {
    specs
        .iter()
        .map(|s| s.parse::<ParameterRange>().map_err(|e| HarnessError::InvalidArgument(format!("--randomize {e}"))))
        .collect()
}

/// Appends the episodes of `log` to the run's `randomization.csv` (header: `episode` and the
/// parameter names), rewriting it whole so a kill never leaves half a file.
pub fn write_parameter_log(run: &Path, ranges: &[ParameterRange], log: &SharedParameterLog) -> Result<()> {
    use std::fmt::Write as _;
    let path = run.join(RANDOMIZATION_FILE);
    let mut text = match std::fs::read_to_string(&path) {
        Ok(old) => old,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let names: Vec<&str> = ranges.iter().map(|r| r.name.as_str()).collect();
            format!("episode,{}\n", names.join(","))
        }
        Err(e) => return Err(HarnessError::io(&path, e)),
    };
    let start = text.lines().count().saturating_sub(1);
    let rows = log.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    for (i, row) in rows.iter().enumerate() {
        let values: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
        let _ = writeln!(text, "{},{}", start + i, values.join(","));
    }
    write_atomic(&path, text.as_bytes())
}
