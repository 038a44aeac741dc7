//! Tests of the training harness: configs, run directories, metrics, TensorBoard files, plots,
//! progress, evaluation and the training loop plumbing.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use deeprl_algos::harness::callbacks::{
    CheckpointCallback, EvalCallback, StopOnReturn, StopReason, TrainContext, TrainOptions, train,
};
use deeprl_algos::harness::config::{
    AlgoConfig, ConfigBuilder, closest_key, config_to_toml, levenshtein, load_config, parse_zoo, read_config,
    zoo_preset_from,
};
use deeprl_algos::harness::evaluate::{EvalReport, evaluate, evaluate_with_limit};
use deeprl_algos::harness::interrupt::{self, InterruptFlag, SignalAction};
use deeprl_algos::harness::metrics::{CSV_HEADER, MetricRow, MetricsLogger, keys, read_metrics, series};
use deeprl_algos::harness::plot::{
    aggregate_curves, format_steps, interpolate, palette, plot_learning_curve, plot_runs,
};
use deeprl_algos::harness::progress::{Progress, ProgressSnapshot, RateLimiter, json_line};
use deeprl_algos::harness::run_dir::{
    CheckpointKind, CheckpointMeta, RunDir, civil_from_days, parse_run_name, run_name, utc_timestamp, write_atomic,
};
use deeprl_algos::harness::tfevents::{EventWhat, EventWriter, FILE_VERSION, read_events, read_records};
use deeprl_algos::harness::{Agent, HarnessError, ProgressMode, Result};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, Env, EnvSpec, Space, StepOutcome, env::check_action};
use prost::Message;
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------------------------
// Helpers

/// A fresh, empty scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-harness-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn at_unix(secs: u64) -> SystemTime {
    UNIX_EPOCH + Duration::from_secs(secs)
}

/// A deterministic env: an episode reset with seed `s` lasts `1 + s % 3` steps; step `t`
/// (1-based) pays `t` for action 1 and 0 for action 0. The observation is the steps left.
struct Countdown {
    spec: EnvSpec,
    obs_space: Space,
    act_space: Space,
    len: usize,
    t: usize,
    /// Cap the episode never reaches on its own if `endless`.
    endless: bool,
}

impl Countdown {
    fn new() -> Self {
        Self {
            spec: EnvSpec::new("Countdown-v0"),
            obs_space: Space::Box(BoxSpace::new(vec![0.0], vec![3.0])),
            act_space: Space::Discrete(2),
            len: 1,
            t: 0,
            endless: false,
        }
    }
}

impl Env for Countdown {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        if let Some(s) = seed {
            self.len = 1 + (s % 3) as usize;
        }
        self.t = 0;
        obs[0] = self.len as f32;
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        check_action(&self.spec.id, &self.act_space, action)?;
        self.t += 1;
        let reward = if action.as_discrete() == Some(1) { self.t as f64 } else { 0.0 };
        obs[0] = self.len.saturating_sub(self.t) as f32;
        Ok(StepOutcome { reward, terminated: !self.endless && self.t >= self.len, truncated: false })
    }
}

// ---------------------------------------------------------------------------------------------
// Config

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct OptimConfig {
    learning_rate: f64,
    betas: Vec<f64>,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self { learning_rate: 3e-4, betas: vec![0.9, 0.999] }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct TestConfig {
    gamma: f64,
    batch_size: usize,
    hidden_sizes: Vec<usize>,
    activation: String,
    normalize_advantages: bool,
    target_kl: Option<f64>,
    optim: OptimConfig,
}

impl Default for TestConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            batch_size: 64,
            hidden_sizes: vec![64, 64],
            activation: "tanh".into(),
            normalize_advantages: true,
            target_kl: None,
            optim: OptimConfig::default(),
        }
    }
}

impl AlgoConfig for TestConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must lie in [0, 1], got {}", self.gamma));
        }
        if self.batch_size == 0 {
            return Err("batch_size must be positive".into());
        }
        Ok(())
    }
}

fn builder() -> ConfigBuilder<TestConfig> {
    ConfigBuilder::new().unwrap()
}

#[test]
fn config_unknown_key_lists_valid_keys_and_suggests_closest() {
    let Err(err) = builder().set("learning_rat=0.1") else { panic!("unknown key accepted") };
    let HarnessError::UnknownKey { key, valid, suggestion } = &err else { panic!("wrong error: {err}") };
    assert_eq!(key, "learning_rat");
    assert_eq!(
        valid,
        &[
            "activation",
            "batch_size",
            "gamma",
            "hidden_sizes",
            "normalize_advantages",
            "optim.betas",
            "optim.learning_rate"
        ]
    );
    assert_eq!(suggestion.as_deref(), Some("optim.learning_rate"));
    let msg = err.to_string();
    assert!(msg.contains("did you mean `optim.learning_rate`"), "{msg}");
    assert!(msg.contains("batch_size, gamma"), "{msg}");

    // Nested unknown key, and an unknown key in a file / preset table.
    let Err(HarnessError::UnknownKey { suggestion, .. }) = builder().set("optim.betaz=[0.5, 0.6]") else { panic!() };
    assert_eq!(suggestion.as_deref(), Some("optim.betas"));
    let Err(HarnessError::UnknownKey { key, suggestion, .. }) = builder().toml_str("gama = 0.5\n", "inline") else {
        panic!()
    };
    assert_eq!((key.as_str(), suggestion.as_deref()), ("gama", Some("gamma")));
    // Nothing close: no suggestion, still the list.
    let Err(HarnessError::UnknownKey { suggestion, valid, .. }) = builder().set("zzzzzzzzzzzz=1") else { panic!() };
    assert_eq!(suggestion, None);
    assert_eq!(valid.len(), 7);
}

#[test]
fn config_set_overrides_nested_keys_and_coerces() {
    let config: TestConfig = builder()
        .set("gamma=1")
        .unwrap() // an integer where a float is expected
        .set("optim.learning_rate = 1e-3")
        .unwrap()
        .set("hidden_sizes=[32, 16, 8]")
        .unwrap()
        .set("activation=relu")
        .unwrap() // a bare word is a string
        .set("normalize_advantages=false")
        .unwrap()
        .set("optim.betas=[0, 0.5]")
        .unwrap()
        .set("target_kl=0.02")
        .unwrap() // an Option that defaults to None
        .build()
        .unwrap();
    assert_eq!(config.gamma, 1.0);
    assert_eq!(config.optim.learning_rate, 1e-3);
    assert_eq!(config.optim.betas, vec![0.0, 0.5]);
    assert_eq!(config.hidden_sizes, vec![32, 16, 8]);
    assert_eq!(config.activation, "relu");
    assert!(!config.normalize_advantages);
    assert_eq!(config.target_kl, Some(0.02));
    assert_eq!(config.batch_size, 64, "untouched keys keep their default");

    // A string key takes the raw text even when it parses as another TOML type.
    let config: TestConfig = builder().set("activation=123").unwrap().build().unwrap();
    assert_eq!(config.activation, "123");
}

#[test]
fn config_layers_preset_then_file_then_set() {
    let dir = scratch("config-layers");
    let preset: toml::Table = toml::from_str("gamma = 0.9\nbatch_size = 32\n[optim]\nlearning_rate = 0.01\n").unwrap();
    let file = dir.join("user.toml");
    std::fs::write(&file, "batch_size = 128\n[optim]\nbetas = [0.8, 0.9]\n").unwrap();
    let config: TestConfig = load_config(Some(&preset), Some(&file), &["gamma=0.5".to_string()]).unwrap();
    assert_eq!(config.gamma, 0.5, "--set wins over the preset");
    assert_eq!(config.batch_size, 128, "the file wins over the preset");
    assert_eq!(config.optim.learning_rate, 0.01, "nested preset keys merge, not replace the table");
    assert_eq!(config.optim.betas, vec![0.8, 0.9]);

    // The resolved config round-trips through config.toml.
    let path = dir.join("config.toml");
    std::fs::write(&path, config_to_toml(&config).unwrap()).unwrap();
    let back: TestConfig = read_config(&path).unwrap();
    assert_eq!(back, config);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn config_type_errors_name_key_and_expected_type() {
    let Err(err) = builder().set("batch_size=fast") else { panic!("accepted a string for an integer") };
    let HarnessError::ConfigType { key, expected, found } = &err else { panic!("wrong error: {err}") };
    assert_eq!((key.as_str(), expected.as_str()), ("batch_size", "an integer"));
    assert!(found.starts_with("a string"), "{found}");
    assert_eq!(err.to_string(), "config key `batch_size`: expected an integer, got a string (\"fast\")");

    let Err(HarnessError::ConfigType { key, expected, .. }) = builder().set("optim.learning_rate=true") else {
        panic!()
    };
    assert_eq!((key.as_str(), expected.as_str()), ("optim.learning_rate", "a float"));
    // An array element of the wrong type names its index.
    let Err(HarnessError::ConfigType { key, expected, .. }) = builder().set("hidden_sizes=[64, 1.5]") else { panic!() };
    assert_eq!((key.as_str(), expected.as_str()), ("hidden_sizes[1]", "an integer"));
    // A float where an integer is expected is not silently truncated.
    assert!(matches!(builder().set("batch_size=64.0"), Err(HarnessError::ConfigType { .. })));
    // A scalar key used as a table.
    let Err(HarnessError::ConfigType { key, .. }) = builder().set("gamma.x=1") else { panic!() };
    assert_eq!(key, "gamma");
    // A wrong type in a file.
    assert!(matches!(builder().toml_str("[optim]\nbetas = \"x\"\n", "f"), Err(HarnessError::ConfigType { .. })));
    // A wrong type for an Option field is caught by serde, naming the key.
    let Err(err) = builder().set("target_kl=[1]") else { panic!() };
    assert!(err.to_string().contains("target_kl"), "{err}");
    // Malformed assignments.
    assert!(matches!(builder().set("gamma"), Err(HarnessError::Config(_))));
    assert!(matches!(builder().set("optim..learning_rate=1"), Err(HarnessError::Config(_))));
}

#[test]
fn config_validate_runs_after_merging() {
    let Err(err) = builder().set("gamma=1.5").unwrap().build() else { panic!("validate did not run") };
    assert!(matches!(&err, HarnessError::InvalidConfig(m) if m.contains("gamma must lie in [0, 1]")), "{err}");
}

#[test]
fn every_zoo_file_is_compiled_in_and_names_a_registered_algorithm() {
    // A preset file the binary does not embed would be silently ignored.
    let zoo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../zoo");
    let names: Vec<&str> = deeprl_algos::registry::algorithms().iter().map(|e| e.name).collect();
    let mut files = 0;
    for entry in std::fs::read_dir(&zoo).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let algo = path.file_stem().unwrap().to_string_lossy().into_owned();
        assert!(names.contains(&algo.as_str()), "zoo/{algo}.toml: no registered algorithm `{algo}`");
        let envs = deeprl_algos::harness::config::zoo_envs(&algo).unwrap();
        assert!(!envs.is_empty(), "zoo/{algo}.toml is not in ZOO_FILES (or has no presets)");
        files += 1;
    }
    assert!(files >= 20, "found {files} zoo files in {}", zoo.display());
}

#[test]
fn zoo_file_parses_one_table_per_env() {
    let text = r#"
["CartPole-v1"]
gamma = 0.98
hidden_sizes = [32]

["Pendulum-v1"]
batch_size = 256
"#;
    let zoo = parse_zoo(text, "zoo/test.toml").unwrap();
    assert_eq!(zoo.keys().collect::<Vec<_>>(), ["CartPole-v1", "Pendulum-v1"]);
    let preset = zoo_preset_from(text, "zoo/test.toml", "CartPole-v1").unwrap().unwrap();
    let config: TestConfig = builder().preset(&preset).unwrap().build().unwrap();
    assert_eq!((config.gamma, config.hidden_sizes.clone()), (0.98, vec![32]));
    assert_eq!(zoo_preset_from(text, "zoo/test.toml", "Acrobot-v1").unwrap(), None);
    let Err(err) = parse_zoo("gamma = 0.9\n", "zoo/bad.toml") else { panic!() };
    assert!(err.to_string().contains("zoo/bad.toml") && err.to_string().contains("`gamma`"), "{err}");
    assert!(parse_zoo("[broken", "zoo/x.toml").is_err());
}

#[test]
fn levenshtein_and_closest_key() {
    assert_eq!(levenshtein("kitten", "sitting"), 3);
    assert_eq!(levenshtein("", "abc"), 3);
    assert_eq!(levenshtein("gamma", "gamma"), 0);
    let valid = vec!["gamma".to_string(), "gae_lambda".to_string(), "optim.learning_rate".to_string()];
    assert_eq!(closest_key("gama", &valid).as_deref(), Some("gamma"));
    assert_eq!(closest_key("gae_lamda", &valid).as_deref(), Some("gae_lambda"));
    assert_eq!(closest_key("learning_rate", &valid).as_deref(), Some("optim.learning_rate"));
    assert_eq!(closest_key("xyzzy_plugh", &valid), None);
}

// ---------------------------------------------------------------------------------------------
// Run directories

#[test]
fn utc_timestamps_match_known_dates() {
    assert_eq!(utc_timestamp(at_unix(0)), "19700101-000000");
    assert_eq!(utc_timestamp(at_unix(951_782_400)), "20000229-000000"); // a leap day
    assert_eq!(utc_timestamp(at_unix(1_700_000_000)), "20231114-221320");
    assert_eq!(utc_timestamp(at_unix(4_107_542_399)), "21000228-235959"); // 2100 is not a leap year
    assert_eq!(utc_timestamp(at_unix(4_107_542_400)), "21000301-000000");
    assert_eq!(civil_from_days(-1), (1969, 12, 31));
    assert_eq!(civil_from_days(-719_468), (0, 3, 1));
}

#[test]
fn run_dir_naming_and_layout() {
    let base = scratch("run-naming");
    let t = at_unix(1_700_000_000);
    assert_eq!(run_name("ppo", "ALE/Pong-v5", 3, t), "ppo-ALE_Pong-v5-3-20231114-221320");
    let run = RunDir::create_at(&base, "reinforce", "CartPole-v1", 7, t).unwrap();
    assert_eq!(run.path(), base.join("reinforce-CartPole-v1-7-20231114-221320"));
    assert!(run.checkpoints_dir().is_dir());
    let info = run.info().unwrap();
    assert_eq!((info.algo.as_str(), info.env_id.as_str(), info.seed), ("reinforce", "CartPole-v1", 7));
    assert_eq!(run.metrics_path(), run.path().join("metrics.csv"));
    assert_eq!(run.eval_path(), run.path().join("eval.json"));
    assert_eq!(run.checkpoint_path(CheckpointKind::Step(500)), run.path().join("checkpoints/step_500"));
    // Same second, same name: the second run gets a suffix instead of sharing the folder.
    let again = RunDir::create_at(&base, "reinforce", "CartPole-v1", 7, t).unwrap();
    assert_eq!(again.path(), base.join("reinforce-CartPole-v1-7-20231114-221320-2"));
    // Names parse back (env ids contain dashes).
    let parsed = parse_run_name("reinforce-CartPole-v1-7-20231114-221320").unwrap();
    assert_eq!((parsed.algo.as_str(), parsed.env_id.as_str(), parsed.seed), ("reinforce", "CartPole-v1", 7));
    assert_eq!(parse_run_name("not-a-run"), None);
    // The config is written atomically as TOML.
    run.write_config(&TestConfig::default()).unwrap();
    let text = std::fs::read_to_string(run.config_path()).unwrap();
    assert!(text.contains("gamma = 0.99") && text.contains("[optim]"), "{text}");
    assert!(RunDir::open(&base.join("missing")).is_err());
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn checkpoints_resume_from_the_latest_complete_one() {
    let base = scratch("checkpoints");
    let run = RunDir::create_at(&base, "dqn", "CartPole-v1", 0, at_unix(0)).unwrap();
    let meta = |kind, step| CheckpointMeta {
        algo: "dqn".into(),
        kind,
        step,
        episodes: step / 10,
        wall_time_s: 1.0,
        eval_mean_return: None,
        log_mark: None,
    };
    let save = |kind, step, content: &str| {
        let content = content.to_string();
        run.save_checkpoint(&meta(kind, step), move |dir| {
            std::fs::write(dir.join("weights.txt"), &content).map_err(|e| HarnessError::io(dir, e))
        })
        .unwrap()
    };
    assert_eq!(run.latest_checkpoint().unwrap(), None);
    save(CheckpointKind::Step(100), 100, "a");
    save(CheckpointKind::Best, 150, "best");
    save(CheckpointKind::Step(200), 200, "b");
    let latest = run.latest_checkpoint().unwrap().unwrap();
    assert_eq!((latest.meta.step, latest.path.clone()), (200, run.checkpoint_path(CheckpointKind::Step(200))));
    // A folder without checkpoint.json (a crash mid-save) is ignored.
    std::fs::create_dir_all(run.checkpoints_dir().join("step_900")).unwrap();
    assert_eq!(run.latest_checkpoint().unwrap().unwrap().meta.step, 200);
    // Saving `best` again replaces the old one.
    let best = save(CheckpointKind::Best, 250, "better");
    assert_eq!(std::fs::read_to_string(best.join("weights.txt")).unwrap(), "better");
    // `final` at the same step as a periodic checkpoint wins; `best` is never a resume point.
    save(CheckpointKind::Final, 200, "final");
    let latest = run.latest_checkpoint().unwrap().unwrap();
    assert_eq!(latest.meta.kind, CheckpointKind::Final);
    // Pruning keeps the newest periodic checkpoint only, and leaves best/final alone.
    run.prune_step_checkpoints(1).unwrap();
    let kinds: Vec<CheckpointKind> = run.checkpoints().unwrap().into_iter().map(|c| c.meta.kind).collect();
    // Equal steps sort by folder name: `final` before `step_200`.
    assert_eq!(kinds, vec![CheckpointKind::Final, CheckpointKind::Step(200), CheckpointKind::Best]);
    // No temporary folders are left behind.
    let leftovers: Vec<_> = std::fs::read_dir(run.checkpoints_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty());
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn atomic_write_replaces_content_without_leftovers() {
    let dir = scratch("atomic");
    let path = dir.join("eval.json");
    write_atomic(&path, b"first").unwrap();
    write_atomic(&path, b"second").unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), b"second");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    assert!(matches!(write_atomic(&dir.join("no/such/dir/file"), b"x"), Err(HarnessError::Io { .. })));
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------------------
// TensorBoard events

/// Bitwise CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), independent of the crate.
fn crc32c_bitwise(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0x82F6_3B78 } else { crc >> 1 };
        }
    }
    !crc
}

/// TFRecord's mask, written as the format documents it (not with `rotate_right`, on purpose).
#[allow(clippy::manual_rotate)]
fn mask(crc: u32) -> u32 {
    ((crc >> 15) | (crc << 17)).wrapping_add(0xa282_ead8)
}

#[test]
fn tfevents_records_have_valid_framing_and_decode() {
    assert_eq!(crc32c_bitwise(b"123456789"), 0xE306_9283, "the reference CRC itself is right");
    let dir = scratch("tfevents");
    let path = dir.join("events.out.tfevents.1.test");
    let start = at_unix(1_700_000_000);
    {
        let mut w = EventWriter::create_file(&path, start).unwrap();
        w.add_scalar_at("train/loss", 0.5, 10, start).unwrap();
        w.add_scalar_at("eval/mean_return", -123.25, 20, start).unwrap();
        w.add_scalar("train/loss", 0.25, 30).unwrap();
    } // dropped: flushed
    let bytes = std::fs::read(&path).unwrap();

    // Walk the records by hand.
    let mut pos = 0;
    let mut payloads = Vec::new();
    while pos < bytes.len() {
        let len_bytes: [u8; 8] = bytes[pos..pos + 8].try_into().unwrap();
        let len = u64::from_le_bytes(len_bytes) as usize;
        let len_crc = u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().unwrap());
        assert_eq!(len_crc, mask(crc32c_bitwise(&len_bytes)), "length CRC of record at {pos}");
        let data = &bytes[pos + 12..pos + 12 + len];
        let data_crc = u32::from_le_bytes(bytes[pos + 12 + len..pos + 16 + len].try_into().unwrap());
        assert_eq!(data_crc, mask(crc32c_bitwise(data)), "data CRC of record at {pos}");
        payloads.push(data.to_vec());
        pos += 16 + len;
    }
    assert_eq!(pos, bytes.len(), "no trailing bytes");
    assert_eq!(payloads.len(), 4);

    let events: Vec<deeprl_algos::harness::tfevents::Event> =
        payloads.iter().map(|p| deeprl_algos::harness::tfevents::Event::decode(p.as_slice()).unwrap()).collect();
    assert_eq!(events[0].what, Some(EventWhat::FileVersion(FILE_VERSION.into())));
    assert_eq!(FILE_VERSION, "brain.Event:2");
    assert_eq!(events[0].wall_time, 1_700_000_000.0);
    assert_eq!((events[1].step, events[1].scalars()), (10, vec![("train/loss", 0.5f32)]));
    assert_eq!((events[2].step, events[2].scalars()), (20, vec![("eval/mean_return", -123.25f32)]));
    assert_eq!((events[3].step, events[3].scalars()), (30, vec![("train/loss", 0.25f32)]));
    assert!(events[3].wall_time >= 1_700_000_000.0);
    // The crate's reader agrees, and catches a flipped bit.
    assert_eq!(read_events(&path).unwrap(), events);
    let mut corrupt = bytes.clone();
    let last = corrupt.len() - 6;
    corrupt[last] ^= 1;
    assert!(read_records(&corrupt).unwrap_err().contains("data CRC mismatch"));
    assert!(read_records(&bytes[..bytes.len() - 2]).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------------------
// Metrics

#[test]
fn metrics_csv_is_long_format_and_mirrored_to_tensorboard() {
    let dir = scratch("metrics");
    let tb_path;
    {
        let mut logger = MetricsLogger::create(&dir).unwrap();
        logger.log(0, "train/loss", 1.5).unwrap();
        logger.log_all(100, &[("rollout/episode_return", 22.0), ("train/loss", -0.125)]).unwrap();
        logger.log(200, "eval/mean_return", f64::NAN).unwrap();
        assert_eq!(logger.latest("train/loss"), Some(-0.125));
        assert_eq!(logger.latest_entry("rollout/episode_return"), Some((100, 22.0)));
        assert_eq!(logger.latest("missing"), None);
        assert!(matches!(logger.log(1, "bad,key", 1.0), Err(HarnessError::InvalidArgument(_))));
        tb_path = logger.tfevents_path().unwrap().to_path_buf();
    } // dropped: flushed
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "step,time,key,value");
    assert_eq!(lines.len(), 5);
    let fields: Vec<Vec<&str>> = lines[1..].iter().map(|l| l.split(',').collect()).collect();
    let without_time: Vec<(&str, &str, &str)> = fields.iter().map(|f| (f[0], f[2], f[3])).collect();
    assert_eq!(
        without_time,
        vec![
            ("0", "train/loss", "1.5"),
            ("100", "rollout/episode_return", "22"),
            ("100", "train/loss", "-0.125"),
            ("200", "eval/mean_return", "NaN")
        ]
    );
    let times: Vec<f64> = fields.iter().map(|f| f[1].parse().unwrap()).collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]) && times[0] >= 0.0, "{times:?}");

    let rows = read_metrics(&dir.join("metrics.csv")).unwrap();
    assert_eq!(series(&rows, "train/loss"), vec![(0, 1.5), (100, -0.125)]);
    assert!(rows[3].value.is_nan());

    // The same scalars went to TensorBoard (after the file_version header).
    let events = read_events(&tb_path).unwrap();
    let scalars: Vec<(i64, String, f32)> = events
        .iter()
        .flat_map(|e| e.scalars().into_iter().map(move |(t, v)| (e.step, t.to_string(), v)))
        .filter(|s| !s.2.is_nan())
        .collect();
    assert_eq!(
        scalars,
        vec![
            (0, "train/loss".to_string(), 1.5),
            (100, "rollout/episode_return".to_string(), 22.0),
            (100, "train/loss".to_string(), -0.125)
        ]
    );

    // Resuming appends (no second header) and continues the clock.
    {
        let mut logger = MetricsLogger::resume(&dir).unwrap();
        assert!(logger.elapsed_s() >= times[3]);
        logger.log(300, "train/loss", 2.0).unwrap();
    }
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(text.matches(CSV_HEADER).count(), 1);
    assert_eq!(read_metrics(&dir.join("metrics.csv")).unwrap().len(), 5);
    std::fs::write(dir.join("metrics.csv"), "step,time,key,value\n1,0.0,a\n").unwrap();
    let Err(err) = read_metrics(&dir.join("metrics.csv")) else { panic!() };
    assert!(err.to_string().contains("line 2"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------------------
// Plots

fn decode_png(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

fn count_pixels(img: &image::RgbImage, pred: impl Fn(&image::Rgb<u8>) -> bool) -> usize {
    img.pixels().filter(|p| pred(p)).count()
}

fn synthetic_rows(scale: f64, offset: f64) -> Vec<MetricRow> {
    let mut rows = Vec::new();
    for i in 0..50u64 {
        let step = i * 200;
        let ret = offset + scale * (i as f64).sqrt() + if i % 2 == 0 { 3.0 } else { -3.0 };
        rows.push(MetricRow { step, time: i as f64, key: keys::EPISODE_RETURN.into(), value: ret });
        rows.push(MetricRow {
            step,
            time: i as f64,
            key: keys::RETURN_MEAN.into(),
            value: offset + scale * (i as f64).sqrt(),
        });
        if i % 10 == 0 {
            rows.push(MetricRow {
                step,
                time: i as f64,
                key: keys::EVAL_MEAN_RETURN.into(),
                value: offset + scale * (i as f64).sqrt() + 5.0,
            });
        }
    }
    rows
}

fn write_rows(path: &Path, rows: &[MetricRow]) {
    let mut f = std::fs::File::create(path).unwrap();
    writeln!(f, "{CSV_HEADER}").unwrap();
    for r in rows {
        writeln!(f, "{},{},{},{}", r.step, r.time, r.key, r.value).unwrap();
    }
}

#[test]
fn learning_curve_png_decodes_and_shows_the_curves() {
    let dir = scratch("plot-curve");
    let out = dir.join("learning_curve.png");
    plot_learning_curve(&synthetic_rows(20.0, 10.0), "reinforce on CartPole-v1 (seed 0)", &out).unwrap();
    let img = decode_png(&out);
    assert_eq!(img.dimensions(), (1024, 640));
    let non_white = count_pixels(&img, |p| p.0 != [255, 255, 255]);
    assert!(non_white > 5_000, "the plot is nearly blank: {non_white} non-white pixels");
    let blue = palette(0);
    let red = palette(3);
    assert!(count_pixels(&img, |p| p.0 == [blue.0, blue.1, blue.2]) > 200, "running-mean line missing");
    assert!(count_pixels(&img, |p| p.0 == [red.0, red.1, red.2]) > 100, "evaluation line missing");
    // Dark pixels in the top band: the title was rendered with the bundled font.
    let title_ink = img.enumerate_pixels().filter(|(_, y, p)| *y < 40 && p.0.iter().all(|c| *c < 100)).count();
    assert!(title_ink > 100, "no title text: {title_ink}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no temporary file left");
    // Nothing to plot is an error, not an empty picture.
    assert!(plot_learning_curve(&[], "empty", &dir.join("empty.png")).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn plot_runs_overlays_groups_of_seeds() {
    let base = scratch("plot-runs");
    let mut dirs = Vec::new();
    for (algo, seed, scale) in [("ppo", 0, 20.0), ("ppo", 1, 25.0), ("dqn", 0, 10.0)] {
        let run = RunDir::create_at(&base, algo, "CartPole-v1", seed, at_unix(1000)).unwrap();
        write_rows(&run.metrics_path(), &synthetic_rows(scale, 0.0));
        dirs.push(run.path().to_path_buf());
    }
    let out = base.join("compare.png");
    plot_runs(&dirs, &out).unwrap();
    let img = decode_png(&out);
    assert_eq!(img.dimensions(), (1024, 640));
    // Two groups: the first two colours of the palette are both drawn (ordered by (algo, env):
    // dqn first, then ppo).
    for i in 0..2 {
        let c = palette(i);
        assert!(count_pixels(&img, |p| p.0 == [c.0, c.1, c.2]) > 200, "group {i} missing");
    }
    assert!(plot_runs(&[], &out).is_err());
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn curves_aggregate_on_a_common_grid() {
    let a = vec![(0.0, 0.0), (10.0, 10.0)];
    let b = vec![(0.0, 2.0), (5.0, 2.0), (10.0, 4.0)];
    assert_eq!(interpolate(&a, 2.5), Some(2.5));
    assert_eq!(interpolate(&b, 7.5), Some(3.0));
    assert_eq!(interpolate(&b, -1.0), Some(2.0));
    assert_eq!(interpolate(&b, 99.0), Some(4.0));
    assert_eq!(interpolate(&[], 1.0), None);
    let agg = aggregate_curves(&[a.clone(), b], 3).unwrap();
    assert_eq!(agg.steps, vec![0.0, 5.0, 10.0]);
    assert_eq!(agg.mean, vec![1.0, 3.5, 7.0]);
    assert_eq!(agg.min, vec![0.0, 2.0, 4.0]);
    assert_eq!(agg.max, vec![2.0, 5.0, 10.0]);
    assert_eq!(agg.std, vec![1.0, 1.5, 3.0]);
    // The grid spans only the steps every curve covers.
    let short = vec![(2.0, 1.0), (6.0, 1.0)];
    let agg = aggregate_curves(&[a, short], 5).unwrap();
    assert_eq!(agg.steps, vec![2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(agg.mean[0], 1.5);
    assert!(aggregate_curves(&[], 5).is_none());
}

#[test]
fn step_axis_labels_are_short() {
    assert_eq!(format_steps(0.0), "0");
    assert_eq!(format_steps(950.0), "950");
    assert_eq!(format_steps(2500.0), "2.5k");
    assert_eq!(format_steps(1_000_000.0), "1M");
    assert_eq!(format_steps(1_250_000.0), "1.25M");
}

// ---------------------------------------------------------------------------------------------
// Progress and interrupts

#[derive(Clone, Default)]
struct SharedBuf(Arc<Mutex<Vec<u8>>>);

impl Write for SharedBuf {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl SharedBuf {
    fn lines(&self) -> Vec<serde_json::Value> {
        let text = String::from_utf8(self.0.lock().unwrap().clone()).unwrap();
        text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    }
}

#[test]
fn quiet_progress_prints_rate_limited_json_lines() {
    let s = ProgressSnapshot { step: 2000, episodes: 31, mean_return: Some(45.5), steps_per_s: 1000.0 };
    assert_eq!(json_line(&s), r#"{"episodes":31,"mean_return":45.5,"step":2000,"steps_per_s":1000.0}"#);
    let none = ProgressSnapshot { mean_return: None, steps_per_s: f64::INFINITY, ..s };
    assert_eq!(json_line(&none), r#"{"episodes":31,"mean_return":null,"step":2000,"steps_per_s":null}"#);

    let t0 = Instant::now();
    let mut limiter = RateLimiter::new(Duration::from_secs(1));
    assert!(limiter.ready(t0));
    assert!(!limiter.ready(t0 + Duration::from_millis(999)));
    assert!(limiter.ready(t0 + Duration::from_millis(1000)));
    assert!(!limiter.ready(t0 + Duration::from_millis(1500)));

    // An hour between lines: the first update prints, later ones wait; finish always prints.
    let buf = SharedBuf::default();
    let mut progress = Progress::json_to(Box::new(buf.clone()), Duration::from_secs(3600), 0);
    progress.update(10, 0, None);
    progress.update(20, 1, Some(5.0));
    progress.update(30, 2, Some(6.0));
    progress.finish(40, 3, Some(7.0));
    let lines = buf.lines();
    assert_eq!(lines.len(), 2);
    assert_eq!((lines[0]["step"].as_u64(), lines[0]["mean_return"].is_null()), (Some(10), true));
    assert_eq!((lines[1]["step"].as_u64(), lines[1]["episodes"].as_u64()), (Some(40), Some(3)));
    assert_eq!(lines[1]["mean_return"].as_f64(), Some(7.0));
    // No limit: every update prints.
    let buf = SharedBuf::default();
    let mut progress = Progress::json_to(Box::new(buf.clone()), Duration::ZERO, 0);
    (1..=5).for_each(|i| progress.update(i, 0, None));
    assert_eq!(buf.lines().len(), 5);
}

#[test]
fn interrupt_flag_stops_then_exits() {
    let flag = InterruptFlag::new();
    assert!(!flag.is_set());
    assert_eq!(flag.on_signal(), SignalAction::RequestStop);
    assert!(flag.is_set());
    assert_eq!(flag.on_signal(), SignalAction::Exit);
    flag.clear();
    assert!(!flag.is_set());
    // Installing the process-wide handler twice is fine.
    interrupt::install_handler().unwrap();
    interrupt::install_handler().unwrap();
}

// ---------------------------------------------------------------------------------------------
// Evaluation

#[test]
fn evaluate_gives_the_hand_computed_returns() {
    let mut env = Countdown::new();
    // Seeds 10, 11, 12: lengths 2, 3, 1; returns 1+2 = 3, 1+2+3 = 6, 1.
    let report = evaluate(&mut env, 3, 10, &mut |_obs| Ok(Action::Discrete(1))).unwrap();
    assert_eq!(report.returns, vec![3.0, 6.0, 1.0]);
    assert_eq!(report.lengths, vec![2, 3, 1]);
    assert!((report.mean - 10.0 / 3.0).abs() < 1e-12);
    // Population std: sqrt(((3 - 10/3)^2 + (6 - 10/3)^2 + (1 - 10/3)^2) / 3) = sqrt(114/27).
    assert!((report.std - (114.0f64 / 27.0).sqrt()).abs() < 1e-12);
    assert_eq!(report.mean_length(), 2.0);
    assert_eq!(report.env_id, "Countdown-v0");

    // The policy sees the observations: act 1 only while two or more steps are left.
    let report = evaluate(&mut env, 3, 10, &mut |obs| Ok(Action::Discrete(usize::from(obs[0] >= 2.0)))).unwrap();
    assert_eq!(report.returns, vec![1.0, 3.0, 0.0]);

    // A never-ending episode is cut at the cap.
    let mut endless = Countdown::new();
    endless.endless = true;
    let report = evaluate_with_limit(&mut endless, 2, 0, 5, &mut |_| Ok(Action::Discrete(1))).unwrap();
    assert_eq!(report.lengths, vec![5, 5]);
    assert_eq!(report.returns, vec![15.0, 15.0]);

    // Errors: no episodes, an invalid action, a failing policy.
    assert!(matches!(
        evaluate(&mut env, 0, 0, &mut |_| Ok(Action::Discrete(0))),
        Err(HarnessError::InvalidArgument(_))
    ));
    let Err(err) = evaluate(&mut env, 1, 0, &mut |_| Ok(Action::Discrete(5))) else { panic!() };
    assert!(matches!(err, HarnessError::Env(_)) && err.to_string().contains("out of range"), "{err}");
    assert!(evaluate(&mut env, 1, 0, &mut |_| Err(HarnessError::InvalidArgument("boom".into()))).is_err());

    // eval.json round-trips.
    let dir = scratch("eval-json");
    let report = EvalReport::from_episodes("Countdown-v0", 10, vec![3.0, 6.0, 1.0], vec![2, 3, 1]);
    report.write_json(&dir.join("eval.json")).unwrap();
    assert_eq!(EvalReport::read_json(&dir.join("eval.json")).unwrap(), report);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    assert_eq!(json["returns"], serde_json::json!([3.0, 6.0, 1.0]));
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------------------
// The training loop plumbing, with a scripted agent

/// An agent that always plays action 1 on a `Countdown` env and learns nothing; it follows the
/// `learn` contract and saves its step counter.
struct ScriptedAgent {
    env: Countdown,
    steps: u64,
    /// Ask for a stop (as Ctrl-C would) at this step.
    stop_at: Option<u64>,
}

impl ScriptedAgent {
    fn new() -> Self {
        Self { env: Countdown::new(), steps: 0, stop_at: None }
    }
}

impl Agent for ScriptedAgent {
    fn algo_name(&self) -> &'static str {
        "scripted"
    }
    fn act(&mut self, _obs: &[f32], _deterministic: bool) -> Result<Action> {
        Ok(Action::Discrete(1))
    }
    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let mut obs = [0.0f32];
        let mut episode = 0u64;
        self.env.reset_into(Some(episode), &mut obs)?;
        let (mut ret, mut len) = (0.0, 0usize);
        while self.steps < total_steps {
            let action = self.act(&obs, false)?;
            let out = self.env.step_into(&action, &mut obs)?;
            self.steps += 1;
            ret += out.reward;
            len += 1;
            if out.done() {
                ctx.record_episode(self.steps, ret, len)?;
                episode += 1;
                self.env.reset_into(Some(episode), &mut obs)?;
                (ret, len) = (0.0, 0);
            }
            if self.stop_at == Some(self.steps) {
                ctx.request_stop(StopReason::Interrupted);
            }
            let step = self.steps;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }
    fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join("agent.json");
        std::fs::write(&path, format!("{{\"steps\":{}}}", self.steps)).map_err(|e| HarnessError::io(&path, e))
    }
}

fn quiet_options(total_steps: u64) -> TrainOptions {
    TrainOptions {
        progress: ProgressMode::Silent,
        stop_on_ctrl_c: false,
        log_every: 10,
        ..TrainOptions::new(total_steps)
    }
}

#[test]
fn train_writes_metrics_checkpoints_and_plot() {
    let base = scratch("train-run");
    let run = RunDir::create_at(&base, "scripted", "Countdown-v0", 0, at_unix(0)).unwrap();
    let run_path = run.path().to_path_buf();
    let mut ctx = TrainContext::for_run(run, quiet_options(60)).unwrap();
    ctx.add_callback(EvalCallback::new(Box::new(Countdown::new()), 20, 3, 10));
    ctx.add_callback(CheckpointCallback::new(25, 2));
    let mut agent = ScriptedAgent::new();
    let summary = train(&mut agent, &mut ctx).unwrap();
    assert_eq!(summary.steps, 60);
    assert_eq!(summary.stop_reason, None);
    // Episodes of lengths 1, 2, 3, 1, 2, 3, ... (seeds 0, 1, 2, ...): 6 steps per 3 episodes.
    assert_eq!(summary.episodes, 30);
    // Their returns 1, 3, 6 repeat: the window of 100 holds all 30, mean 10/3.
    assert!((summary.mean_return.unwrap() - 10.0 / 3.0).abs() < 1e-12);

    let rows = read_metrics(&run_path.join("metrics.csv")).unwrap();
    // Evaluations at steps 20, 40, 60 with the hand-computed mean of seeds 10..13.
    let evals = series(&rows, keys::EVAL_MEAN_RETURN);
    assert_eq!(evals.iter().map(|e| e.0).collect::<Vec<_>>(), vec![20, 40, 60]);
    assert!(evals.iter().all(|e| (e.1 - 10.0 / 3.0).abs() < 1e-12));
    assert_eq!(series(&rows, keys::EPISODE_RETURN).len(), 30);
    assert_eq!(series(&rows, keys::EPISODE_RETURN)[..3], [(1, 1.0), (3, 3.0), (6, 6.0)]);
    let means = series(&rows, keys::RETURN_MEAN);
    assert_eq!(means.first().map(|m| m.0), Some(10));

    let run = RunDir::open(&run_path).unwrap();
    let kinds: Vec<CheckpointKind> = run.checkpoints().unwrap().into_iter().map(|c| c.meta.kind).collect();
    // Periodic at 25 and 50 (keep 2), best at the first evaluation (20; later ones only tie).
    assert_eq!(
        kinds,
        vec![CheckpointKind::Best, CheckpointKind::Step(25), CheckpointKind::Step(50), CheckpointKind::Final]
    );
    let best = run.checkpoint_path(CheckpointKind::Best);
    assert_eq!(std::fs::read_to_string(best.join("agent.json")).unwrap(), "{\"steps\":20}");
    let latest = run.latest_checkpoint().unwrap().unwrap();
    assert_eq!((latest.meta.kind, latest.meta.step, latest.meta.episodes), (CheckpointKind::Final, 60, 30));
    assert_eq!(std::fs::read_to_string(latest.path.join("agent.json")).unwrap(), "{\"steps\":60}");
    assert_eq!(summary.final_checkpoint, Some(latest.path));
    // The learning curve was drawn, and TensorBoard got the scalars.
    assert_eq!(decode_png(&run.learning_curve_path()).dimensions(), (1024, 640));
    let tb: Vec<PathBuf> = std::fs::read_dir(&run_path)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."))
        .collect();
    assert_eq!(tb.len(), 1);
    let n_scalars: usize = read_events(&tb[0]).unwrap().iter().map(|e| e.scalars().len()).sum();
    assert_eq!(n_scalars, rows.len());
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn a_stop_request_ends_learning_with_a_resumable_checkpoint() {
    let base = scratch("train-stop");
    let run = RunDir::create_at(&base, "scripted", "Countdown-v0", 0, at_unix(0)).unwrap();
    let run_path = run.path().to_path_buf();
    let mut ctx = TrainContext::for_run(run, quiet_options(1000)).unwrap();
    let mut agent = ScriptedAgent { stop_at: Some(37), ..ScriptedAgent::new() };
    let summary = train(&mut agent, &mut ctx).unwrap();
    assert_eq!((summary.steps, summary.stop_reason), (37, Some(StopReason::Interrupted)));
    let latest = RunDir::open(&run_path).unwrap().latest_checkpoint().unwrap().unwrap();
    assert_eq!((latest.meta.kind, latest.meta.step), (CheckpointKind::Final, 37));
    assert_eq!(std::fs::read_to_string(latest.path.join("agent.json")).unwrap(), "{\"steps\":37}");

    // Resuming appends to metrics.csv; a budget already spent is refused.
    let mut ctx =
        TrainContext::for_run(RunDir::open(&run_path).unwrap(), TrainOptions { start_step: 37, ..quiet_options(45) })
            .unwrap();
    // Periods align to the resumed step: evaluations at 40 and 45, not at once at 38.
    ctx.add_callback(EvalCallback::new(Box::new(Countdown::new()), 5, 1, 0));
    let mut resumed = ScriptedAgent { steps: 37, ..ScriptedAgent::new() };
    assert_eq!(train(&mut resumed, &mut ctx).unwrap().steps, 45);
    let rows = read_metrics(&run_path.join("metrics.csv")).unwrap();
    assert_eq!(rows.iter().map(|r| r.step).max(), Some(45));
    assert_eq!(series(&rows, keys::EVAL_MEAN_RETURN).iter().map(|e| e.0).collect::<Vec<_>>(), vec![40, 45]);
    let mut ctx = TrainContext::in_memory(TrainOptions { start_step: 50, ..quiet_options(40) });
    assert!(matches!(train(&mut ScriptedAgent::new(), &mut ctx), Err(HarnessError::InvalidArgument(_))));
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn reward_thresholds_stop_training_early() {
    // Training-return threshold: the mean of 1, 3, 6 over the first three episodes is 10/3.
    let mut ctx = TrainContext::in_memory(quiet_options(1000));
    ctx.add_callback(StopOnReturn::new(3.0, 3));
    let summary = train(&mut ScriptedAgent::new(), &mut ctx).unwrap();
    assert_eq!(summary.steps, 6, "stops right after the third episode");
    assert!(matches!(summary.stop_reason, Some(StopReason::RewardThreshold { threshold, .. }) if threshold == 3.0));
    assert_eq!(summary.final_checkpoint, None, "no run folder, no checkpoint");

    // Evaluation threshold: the first evaluation (step 15) already reaches 10/3.
    let mut ctx = TrainContext::in_memory(quiet_options(1000));
    ctx.add_callback(EvalCallback::new(Box::new(Countdown::new()), 15, 3, 10).stop_at(3.0));
    let summary = train(&mut ScriptedAgent::new(), &mut ctx).unwrap();
    assert_eq!(summary.steps, 15);
    assert!((ctx.logger().latest(keys::EVAL_MEAN_RETURN).unwrap() - 10.0 / 3.0).abs() < 1e-12);

    // An unreachable threshold never stops.
    let mut ctx = TrainContext::in_memory(quiet_options(30));
    ctx.add_callback(StopOnReturn::new(100.0, 1));
    let summary = train(&mut ScriptedAgent::new(), &mut ctx).unwrap();
    assert_eq!((summary.steps, summary.stop_reason), (30, None));
}

#[test]
fn on_step_fires_callbacks_when_a_period_is_crossed() {
    // An agent reporting only every 7 steps still gets evaluations at 10, 20, 30 (crossed at 14,
    // 21, 35), not skipped and not repeated.
    struct Coarse;
    impl Agent for Coarse {
        fn algo_name(&self) -> &'static str {
            "coarse"
        }
        fn act(&mut self, _obs: &[f32], _deterministic: bool) -> Result<Action> {
            Ok(Action::Discrete(1))
        }
        fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
            let mut step = 0;
            while step < total_steps {
                step += 7;
                if let ControlFlow::Break(_) = ctx.on_step(self, step)? {
                    break;
                }
            }
            Ok(())
        }
        fn save(&self, _dir: &Path) -> Result<()> {
            Ok(())
        }
    }
    let dir = scratch("coarse");
    let logger = MetricsLogger::csv_only(&dir.join("metrics.csv")).unwrap();
    let mut ctx = TrainContext::new(None, logger, quiet_options(35));
    ctx.add_callback(EvalCallback::new(Box::new(Countdown::new()), 10, 1, 0));
    train(&mut Coarse, &mut ctx).unwrap();
    drop(ctx);
    let rows = read_metrics(&dir.join("metrics.csv")).unwrap();
    let eval_steps: Vec<u64> = series(&rows, keys::EVAL_MEAN_RETURN).iter().map(|e| e.0).collect();
    assert_eq!(eval_steps, vec![14, 21, 35]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_resumed_evaluation_keeps_a_better_earlier_best() {
    let base = scratch("resume-best");
    let run = RunDir::create_at(&base, "scripted", "Countdown-v0", 0, at_unix(0)).unwrap();
    let run_path = run.path().to_path_buf();
    // An earlier best nothing can beat: the evaluations at 10 and 20 save no `best`.
    let mut ctx = TrainContext::for_run(run, quiet_options(20)).unwrap();
    ctx.add_callback(EvalCallback::new(Box::new(Countdown::new()), 10, 1, 0).with_best(Some(1e9)));
    train(&mut ScriptedAgent::new(), &mut ctx).unwrap();
    let run = RunDir::open(&run_path).unwrap();
    assert_eq!(run.best_eval_return().unwrap(), None);
    assert!(!run.checkpoint_path(CheckpointKind::Best).exists());
    // A beatable one: the first evaluation replaces it, and the run dir reports its return.
    let mut ctx = TrainContext::for_run(run, TrainOptions { start_step: 20, ..quiet_options(30) }).unwrap();
    ctx.add_callback(EvalCallback::new(Box::new(Countdown::new()), 10, 1, 0).with_best(Some(-1e9)));
    train(&mut ScriptedAgent { steps: 20, ..ScriptedAgent::new() }, &mut ctx).unwrap();
    let best = RunDir::open(&run_path).unwrap().best_eval_return().unwrap();
    assert!(best.is_some_and(|b| b > -1e9), "{best:?}");
    std::fs::remove_dir_all(&base).unwrap();
}
