//! `deeprl bench robustness`: domain randomisation against training on the nominal simulator
//! (notes §15.1c). Both policies are trained with the same algorithm, budget and seeds, then
//! scored at fixed points across the randomised range: the claim is that the randomised one
//! holds up where the nominal one fails.

use std::path::{Path, PathBuf};
use std::time::Instant;

use deeprl_core::wrappers::ParameterRange;
use serde::Serialize;

use crate::harness::evaluate::evaluate_agent;
use crate::harness::plot::plot_lines;
use crate::harness::run_dir::CheckpointKind;
use crate::harness::{HarnessError, ProgressMode, Result};
use crate::registry::transfer::randomized_env_fn;
use crate::registry::{TrainRequest, eval_seed, load_agent, registry_env_fn, train_request};

/// One robustness comparison.
#[derive(Clone, Debug, Serialize)]
pub struct RobustnessSetup {
    /// Algorithm (its zoo preset for the env).
    pub algo: String,
    /// Environment id.
    pub env_id: String,
    /// The parameter randomised in training.
    pub range: String,
    /// The values the policies are scored at.
    pub grid: Vec<f64>,
    /// Training steps of each policy.
    pub steps: u64,
}

impl Default for RobustnessSetup {
    /// PPO on CartPole-v1 with the pole's half-length drawn from [0.25, 2.5] (nominal 0.5): the
    /// nominal policy drops poles of twice its own length within 20 steps.
    fn default() -> Self {
        Self {
            algo: "ppo".into(),
            env_id: "CartPole-v1".into(),
            range: "length=0.25:2.5".into(),
            grid: vec![0.25, 0.5, 1.0, 1.5, 2.0, 2.5],
            steps: 200_000,
        }
    }
}

impl RobustnessSetup {
    /// The comparison for `env_id`: CartPole-v1's pole length ([`Default`]), or PPO on
    /// InvertedPendulum-v5 with the cart motor's force scaled by `gain_scale` in [0.05, 1]: the
    /// nominal policy drops the pole at a tenth of the force.
    pub fn for_env(env_id: &str) -> Result<Self> {
        match env_id {
            "CartPole-v1" => Ok(Self::default()),
            "InvertedPendulum-v5" => Ok(Self {
                algo: "ppo".into(),
                env_id: env_id.into(),
                range: "gain_scale=0.1:1".into(),
                grid: vec![0.1, 0.15, 0.2, 0.3, 0.5, 1.0],
                steps: 100_000,
            }),
            other => Err(HarnessError::InvalidArgument(format!(
                "bench robustness has no setup for `{other}` (it has CartPole-v1 and InvertedPendulum-v5; \
                 `deeprl train ALGO --env ID --randomize NAME=LOW:HIGH` then `deeprl eval RUN --randomize NAME=V` \
                 compares any other)"
            ))),
        }
    }
}

/// Scores of both policies at each grid value, one per seed.
#[derive(Clone, Debug, Serialize)]
pub struct RobustnessReport {
    /// What was compared.
    pub setup: RobustnessSetup,
    /// `nominal[i][s]`: the nominal policy of seed `s` at `grid[i]`.
    pub nominal: Vec<Vec<f64>>,
    /// The same for the randomised policy.
    pub randomized: Vec<Vec<f64>>,
    /// Training seconds of each (summed over seeds).
    pub train_seconds: (f64, f64),
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Trains both policies for `seeds` seeds under `runs_dir` and scores each over `episodes`
/// evaluation episodes at every grid value.
pub fn run(setup: &RobustnessSetup, seeds: u64, episodes: usize, runs_dir: &Path) -> Result<RobustnessReport> {
    let range: ParameterRange = setup.range.parse()?;
    let mut scores =
        [vec![vec![0.0; seeds as usize]; setup.grid.len()], vec![vec![0.0; seeds as usize]; setup.grid.len()]];
    let mut seconds = [0.0, 0.0];
    for seed in 0..seeds {
        for (k, randomize) in [vec![], vec![range.clone()]].into_iter().enumerate() {
            let mut request = TrainRequest::new(&setup.algo, &setup.env_id);
            request.seed = seed;
            request.steps = Some(setup.steps);
            request.runs_dir = runs_dir.to_path_buf();
            request.progress = ProgressMode::Silent;
            request.eval_every = 0;
            request.checkpoint_every = 0;
            request.randomize = randomize;
            let start = Instant::now();
            let run: PathBuf = train_request(&request)?.run_dir;
            seconds[k] += start.elapsed().as_secs_f64();
            for (i, &value) in setup.grid.iter().enumerate() {
                let fixed = ParameterRange { name: range.name.clone(), low: value, high: value };
                let env_fn =
                    randomized_env_fn(&registry_env_fn(&setup.env_id, &Default::default()), &[fixed], false, None);
                let mut loaded = load_agent(&run, CheckpointKind::Final, Some(env_fn.clone()))?;
                let mut env = env_fn()?;
                let report = evaluate_agent(env.as_mut(), loaded.agent.as_mut(), episodes, eval_seed(seed))?;
                scores[k][i][seed as usize] = report.mean;
            }
        }
    }
    let [nominal, randomized] = scores;
    Ok(RobustnessReport { setup: setup.clone(), nominal, randomized, train_seconds: (seconds[0], seconds[1]) })
}

impl RobustnessReport {
    /// The markdown table of BENCHMARKS.md: mean return over seeds at each grid value.
    pub fn markdown(&self) -> String {
        let name = self.setup.range.split('=').next().unwrap_or_default();
        let mut out =
            format!("| {name} | nominal training | randomised training ({}) |\n|---|---|---|\n", self.setup.range);
        for (i, value) in self.setup.grid.iter().enumerate() {
            out.push_str(&format!("| {value} | {:.1} | {:.1} |\n", mean(&self.nominal[i]), mean(&self.randomized[i])));
        }
        out.push_str(&format!(
            "| mean over the grid | {:.1} | {:.1} |\n",
            mean(&self.nominal.iter().map(|s| mean(s)).collect::<Vec<_>>()),
            mean(&self.randomized.iter().map(|s| mean(s)).collect::<Vec<_>>())
        ));
        out
    }

    /// Both policies' mean return across the grid as a PNG.
    pub fn plot(&self, out: &Path) -> Result<()> {
        let line = |scores: &[Vec<f64>]| self.setup.grid.iter().zip(scores).map(|(&x, s)| (x, mean(s))).collect();
        let seeds = self.nominal.first().map_or(0, Vec::len);
        let series = vec![
            ("trained on the nominal env".to_string(), line(&self.nominal)),
            (format!("trained with {}", self.setup.range), line(&self.randomized)),
        ];
        let title = format!("{} on {}: mean return over {seeds} seeds", self.setup.algo, self.setup.env_id);
        let name = self.setup.range.split('=').next().unwrap_or("parameter");
        plot_lines(&series, &title, (name, "evaluation return"), out)
    }
}
