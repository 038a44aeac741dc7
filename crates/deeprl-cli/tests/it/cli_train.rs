//! `deeprl train / eval / render / plot / zoo` end to end on tiny runs.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{deeprl, stderr, stdout};

/// A fresh temporary folder for one test.
fn temp(name: &str) -> PathBuf {
    crate::common::temp(&format!("train-{name}"))
}

/// The only run directory under `runs`.
fn only_run(runs: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs).expect("runs dir").map(|e| e.expect("entry").path()).collect();
    assert_eq!(dirs.len(), 1, "expected one run in {}: {dirs:?}", runs.display());
    dirs[0].clone()
}

const TINY: &[&str] = &["--set", "num_envs=2", "--set", "steps_per_batch=500", "--set", "hidden_sizes=[16]"];

fn train_tiny(runs: &Path, steps: &str) -> Output {
    let mut args = vec!["train", "reinforce", "--env", "CartPole-v1", "--steps", steps, "--seed", "3", "--quiet"];
    args.extend_from_slice(TINY);
    args.extend_from_slice(&[
        "--eval-every",
        "1000",
        "--eval-episodes",
        "2",
        "--runs-dir",
        runs.to_str().expect("utf-8"),
    ]);
    deeprl(&args)
}

#[test]
fn train_writes_a_complete_run_that_eval_and_render_use() {
    let runs = temp("complete");
    let out = train_tiny(&runs, "2000");
    assert!(out.status.success(), "train failed: {}", stderr(&out));
    assert!(stderr(&out).contains("using zoo preset for CartPole-v1"), "stderr: {}", stderr(&out));
    let last = stdout(&out).lines().last().unwrap_or_default().to_string();
    let summary: serde_json::Value = serde_json::from_str(&last).expect("the last line is JSON");
    assert_eq!(summary["event"], "done");
    assert_eq!(summary["steps"], 2000);
    let run = only_run(&runs);
    for file in ["config.toml", "metrics.csv", "learning_curve.png", "eval.json", "train.json", "run.json"] {
        assert!(run.join(file).is_file(), "{file} missing from {}", run.display());
    }
    assert!(run.join("checkpoints/final/checkpoint.json").is_file());
    assert!(run.join("checkpoints/best/checkpoint.json").is_file());
    let events = std::fs::read_dir(&run)
        .expect("run dir")
        .filter(|e| e.as_ref().is_ok_and(|e| e.file_name().to_string_lossy().starts_with("events.out.tfevents")))
        .count();
    assert_eq!(events, 1, "one TensorBoard event file");
    let config = std::fs::read_to_string(run.join("config.toml")).expect("config");
    assert!(config.contains("steps_per_batch = 500"), "the override is in config.toml: {config}");

    let run_s = run.to_str().expect("utf-8");
    let eval = deeprl(&["eval", run_s, "--episodes", "3", "--json"]);
    assert!(eval.status.success(), "eval failed: {}", stderr(&eval));
    let report: serde_json::Value = serde_json::from_str(stdout(&eval).trim()).expect("eval JSON");
    assert_eq!(report["returns"].as_array().map(Vec::len), Some(3));
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).expect("eval.json")).expect("JSON");
    assert_eq!(written["returns"], report["returns"], "eval updates eval.json");

    let gif = runs.join("episode.gif");
    let render = deeprl(&["render", run_s, "--gif", gif.to_str().expect("utf-8"), "--checkpoint", "best"]);
    assert!(render.status.success(), "render failed: {}", stderr(&render));
    let bytes = std::fs::read(&gif).expect("gif written");
    assert!(bytes.starts_with(b"GIF89a"), "a GIF file");

    let png = runs.join("curves.png");
    let plot = deeprl(&["plot", run_s, "--out", png.to_str().expect("utf-8")]);
    assert!(plot.status.success(), "plot failed: {}", stderr(&plot));
    assert!(std::fs::read(&png).expect("png").starts_with(b"\x89PNG"));
    let _ = std::fs::remove_dir_all(&runs);
}

#[test]
fn resumed_run_ends_with_the_same_weights_as_an_uninterrupted_one() {
    let (a, b) = (temp("resume-a"), temp("resume-b"));
    assert!(train_tiny(&a, "4000").status.success());
    assert!(train_tiny(&b, "2000").status.success());
    let run_b = only_run(&b);
    let resumed = deeprl(&["train", "--resume", run_b.to_str().expect("utf-8"), "--steps", "4000", "--quiet"]);
    assert!(resumed.status.success(), "resume failed: {}", stderr(&resumed));
    let weights = |run: &Path| std::fs::read(run.join("checkpoints/final/weights.safetensors")).expect("weights");
    let run_a = only_run(&a);
    assert!(weights(&run_a) == weights(&run_b), "final weights differ between resumed and straight runs");
    let returns = |run: &Path| {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).expect("eval.json")).expect("JSON");
        v["returns"].clone()
    };
    assert_eq!(returns(&run_a), returns(&run_b));
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn an_unknown_config_key_lists_the_valid_keys() {
    let runs = temp("bad-key");
    let out = deeprl(&[
        "train",
        "reinforce",
        "--env",
        "CartPole-v1",
        "--set",
        "learning_rat=0.1",
        "--runs-dir",
        runs.to_str().expect("utf-8"),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("unknown config key `learning_rat`"), "{err}");
    assert!(err.contains("did you mean `learning_rate`"), "{err}");
    assert!(err.contains("valid keys:") && err.contains("steps_per_batch") && err.contains("baseline"), "{err}");
    assert_eq!(std::fs::read_dir(&runs).expect("runs").count(), 0, "no run directory for a bad config");
    let _ = std::fs::remove_dir_all(&runs);
}

#[test]
fn an_unknown_algorithm_suggests_the_closest_name() {
    let out = deeprl(&["train", "reinforc", "--env", "CartPole-v1"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("unknown algorithm `reinforc`") && err.contains("did you mean `reinforce`"), "{err}");
}

#[test]
fn impossible_resources_are_refused_naming_the_limit() {
    let runs = temp("resources");
    let runs_s = runs.to_str().expect("utf-8");
    let out = deeprl(&["train", "ppo", "--env", "CartPole-v1", "--threads", "100000", "--runs-dir", runs_s]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("--threads") && err.contains("100000") && err.contains("between 1 and"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let out =
        deeprl(&["train", "dqn", "--env", "CartPole-v1", "--set", "buffer_size=100000000000", "--runs-dir", runs_s]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("buffer_size") && err.contains("available"), "{err}");
}

#[test]
fn a_diverging_run_stops_naming_the_knob_and_keeps_no_broken_final_checkpoint() {
    let runs = temp("diverge");
    let runs_s = runs.to_str().expect("utf-8");
    let args = ["train", "ppo", "--env", "CartPole-v1", "--set", "learning_rate=1e37", "--steps", "4096"];
    let out = deeprl(&[&args[..], &["--quiet", "--eval-every", "0", "--runs-dir", runs_s]].concat());
    assert!(!out.status.success(), "a diverging run succeeded");
    let err = stderr(&out);
    assert!(err.contains("training diverged at step") && err.contains("learning_rate"), "{err}");
    assert!(!only_run(&runs).join("checkpoints/final").exists());
}

#[test]
fn a_corrupt_checkpoint_is_an_error_naming_the_file() {
    let runs = temp("corrupt");
    assert!(train_tiny(&runs, "1000").status.success());
    let run = only_run(&runs);
    let weights = run.join("checkpoints/final/weights.safetensors");
    let mut bytes = std::fs::read(&weights).expect("weights");
    let n = bytes.len();
    bytes[n - 3] ^= 0xff;
    std::fs::write(&weights, &bytes).expect("corrupt the weights");
    let out = deeprl(&["eval", run.to_str().expect("utf-8"), "--episodes", "1"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("weights.safetensors") && err.contains("corrupt"), "{err}");
    let _ = std::fs::remove_dir_all(&runs);
}

#[test]
fn zoo_lists_reinforce_with_its_cartpole_preset() {
    let out = deeprl(&["zoo", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let list: serde_json::Value = serde_json::from_str(&stdout(&out)).expect("JSON");
    let reinforce =
        list.as_array().and_then(|a| a.iter().find(|e| e["algo"] == "reinforce")).expect("reinforce listed");
    assert!(reinforce["presets"].as_array().is_some_and(|p| p.iter().any(|e| e == "CartPole-v1")));
    // The table also names the methods with commands of their own.
    let text = stdout(&deeprl(&["zoo"]));
    for line in ["tabular methods", "planners", "meta-learners (deeprl meta FAMILY"] {
        assert!(text.contains(line), "{line} missing from:\n{text}");
    }
}

/// A run's metrics without wall-clock values (the `time` column and `time/*` keys).
fn metrics_without_time(run: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    text.lines()
        .map(|l| l.split(',').enumerate().filter(|(i, _)| *i != 1).map(|(_, f)| f).collect::<Vec<_>>().join(","))
        .filter(|l| !l.contains(",time/"))
        .collect()
}

#[test]
fn seeds_train_side_by_side_and_each_run_is_the_one_its_seed_gives_alone() {
    let runs = temp("seeds");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = cores.min(2).to_string();
    let common =
        ["train", "ppo", "--env", "CartPole-v1", "--steps", "2048", "--eval-every", "1024", "--eval-episodes", "2"];
    let runs_s = runs.join("together");
    let args =
        [&common[..], &["--seeds", "0..3", "--jobs", &jobs, "--runs-dir", runs_s.to_str().expect("utf-8")]].concat();
    let out = deeprl(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("3 of 3 seeds trained"), "{}", stdout(&out));
    for seed in 0..3 {
        let together: Vec<PathBuf> = std::fs::read_dir(&runs_s)
            .expect("runs")
            .map(|e| e.expect("entry").path())
            .filter(|p| {
                p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&format!("ppo-CartPole-v1-{seed}-")))
            })
            .collect();
        assert_eq!(together.len(), 1, "seed {seed}: {together:?}");
        let alone_dir = runs.join(format!("alone-{seed}"));
        let s = seed.to_string();
        let args = [&common[..], &["--seed", &s, "--runs-dir", alone_dir.to_str().expect("utf-8")]].concat();
        let out = deeprl(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(metrics_without_time(&together[0]), metrics_without_time(&only_run(&alone_dir)), "seed {seed}");
    }
    // More jobs than cores, or a repeated seed, is refused before anything trains.
    let too_many = (cores + 1).to_string();
    let out = deeprl(
        &[&common[..], &["--seeds", "0..4", "--jobs", &too_many, "--runs-dir", runs_s.to_str().expect("utf-8")]]
            .concat(),
    );
    assert!(!out.status.success() && stderr(&out).contains("cores"), "{}", stderr(&out));
    let out = deeprl(&[&common[..], &["--seeds", "1,2,1", "--runs-dir", runs_s.to_str().expect("utf-8")]].concat());
    assert!(!out.status.success() && stderr(&out).contains("appears twice"), "{}", stderr(&out));
}

#[test]
fn stop_at_ends_training_once_an_evaluation_reaches_the_return() {
    let runs = temp("stop-at");
    let runs_s = runs.to_str().expect("utf-8");
    let base = ["train", "ppo", "--env", "CartPole-v1", "--steps", "100000", "--quiet", "--runs-dir", runs_s];
    let with = |extra: &[&str]| deeprl(&[&base[..], extra].concat());
    let out = with(&["--eval-every", "2048", "--eval-episodes", "3", "--stop-at", "150"]);
    assert!(out.status.success(), "train failed: {}", stderr(&out));
    let last = stdout(&out).lines().last().unwrap_or_default().to_string();
    let summary: serde_json::Value = serde_json::from_str(&last).expect("the last line is JSON");
    let steps = summary["steps"].as_u64().expect("steps");
    assert!(steps < 100_000, "stopped at the threshold, not the budget: {summary}");
    assert!(summary["stopped"].as_str().is_some_and(|s| s.contains("150")), "{summary}");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(only_run(&runs).join("train.json")).expect("train.json"))
            .expect("json");
    assert_eq!(info["stop_at"], 150.0);

    for (extra, names) in [
        (&["--eval-every", "0", "--stop-at", "150"][..], "--eval-every"),
        (&["--eval-every", "100", "--stop-at", "NaN"], "finite"),
    ] {
        let out = with(extra);
        assert!(!out.status.success() && stderr(&out).contains(names), "{extra:?}: {}", stderr(&out));
    }
    assert_eq!(std::fs::read_dir(&runs).expect("runs").count(), 1, "refused requests make no run");
}
