//! The `deeprl envs` and `deeprl env` commands, run as a user would.

use std::path::PathBuf;
use std::process::{Command, Output};

use crate::common::deeprl;

fn golden(name: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deeprl-envs/tests/data/golden").join(name);
    p.to_string_lossy().into_owned()
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

#[test]
fn envs_lists_every_classic_env_with_limits() {
    let out = deeprl(&["envs"]);
    assert!(out.status.success(), "{}", text(&out));
    let s = text(&out);
    for id in ["CartPole-v1", "Acrobot-v1", "MountainCar-v0", "MountainCarContinuous-v0", "Pendulum-v1", "Taxi-v4"] {
        assert!(s.contains(id), "{id} missing from:\n{s}");
    }
    let json = deeprl(&["envs", "--json"]);
    let parsed: serde_json::Value = serde_json::from_slice(&json.stdout).expect("valid JSON");
    let cartpole = parsed.as_array().unwrap().iter().find(|e| e["id"] == "CartPole-v1").unwrap();
    assert_eq!(cartpole["max_episode_steps"], 500);
    assert_eq!(cartpole["reward_threshold"], 475.0);
}

#[test]
fn random_policy_statistics_and_gif() {
    let dir = std::env::temp_dir().join(format!("deeprl-cli-env-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let gif = dir.join("cartpole.gif");
    let out =
        deeprl(&["env", "CartPole-v1", "--episodes", "5", "--seed", "3", "--quiet", "--gif", gif.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(summary["episodes"], 5);
    let mean = summary["mean_return"].as_f64().unwrap();
    // A random CartPole policy lasts about 22 steps; reward is 1 per step.
    assert!((8.0..100.0).contains(&mean), "mean return {mean}");
    assert_eq!(summary["mean_return"], summary["mean_length"]);
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    // Same seed, same statistics.
    let again = deeprl(&["env", "CartPole-v1", "--episodes", "5", "--seed", "3", "--quiet"]);
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(again["mean_return"], summary["mean_return"]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn replay_matches_recordings_and_fails_on_a_mismatch() {
    for (id, file) in [("CartPole-v1", "CartPole-v1.json"), ("Pendulum-v1", "Pendulum-v1.json")] {
        let out = deeprl(&["env", id, "--replay", &golden(file)]);
        assert!(out.status.success(), "{}", text(&out));
        assert!(text(&out).contains("4 of 4 episodes match") || text(&out).contains("8 of 8 episodes match"));
    }
    // Pendulum with another gravity must not match the recording.
    let out = deeprl(&["env", "Pendulum-v1", "--option", "g=9.81", "--replay", &golden("Pendulum-v1.json")]);
    assert!(!out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("MISMATCH"), "{}", text(&out));
}

#[test]
fn unknown_ids_and_options_are_clear_errors() {
    let out = deeprl(&["env", "CartPole-v2"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("did you mean CartPole-v1"), "{}", text(&out));
    let out = deeprl(&["env", "Pendulum-v1", "--option", "gravity=3"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("unknown option `gravity`"), "{}", text(&out));
    let out = deeprl(&["env", "CartPole-v1", "--replay", "/nonexistent/file.json"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("/nonexistent/file.json"), "{}", text(&out));
}

#[cfg(unix)]
#[test]
fn a_reader_that_stops_early_ends_the_listing_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    // `deeprl envs | head -0`: the reader is gone before the first line is written.
    let mut child = Command::new(env!("CARGO_BIN_EXE_deeprl"))
        .arg("envs")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the deeprl binary runs");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("deeprl ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.signal(), Some(13), "ended by SIGPIPE, as other Unix tools: {:?}", out.status);
}

/// Every golden recording shipped with the project, replayed from the command line as a user
/// would (`deeprl env ID --replay FILE`), matches within the tolerance the CLI states.
#[test]
fn every_golden_recording_matches_from_the_cli() {
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deeprl-envs/tests/data/golden");
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(&golden).unwrap().map(|e| e.unwrap().path()).collect();
    if cfg!(feature = "mujoco") {
        files.extend(std::fs::read_dir(golden.join("mujoco")).unwrap().map(|e| e.unwrap().path()));
    }
    let mut replayed = 0;
    for file in files.iter().filter(|f| f.extension().is_some_and(|e| e == "json")) {
        // `FrozenLake-v1-map_name=4x4-is_slippery=False.json`: the id, then its options.
        let stem = file.file_stem().unwrap().to_string_lossy().into_owned();
        let mut parts = stem.split('-').peekable();
        let mut id = String::new();
        while let Some(part) = parts.next_if(|p| !p.contains('=')) {
            id = if id.is_empty() { part.to_string() } else { format!("{id}-{part}") };
        }
        let mut args = vec!["env".to_string(), id.clone(), "--replay".into(), file.display().to_string()];
        for option in parts {
            args.extend(["--option".to_string(), option.to_string()]);
        }
        let out = Command::new(env!("CARGO_BIN_EXE_deeprl")).args(&args).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let err = String::from_utf8_lossy(&out.stderr);
        if err.contains("holds a transition table") {
            continue; // toy-text recordings are transition tables, checked by deeprl-envs.
        }
        assert!(out.status.success(), "{id}: {text}{err}");
        assert!(text.contains("tolerance: observations within") && !text.contains("MISMATCH"), "{id}: {text}");
        replayed += 1;
    }
    // The five classic-control tasks and the nine MuJoCo tasks (the toy-text files are tables).
    let expected = if cfg!(feature = "mujoco") { 14 } else { 5 };
    assert_eq!(replayed, expected, "golden files replayed");
}
