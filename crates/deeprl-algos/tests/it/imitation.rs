//! Imitation learning: demonstration files, behaviour cloning (discrete, continuous, mixture),
//! DAgger against BC at equal expert labels, and the imitation reward.

use std::path::PathBuf;

use deeprl_algos::common::expert::log_sigmoid;
use deeprl_algos::harness::evaluate::{evaluate, evaluate_agent};
use deeprl_algos::harness::{Agent, HarnessError, Result};
use deeprl_algos::imitation::dagger::{DaggerConfig, record_expert_labels, run_dagger};
use deeprl_algos::imitation::{
    Bc, BcConfig, BcLoss, BcPolicy, CartPoleExpert, CountingExpert, CueMemory, CueMemoryExpert, DemoStep,
    Demonstrations, ExpertLogProb, ExpertPolicy, FnExpert, ImitationReward, Tightrope, TightropeExpert,
    record_from_agent, record_from_expert,
};
use deeprl_core::wrappers::FrameStack;
use deeprl_core::{Action, BoxSpace, Env, Space};

fn one_thread() {
    // SAFETY: called at the start of each test, before candle runs; every test sets the same value.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-imitation-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("creating {}: {e}", dir.display()));
    dir
}

fn cartpole() -> Box<dyn Env> {
    deeprl_envs::make("CartPole-v1").unwrap_or_else(|e| panic!("CartPole-v1: {e}"))
}

#[test]
fn cartpole_expert_balances_for_the_full_500_steps() -> Result<()> {
    let mut env = cartpole();
    let mut expert = CartPoleExpert::new();
    let report = evaluate(env.as_mut(), 100, 77, &mut |obs| expert.label(obs))?;
    assert!(report.returns.iter().all(|r| *r == 500.0), "{:?}", report.returns);
    Ok(())
}

#[test]
fn bc_from_ten_expert_episodes_reaches_475_on_cartpole() -> Result<()> {
    // The issue names a PPO expert; the scripted controller (which scores 500) stands in for it.
    one_thread();
    let dir = scratch("bc-cartpole");
    let mut env = cartpole();
    let mut expert = CartPoleExpert::new();
    let demos = record_from_expert(&mut expert, "CartPoleExpert", env.as_mut(), 10, 0)?;
    assert_eq!((demos.len(), demos.num_episodes()), (5000, 10));
    let path = dir.join("cartpole.safetensors");
    demos.save(&path)?;
    let loaded = Demonstrations::load_for_env(&path, env.as_ref())?;
    assert_eq!(loaded, demos);

    let mut bc = Bc::for_env(BcConfig::default(), env.as_ref(), 0)?;
    assert_eq!(bc.loss(), BcLoss::CrossEntropy);
    bc.fit_config(&loaded)?;
    let report = evaluate_agent(env.as_mut(), &mut bc, 20, 10_000)?;
    assert!(report.mean >= 475.0, "BC mean return {} ({:?})", report.mean, report.returns);

    // Save/load keeps the policy: same deterministic actions and log-probabilities.
    let ckpt = dir.join("ckpt");
    std::fs::create_dir_all(&ckpt).map_err(|e| HarnessError::io(&ckpt, e))?;
    bc.save(&ckpt)?;
    let mut restored = Bc::load(&ckpt)?;
    assert_eq!(restored.updates(), bc.updates());
    let rows = &loaded.obs()[..40];
    let actions = &loaded.actions()[..10];
    assert_eq!(restored.log_prob(rows, actions, 10)?, bc.log_prob(rows, actions, 10)?);
    for row in rows.chunks_exact(4) {
        assert_eq!(restored.act(row, true)?, bc.act(row, true)?);
    }
    // A trained agent records its own demonstrations (`deeprl record`).
    let own = dir.join("bc.safetensors");
    let recorded = record_from_agent(&mut restored, env.as_mut(), 2, 9, &own)?;
    let reread = Demonstrations::load_for_env(&own, env.as_ref())?;
    assert_eq!((reread.source(), reread.num_episodes()), ("agent:bc", 2));
    assert_eq!(reread, recorded);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn demonstrations_round_trip_with_infinite_bounds_and_metadata() -> Result<()> {
    let dir = scratch("round-trip");
    let mut env = Tightrope::new();
    let mut expert = TightropeExpert::default();
    let demos = record_from_expert(&mut expert, "TightropeExpert", &mut env, 2, 5)?;
    assert_eq!(demos.len(), 400);
    assert_eq!(demos.episode_returns(), vec![200.0, 200.0]);
    assert_eq!(demos.truncated().iter().filter(|t| **t == 1).count(), 2);
    assert!(demos.terminated().iter().all(|t| *t == 0));
    let path = dir.join("tightrope.safetensors");
    demos.save(&path)?;
    let loaded = Demonstrations::load_for_env(&path, &env)?;
    assert_eq!(loaded, demos);
    assert_eq!(loaded.source(), "expert:TightropeExpert");
    // The observation space keeps its infinite bounds.
    assert_eq!(loaded.observation_space().as_box().map(|b| b.low[0]), Some(f32::NEG_INFINITY));
    // The header metadata is readable by any safetensors reader.
    let bytes = std::fs::read(&path).map_err(|e| HarnessError::io(&path, e))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| HarnessError::parse(&path, e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    assert_eq!(meta.get("env_id").map(String::as_str), Some("Tightrope-v0"));
    assert_eq!(meta.get("num_episodes").map(String::as_str), Some("2"));
    assert_eq!(
        meta.get("action_space").map(String::as_str),
        Some(r#"{"Box":{"high":[3.0],"low":[-3.0],"shape":[1]}}"#)
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// Writes a demonstrations-like file with the given tensors and metadata.
fn write_raw(
    path: &std::path::Path,
    tensors: &[(&str, safetensors::Dtype, Vec<usize>, Vec<u8>)],
    meta: &[(&str, &str)],
) {
    let views: Vec<(&str, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| {
            (*n, safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap_or_else(|e| panic!("view {n}: {e}")))
        })
        .collect();
    let meta = meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let bytes = safetensors::tensor::serialize(views, Some(meta)).unwrap_or_else(|e| panic!("serialise: {e}"));
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
}

fn load_error(path: &std::path::Path) -> String {
    match Demonstrations::load(path) {
        Ok(_) => panic!("{} loaded although it is invalid", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn loading_names_the_file_the_field_and_expected_versus_found() -> Result<()> {
    use safetensors::Dtype::{F32, U8};
    let dir = scratch("bad-files");
    let meta = [
        ("format", "deeprl-demonstrations"),
        ("version", "1"),
        ("env_id", "CartPole-v1"),
        ("observation_space", r#"{"Box":{"low":[-1,-1,-1,-1],"high":[1,1,1,1],"shape":[4]}}"#),
        ("action_space", r#"{"Discrete":2}"#),
        ("num_episodes", "1"),
        ("source", "test"),
    ];
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let good = |obs_cols: usize, action: f32, starts: Vec<u8>| {
        vec![
            ("obs", F32, vec![2, obs_cols], f32s(&vec![0.1; 2 * obs_cols])),
            ("actions", F32, vec![2, 1], f32s(&[1.0, action])),
            ("rewards", F32, vec![2], f32s(&[1.0, 1.0])),
            ("episode_starts", U8, vec![2], starts),
            ("terminated", U8, vec![2], vec![0, 1]),
            ("truncated", U8, vec![2], vec![0, 0]),
        ]
    };
    let ok = dir.join("ok.safetensors");
    write_raw(&ok, &good(4, 0.0, vec![1, 0]), &meta);
    assert_eq!(Demonstrations::load(&ok)?.len(), 2);

    let wrong_shape = dir.join("wrong-shape.safetensors");
    write_raw(&wrong_shape, &good(3, 0.0, vec![1, 0]), &meta);
    let e = load_error(&wrong_shape);
    assert!(
        e.contains("wrong-shape.safetensors") && e.contains("tensor `obs`: expected shape [2, 4], found [2, 3]"),
        "{e}"
    );

    let bad_action = dir.join("bad-action.safetensors");
    write_raw(&bad_action, &good(4, 2.0, vec![1, 0]), &meta);
    let e = load_error(&bad_action);
    assert!(e.contains("tensor `actions` row 1") && e.contains("Discrete(2)"), "{e}");

    let bad_flag = dir.join("bad-flag.safetensors");
    write_raw(&bad_flag, &good(4, 0.0, vec![1, 7]), &meta);
    assert!(load_error(&bad_flag).contains("tensor `episode_starts`: expected 0 or 1, found 7 at row 1"));

    let wrong_count = dir.join("wrong-count.safetensors");
    write_raw(&wrong_count, &good(4, 0.0, vec![1, 1]), &meta);
    assert!(load_error(&wrong_count).contains("`num_episodes`: 1, but `episode_starts` marks 2 episodes"));

    let no_space = dir.join("no-space.safetensors");
    write_raw(&no_space, &good(4, 0.0, vec![1, 0]), &meta[..4]);
    assert!(load_error(&no_space).contains("metadata field `action_space` is missing"));

    let truncated = dir.join("truncated.safetensors");
    let bytes = std::fs::read(&ok).map_err(|e| HarnessError::io(&ok, e))?;
    std::fs::write(&truncated, &bytes[..bytes.len() - 5]).map_err(|e| HarnessError::io(&truncated, e))?;
    assert!(load_error(&truncated).contains("corrupt or truncated"));

    // Valid file, wrong environment: the spaces are compared and both are named.
    let e = match Demonstrations::load_for_env(&ok, &Tightrope::new()) {
        Ok(_) => panic!("a CartPole dataset fitted the tightrope"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("env_id: expected \"Tightrope-v0\""), "{e}");
    assert!(e.contains("action_space: expected Box(-3, 3, [1]) (the environment), found Discrete(2)"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn push_rejects_steps_that_do_not_fit_the_spaces() {
    let mut data = Demonstrations::new("x", &Space::Box(BoxSpace::uniform(-1.0, 1.0, &[2])), &Space::Discrete(3), "t");
    let step = |obs: &'static [f32], action: &'static Action, start| DemoStep {
        obs,
        action,
        reward: 0.0,
        episode_start: start,
        terminated: false,
        truncated: false,
    };
    assert!(data.push(step(&[0.0, 0.0], &Action::Discrete(1), false)).is_err(), "first step must start an episode");
    assert!(data.push(step(&[0.0], &Action::Discrete(1), true)).is_err());
    assert!(data.push(step(&[0.0, 0.0], &Action::Discrete(3), true)).is_err());
    assert!(data.push(step(&[0.0, 0.0], &Action::Discrete(2), true)).is_ok());
    assert_eq!(data.actions(), &[2.0]);
}

#[test]
fn stack_frames_matches_what_the_frame_stack_wrapper_shows() -> Result<()> {
    let mut expert = CartPoleExpert::new();
    let demos = record_from_expert(&mut expert, "e", cartpole().as_mut(), 3, 11)?;
    let stacked = demos.stack_frames(3)?;
    // The same episodes through FrameStack, the expert acting on the newest frame.
    let mut wrapped = FrameStack::new(cartpole(), 3)?;
    let mut newest = FnExpert::new(|obs: &[f32]| expert.label(&obs[8..]));
    let direct = record_from_expert(&mut newest, "e", &mut wrapped, 3, 11)?;
    assert_eq!(stacked.observation_space(), wrapped.observation_space());
    assert_eq!(stacked.obs(), direct.obs());
    assert_eq!(stacked.actions(), demos.actions());
    assert_eq!(stacked.obs_dim(), 12);
    Ok(())
}

#[test]
fn mixture_policy_keeps_both_modes_while_a_single_gaussian_averages_them() -> Result<()> {
    // §2.3.2: an expert that picks +1 or −1 with equal probability regardless of the state.
    one_thread();
    let obs_space = Space::Box(BoxSpace::uniform(-1.0, 1.0, &[1]));
    let act_space = Space::Box(BoxSpace::uniform(-2.0, 2.0, &[1]));
    let mut data = Demonstrations::new("TwoModes", &obs_space, &act_space, "synthetic");
    let mut rng = deeprl_core::seeding::rng_from_seed(3);
    for i in 0..2000 {
        let obs = [rand::RngExt::random_range(&mut rng, -1.0f32..1.0)];
        let sign = if rand::RngExt::random::<bool>(&mut rng) { 1.0 } else { -1.0 };
        let action = Action::Continuous(vec![sign]);
        let step = DemoStep {
            obs: &obs,
            action: &action,
            reward: 0.0,
            episode_start: i % 100 == 0,
            terminated: false,
            truncated: i % 100 == 99,
        };
        data.push(step)?;
    }
    let config = |loss| BcConfig { loss, hidden_sizes: vec![32, 32], gradient_steps: 1500, ..BcConfig::default() };
    // Five components, started evenly over [−2, 2]: the fit must empty the ones between the modes.
    let mut mixture = Bc::new(config(BcLoss::Mixture), &obs_space, &act_space, 1)?;
    mixture.fit_config(&data)?;
    let mut gaussian = Bc::new(config(BcLoss::GaussianNll), &obs_space, &act_space, 1)?;
    gaussian.fit_config(&data)?;

    for s in [-0.6f32, 0.0, 0.5] {
        let obs = [s, s, s];
        let mix = mixture.log_prob(&obs, &[-1.0, 0.0, 1.0], 3)?;
        let density: Vec<f32> = mix.iter().map(|l| l.exp()).collect();
        assert!(density[0] > 1.0 && density[2] > 1.0, "mixture density at ±1 for s = {s}: {density:?}");
        assert!(density[1] < 0.05, "mixture density at 0 for s = {s}: {density:?}");
        let mode = mixture.act(&[s], true)?;
        let m = mode.as_continuous().map_or(f32::NAN, |v| v[0]);
        assert!((m.abs() - 1.0).abs() < 0.1, "mixture mode {m} is one of the expert's actions");

        let mean = gaussian.act(&[s], true)?.as_continuous().map_or(f32::NAN, |v| v[0]);
        assert!(mean.abs() < 0.15, "single Gaussian mean {mean} averages the modes (s = {s})");
        let g: Vec<f32> = gaussian.log_prob(&obs, &[-1.0, 0.0, 1.0], 3)?.iter().map(|l| l.exp()).collect();
        assert!(g[1] > g[0] && g[1] > g[2], "single Gaussian puts most mass between the modes: {g:?}");
    }
    Ok(())
}

#[test]
fn dagger_beats_bc_at_the_same_number_of_expert_labels_on_the_tightrope() -> Result<()> {
    // §2.1–2.2: the expert's demonstrations hug the centre of an unstable rope, so BC never sees
    // how to recover; DAgger labels the off-centre states its learner drifts into.
    one_thread();
    let budget = 800;
    let config =
        BcConfig { loss: BcLoss::Mse, hidden_sizes: vec![32, 32], gradient_steps: 1000, ..BcConfig::default() };
    let dagger_config = DaggerConfig {
        total_steps: budget as u64,
        initial_labels: 200,
        labels_per_iteration: 200,
        ..DaggerConfig::default()
    };
    let mut env = Tightrope::new();
    let mut bc_returns = Vec::new();
    let mut dagger_returns = Vec::new();
    for seed in 0..5u64 {
        let mut expert = TightropeExpert::default();
        let mut counted = CountingExpert::new(&mut expert);
        let demos = record_expert_labels(&mut counted, &mut env, budget, seed)?;
        assert_eq!((demos.len(), counted.labels()), (budget, budget));
        let mut bc = Bc::new(config.clone(), env.observation_space(), env.action_space(), seed)?;
        bc.fit_config(&demos)?;
        bc_returns.push(evaluate_agent(&mut env, &mut bc, 10, 10_000)?.mean);

        let mut learner = Bc::new(config.clone(), env.observation_space(), env.action_space(), seed)?;
        let mut counted = CountingExpert::new(&mut expert);
        let report = run_dagger(&mut learner, &mut counted, &mut env, &dagger_config, seed)?;
        assert_eq!((report.labels, counted.labels(), report.dataset.len()), (budget, budget, budget));
        assert_eq!(report.iterations.len(), 4);
        dagger_returns.push(evaluate_agent(&mut env, &mut learner, 10, 10_000)?.mean);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (bc, dagger) = (mean(&bc_returns), mean(&dagger_returns));
    assert!(dagger > bc + 60.0, "DAgger {dagger} ({dagger_returns:?}) vs BC {bc} ({bc_returns:?})");
    assert!(dagger >= 190.0, "DAgger {dagger_returns:?}");
    Ok(())
}

#[test]
fn dagger_trains_from_the_registry_with_a_scripted_or_a_run_directory_expert() -> Result<()> {
    // `deeprl train dagger`: the zoo preset's scripted expert, then a BC run's best checkpoint as
    // the expert (the path a user takes with a trained agent); steps are expert labels.
    use deeprl_algos::harness::ProgressMode;
    use deeprl_algos::registry::{TrainRequest, train_request};
    one_thread();
    let preset = deeprl_algos::harness::config::zoo_preset("dagger", "CartPole-v1")?;
    let config: DaggerConfig = deeprl_algos::harness::config::load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.expert.as_str(), config.bc.gradient_steps), ("scripted", 1000), "the zoo preset");
    let dir = scratch("dagger-registry");
    let request = |algo: &str, env: &str, overrides: &[String]| {
        let mut r = TrainRequest::new(algo, env);
        r.runs_dir = dir.join("runs");
        r.progress = ProgressMode::Silent;
        r.eval_every = 0;
        r.eval_episodes = 10;
        r.overrides = overrides.to_vec();
        r
    };
    let scripted = train_request(&request("dagger", "CartPole-v1", &[]))?;
    assert_eq!(scripted.summary.steps, 2000, "the preset's label budget");
    assert!(scripted.eval.mean >= 475.0, "DAgger with the scripted expert: {:?}", scripted.eval.returns);

    let mut env = cartpole();
    let demos = record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", env.as_mut(), 10, 3)?;
    let path = dir.join("demos.safetensors");
    demos.save(&path)?;
    let bc = train_request(&request("bc", "CartPole-v1", &[format!("dataset={}", path.display())]))?;
    let expert = format!("expert={}", bc.run_dir.display());
    let learned = train_request(&request("dagger", "CartPole-v1", &[expert, "total_steps=1500".into()]))?;
    assert!(learned.eval.mean >= 475.0, "DAgger with a BC run as expert: {:?}", learned.eval.returns);

    // Refusals say what is wrong before anything trains.
    let err = train_request(&request("dagger", "Pendulum-v1", &[])).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("scripted") && err.contains("Pendulum-v1"), "{err}");
    let missing = format!("expert={}", dir.join("no-such-run").display());
    let err =
        train_request(&request("dagger", "CartPole-v1", &[missing])).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("no-such-run"), "{err}");
    let err = train_request(&request("dagger", "CartPole-v1", &["bc.dataset=x.safetensors".into()]))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("bc.dataset"), "{err}");
    Ok(())
}

#[test]
fn imitation_reward_is_the_expert_log_probability() -> Result<()> {
    let expert = CartPoleExpert::new().with_temperature(1.0)?;
    let gains = expert.gains();
    let mut env = ImitationReward::new(cartpole(), expert.clone());
    let mut obs = env.reset(Some(4))?;
    for t in 0..50 {
        let u: f64 = gains.iter().zip(&obs).map(|(k, o)| k * f64::from(*o)).sum();
        let action = Action::Discrete(t % 2);
        let step = env.step(&action)?;
        // §2.4: r = log π*(a|s) with π*(1|s) = σ(u), by hand.
        let expected = if t % 2 == 1 { log_sigmoid(u) } else { log_sigmoid(-u) };
        assert!((step.reward - expected).abs() < 1e-12, "step {t}: {} vs {expected}", step.reward);
        assert_eq!(env.last_env_reward(), 1.0);
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    // The two log-probabilities of a state normalise: σ(u) + σ(−u) = 1.
    let mut e = expert;
    let s = [0.1f32, -0.3, 0.02, 0.4];
    let total = e.log_prob(&s, &Action::Discrete(0))?.exp() + e.log_prob(&s, &Action::Discrete(1))?.exp();
    assert!((total - 1.0).abs() < 1e-12);
    assert!((log_sigmoid(0.0) + std::f64::consts::LN_2).abs() < 1e-15);
    assert!((log_sigmoid(-800.0) + 800.0).abs() < 1e-9, "no overflow");
    assert!(e.log_prob(&s, &Action::Discrete(2)).is_err());
    Ok(())
}

/// Success rate of `bc` over `episodes` CueMemory episodes (seeds 10_000 + i), forgetting its
/// memory at every episode start.
fn cue_success(bc: &mut Bc, env: &mut CueMemory, episodes: usize) -> Result<f64> {
    let mut obs = vec![0.0f32; 3];
    let mut successes = 0.0;
    for i in 0..episodes {
        env.reset_into(Some(10_000 + i as u64), &mut obs)?;
        bc.reset_memory();
        loop {
            let action = bc.act(&obs, true)?;
            let outcome = env.step_into(&action, &mut obs)?;
            successes += outcome.reward;
            if outcome.done() {
                break;
            }
        }
    }
    Ok(successes / episodes as f64)
}

#[test]
fn gru_bc_remembers_the_cue_that_mlp_bc_cannot_see() -> Result<()> {
    one_thread();
    let mut env = CueMemory::new();
    let mut expert = CueMemoryExpert::default();
    let demos = record_from_expert(&mut expert, "CueMemoryExpert", &mut env, 200, 0)?;
    assert_eq!((demos.len(), demos.episode_returns().iter().sum::<f64>()), (1600, 200.0), "the expert always wins");

    let gru_config = BcConfig {
        policy: BcPolicy::Gru,
        hidden_sizes: vec![32],
        gru_hidden_size: 32,
        sequence_length: 16,
        sequences_per_batch: 16,
        learning_rate: 3e-3,
        gradient_steps: 300,
        ..BcConfig::default()
    };
    let mut gru = Bc::for_env(gru_config, &env, 0)?;
    let loss = gru.fit_config(&demos)?;
    let gru_success = cue_success(&mut gru, &mut env, 200)?;
    // The harness's evaluation resets the memory at each episode start (Agent::start_episode).
    let harness_eval = deeprl_algos::harness::evaluate_agent(&mut env, &mut gru, 200, 10_000)?;
    assert_eq!(harness_eval.mean, gru_success, "evaluate_agent starts every episode with a fresh memory");

    let mut mlp = Bc::for_env(BcConfig { gradient_steps: 500, ..BcConfig::default() }, &env, 0)?;
    mlp.fit_config(&demos)?;
    let mlp_success = cue_success(&mut mlp, &mut env, 200)?;
    eprintln!("cue memory: GRU BC {gru_success} (loss {loss}), MLP BC {mlp_success}");
    assert!(gru_success >= 0.9, "GRU BC success {gru_success} (final loss {loss})");
    assert!((0.35..=0.65).contains(&mlp_success), "MLP BC success {mlp_success}: it cannot see the cue");

    // The recurrent policy survives save/load: same log-probabilities of an episode.
    let dir = scratch("gru-bc");
    gru.save(&dir)?;
    let restored = Bc::load(&dir)?;
    let (rows, actions) = (&demos.obs()[..24], &demos.actions()[..8]);
    assert_eq!(restored.log_prob(rows, actions, 8)?, gru.log_prob(rows, actions, 8)?);
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
