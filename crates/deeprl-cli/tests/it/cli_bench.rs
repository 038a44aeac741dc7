//! `deeprl bench` end to end on tiny budgets (speed itself is never asserted in tests).

use std::path::PathBuf;

use crate::common::deeprl;

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-cli-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Runs `deeprl bench pg --only ARGS…` with its runs and JSON under `dir`; returns the printed
/// table and the JSON results.
fn bench_pg_row(dir: &std::path::Path, only_and_args: &[&str]) -> (String, serde_json::Value) {
    let (json, runs) = (dir.join("bench.json"), dir.join("runs"));
    let mut args = vec!["bench", "pg", "--only"];
    args.extend_from_slice(only_and_args);
    args.extend_from_slice(&["--runs-dir", runs.to_str().expect("utf-8 path")]);
    args.extend_from_slice(&["--json", json.to_str().expect("utf-8 path")]);
    let out = deeprl(&args);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let results = serde_json::from_str(&std::fs::read_to_string(&json).expect("json written")).expect("valid json");
    (text(&out.stdout), results)
}

#[test]
fn throughput_rows_print_a_table_against_gymnasium() {
    let out = deeprl(&["bench", "envs", "--only", "CartPole", "--throughput-steps", "2000"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    assert!(table.contains("| CartPole-v1 |"), "{table}");
    assert!(table.contains("107816"), "the Gymnasium reference is shown: {table}");
    assert!(!table.contains("Acrobot"), "--only filters rows: {table}");
}

#[test]
fn a_training_row_trains_each_seed_and_writes_json() {
    let dir = temp("train");
    let runs = dir.join("runs");
    let (_, results) = bench_pg_row(&dir, &["a2c/CartPole", "--steps", "2000", "--seeds", "2", "--eval-episodes", "2"]);
    let seeds = results[0]["seeds"].as_array().expect("seeds array");
    assert_eq!(seeds.len(), 2);
    assert_eq!(seeds[1]["seed"], 1);
    assert_eq!(seeds[0]["steps"], 2000);
    // The budget differs from the reference job's, so no speed-up is claimed.
    assert!(results[0]["job"]["anchor"].is_null(), "{results}");
    assert_eq!(std::fs::read_dir(&runs).expect("runs").count(), 2, "one run directory per seed");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unknown_suite_is_an_error_with_a_suggestion() {
    let out = deeprl(&["bench", "vlaue"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("did you mean `value`"), "{}", text(&out.stderr));
}

#[test]
fn a_filter_matching_nothing_is_an_error() {
    let out = deeprl(&["bench", "pg", "--only", "no-such-row"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("no row of suite `pg` matches"), "{}", text(&out.stderr));
}

#[test]
fn robustness_names_its_tasks_and_env_belongs_to_it_alone() {
    let out = deeprl(&["bench", "robustness", "--env", "Hopper-v5"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("CartPole-v1 and InvertedPendulum-v5"), "{err}");
    let out = deeprl(&["bench", "pg", "--env", "InvertedPendulum-v5"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("`deeprl bench robustness` only"), "{}", text(&out.stderr));
}

#[test]
fn the_meta_suite_tables_every_method_over_seeds_with_a_plot() {
    let dir = temp("meta");
    let (json, plot) = (dir.join("meta.json"), dir.join("meta.png"));
    let out = deeprl(&[
        "bench",
        "meta",
        "--seeds",
        "2",
        "--steps",
        "2",
        "--eval-episodes",
        "2",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    for row in ["| Maml (2 seeds) |", "| FirstOrder (2 seeds) |", "| Pretrained (2 seeds) |"] {
        assert!(table.contains(row), "{row} missing:\n{table}");
    }
    for row in ["| Semicircle (2 seeds) |", "| Square (2 seeds) |"] {
        assert!(table.contains(row), "PEARL's {row} missing:\n{table}");
    }
    for row in ["| rl2 (2 seeds) |", "| thompson (2 seeds) |", "| ucb (2 seeds) |", "| uniform (2 seeds) |"] {
        assert!(table.contains(row), "{row} missing:\n{table}");
    }
    let value: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = &value["navigation"];
    assert_eq!(rows.as_array().map(Vec::len), Some(3));
    assert_eq!(rows[0]["returns"].as_array().map(Vec::len), Some(2), "one curve per seed");
    assert_eq!(value["pearl"][0]["returns"][1].as_array().map(Vec::len), Some(3), "PEARL's episodes 1 to 3");
    assert_eq!(value["bandit"][0]["regret"].as_array().map(Vec::len), Some(2), "RL²'s regret per seed");
    assert!(std::fs::metadata(&plot).unwrap().len() > 1000);
}

#[test]
fn profile_reports_where_each_seeds_training_time_went() {
    let dir = temp("profile");
    let args = ["ppo/CartPole", "--steps", "4096", "--seeds", "1", "--eval-episodes", "1", "--profile"];
    let (table, results) = bench_pg_row(&dir, &args);
    let header = "| job | train s | env | forward | backward | optimizer | buffer | logging | other |";
    assert!(table.contains(header), "{table}");
    let profile = &results[0]["seeds"][0]["profile"];
    let seconds: Vec<f64> = profile["seconds"].as_array().expect("seconds").iter().filter_map(|v| v.as_f64()).collect();
    let calls: Vec<u64> = profile["calls"].as_array().expect("calls").iter().filter_map(|v| v.as_u64()).collect();
    let train = results[0]["seeds"][0]["train_seconds"].as_f64().expect("train seconds");
    // The preset steps 8 CartPoles together (512 vector steps in 4,096), acts with a forward
    // pass per vector step, and updates 16 rollouts × 20 epochs × 1 minibatch, each a backward
    // pass and an Adam step of the policy and of the value network.
    assert_eq!(calls[0], 512 + 1, "vector steps and the first reset: {profile}");
    assert!(calls[1] >= 512 && calls[2] >= 640 && calls[3] >= 640, "{profile}");
    assert!(seconds.iter().all(|&s| s >= 0.0) && seconds.iter().sum::<f64>() <= train, "{profile} vs {train}");
    // `deeprl train --profile` prints the same phases and writes them beside the run.
    let runs = dir.join("train-runs");
    let runs = runs.to_str().expect("utf-8 path");
    let out = deeprl(&[
        "train",
        "ppo",
        "--env",
        "CartPole-v1",
        "--steps",
        "4096",
        "--quiet",
        "--profile",
        "--runs-dir",
        runs,
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let line = text(&out.stdout).lines().last().unwrap_or_default().to_string();
    let done: serde_json::Value = serde_json::from_str(&line).expect("a JSON summary line");
    assert_eq!(done["profile"]["phases"]["env"]["calls"], 513, "{done}");
    let run = PathBuf::from(done["run_dir"].as_str().expect("run_dir"));
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("profile.json")).expect("profile.json")).expect("json");
    assert_eq!(written, done["profile"]);
    let out = deeprl(&["train", "ppo", "--env", "CartPole-v1", "--seeds", "0..2", "--profile"]);
    assert!(!out.status.success() && text(&out.stderr).contains("--profile"), "{}", text(&out.stderr));
    // Without --profile nothing is recorded.
    let plain =
        deeprl(&["bench", "pg", "--only", "ppo/CartPole", "--steps", "2048", "--seeds", "1", "--eval-episodes", "1"]);
    assert!(plain.status.success() && !text(&plain.stdout).contains("| job | train s | env |"));
    let _ = std::fs::remove_dir_all(&dir);
}
