//! A corpus of bad input fed to the `deeprl` binary: arguments, configs, checkpoints,
//! recordings, datasets and folders. Each must exit non-zero without a panic, name the
//! problem, and leave what was there untouched.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::deeprl;

/// Every file under `dir` with its bytes, to check that a refused command changed nothing.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, out);
            } else {
                out.insert(path.clone(), std::fs::read(&path).unwrap_or_default());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, &mut out);
    out
}

/// A finished tiny PPO run to damage copies of.
fn good_run(root: &Path) -> PathBuf {
    let runs = root.join("good");
    let out = deeprl(&[
        "train",
        "ppo",
        "--env",
        "CartPole-v1",
        "--steps",
        "512",
        "--quiet",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--runs-dir",
        runs.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::read_dir(&runs).unwrap().next().unwrap().unwrap().path()
}

/// A copy of the run `src` at `dst`, then `damage` applied to it.
fn damaged_copy(src: &Path, dst: &Path, damage: impl FnOnce(&Path)) -> PathBuf {
    let status = Command::new("cp").arg("-r").arg(src).arg(dst).status().unwrap();
    assert!(status.success());
    damage(dst);
    dst.to_path_buf()
}

#[test]
fn bad_input_is_refused_naming_the_problem_and_changes_nothing() {
    let root = crate::common::temp("bad-corpus");
    let run = good_run(&root);
    let ckpt = run.join("checkpoints/final");
    let weights = std::fs::read_dir(&ckpt)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .expect("a safetensors weights file");
    let weights_name = weights.file_name().unwrap().to_string_lossy().into_owned();
    let file = |name: &str, bytes: &[u8]| {
        let p = root.join(name);
        std::fs::write(&p, bytes).unwrap();
        p.to_str().unwrap().to_string()
    };
    let binary = file("binary.bin", &(0..=255u8).cycle().take(3000).collect::<Vec<_>>());
    let wrong_type = file("wrong_type.toml", b"learning_rate = \"fast\"\n");
    let unknown_key = file("unknown.toml", b"learning_rat = 3e-4\n");
    let bad_toml = file("bad.toml", b"learning_rate = = 1\n[[[\n");
    let bad_json = file("bad.json", b"{\"env\": \"CartPole-v1\", \"episodes\": [");
    let junk_dir = root.join("junk");
    std::fs::create_dir_all(junk_dir.join("checkpoints/final")).unwrap();
    std::fs::write(junk_dir.join("checkpoints/final/checkpoint.json"), b"not json").unwrap();
    std::fs::write(junk_dir.join("run.json"), b"\x00\x01").unwrap();

    let truncated = damaged_copy(&run, &root.join("truncated"), |r| {
        let w = r.join("checkpoints/final").join(&weights_name);
        let bytes = std::fs::read(&w).unwrap();
        std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
    });
    let wrong_algo = damaged_copy(&run, &root.join("wrong_algo"), |r| {
        let meta = r.join("checkpoints/final/checkpoint.json");
        let text = std::fs::read_to_string(&meta).unwrap().replace("\"ppo\"", "\"sac\"");
        std::fs::write(&meta, text).unwrap();
    });
    let wrong_env = damaged_copy(&run, &root.join("wrong_env"), |r| {
        let info = r.join("train.json");
        let text = std::fs::read_to_string(&info).unwrap().replace("CartPole-v1", "Pendulum-v1");
        std::fs::write(&info, text).unwrap();
    });
    let runs_dir = root.join("new-runs");
    let runs = runs_dir.to_str().unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();

    // (arguments, what the message must name)
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["train".into(), "ppo".into(), "--env".into(), "NoSuchEnv-v0".into()], "NoSuchEnv-v0"),
        (vec!["train".into(), "ppo".into(), "--env".into(), "gym:NoSuchGymEnv-v0".into()], "gym:NoSuchGymEnv-v0"),
        (vec!["train".into(), "pp0".into(), "--env".into(), "CartPole-v1".into()], "did you mean `ppo`"),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--steps".into(), "0".into()],
            "step budget",
        ),
        (vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--steps".into(), "-5".into()], "-5"),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--threads".into(), "0".into()],
            "--threads",
        ),
        (
            vec![
                "train".into(),
                "ppo".into(),
                "--env".into(),
                "CartPole-v1".into(),
                "--set".into(),
                "n_envs=100000000".into(),
            ],
            "n_envs",
        ),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--set".into(), "gamma=2".into()],
            "gamma",
        ),
        (
            vec![
                "train".into(),
                "ppo".into(),
                "--env".into(),
                "CartPole-v1".into(),
                "--set".into(),
                "learning_rate".into(),
            ],
            "learning_rate",
        ),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--config".into(), binary.clone()],
            "binary.bin",
        ),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--config".into(), wrong_type],
            "learning_rate",
        ),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--config".into(), unknown_key],
            "learning_rat",
        ),
        (
            vec!["train".into(), "ppo".into(), "--env".into(), "CartPole-v1".into(), "--config".into(), bad_toml],
            "bad.toml",
        ),
        (
            vec![
                "train".into(),
                "ppo".into(),
                "--env".into(),
                "CartPole-v1".into(),
                "--config".into(),
                s(&root.join("missing.toml")),
            ],
            "missing.toml",
        ),
        (vec!["train".into(), "dqn".into(), "--env".into(), "Pendulum-v1".into()], "discrete action space"),
        (
            vec![
                "train".into(),
                "bc".into(),
                "--env".into(),
                "CartPole-v1".into(),
                "--set".into(),
                format!("dataset={binary}"),
            ],
            "binary.bin",
        ),
        (vec!["train".into(), "gail".into(), "--env".into(), "CartPole-v1".into()], "demo_path"),
        (vec!["env".into(), "CartPole-v1".into(), "--replay".into(), binary.clone()], "binary.bin"),
        (vec!["env".into(), "CartPole-v1".into(), "--replay".into(), bad_json], "bad.json"),
        (vec!["env".into(), "CartPole-v1".into(), "--option".into(), "gravity=9".into()], "gravity"),
        (vec!["eval".into(), s(&root.join("nowhere"))], "nowhere"),
        (vec!["eval".into(), s(&root)], "not a run directory"),
        (vec!["eval".into(), s(&junk_dir)], "junk"),
        (vec!["eval".into(), s(&truncated)], &weights_name),
        (vec!["eval".into(), s(&wrong_algo)], "sac"),
        (vec!["eval".into(), s(&wrong_env)], "Pendulum-v1"),
        (vec!["train".into(), "--resume".into(), s(&truncated)], &weights_name),
        (vec!["train".into(), "--resume".into(), s(&junk_dir)], "junk"),
        (vec!["train".into(), "--resume".into(), s(&run), "--steps".into(), "100".into()], "past the budget"),
    ];
    let before = snapshot(&root);
    for (args, names) in &cases {
        let mut args: Vec<&str> = args.iter().map(String::as_str).collect();
        if args[0] == "train" && !args.contains(&"--resume") {
            args.extend(["--runs-dir", runs]);
        }
        let out = deeprl(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded: {err}");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(err.contains(names), "{args:?}: the message does not name `{names}`: {err}");
    }
    let after = snapshot(&root);
    let changed: Vec<&PathBuf> = before
        .iter()
        .filter(|(p, b)| after.get(*p) != Some(b))
        .map(|(p, _)| p)
        .chain(after.keys().filter(|p| !before.contains_key(*p) && !p.starts_with(&runs_dir)))
        .collect();
    assert!(changed.is_empty(), "refused commands changed files: {changed:?}");
    let _ = std::fs::remove_dir_all(&root);
}
