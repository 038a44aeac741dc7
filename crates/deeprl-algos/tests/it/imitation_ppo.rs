//! Imitation with PPO: behaviour cloning from a trained PPO expert's recorded episodes, PPO
//! pre-trained by behaviour cloning on demonstrations and fine-tuned with the imitation loss
//! (notes §17.4), and demonstration files that do not fit the environment.

use std::path::PathBuf;

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, ProgressMode, Result};
use deeprl_algos::imitation::{Bc, BcConfig, CartPoleExpert, Demonstrations, record_from_agent, record_from_expert};
use deeprl_algos::pg::ppo::{Ppo, PpoConfig};
use deeprl_core::Env;

fn one_thread() {
    // SAFETY: called at the start of each test, before candle runs; every test sets the same value.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-imitation-ppo-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("creating {}: {e}", dir.display()));
    dir
}

fn make(id: &str) -> Box<dyn Env> {
    deeprl_envs::make(id).unwrap_or_else(|e| panic!("{id}: {e}"))
}

fn quiet(total: u64) -> TrainOptions {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    options
}

/// RL-Zoo's PPO preset for CartPole-v1 (zoo/ppo.toml).
fn zoo_cartpole() -> PpoConfig {
    PpoConfig {
        n_envs: 8,
        n_steps: 32,
        batch_size: 256,
        n_epochs: 20,
        gamma: 0.98,
        gae_lambda: 0.8,
        learning_rate: 1e-3,
        learning_rate_schedule: deeprl_algos::common::schedule::ScheduleKind::Linear,
        clip_range: 0.2,
        clip_range_schedule: deeprl_algos::common::schedule::ScheduleKind::Linear,
        ent_coef: 0.0,
        ..PpoConfig::default()
    }
}

#[test]
fn bc_from_ten_episodes_of_a_ppo_expert_reaches_475_on_cartpole() -> Result<()> {
    one_thread();
    let dir = scratch("ppo-expert");
    let mut expert = Ppo::new(zoo_cartpole(), make("CartPole-v1"), 1)?;
    train(&mut expert, &mut TrainContext::in_memory(quiet(100_000)))?;
    // The recorder of `deeprl record`: the expert's deterministic policy, written to a file.
    let path = dir.join("ppo_cartpole.safetensors");
    let mut env = make("CartPole-v1");
    let recorded = record_from_agent(&mut expert, env.as_mut(), 10, 1000, &path)?;
    let demos = Demonstrations::load_for_env(&path, env.as_ref())?;
    assert_eq!(demos, recorded);
    assert_eq!((demos.source(), demos.num_episodes()), ("agent:ppo", 10));
    let expert_mean = demos.episode_returns().iter().sum::<f64>() / 10.0;
    assert!(expert_mean >= 475.0, "the PPO expert's demonstrations average {expert_mean}");

    let mut bc = Bc::for_env(BcConfig { dataset: path.display().to_string(), ..BcConfig::default() }, env.as_ref(), 0)?;
    bc.fit_config(&demos)?;
    let report = evaluate_agent(env.as_mut(), &mut bc, 20, 10_000)?;
    assert!(report.mean >= 475.0, "BC from the PPO expert: mean return {} ({:?})", report.mean, report.returns);
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

/// Ten episodes of the scripted CartPole expert, saved under `dir`.
fn expert_demos(dir: &std::path::Path) -> Result<PathBuf> {
    let mut env = make("CartPole-v1");
    let demos = record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", env.as_mut(), 10, 0)?;
    let path = dir.join("cartpole_expert.safetensors");
    demos.save(&path)?;
    Ok(path)
}

#[test]
fn bc_pretraining_starts_ppo_near_the_expert_and_fine_tuning_keeps_it() -> Result<()> {
    one_thread();
    let dir = scratch("pretrain");
    let path = expert_demos(&dir)?;
    let config = PpoConfig {
        demo_path: path.display().to_string(),
        bc_pretrain_epochs: 20,
        bc_batch_size: 64,
        bc_coef: 0.5,
        bc_coef_decay: 0.98,
        ..zoo_cartpole()
    };
    let mut eval_env = make("CartPole-v1");
    let mut scratch_agent = Ppo::new(zoo_cartpole(), make("CartPole-v1"), 0)?;
    let from_scratch = evaluate_agent(eval_env.as_mut(), &mut scratch_agent, 10, 10_000)?;

    let mut agent = Ppo::new(config, make("CartPole-v1"), 0)?;
    let loss = agent.pretrain_bc()?;
    assert!(loss.is_some_and(|l| l < 0.3), "pre-training loss {loss:?}");
    let pretrained = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 10_000)?;
    eprintln!("before RL: from scratch {}, BC-pretrained {}", from_scratch.mean, pretrained.mean);
    assert!(from_scratch.mean < 100.0, "PPO from scratch already scores {}", from_scratch.mean);
    assert!(pretrained.mean >= 400.0, "BC-pretrained PPO scores {} before RL", pretrained.mean);

    // Fine-tuning with the decaying imitation loss; the first `learn` does not pre-train again.
    let mut ctx = TrainContext::in_memory(quiet(30_000));
    train(&mut agent, &mut ctx)?;
    let tuned = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!("after 30k RL steps: {}", tuned.mean);
    assert!(tuned.mean >= 475.0, "fine-tuned PPO scores {} ({:?})", tuned.mean, tuned.returns);

    // A checkpoint loads without the demonstrations file (they are reloaded only to train on).
    let ckpt = dir.join("ckpt");
    std::fs::create_dir_all(&ckpt).map_err(|e| deeprl_algos::harness::HarnessError::io(&ckpt, e))?;
    agent.save(&ckpt)?;
    std::fs::remove_file(&path).map_err(|e| deeprl_algos::harness::HarnessError::io(&path, e))?;
    let mut loaded = Ppo::load(&ckpt, make("CartPole-v1"))?;
    assert_eq!(loaded.config().demo_path, agent.config().demo_path);
    assert_eq!(loaded.act(&[0.01, -0.2, 0.03, 0.1], true)?, agent.act(&[0.01, -0.2, 0.03, 0.1], true)?);
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn demonstrations_that_do_not_fit_the_environment_are_a_clear_error() -> Result<()> {
    let dir = scratch("mismatch");
    let path = expert_demos(&dir)?;
    let config = PpoConfig { demo_path: path.display().to_string(), bc_pretrain_epochs: 1, ..zoo_cartpole() };
    // CartPole demonstrations (4 observation values, 2 actions) for Acrobot (6 values, 3 actions).
    let message = match Ppo::new(config.clone(), make("Acrobot-v1"), 0) {
        Ok(_) => panic!("CartPole demonstrations were accepted for Acrobot-v1"),
        Err(e) => e.to_string(),
    };
    assert!(message.contains(&path.display().to_string()), "the error names the file: {message}");
    for part in ["observation_space", "action_space", "Discrete(3)", "Discrete(2)", "Acrobot-v1"] {
        assert!(message.contains(part), "the error names {part}: {message}");
    }
    // Behaviour cloning reports the same.
    let bc_config = BcConfig { dataset: path.display().to_string(), ..BcConfig::default() };
    let message = Bc::for_env(bc_config, make("Acrobot-v1").as_ref(), 0).err().map(|e| e.to_string());
    assert!(
        message.as_deref().is_some_and(|m| m.contains(&path.display().to_string()) && m.contains("observation_space")),
        "{message:?}"
    );
    // A missing file and a missing path are errors too.
    let missing = dir.join("nope.safetensors");
    let message =
        Ppo::new(PpoConfig { demo_path: missing.display().to_string(), ..config.clone() }, make("CartPole-v1"), 0)
            .err()
            .map(|e| e.to_string());
    assert!(message.as_deref().is_some_and(|m| m.contains("nope.safetensors")), "{message:?}");
    let message =
        Ppo::new(PpoConfig { demo_path: String::new(), ..config }, make("CartPole-v1"), 0).err().map(|e| e.to_string());
    assert!(message.as_deref().is_some_and(|m| m.contains("demo_path")), "{message:?}");
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
