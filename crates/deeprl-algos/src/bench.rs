//! Benchmark suites: the jobs behind `deeprl bench` and BENCHMARKS.md.
//!
//! Two kinds of row:
//! - **training jobs** train a registered algorithm with its zoo preset (exactly what
//!   `deeprl train ALGO --env ID` does) over several seeds and report the training wall-clock
//!   and the final deterministic evaluation, next to the Python reference measured on this
//!   machine (`shared/reference/ANCHORS.md`) and the target the issue tracker set;
//! - **throughput jobs** step a registered environment with uniformly random actions and report
//!   steps per second against Gymnasium's figure: one environment on one thread (what
//!   Gymnasium's figure measures, and what the target applies to), and a vector of
//!   [`VEC_ENVS`] environments stepped by a `ThreadedVecEnv` on [`VEC_WORKERS`] threads.
//!
//! Suites: `envs` (classic-control throughput), `pg` (policy gradients), `value` (Q-learning,
//! DDPG/TD3/SAC), `exploration` (DeepSea: bootstrapped DQN and RND against dithering), `mujoco` (MuJoCo throughput; its learning rows take hours and are marked
//! `long`), `all`.

use std::path::PathBuf;
use std::time::Instant;

use deeprl_core::Action;
use deeprl_core::seeding::rng_from_seed;
use deeprl_core::vec_env::{ThreadedVecEnv, VecEnv};
use serde::Serialize;

use crate::harness::config::closest_key;
use crate::harness::{HarnessError, ProgressMode, Result};
use crate::registry::{TrainRequest, train_request};

/// The benchmark suites, in the order `all` runs them.
pub const SUITES: &[&str] = &["envs", "pg", "value", "model-based", "distributed", "exploration", "mujoco"];

pub mod meta;
mod report;
pub mod robustness;

pub use report::{markdown_table, profile_table, write_json};

/// Environments in the vector of a throughput row's multi-threaded figure.
pub const VEC_ENVS: usize = 8;

/// Worker threads of a throughput row's multi-threaded figure (the build machine's cores).
pub const VEC_WORKERS: usize = 2;

/// A reference figure a row is compared against.
#[derive(Clone, Debug, Serialize)]
pub struct Anchor {
    /// Where the figure comes from, e.g. `SB3 2.9.2 (this machine)`.
    pub source: &'static str,
    /// Training wall-clock in seconds, for training jobs.
    pub seconds: Option<f64>,
    /// Final evaluation return, for training jobs.
    pub eval_return: Option<f64>,
    /// Environment steps per second, for throughput jobs.
    pub steps_per_s: Option<f64>,
}

/// What a row must reach to pass.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Target {
    /// Least median evaluation return.
    pub min_return: Option<f64>,
    /// Most median training seconds.
    pub max_seconds: Option<f64>,
    /// Least steps per second (throughput jobs).
    pub min_steps_per_s: Option<f64>,
}

/// What a row runs.
#[derive(Clone, Debug, Serialize)]
pub enum JobKind {
    /// Train `algo` with its zoo preset for `steps` environment steps.
    Train {
        /// Registered algorithm name.
        algo: &'static str,
        /// Step budget (`None`: the preset's `total_steps`).
        steps: Option<u64>,
        /// Extra `key=value` config overrides.
        overrides: Vec<&'static str>,
        /// Environment options (`key=value`, as `deeprl train --option`).
        env_options: Vec<&'static str>,
    },
    /// IMPALA's learner in this thread with `actors` actor threads, talking over a Redis server
    /// this process starts (loopback, a free port, a password): the transport's cost next to
    /// the in-process rows.
    OverRedis {
        /// Frame budget.
        steps: u64,
        /// Actor threads.
        actors: usize,
    },
    /// Step the environment with random actions for `steps` steps.
    Throughput {
        /// Steps to run (after a short warm-up).
        steps: u64,
    },
}

/// One benchmark row.
#[derive(Clone, Debug, Serialize)]
pub struct BenchJob {
    /// Environment id.
    pub env_id: &'static str,
    /// What to run.
    pub kind: JobKind,
    /// The reference figure, if there is one.
    pub anchor: Option<Anchor>,
    /// The target set by the issue tracker.
    pub target: Target,
    /// Whether the row takes long enough (tens of minutes or more) to be skipped unless asked.
    pub long: bool,
}

impl BenchJob {
    /// A short name: `ppo/CartPole-v1` or `steps/CartPole-v1`.
    pub fn name(&self) -> String {
        match &self.kind {
            JobKind::Train { algo, overrides, .. } if *algo == "impala" => {
                let actors = overrides.iter().find_map(|o| o.strip_prefix("n_actors=")).unwrap_or("2");
                format!("impala, {actors} actor threads/{}", self.env_id)
            }
            JobKind::Train { algo, overrides, env_options, .. } => {
                let mut name = format!("{algo}/{}", self.env_id);
                for option in env_options.iter().chain(overrides) {
                    name.push(' ');
                    name.push_str(option);
                }
                name
            }
            JobKind::OverRedis { actors, .. } => format!("impala over Redis, {actors} actor threads/{}", self.env_id),
            JobKind::Throughput { .. } => format!("steps/{}", self.env_id),
        }
    }
}

const SB3: &str = "SB3 2.9.2, this machine";
const GYM: &str = "Gymnasium 1.4.0, this machine";
const ZOO: &str = "rl-zoo published";

fn sb3(seconds: f64, eval_return: f64) -> Option<Anchor> {
    Some(Anchor { source: SB3, seconds: Some(seconds), eval_return: Some(eval_return), steps_per_s: None })
}

fn zoo(eval_return: f64) -> Option<Anchor> {
    Some(Anchor { source: ZOO, seconds: None, eval_return: Some(eval_return), steps_per_s: None })
}

fn gym(steps_per_s: f64) -> Option<Anchor> {
    Some(Anchor { source: GYM, seconds: None, eval_return: None, steps_per_s: Some(steps_per_s) })
}

fn train(
    algo: &'static str,
    env_id: &'static str,
    steps: Option<u64>,
    anchor: Option<Anchor>,
    target: Target,
) -> BenchJob {
    BenchJob { anchor, ..train_with(algo, env_id, steps, Vec::new(), Vec::new(), target) }
}

/// A training row with config overrides and env options (`key=value`), and no reference.
fn train_with(
    algo: &'static str,
    env_id: &'static str,
    steps: Option<u64>,
    overrides: Vec<&'static str>,
    env_options: Vec<&'static str>,
    target: Target,
) -> BenchJob {
    BenchJob { env_id, kind: JobKind::Train { algo, steps, overrides, env_options }, anchor: None, target, long: false }
}

/// Navigation2D-v0 as PlaNet's CI test sees it: 16×16 grey frames, a point drawn large enough
/// to show in them, a 0.5-wide arena.
const PLANET_REACH: &[&str] = &["pixels=16", "marker=32", "arena=0.5"];

/// Model-based RL version 0.5 (notes §10.1) as PETS overrides: 1,000 random steps, one fit,
/// open-loop plans, one deterministic model.
const LADDER_V05: &[&str] = &[
    "ensemble_size=1",
    "particles=1",
    "sample_next_states=false",
    "initial_random_steps=1000",
    "refit=false",
    "replan_every=25",
];
/// Version 1.0: as 0.5 but refitting on the aggregated data (200 random steps, as PETS).
const LADDER_V10: &[&str] = &["ensemble_size=1", "particles=1", "sample_next_states=false", "replan_every=25"];
/// Version 1.5: as 1.0 but replanning every step (MPC).
const LADDER_V15: &[&str] = &["ensemble_size=1", "particles=1", "sample_next_states=false"];

fn returns(min_return: f64) -> Target {
    Target { min_return: Some(min_return), ..Target::default() }
}

fn throughput(env_id: &'static str, anchor: Option<Anchor>, min_steps_per_s: Option<f64>) -> BenchJob {
    BenchJob {
        env_id,
        kind: JobKind::Throughput { steps: 200_000 },
        anchor,
        target: Target { min_steps_per_s, ..Target::default() },
        long: false,
    }
}

/// The rows of `suite` (one of [`SUITES`] or `all`); an unknown name is an
/// error that suggests the closest.
pub fn suite(name: &str) -> Result<Vec<BenchJob>> {
    let jobs = match name {
        "envs" => vec![
            throughput("CartPole-v1", gym(107_816.0), None),
            throughput("Acrobot-v1", gym(23_138.0), None),
            throughput("MountainCar-v0", gym(73_541.0), None),
            throughput("MountainCarContinuous-v0", None, None),
            throughput("Pendulum-v1", gym(22_315.0), None),
        ],
        "pg" => vec![
            train(
                "ppo",
                "CartPole-v1",
                Some(100_000),
                sb3(26.6, 500.0),
                Target { min_return: Some(500.0), max_seconds: Some(2.7), ..Target::default() },
            ),
            train(
                "a2c",
                "CartPole-v1",
                Some(100_000),
                sb3(12.5, 500.0),
                Target { min_return: Some(500.0), max_seconds: Some(1.25), ..Target::default() },
            ),
            train("trpo", "CartPole-v1", Some(100_000), None, returns(475.0)),
            train("reinforce", "CartPole-v1", Some(200_000), None, returns(475.0)),
            train("online_ac", "CartPole-v1", Some(100_000), None, returns(475.0)),
            train("ppo", "Pendulum-v1", Some(200_000), zoo(-172.2), returns(-250.0)),
            train("ppo", "Acrobot-v1", Some(200_000), zoo(-73.5), returns(-100.0)),
            train("a2c", "Acrobot-v1", Some(100_000), zoo(-83.4), returns(-100.0)),
            train("trpo", "Acrobot-v1", Some(100_000), None, returns(-100.0)),
            train("trpo", "Pendulum-v1", Some(100_000), None, returns(-250.0)),
            train("ppo", "MountainCarContinuous-v0", Some(100_000), zoo(88.3), returns(90.0)),
            train("a2c", "MountainCarContinuous-v0", Some(100_000), None, returns(90.0)),
        ],
        "value" => vec![
            train(
                "dqn",
                "CartPole-v1",
                Some(50_000),
                sb3(55.2, 500.0),
                Target { min_return: Some(500.0), max_seconds: Some(11.0), ..Target::default() },
            ),
            train(
                "td3",
                "Pendulum-v1",
                Some(20_000),
                sb3(94.8, -120.5),
                Target { min_return: Some(-160.0), max_seconds: Some(63.0), ..Target::default() },
            ),
            train(
                "sac",
                "Pendulum-v1",
                Some(20_000),
                sb3(194.1, -122.2),
                Target { min_return: Some(-160.0), max_seconds: Some(129.0), ..Target::default() },
            ),
            train("ddpg", "Pendulum-v1", Some(20_000), zoo(-152.1), returns(-300.0)),
            train("sac", "MountainCarContinuous-v0", Some(50_000), zoo(94.7), returns(90.0)),
            train("soft_q", "CartPole-v1", Some(30_000), None, returns(475.0)),
            train("naf", "Pendulum-v1", Some(15_000), None, returns(-250.0)),
            train("cem_q", "Pendulum-v1", Some(15_000), None, returns(-250.0)),
        ],
        "model-based" => vec![
            // §10.1's ladder on one learned-model code path (one deterministic network unless
            // PETS): v0.5 fits once on random data and executes plans open loop, v1.0 refits
            // and replans after each executed plan, v1.5 replans every step (MPC).
            train_with("pets", "Pendulum-v1", Some(2_000), LADDER_V05.to_vec(), vec![], Target::default()),
            train_with("pets", "Pendulum-v1", Some(2_000), LADDER_V10.to_vec(), vec![], Target::default()),
            train_with("pets", "Pendulum-v1", Some(2_000), LADDER_V15.to_vec(), vec![], Target::default()),
            train("pets", "Pendulum-v1", Some(2_000), None, returns(-250.0)),
            // Version 2.0: the policy learned by backpropagation through the model (§11.2).
            train("model_backprop", "Pendulum-v1", Some(3_000), None, returns(-300.0)),
            // Guided policy search and PLATO (§11.3): iLQR on the known dynamics as the teacher
            // of a policy that is then scored acting alone; LQR's cost on the LQ task is −8.9.
            train("gps", "LinearGaussian-v0", Some(16_000), None, Target::default()),
            train("gps", "Pendulum-v1", Some(64_000), None, returns(-300.0)),
            train("plato", "Pendulum-v1", Some(4_000), None, returns(-250.0)),
            // MBPO against SAC (its defaults) at the same number of real steps.
            train("mbpo", "Pendulum-v1", Some(5_000), None, returns(-200.0)),
            train("sac", "Pendulum-v1", Some(5_000), None, Target::default()),
            // PlaNet (§10.4): planning in the latent space of a model learned from frames alone;
            // the reach task from 16×16 frames (standing still −35.4), and the Pendulum swing-up
            // from 32×32 frames (about 30 minutes a seed, so a long row).
            train_with("planet", "Navigation2D-v0", Some(2_000), vec![], PLANET_REACH.to_vec(), returns(-20.0)),
            BenchJob {
                long: true,
                ..train_with("planet", "Pendulum-v1", Some(20_000), vec![], vec!["pixels=32"], returns(-250.0))
            },
        ],
        "distributed" => {
            let frames = 300_000;
            let impala =
                |overrides| train_with("impala", "CartPole-v1", Some(frames), overrides, vec![], returns(475.0));
            vec![
                impala(vec!["n_actors=2", "batch_unrolls=2"]),
                impala(vec!["n_actors=1", "batch_unrolls=2"]),
                BenchJob {
                    env_id: "CartPole-v1",
                    kind: JobKind::OverRedis { steps: frames, actors: 2 },
                    anchor: None,
                    target: returns(475.0),
                    long: false,
                },
                train("a2c", "CartPole-v1", Some(frames), None, returns(475.0)),
                train("a3c", "CartPole-v1", Some(frames), None, returns(475.0)),
                train("apex", "CartPole-v1", Some(250_000), None, returns(475.0)),
                // The memory task: R2D2 against a feed-forward DQN (its defaults; no preset there).
                train("r2d2", "CartPoleNoVel-v1", Some(150_000), None, returns(400.0)),
                train("dqn", "CartPoleNoVel-v1", Some(150_000), None, returns(400.0)),
            ]
        }
        "exploration" => {
            // DeepSea (bsuite): +1 only for N right moves in a row. Each method against the
            // dithering baseline of its family, on the same budget; target: the greedy policy
            // takes the treasure path (optimal return 0.99).
            let deep_sea = |algo, size, steps, overrides| {
                train_with(algo, "DeepSea-v0", Some(steps), overrides, vec![size], returns(0.9))
            };
            let pixel_sea = |overrides| {
                train_with("dqn", "DeepSea-v0", Some(6_000), overrides, vec!["size=10", "pixels=20"], returns(0.9))
            };
            let sparse_car =
                |bonus| train_with("ppo", "MountainCarSparse-v0", Some(300_000), vec![bonus], vec![], returns(0.9));
            vec![
                deep_sea("boot_dqn", "size=10", 3_000, vec![]),
                // DQN's DeepSea preset (RND on the sampled rewards, ε at 0 after 600 steps)
                // with each bonus and without one.
                deep_sea("dqn", "size=10", 6_000, vec!["exploration_bonus=rnd"]),
                deep_sea("dqn", "size=10", 6_000, vec!["exploration_bonus=counts"]),
                deep_sea("dqn", "size=10", 6_000, vec!["exploration_bonus=ex2"]),
                deep_sea("dqn", "size=10", 6_000, vec!["exploration_bonus=density"]),
                deep_sea("dqn", "size=10", 6_000, vec!["exploration_bonus=none"]),
                deep_sea("dqn", "size=20", 40_000, vec!["intrinsic_anneal_steps=30000"]),
                // The same from DeepSea-10's 20×20 grey render (400 pixels, not the one-hot grid).
                pixel_sea(vec!["exploration_bonus=rnd"]),
                pixel_sea(vec!["exploration_bonus=none"]),
                deep_sea("soft_q", "size=10", 6_000, vec!["exploration_bonus=rnd"]),
                deep_sea("soft_q", "size=10", 6_000, vec!["exploration_bonus=none"]),
                // Size 14 for PPO: on size 10 its dithering finds the treasure by luck on one
                // seed of three.
                deep_sea("ppo", "size=14", 200_000, vec![]),
                deep_sea("ppo", "size=14", 200_000, vec!["exploration_bonus=none"]),
                deep_sea("ppo", "size=14", 200_000, vec!["exploration_bonus=counts"]),
                deep_sea("ppo", "size=14", 200_000, vec!["exploration_bonus=ex2"]),
                deep_sea("ppo", "size=14", 200_000, vec!["exploration_bonus=density"]),
                // Online actor-critic's DeepSea preset (RND on each step's reward).
                deep_sea("online_ac", "size=10", 20_000, vec![]),
                deep_sea("online_ac", "size=10", 20_000, vec!["exploration_bonus=counts"]),
                deep_sea("online_ac", "size=10", 20_000, vec!["exploration_bonus=none"]),
                deep_sea("a2c", "size=14", 200_000, vec!["exploration_bonus=rnd"]),
                deep_sea("a2c", "size=14", 200_000, vec!["exploration_bonus=none"]),
                // REINFORCE's DeepSea preset (SimHash counts as an intrinsic return-to-go).
                deep_sea("reinforce", "size=14", 200_000, vec![]),
                // The same bonus over batches of 280 whole episodes (about 4,000 steps).
                deep_sea("reinforce", "size=14", 200_000, vec!["episodes_per_batch=280"]),
                deep_sea("reinforce", "size=14", 200_000, vec!["exploration_bonus=none"]),
                deep_sea("trpo", "size=14", 200_000, vec![]),
                deep_sea("trpo", "size=14", 200_000, vec!["exploration_bonus=none"]),
                deep_sea("boot_dqn", "size=20", 20_000, vec![]),
                deep_sea(
                    "boot_dqn",
                    "size=20",
                    20_000,
                    vec!["exploration_bonus=counts", "intrinsic_anneal_steps=15000"],
                ),
                deep_sea("ppo", "size=20", 400_000, vec![]),
                train("ppo", "MountainCarSparse-v0", Some(300_000), None, returns(0.9)),
                sparse_car("exploration_bonus=counts"),
                sparse_car("exploration_bonus=ex2"),
                sparse_car("exploration_bonus=density"),
                sparse_car("exploration_bonus=none"),
                // The sparse U maze with continuous actions: SAC's preset (RND, annealed to 0 by
                // 20k steps, γ = 0.95) against the same SAC without the bonus.
                train("sac", "PointMaze-v0", Some(40_000), None, returns(0.9)),
                train_with("sac", "PointMaze-v0", Some(40_000), vec!["exploration_bonus=none"], vec![], returns(0.9)),
            ]
        }
        "mujoco" => {
            let mut jobs = vec![
                throughput("InvertedPendulum-v5", None, None),
                throughput("InvertedDoublePendulum-v5", None, None),
                throughput("Reacher-v5", None, None),
                throughput("Swimmer-v5", None, None),
                throughput("HalfCheetah-v5", gym(12_899.0), Some(40_000.0)),
                throughput("Hopper-v5", None, None),
                throughput("Walker2d-v5", None, None),
                throughput("Ant-v5", None, None),
                throughput("Humanoid-v5", None, None),
                train("ppo", "InvertedPendulum-v5", Some(60_000), None, returns(950.0)),
                // MBPO (§11.4) on the same task, its preset: 5,000 real steps.
                train("mbpo", "InvertedPendulum-v5", Some(5_000), None, returns(950.0)),
            ];
            let mut long = vec![
                train("sac", "HalfCheetah-v5", Some(300_000), zoo(9535.0), returns(5000.0)),
                train("td3", "Hopper-v5", Some(300_000), zoo(3606.0), returns(2500.0)),
                train("ppo", "Hopper-v5", Some(1_000_000), zoo(2410.0), returns(2000.0)),
            ];
            for job in &mut long {
                job.long = true;
            }
            jobs.extend(long);
            jobs
        }
        "all" => {
            let mut jobs = Vec::new();
            for name in SUITES {
                jobs.extend(suite(name)?);
            }
            jobs
        }
        other => {
            let mut names: Vec<String> = SUITES.iter().map(|s| s.to_string()).collect();
            names.push("all".to_string());
            let hint = closest_key(other, &names).map(|s| format!(" (did you mean `{s}`?)")).unwrap_or_default();
            return Err(HarnessError::InvalidArgument(format!(
                "unknown benchmark suite `{other}`{hint}; known: {}",
                names.join(", ")
            )));
        }
    };
    Ok(jobs)
}

/// How a suite is run.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Seeds `0..seeds` for training jobs.
    pub seeds: u64,
    /// Overrides every training job's step budget (for quick checks; the anchors then do not
    /// compare).
    pub steps: Option<u64>,
    /// Overrides every throughput job's step count.
    pub throughput_steps: Option<u64>,
    /// Episodes of the final deterministic evaluation (ANCHORS.md used 20).
    pub eval_episodes: usize,
    /// Folder receiving the run directories.
    pub runs_dir: PathBuf,
    /// Profile each training run ([`deeprl_core::profile`]; [`profile_table`] reports it).
    pub profile: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            seeds: 5,
            steps: None,
            throughput_steps: None,
            eval_episodes: 20,
            runs_dir: PathBuf::from("runs/bench"),
            profile: false,
        }
    }
}

/// One seed of a training job.
#[derive(Clone, Debug, Serialize)]
pub struct SeedResult {
    /// Run seed.
    pub seed: u64,
    /// Seconds of training (no evaluation inside; the final evaluation is not counted).
    pub train_seconds: f64,
    /// Steps trained.
    pub steps: u64,
    /// Mean return of the final deterministic evaluation.
    pub eval_return: f64,
    /// The run directory.
    pub run_dir: PathBuf,
    /// Where the training time went (with [`BenchOptions::profile`]).
    pub profile: Option<deeprl_core::profile::Totals>,
}

/// Throughput of a vector of environments stepped on worker threads.
#[derive(Clone, Debug, Serialize)]
pub struct VecThroughput {
    /// Environments in the vector.
    pub num_envs: usize,
    /// Worker threads stepping them.
    pub workers: usize,
    /// Environment steps per second, all environments together.
    pub steps_per_s: f64,
}

/// A finished row.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    /// The row.
    pub job: BenchJob,
    /// Per-seed results of a training job (empty for throughput jobs).
    pub seeds: Vec<SeedResult>,
    /// Median training seconds over seeds.
    pub median_seconds: Option<f64>,
    /// Median evaluation return over seeds.
    pub median_return: Option<f64>,
    /// Steps per second of a throughput job: one environment on one thread.
    pub steps_per_s: Option<f64>,
    /// Steps per second of a throughput job's vector of [`VEC_ENVS`] environments on
    /// [`VEC_WORKERS`] threads.
    pub vec_steps_per_s: Option<VecThroughput>,
    /// Whether every target of the row was met.
    pub passed: bool,
}

impl BenchResult {
    /// The speed-up over the anchor (its seconds over ours, or our steps/s over its).
    pub fn speedup(&self) -> Option<f64> {
        let anchor = self.job.anchor.as_ref()?;
        match (anchor.seconds, self.median_seconds, anchor.steps_per_s, self.steps_per_s) {
            (Some(theirs), Some(ours), _, _) if ours > 0.0 => Some(theirs / ours),
            (_, _, Some(theirs), Some(ours)) if theirs > 0.0 => Some(ours / theirs),
            _ => None,
        }
    }
}

/// The median of `values` (the mean of the middle two for an even count); `None` if empty.
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    Some(if sorted.len() % 2 == 1 { sorted[mid] } else { 0.5 * (sorted[mid - 1] + sorted[mid]) })
}

/// Runs one row; `on_seed` hears about each finished seed (for progress output).
pub fn run_job(job: &BenchJob, options: &BenchOptions, on_seed: &mut dyn FnMut(&SeedResult)) -> Result<BenchResult> {
    match &job.kind {
        JobKind::Train { .. } | JobKind::OverRedis { .. } => {
            let (algo, steps, overrides, env_options, redis_actors) = match &job.kind {
                JobKind::Train { algo, steps, overrides, env_options } => {
                    (*algo, *steps, overrides.clone(), env_options.clone(), None)
                }
                JobKind::OverRedis { steps, actors } => ("impala", Some(*steps), Vec::new(), Vec::new(), Some(*actors)),
                JobKind::Throughput { .. } => unreachable!("matched above"),
            };
            let steps = &steps;
            let mut seeds = Vec::new();
            deeprl_core::profile::enable(options.profile);
            for seed in 0..options.seeds.max(1) {
                let mut request = TrainRequest::new(algo, job.env_id);
                request.steps = options.steps.or(*steps);
                request.overrides = overrides.iter().map(|s| s.to_string()).collect();
                let pairs: Vec<(&str, &str)> = env_options.iter().filter_map(|o| o.split_once('=')).collect();
                request.env_options = deeprl_envs::registry::EnvOptions::from_pairs(&pairs)?;
                request.seed = seed;
                request.runs_dir = options.runs_dir.clone();
                request.progress = ProgressMode::Silent;
                request.eval_every = 0;
                request.eval_episodes = options.eval_episodes.max(1);
                request.checkpoint_every = 0;
                let outcome = match redis_actors {
                    Some(actors) => train_over_local_redis(request, actors, seed),
                    None => train_request(&request),
                };
                let outcome = outcome.inspect_err(|_| deeprl_core::profile::enable(false))?;
                let result = SeedResult {
                    seed,
                    train_seconds: outcome.summary.wall_time_s,
                    steps: outcome.summary.steps,
                    eval_return: outcome.eval.mean,
                    run_dir: outcome.run_dir,
                    profile: outcome.summary.profile,
                };
                on_seed(&result);
                seeds.push(result);
            }
            deeprl_core::profile::enable(false);
            let secs: Vec<f64> = seeds.iter().map(|s| s.train_seconds).collect();
            let rets: Vec<f64> = seeds.iter().map(|s| s.eval_return).collect();
            let median_seconds = median(&secs);
            let median_return = median(&rets);
            let passed = job.target.min_return.is_none_or(|t| median_return.is_some_and(|r| r >= t))
                && job.target.max_seconds.is_none_or(|t| median_seconds.is_some_and(|s| s <= t));
            let mut job = job.clone();
            if options.steps.is_some_and(|s| Some(s) != *steps) {
                // Another budget than the reference's: its figures no longer compare.
                job.anchor = None;
            }
            Ok(BenchResult {
                job,
                seeds,
                median_seconds,
                median_return,
                steps_per_s: None,
                vec_steps_per_s: None,
                passed,
            })
        }
        JobKind::Throughput { steps } => {
            let steps = options.throughput_steps.unwrap_or(*steps).max(1);
            let steps_per_s = env_throughput(job.env_id, steps)?;
            let vec_steps_per_s = VecThroughput {
                num_envs: VEC_ENVS,
                workers: VEC_WORKERS,
                steps_per_s: vec_env_throughput(job.env_id, VEC_ENVS, VEC_WORKERS, steps)?,
            };
            // The target is Gymnasium's measure: one environment on one thread.
            let passed = job.target.min_steps_per_s.is_none_or(|t| steps_per_s >= t);
            Ok(BenchResult {
                job: job.clone(),
                seeds: Vec::new(),
                median_seconds: None,
                median_return: None,
                steps_per_s: Some(steps_per_s),
                vec_steps_per_s: Some(vec_steps_per_s),
                passed,
            })
        }
    }
}

/// A redis-server this process starts for a benchmark row and stops on drop: loopback, a free
/// port, a password. The binary: `$DEEPRL_REDIS_SERVER`, else `.deps/redis/bin/redis-server`
/// (what `scripts/install-redis.sh` installs), else `redis-server` on PATH.
struct LocalRedis {
    child: std::process::Child,
    url: String,
}

impl LocalRedis {
    fn start() -> Result<Self> {
        let binary = std::env::var_os("DEEPRL_REDIS_SERVER").map(PathBuf::from).unwrap_or_else(|| {
            let local = PathBuf::from(".deps/redis/bin/redis-server");
            if local.exists() { local } else { PathBuf::from("redis-server") }
        });
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| HarnessError::io("127.0.0.1:0", e))?
            .port();
        let password = format!("bench-{}-{}", std::process::id(), deeprl_core::seeding::mix64(port as u64));
        let child = std::process::Command::new(&binary)
            .args(["--port", &port.to_string(), "--bind", "127.0.0.1", "--requirepass", &password])
            .args(["--save", "", "--appendonly", "no"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .map_err(|e| {
                HarnessError::Transport(format!(
                    "starting {} for the Redis rows ({e}); install it with `bash scripts/install-redis.sh`",
                    binary.display()
                ))
            })?;
        let server = Self { child, url: format!("redis://:{password}@127.0.0.1:{port}") };
        let started = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if started.elapsed().as_secs() > 10 {
                return Err(HarnessError::Transport(format!(
                    "{} did not listen on port {port} within 10 s",
                    binary.display()
                )));
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        Ok(server)
    }
}

impl Drop for LocalRedis {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Trains `request` as a Redis learner with `actors` actor threads on a fresh local server.
fn train_over_local_redis(
    mut request: TrainRequest,
    actors: usize,
    seed: u64,
) -> Result<crate::registry::TrainOutcome> {
    let server = LocalRedis::start()?;
    let broker = crate::distributed::BrokerSettings::new(&server.url, "bench")?;
    request.broker = Some(broker.clone());
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..actors)
            .map(|i| {
                let broker = broker.clone();
                scope.spawn(move || {
                    let wait = std::time::Duration::from_secs(30);
                    crate::distributed::run_remote_actor(&broker, i as u64, seed * 100 + i as u64, None, wait)
                })
            })
            .collect();
        let outcome = train_request(&request);
        for h in handles {
            match h.join() {
                Ok(result) => {
                    result?;
                }
                Err(_) => return Err(HarnessError::Transport("a benchmark actor thread panicked".into())),
            }
        }
        outcome
    })
}

/// Steps per second of `env_id` (made through the registry, time limit included) under
/// uniformly random actions drawn each step, resetting at episode ends — the loop
/// `env.step(env.action_space.sample())` that Gymnasium's figure measures.
pub fn env_throughput(env_id: &str, steps: u64) -> Result<f64> {
    let mut env = deeprl_envs::make(env_id)?;
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let space = env.action_space().clone();
    let mut rng = rng_from_seed(0);
    let mut action: Action = space.sample(&mut rng);
    env.reset_into(Some(0), &mut obs)?;
    // Warm-up: page in the model and settle the clock.
    let warmup = (steps / 20).clamp(1, 10_000);
    let mut run = |n: u64, env: &mut Box<dyn deeprl_core::Env>, action: &mut Action| -> Result<()> {
        for _ in 0..n {
            resample(&space, &mut rng, action);
            let out = env.step_into(action, &mut obs)?;
            if out.terminated || out.truncated {
                env.reset_into(None, &mut obs)?;
            }
        }
        Ok(())
    };
    run(warmup, &mut env, &mut action)?;
    let start = Instant::now();
    run(steps, &mut env, &mut action)?;
    let secs = start.elapsed().as_secs_f64().max(1e-9);
    Ok(steps as f64 / secs)
}

/// Steps per second, all environments together, of `num_envs` copies of `env_id` (made
/// through the registry) in a [`ThreadedVecEnv`] on `workers` threads, under uniformly
/// random actions drawn each step on the calling thread, over `steps` environment steps
/// in all (`steps / num_envs` vector steps; same-step auto-reset at episode ends).
pub fn vec_env_throughput(env_id: &str, num_envs: usize, workers: usize, steps: u64) -> Result<f64> {
    let mut venv = ThreadedVecEnv::from_fn(num_envs, workers, |_| deeprl_envs::make(env_id))?;
    let space = venv.action_space().clone();
    let mut rng = rng_from_seed(0);
    let mut actions: Vec<Action> = (0..num_envs.max(1)).map(|_| space.sample(&mut rng)).collect();
    venv.reset(Some(0))?;
    let vector_steps = (steps / num_envs.max(1) as u64).max(1);
    let warmup = (vector_steps / 20).clamp(1, 1_000);
    let mut run = |n: u64, venv: &mut ThreadedVecEnv, actions: &mut [Action]| -> Result<()> {
        for _ in 0..n {
            for action in actions.iter_mut() {
                resample(&space, &mut rng, action);
            }
            venv.step(actions)?;
        }
        Ok(())
    };
    run(warmup, &mut venv, &mut actions)?;
    let start = Instant::now();
    run(vector_steps, &mut venv, &mut actions)?;
    let secs = start.elapsed().as_secs_f64().max(1e-9);
    Ok((vector_steps * num_envs as u64) as f64 / secs)
}

/// Draws a new uniformly random action into `action`, reusing its storage.
fn resample(space: &deeprl_core::Space, rng: &mut deeprl_core::seeding::DeepRng, action: &mut Action) {
    use rand::RngExt;
    match (space, action) {
        (deeprl_core::Space::Discrete(n), Action::Discrete(a)) => *a = rng.random_range(0..*n),
        (deeprl_core::Space::Box(b), Action::Continuous(v)) => {
            for (x, (lo, hi)) in v.iter_mut().zip(b.low.iter().zip(&b.high)) {
                *x = lo + (hi - lo) * rng.random::<f32>();
            }
        }
        (space, action) => *action = space.sample(rng),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn unknown_suite_suggests_the_closest() {
        let err = suite("vlaue").map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("`value`"), "{err}");
    }

    #[test]
    fn every_training_row_names_a_registered_algorithm() {
        let names: Vec<&str> = crate::registry::algorithms().iter().map(|a| a.name).collect();
        for job in suite("all").unwrap_or_default() {
            if let JobKind::Train { algo, .. } = job.kind {
                assert!(names.contains(&algo), "bench row {} names an unregistered algorithm", job.name());
            }
        }
    }

    #[test]
    fn speedup_divides_the_reference_time_by_ours() {
        let job = train("ppo", "CartPole-v1", Some(1), sb3(26.6, 500.0), Target::default());
        let result = BenchResult {
            job,
            seeds: Vec::new(),
            median_seconds: Some(2.66),
            median_return: Some(500.0),
            steps_per_s: None,
            vec_steps_per_s: None,
            passed: true,
        };
        let s = result.speedup().unwrap_or(0.0);
        assert!((s - 10.0).abs() < 1e-9, "{s}");
    }

    #[test]
    fn throughput_counts_steps_over_episode_ends() {
        let rate = env_throughput("CartPole-v1", 2_000).unwrap_or(0.0);
        assert!(rate > 0.0 && rate.is_finite(), "{rate}");
    }

    #[test]
    fn threaded_throughput_steps_every_env_and_names_a_bad_id() {
        // 2,000 CartPole steps over 4 envs on 2 threads: episodes end (and auto-reset) inside.
        let rate = vec_env_throughput("CartPole-v1", 4, 2, 2_000).unwrap_or(0.0);
        assert!(rate > 0.0 && rate.is_finite(), "{rate}");
        let err = vec_env_throughput("CartPole-v9", 4, 2, 10).map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("CartPole-v9"), "{err}");
    }

    #[test]
    fn throughput_table_shows_both_figures() {
        let job = throughput("CartPole-v1", gym(100.0), Some(150.0));
        let result = BenchResult {
            job,
            seeds: Vec::new(),
            median_seconds: None,
            median_return: None,
            steps_per_s: Some(200.0),
            vec_steps_per_s: Some(VecThroughput { num_envs: VEC_ENVS, workers: VEC_WORKERS, steps_per_s: 350.0 }),
            passed: true,
        };
        let table = markdown_table(&[result]);
        assert!(table.contains("| CartPole-v1 | 200 | 350 | 100 | 2.0x | ≥ 150 | yes |"), "{table}");
    }
}
