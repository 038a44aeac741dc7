//! Runs killed with SIGKILL at arbitrary moments (as the OOM killer or a preempted node does)
//! can still be evaluated and resumed: `eval` takes the newest complete checkpoint when `final`
//! is missing, and `--resume` cuts `metrics.csv` (and the event files) back to the checkpoint,
//! torn tail included, and the checkpoint's run-time state (environments mid-episode, replay
//! buffer, unlogged sums) makes the resumed run's metrics equal an uninterrupted run's row for
//! row, on-policy and off-policy alike.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use rand::{RngExt, SeedableRng};

use crate::common::{deeprl, stderr};

/// One algorithm's kill test: a short run with frequent checkpoints.
struct Case {
    algo: &'static str,
    env: &'static str,
    steps: &'static str,
    extra: &'static [&'static str],
    /// Whether a resumed run reproduces the uninterrupted run's metrics exactly.
    exact: bool,
}

const CASES: &[Case] = &[
    Case { algo: "reinforce", env: "CartPole-v1", steps: "60000", extra: &[], exact: true },
    Case { algo: "ppo", env: "CartPole-v1", steps: "40000", extra: &[], exact: true },
    Case { algo: "dqn", env: "CartPole-v1", steps: "8000", extra: &[], exact: true },
    Case { algo: "sac", env: "Pendulum-v1", steps: "700", extra: &["--set", "batch_size=64"], exact: true },
];

fn train_args<'a>(case: &'a Case, runs: &'a str) -> Vec<&'a str> {
    let mut args = vec!["train", case.algo, "--env", case.env, "--steps", case.steps, "--seed", "1", "--quiet"];
    args.extend_from_slice(&["--eval-every", "0", "--checkpoint-every", "500", "--runs-dir", runs]);
    args.extend_from_slice(case.extra);
    args
}

fn only_run(runs: &Path) -> Option<PathBuf> {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs).ok()?.map(|e| e.expect("entry").path()).collect();
    assert!(dirs.len() <= 1, "expected at most one run in {}: {dirs:?}", runs.display());
    dirs.into_iter().next()
}

/// `metrics.csv` without the wall-clock parts (the `time` column and `time/*` rows).
fn metrics_without_time(run: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    text.lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.splitn(4, ',').collect();
            assert_eq!(f.len(), 4, "a metrics row with {} fields: {l:?}", f.len());
            (!f[2].starts_with("time/")).then(|| format!("{},{},{}", f[0], f[2], f[3]))
        })
        .collect()
}

/// Starts a run, kills it with SIGKILL after `delay`, and returns the run directory (if the
/// process got as far as creating one).
fn run_and_kill(case: &Case, runs: &Path, delay: Duration) -> Option<PathBuf> {
    let runs_str = runs.to_str().expect("utf-8");
    let mut child = Command::new(env!("CARGO_BIN_EXE_deeprl"))
        .args(train_args(case, runs_str))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn deeprl train");
    std::thread::sleep(delay);
    // Child::kill sends SIGKILL on Unix: no handler runs, buffers are not flushed.
    let _ = child.kill();
    let _ = child.wait();
    only_run(runs)
}

#[test]
fn runs_killed_at_random_moments_evaluate_and_resume() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
    // Kills that landed mid-run (no `final` yet): the test means nothing without them.
    let mut mid_run = 0;
    for case in CASES {
        let reference = if case.exact {
            let dir = crate::common::temp(&format!("kill-{}-reference", case.algo));
            let out = deeprl(&train_args(case, dir.to_str().expect("utf-8")));
            assert!(out.status.success(), "{}: uninterrupted run failed: {}", case.algo, stderr(&out));
            Some(metrics_without_time(&only_run(&dir).expect("a run")))
        } else {
            None
        };
        for attempt in 0..3 {
            let runs = crate::common::temp(&format!("kill-{}-{attempt}", case.algo));
            let delay = Duration::from_millis(rng.random_range(150..1500));
            let Some(run) = run_and_kill(case, &runs, delay) else { continue };
            let run_s = run.to_str().expect("utf-8");
            let what = format!("{} killed after {delay:?} ({run_s})", case.algo);
            let has_checkpoint = std::fs::read_dir(run.join("checkpoints"))
                .map(|d| d.flatten().any(|e| e.path().join("checkpoint.json").is_file()))
                .unwrap_or(false);

            let eval = deeprl(&["eval", run_s, "--episodes", "1"]);
            assert!(!stderr(&eval).contains("panicked"), "{what}: eval panicked: {}", stderr(&eval));
            if !has_checkpoint {
                assert!(!eval.status.success(), "{what}: eval without a checkpoint succeeded");
                assert!(stderr(&eval).contains("no complete checkpoint"), "{what}: {}", stderr(&eval));
                continue;
            }
            assert!(eval.status.success(), "{what}: eval failed: {}", stderr(&eval));
            if !run.join("checkpoints/final/checkpoint.json").is_file() {
                mid_run += 1;
                assert!(stderr(&eval).contains("using the newest complete one"), "{what}: {}", stderr(&eval));
            }

            let resumed = deeprl(&["train", "--resume", run_s]);
            assert!(resumed.status.success(), "{what}: resume failed: {}", stderr(&resumed));
            if case.exact {
                assert!(stderr(&resumed).contains("; exact"), "{what}: {}", stderr(&resumed));
            }
            let rows = metrics_without_time(&run);
            let last_step: u64 =
                rows.last().and_then(|r| r.split(',').next()).and_then(|s| s.parse().ok()).unwrap_or(0);
            let budget: u64 = case.steps.parse().expect("a step count");
            assert!(last_step >= budget, "{what}: the resumed run stopped at step {last_step}, before {budget}");
            if let Some(reference) = &reference {
                let at = rows.iter().zip(reference).position(|(a, b)| a != b);
                assert!(
                    at.is_none() && rows.len() == reference.len(),
                    "{what}: resumed metrics differ from the uninterrupted run's at row {at:?} \
                     (rows {} vs {}): {:?} vs {:?}",
                    rows.len(),
                    reference.len(),
                    at.map(|i| &rows[i]),
                    at.map(|i| &reference[i]),
                );
            }
            let eval = deeprl(&["eval", run_s, "--episodes", "1"]);
            assert!(eval.status.success(), "{what}: eval after resume failed: {}", stderr(&eval));
            let _ = std::fs::remove_dir_all(&runs);
        }
    }
    assert!(mid_run >= 4, "only {mid_run} kills landed mid-run");
}

/// A finished short PPO run with one periodic checkpoint, cut back as a kill after it would
/// leave it (no `final`); returns the run and that checkpoint.
fn interrupted_ppo_run(name: &str, extra: &[&str]) -> (PathBuf, PathBuf) {
    let runs = crate::common::temp(name);
    let runs_s = runs.to_str().expect("utf-8");
    let mut args = vec!["train", "ppo", "--env", "CartPole-v1", "--steps", "2048", "--quiet", "--runs-dir", runs_s];
    args.extend_from_slice(&["--eval-every", "0", "--checkpoint-every", "1024"]);
    args.extend_from_slice(extra);
    let out = deeprl(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = only_run(&runs).expect("a run");
    std::fs::remove_dir_all(run.join("checkpoints/final")).expect("remove final");
    let checkpoint = std::fs::read_dir(run.join("checkpoints"))
        .expect("checkpoints")
        .flatten()
        .map(|e| e.path())
        .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("step_")))
        .expect("a periodic checkpoint");
    (run, checkpoint)
}

#[test]
fn without_resume_state_a_resume_says_it_is_approximate() {
    let (run, checkpoint) = interrupted_ppo_run("kill-no-state", &["--no-resume-state"]);
    assert!(!checkpoint.join("resume_state.bin").exists());
    let out = deeprl(&["train", "--resume", run.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("approximate, environments restart"), "{}", stderr(&out));
}

#[test]
fn a_corrupt_resume_state_is_refused_naming_the_file_and_changes_nothing() {
    let (run, checkpoint) = interrupted_ppo_run("kill-corrupt-state", &[]);
    let state = checkpoint.join("resume_state.bin");
    let mut bytes = std::fs::read(&state).expect("resume state");
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x5a;
    std::fs::write(&state, &bytes).expect("corrupt it");
    let metrics_before = std::fs::read(run.join("metrics.csv")).expect("metrics");
    let train_before = std::fs::read(run.join("train.json")).expect("train.json");
    let out = deeprl(&["train", "--resume", run.to_str().expect("utf-8")]);
    let err = stderr(&out);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("resume_state.bin") && err.contains("checksum") && err.contains("delete the file"), "{err}");
    assert_eq!(std::fs::read(run.join("metrics.csv")).expect("metrics"), metrics_before);
    assert_eq!(std::fs::read(run.join("train.json")).expect("train.json"), train_before);
    // Following the advice resumes (approximately).
    std::fs::remove_file(&state).expect("delete");
    let out = deeprl(&["train", "--resume", run.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("approximate"), "{}", stderr(&out));
}
