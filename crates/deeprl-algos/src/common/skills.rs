//! A DIAYN run's skill discriminator `q_φ(z | s)`, read back from its run directory as the
//! reward of the tasks it proposes: unsupervised meta-RL (notes §19.4, Gupta et al. 2018)
//! meta-trains on `r_z(s) = log q_φ(z | s) − log p(z)`, one task per skill `z` discovered
//! without any reward (§19.3), before it ever sees a task of interest.
//!
//! Read from the checkpoint alone (the discriminator's weights and the run's config), so a
//! learner of another family uses the skills without DIAYN's agent.

use std::path::{Path, PathBuf};

use deeprl_nn::fast::FastMlp;
use deeprl_nn::{Activation, MlpConfig, MlpInit};

use crate::harness::error::with_context as nn;
use crate::harness::run_dir::{CheckpointKind, RunDir};
use crate::harness::{HarnessError, Result};

/// The discriminator of a DIAYN run, as task rewards.
pub struct SkillDiscriminator {
    net: FastMlp,
    skills: usize,
    state_dim: usize,
    /// The environment the skills were discovered on, with its options.
    pub env_id: String,
    /// The run directory it came from.
    pub source: PathBuf,
}

/// Rows evaluated in one forward pass.
const CHUNK_ROWS: usize = 128;

impl SkillDiscriminator {
    /// The discriminator of the DIAYN run at `run` (its final checkpoint), for states of
    /// `state_dim` values.
    pub fn from_run(run: &Path, state_dim: usize) -> Result<Self> {
        let bad = |what: String| HarnessError::InvalidArgument(format!("{}: {what}", run.display()));
        let dir = RunDir::open(run)?.checkpoint_path(CheckpointKind::Final);
        let (meta, tensors) = deeprl_nn::checkpoint::read_checkpoint_tensors(&dir)
            .map_err(|e| HarnessError::algorithm(format!("reading the skills of {}", run.display()), e))?;
        if meta.algorithm != "diayn" {
            return Err(bad(format!(
                "its checkpoint is {}'s, not DIAYN's (train a DIAYN run with `deeprl train diayn`)",
                meta.algorithm
            )));
        }
        let config: toml::Table = meta.config.parse().map_err(|e| bad(format!("its config: {e}")))?;
        let skills = config.get("skills").and_then(toml::Value::as_integer).filter(|&k| k >= 2);
        let Some(skills) = skills.map(|k| k as usize) else {
            return Err(bad("its config has no `skills` ≥ 2".into()));
        };
        let hidden: Option<Vec<usize>> = config
            .get("discriminator_hidden")
            .and_then(toml::Value::as_array)
            .and_then(|a| a.iter().map(|v| v.as_integer().filter(|&w| w > 0).map(|w| w as usize)).collect());
        let Some(hidden) = hidden else { return Err(bad("its config has no `discriminator_hidden`".into())) };
        // The shape DIAYN builds (continuous/diayn.rs): ReLU hidden layers, logits out.
        let shape = MlpConfig {
            input_dim: state_dim,
            hidden,
            output_dim: skills,
            activation: Activation::Relu,
            output_activation: Activation::Identity,
            init: MlpInit::TorchDefault,
        };
        let mut rng = deeprl_core::seeding::rng_from_seed(0);
        let mut net = nn("building the skill discriminator", FastMlp::new(&shape, &mut rng))?;
        net.load_tensors("discriminator", &tensors)
            .map_err(|e| bad(format!("its discriminator does not fit {state_dim}-value states: {e}")))?;
        Ok(Self { net, skills, state_dim, env_id: meta.env_id, source: run.to_path_buf() })
    }

    /// Number of skills `K` (tasks).
    pub fn skills(&self) -> usize {
        self.skills
    }

    /// `r_z(s) = log q_φ(z | s) + ln K` for each row of `states` (`[n × state_dim]`) into
    /// `out [n]`: the uniform prior's `−log p(z) = ln K` makes a state that tells nothing 0.
    pub fn rewards(&self, states: &[f32], skill: usize, out: &mut [f64]) -> Result<()> {
        let (d, k) = (self.state_dim, self.skills);
        if skill >= k || states.len() != out.len() * d {
            return Err(HarnessError::InvalidArgument(format!(
                "skill rewards: skill {skill} of {k}, {} state values for {} rows of {d}",
                states.len(),
                out.len()
            )));
        }
        let ln_k = (k as f64).ln();
        // A workspace per call: the tasks of a meta-batch share the discriminator across threads.
        let mut ws = nn("the skill discriminator's workspace", self.net.workspace(CHUNK_ROWS))?;
        for (chunk, rewards) in states.chunks(CHUNK_ROWS * d).zip(out.chunks_mut(CHUNK_ROWS)) {
            let logits = nn("the skill discriminator", self.net.forward_ws(chunk, chunk.len() / d, &mut ws))?;
            for (row, r) in logits.chunks_exact(k).zip(rewards.iter_mut()) {
                *r = log_softmax_at(row, skill) + ln_k;
            }
        }
        Ok(())
    }
}

/// `log softmax(logits)[i]`, computed stably.
fn log_softmax_at(logits: &[f32], i: usize) -> f64 {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = logits.iter().map(|&l| (l as f64 - max).exp()).sum();
    logits[i] as f64 - max - sum.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_softmax_matches_the_closed_form_and_survives_large_logits() {
        // log(e^1 / (e^1 + e^2 + e^3)) = 1 − ln(e + e² + e³).
        let want = 1.0 - (1f64.exp() + 2f64.exp() + 3f64.exp()).ln();
        assert!((log_softmax_at(&[1.0, 2.0, 3.0], 0) - want).abs() < 1e-6);
        assert!((log_softmax_at(&[1000.0, 1000.0], 1) - (0.5f64).ln()).abs() < 1e-9);
    }
}
