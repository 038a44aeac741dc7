//! `deeprl vae` (notes §12) end to end: a VAE of Pendulum-v1's observations beats the
//! independent per-value baseline on held-out data by a wide margin (the observations lie on a
//! circle, which no product of independent Gaussians describes), and the run directory holds
//! the metrics, weights and the samples plot; bad arguments are refused.

use crate::common::{deeprl, stderr, temp};

#[test]
fn a_vae_of_pendulum_observations_beats_the_independent_baseline() {
    let runs = temp("vae");
    let runs_arg = runs.to_str().expect("utf-8");
    let out = deeprl(&[
        "vae",
        "--env",
        "Pendulum-v1",
        "--steps",
        "1500",
        "--samples",
        "3000",
        "--quiet",
        "--runs-dir",
        runs_arg,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("a JSON report");
    let (elbo, baseline) =
        (report["heldout_elbo"].as_f64().unwrap(), report["baseline_log_likelihood"].as_f64().unwrap());
    // Measured: ELBO −3.53 against −4.55 (1,500 steps); a collapsed posterior scores the baseline.
    assert!(elbo > baseline + 0.5, "held-out ELBO {elbo} against the baseline {baseline}");
    assert!(report["heldout_kl"].as_f64().unwrap() > 1.0, "the posterior carries information: {report}");
    let run = std::path::PathBuf::from(report["run_dir"].as_str().unwrap());
    for file in ["config.json", "metrics.csv", "report.json", "samples.png", "weights/meta.json"] {
        assert!(run.join(file).exists(), "{file} in {}", run.display());
    }
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert!(metrics.contains("train/elbo") && metrics.contains("heldout/elbo"), "{metrics}");
    for (args, expected) in [
        (vec!["--env", "Pendulum-v1", "--model", "pixels"], "observations, frames or dynamics"),
        (vec!["--env", "Pendulum-v1", "--model", "frames", "--frame-size", "2"], "--frame-size"),
        (vec!["--env", "Pendulum-v1", "--samples", "5"], "at least 20 samples"),
        (vec!["--env", "CartPole-v2"], "CartPole-v2"),
    ] {
        let mut all = vec!["vae", "--steps", "10", "--runs-dir", runs_arg];
        all.extend(args);
        let out = deeprl(&all);
        assert!(!out.status.success(), "{all:?} should fail");
        assert!(stderr(&out).contains(expected), "{all:?}: {}", stderr(&out));
    }
    std::fs::remove_dir_all(&runs).ok();
}
