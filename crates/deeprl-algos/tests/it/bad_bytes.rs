//! Arbitrary bytes never panic the readers of user files: configs (TOML), checkpoints
//! (safetensors + JSON metadata), metrics, demonstrations and golden recordings. Each reader
//! gets seeded random bytes and mutations of a valid file (bit flips, cuts, splices) and
//! must return `Ok` or an error, never unwind.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use deeprl_algos::harness::metrics::read_metrics;
use deeprl_algos::imitation::{CartPoleExpert, Demonstrations, record_from_expert};
use deeprl_algos::pg::ppo::PpoConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-bytes-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `seed`'s `n` variants of `valid`: random bytes, bit flips, truncations and splices.
fn variants(valid: &[u8], n: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let mut v = valid.to_vec();
            match i % 4 {
                0 => (0..rng.random_range(0..600)).map(|_| rng.random()).collect(),
                1 => {
                    for _ in 0..rng.random_range(1..8) {
                        if !v.is_empty() {
                            let at = rng.random_range(0..v.len());
                            v[at] ^= 1 << rng.random_range(0..8);
                        }
                    }
                    v
                }
                2 => {
                    v.truncate(rng.random_range(0..=v.len()));
                    v
                }
                _ => {
                    let at = rng.random_range(0..=v.len());
                    let junk: Vec<u8> = (0..rng.random_range(1..40)).map(|_| rng.random()).collect();
                    v.splice(at..at, junk);
                    v
                }
            }
        })
        .collect()
}

/// Feeds each variant of `valid` to `read` through the file `path`; a panic names the input.
fn never_panics(what: &str, valid: &[u8], path: &Path, read: impl Fn(&Path)) {
    for (i, bytes) in variants(valid, 120, what.len() as u64).iter().enumerate() {
        std::fs::write(path, bytes).unwrap();
        let outcome = catch_unwind(AssertUnwindSafe(|| read(path)));
        assert!(outcome.is_ok(), "{what}: variant {i} ({} bytes) panicked: {bytes:?}", bytes.len());
    }
}

#[test]
fn readers_of_user_files_never_panic_on_arbitrary_bytes() {
    let dir = scratch("readers");
    // Configs: the TOML reader with the PPO config's validation.
    let config = b"learning_rate = 3e-4\nn_envs = 8\nhidden_sizes = [64, 64]\nactivation = \"tanh\"\n";
    never_panics("config", config, &dir.join("c.toml"), |p| {
        let _ = deeprl_algos::harness::config::read_config::<PpoConfig>(p);
    });
    // Metrics.
    let metrics = b"step,time,key,value\n100,0.1,train/loss,0.5\n200,0.2,rollout/episode_return,21\n";
    never_panics("metrics", metrics, &dir.join("m.csv"), |p| {
        let _ = read_metrics(p);
    });
    // Demonstrations (safetensors).
    let mut env = deeprl_envs::make("CartPole-v1").unwrap();
    let demos = record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", env.as_mut(), 1, 0).unwrap();
    let demo_path = dir.join("valid-demos.safetensors");
    demos.save(&demo_path).unwrap();
    let valid = std::fs::read(&demo_path).unwrap();
    never_panics("demonstrations", &valid, &dir.join("d.safetensors"), |p| {
        let _ = Demonstrations::load(p);
    });
    // Golden recordings (JSON).
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deeprl-envs/tests/data/golden/CartPole-v1.json");
    let valid = std::fs::read(golden).unwrap();
    never_panics("golden", &valid[..valid.len().min(4000)], &dir.join("g.json"), |p| {
        let _ = deeprl_envs::golden::GoldenFile::load(p);
    });
    // Checkpoints: a PPO checkpoint's weights and metadata, each damaged in turn.
    let ckpt = dir.join("ckpt");
    let env_fn: deeprl_algos::common::EnvFn = std::sync::Arc::new(|| deeprl_envs::make("CartPole-v1"));
    let agent = deeprl_algos::pg::ppo::Ppo::from_factory(PpoConfig::default(), &env_fn, 0).unwrap();
    deeprl_algos::harness::Agent::save(&agent, &ckpt).unwrap();
    for entry in std::fs::read_dir(&ckpt).unwrap().flatten() {
        let file = entry.path();
        if !file.is_file() {
            continue;
        }
        let valid = std::fs::read(&file).unwrap();
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        never_panics(&name, &valid, &file, |_| {
            let _ = deeprl_algos::pg::ppo::Ppo::load_from_factory(&ckpt, &env_fn);
        });
        std::fs::write(&file, &valid).unwrap();
    }
    let _ = std::fs::remove_dir_all(&dir);
}
