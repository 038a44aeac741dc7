//! Transfer (notes §15.1) end to end: domain randomisation makes a CartPole policy robust to the
//! pole's length, `eval --randomize/--env` scores a policy elsewhere, and `--init-from` scores
//! it 0-shot and fine-tunes from its layers.

use std::path::{Path, PathBuf};

use crate::common::{deeprl, stderr, temp};

/// Trains PPO on CartPole-v1 (its zoo preset) with `extra` arguments; returns the run directory.
fn train(runs: &Path, extra: &[&str]) -> PathBuf {
    let mut args = vec!["train", "ppo", "--env", "CartPole-v1", "--quiet", "--eval-every", "0"];
    args.extend_from_slice(&["--runs-dir", runs.to_str().expect("utf-8")]);
    args.extend_from_slice(extra);
    let out = deeprl(&args);
    assert!(out.status.success(), "train {extra:?} failed: {}", stderr(&out));
    let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
    let done: serde_json::Value = serde_json::from_str(&line).expect("a JSON summary line");
    PathBuf::from(done["run_dir"].as_str().expect("run_dir"))
}

/// The mean return of `run`'s final policy over 10 episodes of CartPole-v1 with `args`.
fn eval(run: &Path, args: &[&str]) -> f64 {
    let mut all = vec!["eval", run.to_str().expect("utf-8"), "--json", "--episodes", "10"];
    all.extend_from_slice(args);
    let out = deeprl(&all);
    assert!(out.status.success(), "eval {args:?} failed: {}", stderr(&out));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("a JSON report");
    report["mean"].as_f64().expect("mean")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("readable")).expect("JSON")
}

#[test]
fn randomised_pole_lengths_make_a_robust_policy_and_init_from_fine_tunes_the_nominal_one() {
    let runs = temp("transfer");
    let nominal = train(&runs, &["--steps", "100000"]);
    let robust = train(&runs, &["--steps", "200000", "--randomize", "length=0.25:2.5"]);
    // The nominal policy balances its own pole and drops a longer one; the randomised one
    // balances both (seed 0: 500 / 18 / 20 against 498 / 492 / 494).
    assert!(eval(&nominal, &[]) >= 475.0);
    for length in ["length=1.5", "length=2"] {
        let (n, r) = (eval(&nominal, &["--randomize", length]), eval(&robust, &["--randomize", length]));
        assert!(n < 100.0 && r > 400.0, "{length}: nominal {n}, randomised {r}");
    }
    // The run records its ranges (evaluation rebuilds them) and every training episode's draw.
    assert_eq!(json(&robust.join("train.json"))["randomize"][0], "length=0.25:2.5");
    let log = std::fs::read_to_string(robust.join("randomization.csv")).expect("randomization.csv");
    let lengths: Vec<f64> = log.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    assert!(lengths.len() > 500 && lengths.iter().all(|l| (0.25..2.5).contains(l)), "{} rows", lengths.len());
    assert!(!nominal.join("randomization.csv").exists());

    // Fine-tuning the nominal policy on the long pole: 0-shot it fails, 10k steps later it beats
    // a run from scratch with the same budget (seed 0: 350 against 122).
    let budget = ["--steps", "10000", "--randomize", "length=1.5"];
    let from = nominal.to_str().expect("utf-8");
    let tuned = train(&runs, &[&budget[..], &["--init-from", from]].concat());
    let scratch = train(&runs, &budget);
    let record = json(&tuned.join("transfer.json"));
    assert_eq!(record["weights"]["copied"].as_array().map(Vec::len), Some(12), "{record}");
    let zero_shot = record["zero_shot"]["mean"].as_f64().expect("a 0-shot score");
    let (tuned_score, scratch_score) = (
        json(&tuned.join("eval.json"))["mean"].as_f64().unwrap(),
        json(&scratch.join("eval.json"))["mean"].as_f64().unwrap(),
    );
    assert!(
        zero_shot < 100.0 && tuned_score > scratch_score + 100.0,
        "0-shot {zero_shot}, tuned {tuned_score}, scratch {scratch_score}"
    );
}

#[test]
fn transfer_across_spaces_keeps_the_fitting_layers_and_refusals_say_why() {
    let runs = temp("transfer-spaces");
    let source = train(&runs, &["--steps", "2000"]);
    let from = source.to_str().expect("utf-8");
    // Acting directly on Acrobot (6 observations, 3 actions) is refused naming both spaces.
    let out = deeprl(&["eval", from, "--env", "Acrobot-v1"]);
    let err = stderr(&out);
    assert!(!out.status.success() && err.contains("Discrete(2)") && err.contains("Discrete(3)"), "{err}");
    // Fine-tuning there keeps the hidden layers; the first layers and the policy head start fresh.
    let mut args = vec!["train", "ppo", "--env", "Acrobot-v1", "--steps", "2000", "--quiet", "--eval-every", "0"];
    args.extend_from_slice(&["--eval-episodes", "1", "--init-from", from, "--runs-dir", runs.to_str().unwrap()]);
    let out = deeprl(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let run =
        std::fs::read_dir(&runs).unwrap().map(|e| e.unwrap().path()).find(|p| p.to_string_lossy().contains("Acrobot"));
    let record = json(&run.expect("an Acrobot run").join("transfer.json"));
    let fresh: Vec<&str> =
        record["weights"]["fresh"].as_array().unwrap().iter().map(|f| f[0].as_str().unwrap()).collect();
    assert_eq!(fresh, ["pi.0.weight", "pi.2.bias", "pi.2.weight", "vf.0.weight"]);
    assert!(record["zero_shot"].is_null() && record["zero_shot_skipped"].as_str().unwrap().contains("Acrobot-v1"));
    // Frozen layers come over and stay as they came; the others train.
    let frozen_runs = runs.join("frozen");
    let mut args = vec!["train", "ppo", "--env", "Acrobot-v1", "--steps", "4000", "--quiet", "--eval-every", "0"];
    args.extend_from_slice(&["--eval-episodes", "1", "--init-from", from, "--runs-dir", frozen_runs.to_str().unwrap()]);
    args.extend_from_slice(&["--set", r#"frozen_layers=["pi.1", "vf"]"#]);
    let out = deeprl(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let tuned = std::fs::read_dir(&frozen_runs).unwrap().next().unwrap().unwrap().path();
    let weights = |dir: PathBuf| deeprl_nn::read_checkpoint_tensors(&dir).expect("a checkpoint").1;
    let (before, after) = (weights(source.join("checkpoints/final")), weights(tuned.join("checkpoints/final")));
    let same = |name: &str| {
        let values = |t: &deeprl_nn::candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        values(&before[name]) == values(&after[name])
    };
    assert!(
        same("pi.1.weight") && same("pi.1.bias") && same("vf.1.weight") && same("vf.2.bias"),
        "frozen layers moved"
    );
    assert!(!same("pi.0.bias"), "an unfrozen layer trains");
    let out = deeprl(&["train", "ppo", "--env", "CartPole-v1", "--set", r#"frozen_layers=["pi.7"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("the layers: pi.0, pi.1, pi.2"), "{}", stderr(&out));
    // Another algorithm's run, an unknown layer and an unknown parameter change nothing on disk.
    let before = std::fs::read_dir(&runs).unwrap().count();
    for (bad, says) in [
        (vec!["train", "dqn", "--env", "CartPole-v1", "--init-from", from], "a ppo run"),
        (vec!["train", "ppo", "--env", "CartPole-v1", "--init-from", from, "--reinit", "pi.9"], "its layers: pi.0"),
        (vec!["train", "ppo", "--env", "CartPole-v1", "--randomize", "mass=1:2"], "it has: gravity"),
        (vec!["train", "ppo", "--env", "CartPole-v1", "--randomize", "length=2:1"], "NAME=LOW:HIGH"),
    ] {
        let mut args = bad.clone();
        args.extend_from_slice(&["--quiet", "--runs-dir", runs.to_str().unwrap()]);
        let out = deeprl(&args);
        assert!(!out.status.success() && stderr(&out).contains(says), "{bad:?}: {}", stderr(&out));
    }
    assert_eq!(std::fs::read_dir(&runs).unwrap().count(), before, "a refused run leaves nothing behind");
}

#[test]
fn meta_learners_report_adaptation_curves_and_refuse_bad_settings() {
    let dir = temp("meta");
    let (plot, out_json) = (dir.join("curves.png"), dir.join("meta.json"));
    let out = deeprl(&[
        "meta",
        "sinusoid",
        "--method",
        "all",
        "--iterations",
        "20",
        "--set",
        "eval_tasks=4",
        "--quiet",
        "--plot",
        plot.to_str().unwrap(),
        "--json",
        out_json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    for method in ["Maml:", "FirstOrder:", "Reptile:", "Pretrained:"] {
        assert!(text.contains(method), "{text}");
    }
    assert!(std::fs::metadata(&plot).unwrap().len() > 1000);
    let runs = json(&out_json);
    assert_eq!(runs.as_array().map(Vec::len), Some(4));
    assert_eq!(runs[0]["outcome"]["curve"]["mse"].as_array().map(Vec::len), Some(11), "steps 0 through 10");
    let out = deeprl(&[
        "meta",
        "navigation",
        "--iterations",
        "2",
        "--set",
        "eval_tasks=2",
        "--set",
        "episodes=2",
        "--set",
        "meta_batch=2",
        "--quiet",
    ]);
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("Maml: return before"),
        "{}",
        stderr(&out)
    );
    let (plot, out_json) = (dir.join("pearl.png"), dir.join("pearl.json"));
    let mut args = vec!["meta", "navigation", "--method", "pearl", "--iterations", "2", "--set", "train_tasks=3"];
    args.extend_from_slice(&["--set", "eval_tasks=2", "--set", "gradient_steps=5", "--set", "goals=\"square\""]);
    args.extend_from_slice(&["--quiet", "--plot", plot.to_str().unwrap(), "--json", out_json.to_str().unwrap()]);
    let out = deeprl(&args);
    let shown = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && shown.contains("PEARL: return before adaptation"), "{}", stderr(&out));
    assert!(std::fs::metadata(&plot).unwrap().len() > 1000);
    let pearl = json(&out_json);
    assert_eq!(pearl["config"]["goals"], "square");
    assert_eq!(pearl["outcome"]["returns"].as_array().map(Vec::len), Some(3), "episodes 1 to 3 of a new goal");
    let (plot, out_json) = (dir.join("rl2.png"), dir.join("rl2.json"));
    let mut args = vec!["meta", "bandit", "--iterations", "2", "--set", "trials_per_batch=8", "--set", "eval_trials=4"];
    args.extend_from_slice(&["--quiet", "--plot", plot.to_str().unwrap(), "--json", out_json.to_str().unwrap()]);
    let out = deeprl(&args);
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("RL² on 5-armed bandits"),
        "{}",
        stderr(&out)
    );
    assert!(std::fs::metadata(&plot).unwrap().len() > 1000);
    let curves = &json(&out_json)["outcome"]["curves"];
    let names: Vec<&str> = curves.as_array().unwrap().iter().filter_map(|c| c["strategy"].as_str()).collect();
    assert_eq!(names, ["rl2", "thompson", "ucb", "uniform"]);
    assert_eq!(curves[0]["regret"].as_array().map(Vec::len), Some(10), "one point per pull");
    let out = deeprl(&[
        "meta",
        "mdp",
        "--iterations",
        "2",
        "--set",
        "trials_per_batch=8",
        "--set",
        "eval_trials=4",
        "--quiet",
    ]);
    let shown = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && shown.contains("MDPs of 3 states") && shown.contains("psrl"), "{}", stderr(&out));
    for (args, says) in [
        (vec!["meta", "sinusoid", "--method", "maml2"], "maml, first_order, reptile"),
        (vec!["meta", "sinusoid", "--set", "shots=0"], "shots must be at least 1"),
        (vec!["meta", "sinusoid", "--set", "shot=3"], "shots"),
        (vec!["meta", "circles"], "the families are: sinusoid, navigation, bandit, mdp"),
        (vec!["meta", "bandit", "--method", "maml"], "the bandit family has one method, rl2"),
        (vec!["meta", "bandit", "--set", "actions=1"], "actions must be at least 2"),
        (vec!["meta", "mdp", "--set", "arms=3"], "unknown config key `arms`"),
        (vec!["meta", "bandit", "--set", "trials_per_batch=4"], "at least two trials per minibatch"),
        (vec!["meta", "navigation", "--method", "reptile"], "maml, first_order, pretrained"),
        (vec!["meta", "navigation", "--set", "episodes=1"], "episodes must be at least 2"),
        (vec!["meta", "navigation", "--method", "pearl", "--set", "latent_dim=0"], "latent_dim must be at least 1"),
        (vec!["meta", "navigation", "--method", "pearl", "--set", "goals=\"ring\""], "semicircle"),
        (vec!["meta", "navigation", "--method", "pearl", "--set", "episodes=3"], "unknown config key `episodes`"),
        (vec!["meta", "navigation", "--set", "tasks=skills"], "needs skills_run, a DIAYN run"),
        (vec!["meta", "navigation", "--set", "tasks=skills", "--set", "skills_run=no-such-run"], "no-such-run"),
        (vec!["meta", "navigation", "--set", "arena=0.3"], "arena must be 0 (none) or at least 0.5"),
    ] {
        let out = deeprl(&args);
        assert!(!out.status.success() && stderr(&out).contains(says), "{args:?}: {}", stderr(&out));
    }
}

#[test]
fn a_contextual_policy_told_its_goal_solves_every_navigation_task_where_a_blind_one_cannot() {
    // Notes §15.2: one policy for a family of goals. Seed 0, PPO, 200k steps: −7.9 told the
    // goal (`--context` appends goal_x, goal_y to the observation) against −38.2 without it.
    let runs = temp("context");
    let train = |extra: &[&str]| {
        let mut args =
            vec!["train", "ppo", "--env", "Navigation2D-v0", "--steps", "200000", "--quiet", "--eval-every", "0"];
        args.extend_from_slice(&["--eval-episodes", "40", "--runs-dir", runs.to_str().unwrap()]);
        args.extend_from_slice(&["--randomize", "goal_x=-0.5:0.5", "--randomize", "goal_y=-0.5:0.5"]);
        args.extend_from_slice(extra);
        let out = deeprl(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
        let done: serde_json::Value = serde_json::from_str(&line).expect("a JSON summary");
        (PathBuf::from(done["run_dir"].as_str().unwrap()), done["eval_mean_return"].as_f64().unwrap())
    };
    let (told, told_score) = train(&["--context"]);
    let (_, blind_score) = train(&[]);
    assert!(told_score > -12.0 && blind_score < -25.0, "told {told_score}, blind {blind_score}");
    // Evaluation rebuilds the context from train.json; a fixed goal scores like the family.
    assert_eq!(json(&told.join("train.json"))["randomize_context"], true);
    let fixed = eval(&told, &["--randomize", "goal_x=0.4", "--randomize", "goal_y=-0.3"]);
    assert!(fixed > -15.0, "a fixed goal: {fixed}");
    let out = deeprl(&["train", "ppo", "--env", "Navigation2D-v0", "--randomize", "goal_x=0:0.9", "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("outside [-0.5, 0.5]"), "{}", stderr(&out));
}

#[test]
fn two_experts_distil_into_one_student_that_keeps_nine_tenths_of_each() {
    // Notes §15.2 (policy distillation): a PPO expert on the nominal pole (it drops a pole of
    // length 2 within 18 steps) and one trained on length 2 only; BC on both experts' pooled
    // demonstrations (`dataset = "a,b"`). Seed 0, 20 evaluation episodes: the student scores
    // 493.6 and 489.6 against the experts' 500 and 500.
    let runs = temp("distil");
    let nominal = train(&runs, &["--steps", "100000"]);
    let long = train(&runs, &["--steps", "150000", "--randomize", "length=2"]);
    let demos: Vec<String> = [(&nominal, "a"), (&long, "b")]
        .iter()
        .map(|(run, name)| {
            let out = runs.join(format!("{name}.safetensors"));
            let rec = deeprl(&["record", run.to_str().unwrap(), "--episodes", "10", "--out", out.to_str().unwrap()]);
            assert!(rec.status.success(), "{}", stderr(&rec));
            out.display().to_string()
        })
        .collect();
    let dataset = format!("dataset={}", demos.join(","));
    let mut args = vec!["train", "bc", "--env", "CartPole-v1", "--set", &dataset, "--steps", "20000", "--quiet"];
    args.extend_from_slice(&["--eval-every", "0", "--runs-dir", runs.to_str().unwrap()]);
    let out = deeprl(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
    let student = PathBuf::from(serde_json::from_str::<serde_json::Value>(&line).unwrap()["run_dir"].as_str().unwrap());
    for (expert, length) in [(&nominal, "length=0.5"), (&long, "length=2")] {
        let (e, s) = (eval(expert, &["--randomize", length]), eval(&student, &["--randomize", length]));
        assert!(s >= 0.9 * e, "{length}: student {s}, expert {e}");
    }
    assert!(eval(&nominal, &["--randomize", "length=2"]) < 100.0, "the nominal expert alone fails the long pole");
    let missing = format!("dataset={},{}", demos[0], runs.join("missing.safetensors").display());
    let out = deeprl(&[
        "train",
        "bc",
        "--env",
        "CartPole-v1",
        "--set",
        &missing,
        "--quiet",
        "--runs-dir",
        runs.to_str().unwrap(),
    ]);
    assert!(!out.status.success() && stderr(&out).contains("missing.safetensors"), "{}", stderr(&out));
}

/// Trains `algo` on `env` for `steps`, then fine-tunes it from that run (`--init-from`) with
/// `frozen` as its `frozen_layers`; returns a test of whether a tensor kept its value.
fn fine_tune_with_frozen_layers(
    algo: &str,
    env: &str,
    steps: &str,
    sets: &[&str],
    frozen: &str,
) -> impl Fn(&str) -> bool + use<> {
    let runs = temp(&format!("frozen-{algo}"));
    let run = |extra: &[&str]| {
        let mut args = vec!["train", algo, "--env", env, "--steps", steps, "--quiet", "--eval-every", "0"];
        args.extend_from_slice(&["--eval-episodes", "1", "--runs-dir", runs.to_str().expect("utf-8")]);
        for set in sets {
            args.extend_from_slice(&["--set", set]);
        }
        args.extend_from_slice(extra);
        let out = deeprl(&args);
        assert!(out.status.success(), "{algo} {extra:?}: {}", stderr(&out));
        let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
        let done: serde_json::Value = serde_json::from_str(&line).expect("a JSON summary line");
        PathBuf::from(done["run_dir"].as_str().expect("run_dir"))
    };
    let source = run(&[]);
    let from = source.to_str().expect("utf-8").to_string();
    let frozen_set = format!("frozen_layers={frozen}");
    let tuned = run(&["--init-from", &from, "--seed", "1", "--set", &frozen_set]);
    let weights = |dir: PathBuf| deeprl_nn::read_checkpoint_tensors(&dir).expect("a checkpoint").1;
    let (before, after) = (weights(source.join("checkpoints/final")), weights(tuned.join("checkpoints/final")));
    move |name: &str| {
        let values = |t: &deeprl_nn::candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        values(&before[name]) == values(&after[name])
    }
}

#[test]
fn a2c_and_online_actor_critic_fine_tune_with_frozen_layers_too() {
    // The same `frozen_layers` key as PPO's, on the other learners of the shared actor-critic.
    for algo in ["a2c", "online_ac"] {
        let same = fine_tune_with_frozen_layers(algo, "CartPole-v1", "3000", &[], r#"["pi.0", "vf"]"#);
        assert!(
            same("pi.0.weight") && same("pi.0.bias") && same("vf.0.weight") && same("vf.1.bias"),
            "{algo}: frozen layers moved"
        );
        assert!(!same("pi.1.weight"), "{algo}: an unfrozen layer trains");
        let out = deeprl(&["train", algo, "--env", "CartPole-v1", "--set", r#"frozen_layers=["pi.9"]"#, "--quiet"]);
        assert!(!out.status.success() && stderr(&out).contains("the layers: pi.0"), "{algo}: {}", stderr(&out));
    }
}

#[test]
fn sac_td3_and_mbpo_fine_tune_with_frozen_layers() {
    let sets = ["learning_starts=200", "actor_hidden=[32, 32]", "critic_hidden=[32, 32]"];
    for algo in ["sac", "td3"] {
        let same = fine_tune_with_frozen_layers(algo, "Pendulum-v1", "600", &sets, r#"["actor.0", "critic0"]"#);
        assert!(
            same("actor.0.weight") && same("critic0.0.weight") && same("critic0.2.bias"),
            "{algo}: frozen layers moved"
        );
        assert!(!same("actor.1.weight") && !same("critic1.0.weight"), "{algo}: the other layers train");
        let out = deeprl(&["train", algo, "--env", "Pendulum-v1", "--set", r#"frozen_layers=["critic7"]"#, "--quiet"]);
        assert!(!out.status.success() && stderr(&out).contains("the layers: actor.0"), "{algo}: {}", stderr(&out));
    } // MBPO's SAC the same way, its dynamics ensemble training in full.
    let sets = [
        "learning_starts=200",
        "actor_hidden=[32, 32]",
        "critic_hidden=[32, 32]",
        "model_hidden=[32, 32]",
        "ensemble_size=2",
        "model_train_freq=200",
        "rollouts_per_step=4",
    ];
    let same = fine_tune_with_frozen_layers("mbpo", "Pendulum-v1", "600", &sets, r#"["actor.0", "critic0"]"#);
    assert!(same("actor.0.weight") && same("critic0.0.weight"), "MBPO: frozen layers moved");
    assert!(!same("actor.1.weight") && !same("critic1.0.weight"), "MBPO: the other layers train");
}

#[test]
fn model_based_policy_learners_fine_tune_with_frozen_layers() {
    // Model-based v2.0's policy (its dynamics ensemble trains in full), and the policies GPS and
    // PLATO distil from iLQR: the frozen layer keeps the source's values bit for bit.
    let backprop = [
        "initial_random_steps=200",
        "train_freq=100",
        "ensemble_size=2",
        "model_hidden=[16, 16]",
        "policy_updates=3",
        "horizon=5",
        "batch_size=16",
    ];
    let gps = ["conditions=2", "ilqr_iterations=2", "policy_hidden=[16]", "epochs=2"];
    let plato = ["fit_every=100", "mpc_horizon=10", "mpc_iterations=2", "policy_hidden=[16]", "epochs=2"];
    for (algo, env, steps, sets) in [
        ("model_backprop", "Pendulum-v1", "400", &backprop[..]),
        ("gps", "LinearGaussian-v0", "400", &gps[..]),
        ("plato", "Pendulum-v1", "300", &plato[..]),
    ] {
        let same = fine_tune_with_frozen_layers(algo, env, steps, sets, r#"["policy.0"]"#);
        assert!(same("policy.0.weight") && same("policy.0.bias"), "{algo}: the frozen layer moved");
        assert!(!same("policy.1.weight"), "{algo}: the other layer trains");
    }
    let out = deeprl(&["train", "plato", "--env", "Pendulum-v1", "--set", r#"frozen_layers=["policy.7"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("the layers: policy.0"), "{}", stderr(&out));
    // PETS plans with its ensemble alone: a member's layer stays as transferred (through
    // PETS's weight penalty too) while the rest of the ensemble trains.
    let pets = [
        "initial_random_steps=100",
        "train_freq=100",
        "ensemble_size=2",
        "hidden_sizes=[16, 16]",
        "particles=2",
        "horizon=5",
        "population=20",
        "cem_iterations=2",
    ];
    let same = fine_tune_with_frozen_layers("pets", "Pendulum-v1", "300", &pets, r#"["model0.0"]"#);
    assert!(same("model0.0.weight") && same("model0.0.bias"), "pets: the frozen layer moved");
    assert!(!same("model0.1.weight") && !same("model1.0.weight"), "pets: the other layers train");
    let out = deeprl(&["train", "pets", "--env", "Pendulum-v1", "--set", r#"frozen_layers=["model9"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("the layers: model0.0"), "{}", stderr(&out));
}

#[test]
fn dqn_and_soft_q_fine_tune_with_a_frozen_first_layer() {
    // CartPole's preset trains every 256 steps; 1,500 steps with 500 random ones take a few
    // phases. The frozen layer and its target copy keep the source's values bit for bit.
    let sets = ["learning_starts=500", "hidden_sizes=[32, 32]"];
    let same = fine_tune_with_frozen_layers("dqn", "CartPole-v1", "1500", &sets, r#"["mlp.0"]"#);
    assert!(same("q.mlp.0.weight") && same("q.mlp.0.bias") && same("q_target.mlp.0.weight"), "frozen layer moved");
    assert!(!same("q.mlp.1.weight") && !same("q.mlp.2.bias"), "the other layers train");
    let out = deeprl(&["train", "dqn", "--env", "CartPole-v1", "--set", r#"frozen_layers=["mlp.5"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("the layers: mlp.0, mlp.1, mlp.2"), "{}", stderr(&out));
    // Soft Q-learning's one network, `q`, the same way.
    let same = fine_tune_with_frozen_layers("soft_q", "CartPole-v1", "1500", &sets, r#"["q.0"]"#);
    assert!(same("q.0.weight") && same("q.0.bias") && same("q_target.0.weight"), "soft Q's frozen layer moved");
    assert!(!same("q.1.weight") && !same("q.2.bias"), "soft Q's other layers train");
    let out = deeprl(&["train", "soft_q", "--env", "CartPole-v1", "--set", r#"frozen_layers=["q.7"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("the layers: q.0, q.1, q.2"), "{}", stderr(&out));
}

#[test]
fn trpo_and_reinforce_fine_tune_with_frozen_layers() {
    // The step is solved over the unfrozen policy parameters only (gradient and Fisher-vector
    // products projected), and the value network's frozen layers take no Adam step.
    let same = fine_tune_with_frozen_layers("trpo", "CartPole-v1", "2048", &["n_steps=512"], r#"["pi.0", "vf.1"]"#);
    assert!(same("pi.0.weight") && same("pi.0.bias") && same("vf.1.weight"), "frozen layers moved");
    assert!(!same("pi.1.weight") && !same("vf.0.weight"), "the other layers train");
    let out = deeprl(&["train", "trpo", "--env", "CartPole-v1", "--set", r#"frozen_layers=["pi.4"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("the layers: pi.0"), "{}", stderr(&out));
    // REINFORCE: its flat Adam skips the frozen policy parameters, its value fit the frozen layers.
    let same = fine_tune_with_frozen_layers("reinforce", "CartPole-v1", "3000", &[], r#"["pi.0", "vf.2"]"#);
    assert!(same("pi.0.weight") && same("pi.0.bias") && same("vf.2.weight"), "REINFORCE's frozen layers moved");
    assert!(!same("pi.1.weight") && !same("vf.0.weight"), "REINFORCE's other layers train");
    let out = deeprl(&["train", "reinforce", "--env", "CartPole-v1", "--set", r#"frozen_layers=["pi.7"]"#, "--quiet"]);
    assert!(!out.status.success() && stderr(&out).contains("a policy parameter: pi.0.bias"), "{}", stderr(&out));
}
