//! Behaviour fingerprints: a short fixed-seed run of every algorithm the registry trains,
//! through the same path as `deeprl train` (zoo preset, evaluation and checkpoint
//! callbacks, final evaluation), must reproduce its committed `metrics.csv` bit for bit.
//!
//! The fingerprint is every metrics row but wall time (`time` column, `time/*` keys), plus
//! the final evaluation's returns. A refactor that claims to preserve behaviour keeps these
//! files unchanged; a change that is meant to move numbers regenerates them with
//! `DEEPRL_BLESS=1 cargo test --release -p deeprl-algos --test behaviour` (one algorithm's cases:
//! `DEEPRL_BEHAVIOUR_ONLY=ALGO`) and says why in its
//! commit.

use std::path::{Path, PathBuf};

use deeprl_algos::harness::ProgressMode;
use deeprl_algos::harness::metrics::read_metrics;
use deeprl_algos::imitation::{CartPoleExpert, record_from_expert};
use deeprl_algos::registry::{TrainRequest, algorithms, train_request};

/// One fingerprinted run: algorithm, env, step budget, `--set` overrides.
struct Case {
    algo: &'static str,
    env: &'static str,
    steps: u64,
    overrides: &'static [&'static str],
    /// Env options (`--option`), e.g. pixels for the algorithms that learn from images.
    env_options: &'static [(&'static str, &'static str)],
}

const fn case(algo: &'static str, env: &'static str, steps: u64, overrides: &'static [&'static str]) -> Case {
    Case { algo, env, steps, overrides, env_options: &[] }
}

/// Budgets are a few updates' worth: enough that losses, targets and optimiser state move.
const CASES: &[Case] = &[
    case("reinforce", "CartPole-v1", 3000, &[]),
    case("reinforce", "Pendulum-v1", 3000, &[]),
    case("reinforce", "MountainCarSparse-v0", 3000, &["steps_per_batch=1000", "exploration_bonus=rnd"]),
    case("reinforce", "DeepSea-v0", 3000, &["episodes_per_batch=40", "exploration_bonus=counts"]),
    case("dqn", "CartPole-v1", 2000, &["learning_starts=500"]),
    case("dqn", "DeepSea-v0", 1500, &["learning_starts=200"]),
    case("dqn", "MountainCarSparse-v0", 1500, &["learning_starts=200", "exploration_bonus=ex2"]),
    case("soft_q", "MountainCarSparse-v0", 1500, &["learning_starts=200", "exploration_bonus=density"]),
    case("soft_q", "CartPole-v1", 2000, &["learning_starts=500"]),
    case("soft_q", "DeepSea-v0", 1500, &["learning_starts=200"]),
    case("boot_dqn", "DeepSea-v0", 1000, &["n_heads=4"]),
    case("boot_dqn", "MountainCarSparse-v0", 1000, &["n_heads=4", "exploration_bonus=rnd"]),
    case("naf", "Pendulum-v1", 1000, &["learning_starts=400"]),
    case("naf", "PointMaze-v0", 1000, &["learning_starts=400", "exploration_bonus=rnd"]),
    case("cem_q", "Pendulum-v1", 700, &["learning_starts=400"]),
    case(
        "cem_q",
        "PointMaze-v0",
        700,
        &["learning_starts=400", "exploration_bonus=rnd", "intrinsic_anneal_steps=1000"],
    ),
    case("ddpg", "Pendulum-v1", 1000, &["learning_starts=400"]),
    case("td3", "Pendulum-v1", 1000, &["learning_starts=400"]),
    case("td3", "PointMaze-v0", 1000, &["learning_starts=400", "exploration_bonus=counts", "intrinsic_coef=1"]),
    case("sac", "Pendulum-v1", 1000, &["learning_starts=400"]),
    case("sac", "PointMaze-v0", 1000, &["learning_starts=400", "exploration_bonus=rnd", "intrinsic_anneal_steps=2000"]),
    case(
        "pets",
        "Pendulum-v1",
        400,
        &[
            "initial_random_steps=200",
            "train_freq=100",
            "model_epochs=2",
            "horizon=8",
            "population=40",
            "cem_iterations=2",
        ],
    ),
    case(
        "mbpo",
        "Pendulum-v1",
        500,
        &[
            "learning_starts=200",
            "model_train_freq=100",
            "rollouts_per_step=10",
            "gradient_steps=2",
            "batch_size=64",
            "actor_hidden=[32, 32]",
            "critic_hidden=[32, 32]",
            "model_hidden=[32, 32]",
            "ensemble_size=3",
        ],
    ),
    case(
        "model_backprop",
        "Pendulum-v1",
        500,
        &["initial_random_steps=200", "train_freq=100", "policy_updates=5", "horizon=5", "batch_size=16"],
    ),
    case(
        "gps",
        "Pendulum-v1",
        1000,
        &["conditions=2", "ilqr_iterations=3", "init_mpc_horizon=10", "samples=1", "epochs=2", "policy_hidden=[16]"],
    ),
    case(
        "plato",
        "Pendulum-v1",
        500,
        &["fit_every=100", "mpc_horizon=10", "mpc_iterations=2", "epochs=2", "policy_hidden=[16]"],
    ),
    case("ppo", "CartPole-v1", 2048, &[]),
    case("ppo", "Pendulum-v1", 2048, &["n_steps=256"]),
    case("ppo", "DeepSea-v0", 4096, &["n_steps=128"]),
    case("ppo", "MountainCarSparse-v0", 4096, &["n_steps=128", "exploration_bonus=counts"]),
    case("ppo", "PointMaze-v0", 2048, &["n_steps=128", "exploration_bonus=density"]),
    case("a2c", "CartPole-v1", 2000, &[]),
    case("a2c", "DeepSea-v0", 2000, &[]),
    case("a2c", "MountainCarSparse-v0", 2000, &["exploration_bonus=ex2"]),
    case("trpo", "CartPole-v1", 3000, &[]),
    case("trpo", "Pendulum-v1", 3000, &[]),
    case("trpo", "DeepSea-v0", 4096, &["n_steps=512", "batch_size=64"]),
    case("online_ac", "CartPole-v1", 1000, &[]),
    case("online_ac", "MountainCarSparse-v0", 1000, &["exploration_bonus=rnd"]),
    case("diayn", "PointMaze-v0", 1200, &["sac.learning_starts=400", "sac.batch_size=64"]),
    case(
        "skew_fit",
        "PointMaze-v0",
        1200,
        &["sac.learning_starts=400", "sac.batch_size=64", "vae_every=300", "vae_steps=20", "vae_candidates=256"],
    ),
    Case {
        algo: "planet",
        env: "Navigation2D-v0",
        steps: 300,
        overrides: &[
            "seed_episodes=1",
            "updates_per_episode=3",
            "batch_size=4",
            "sequence_length=8",
            "deter_size=8",
            "stoch_size=4",
            "hidden_size=16",
            "embed_size=8",
            "population=20",
            "cem_iterations=2",
            "horizon=4",
        ],
        env_options: &[("pixels", "8")],
    },
    case("bc", "CartPole-v1", 200, &[]),
    case("dagger", "CartPole-v1", 1000, &["initial_labels=250", "labels_per_iteration=250", "bc.gradient_steps=100"]),
    case("gail", "CartPole-v1", 2048, &[]),
    case("gcl", "CartPole-v1", 2048, &[]),
    case("impala", "CartPole-v1", 4096, &[]),
    case("a3c", "CartPole-v1", 4096, &[]),
    case("apex", "CartPole-v1", 4096, &[]),
    case("r2d2", "CartPoleNoVel-v1", 4096, &[]),
];

/// Algorithms whose resume restarts the environments (the actors and workers of IMPALA, A3C,
/// Ape-X and R2D2 own them): resumed, but not compared bit for bit.
const APPROXIMATE_RESUME: &[&str] = &["impala", "a3c", "apex", "r2d2"];

/// Algorithms that read demonstrations, and the config key naming the file.
fn demo_key(algo: &str) -> Option<&'static str> {
    match algo {
        "bc" => Some("dataset"),
        "gail" | "gcl" => Some("demo_path"),
        _ => None,
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-behaviour-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Ten scripted-expert CartPole-v1 episodes, saved where the imitation algorithms read them.
fn cartpole_demos(dir: &Path) -> PathBuf {
    let mut env = deeprl_envs::make("CartPole-v1").unwrap();
    let demos = record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", env.as_mut(), 10, 7).unwrap();
    let path = dir.join("demos.safetensors");
    demos.save(&path).unwrap();
    path
}

/// The fingerprint of one run directory (see the module docs).
fn fingerprint(run: &Path) -> String {
    let rows = read_metrics(&run.join("metrics.csv")).unwrap();
    let mut out = String::from("step,key,value\n");
    for row in rows.iter().filter(|r| !r.key.starts_with("time/")) {
        out.push_str(&format!("{},{},{}\n", row.step, row.key, row.value));
    }
    let eval: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).unwrap()).unwrap();
    out.push_str(&format!("final_eval,returns,{}\n", eval["returns"]));
    out
}

fn run_case(case: &Case, demos: &Path, runs: &Path) -> (String, PathBuf) {
    let mut request = TrainRequest::new(case.algo, case.env);
    request.steps = Some(case.steps);
    request.seed = 0;
    request.runs_dir = runs.to_path_buf();
    request.progress = ProgressMode::Silent;
    request.eval_every = case.steps / 2;
    request.eval_episodes = 2;
    request.checkpoint_every = case.steps / 2;
    request.keep_checkpoints = 0;
    request.overrides = case.overrides.iter().map(|s| s.to_string()).collect();
    request.env_options = deeprl_envs::registry::EnvOptions::from_pairs(case.env_options).unwrap();
    if let Some(key) = demo_key(case.algo) {
        request.overrides.push(format!("{key}={}", demos.display()));
    }
    let outcome = train_request(&request).unwrap_or_else(|e| panic!("{} on {}: {e}", case.algo, case.env));
    (fingerprint(&outcome.run_dir), outcome.run_dir)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// A copy of the finished run `run` as a kill would have left it just after its first
/// periodic checkpoint: later checkpoints (and `final`, and a `best` from later) and
/// `eval.json` gone, `metrics.csv` still holding the rows written after it.
fn interrupted_copy(run: &Path, dest: &Path) -> (PathBuf, u64) {
    copy_dir(run, dest);
    let checkpoints = dest.join("checkpoints");
    let step_of = |dir: &Path| -> u64 {
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("checkpoint.json")).unwrap()).unwrap();
        meta["step"].as_u64().unwrap()
    };
    let mut periodic: Vec<PathBuf> = std::fs::read_dir(&checkpoints)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("step_"))
        .collect();
    periodic.sort_by_key(|p| step_of(p));
    let keep = periodic.first().unwrap_or_else(|| panic!("{}: no periodic checkpoint", run.display()));
    let at = step_of(keep);
    for entry in std::fs::read_dir(&checkpoints).unwrap() {
        let path = entry.unwrap().path();
        if path.join("checkpoint.json").exists() && step_of(&path) > at || path.ends_with("final") {
            std::fs::remove_dir_all(&path).unwrap();
        }
    }
    std::fs::remove_file(dest.join("eval.json")).unwrap();
    (dest.to_path_buf(), at)
}

/// Resumes an interrupted copy of `run` and returns the fingerprint of the finished copy
/// (`None` when the first checkpoint already reached the budget: REINFORCE's whole-episode
/// batches overshoot it, and its kill test checks its resume).
fn resumed_fingerprint(case: &Case, run: &Path, scratch: &Path) -> Option<String> {
    let (copy, at) = interrupted_copy(run, &scratch.join(format!("resumed-{}-{}", case.algo, case.env)));
    if at >= case.steps {
        return None;
    }
    let mut request = TrainRequest::new(case.algo, case.env);
    request.resume = Some(copy.clone());
    request.progress = ProgressMode::Silent;
    train_request(&request).unwrap_or_else(|e| panic!("resuming {} on {}: {e}", case.algo, case.env));
    Some(fingerprint(&copy))
}

fn expected_path(case: &Case) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/behaviour").join(format!("{}-{}.csv", case.algo, case.env))
}

#[test]
fn every_registered_algorithm_has_a_fingerprint() {
    for entry in algorithms() {
        assert!(CASES.iter().any(|c| c.algo == entry.name), "no behaviour fingerprint for `{}`", entry.name);
    }
}

#[test]
fn fixed_seed_runs_reproduce_their_fingerprints() {
    // SAFETY: set before this test's first network operation; every test here uses one thread.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    let dir = scratch("all");
    let demos = cartpole_demos(&dir);
    let bless = std::env::var_os("DEEPRL_BLESS").is_some();
    let mut mismatches = Vec::new();
    let mut resumes_checked = 0;
    // DEEPRL_BEHAVIOUR_ONLY=ALGO runs (or blesses) one algorithm's cases alone.
    let only = std::env::var("DEEPRL_BEHAVIOUR_ONLY").ok();
    let cases: Vec<&Case> = CASES.iter().filter(|c| only.as_deref().is_none_or(|a| a == c.algo)).collect();
    assert!(!cases.is_empty(), "no behaviour case for DEEPRL_BEHAVIOUR_ONLY={only:?}");
    for &case in &cases {
        let (got, run) = run_case(case, &demos, &dir.join("runs"));
        // Exact resume: the run interrupted after its first checkpoint and resumed finishes
        // with the same fingerprint as the uninterrupted one.
        let resumed = resumed_fingerprint(case, &run, &dir).filter(|_| !APPROXIMATE_RESUME.contains(&case.algo));
        resumes_checked += usize::from(resumed.is_some());
        if let Some(resumed) = resumed.filter(|r| *r != got) {
            let line = got.lines().zip(resumed.lines()).position(|(a, b)| a != b).unwrap_or(0);
            mismatches.push(format!(
                "{} on {} resumed: line {}: got `{}`, uninterrupted `{}`",
                case.algo,
                case.env,
                line + 1,
                resumed.lines().nth(line).unwrap_or("<end>"),
                got.lines().nth(line).unwrap_or("<end>")
            ));
        }
        // A fingerprint without training rows would pass vacuously.
        let learned = got.lines().skip(1).any(|l| {
            let key = l.split(',').nth(1).unwrap_or("");
            !(key.starts_with("rollout/") || key.starts_with("eval/") || key == "returns")
        });
        assert!(learned, "{} on {}: no training metrics", case.algo, case.env);
        let path = expected_path(case);
        if bless {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &got).unwrap();
            continue;
        }
        let want = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (bless with DEEPRL_BLESS=1)", path.display()));
        if got != want {
            let line = got.lines().zip(want.lines()).position(|(a, b)| a != b).unwrap_or(0);
            mismatches.push(format!(
                "{} on {}: line {}: got `{}`, want `{}`",
                case.algo,
                case.env,
                line + 1,
                got.lines().nth(line).unwrap_or("<end>"),
                want.lines().nth(line).unwrap_or("<end>")
            ));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    if only.is_none() {
        assert!(
            resumes_checked >= CASES.len() - 2 - APPROXIMATE_RESUME.len(),
            "only {resumes_checked} resumes checked"
        );
    }
    assert!(mismatches.is_empty(), "behaviour changed:\n{}", mismatches.join("\n"));
}

#[cfg(feature = "mujoco")]
#[test]
fn mujoco_runs_resume_bit_for_bit() {
    // MuJoCo envs snapshot their whole simulator data, so these resume exactly too (compared
    // with the uninterrupted run of the same build: no committed file, since libmujoco's
    // floating point is only promised to 1e-13 across machines).
    // SAFETY: set before this test's first network operation; every test here uses one thread.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    let dir = scratch("mujoco");
    let cases = [
        case("ppo", "Hopper-v5", 2048, &["n_steps=256", "n_envs=1", "batch_size=64"]),
        case(
            "sac",
            "HalfCheetah-v5",
            600,
            &["learning_starts=200", "batch_size=64", "actor_hidden=[64, 64]", "critic_hidden=[64, 64]"],
        ),
    ];
    for case in &cases {
        let (got, run) = run_case(case, &dir, &dir.join("runs"));
        let resumed = resumed_fingerprint(case, &run, &dir).expect("a checkpoint before the end");
        let line = got.lines().zip(resumed.lines()).position(|(a, b)| a != b);
        assert!(
            line.is_none() && got.lines().count() == resumed.lines().count(),
            "{} on {} resumed: first difference at line {line:?}",
            case.algo,
            case.env
        );
    }
}
