//! Meta-learning (notes §15, §18) on the sinusoid regression tasks of the MAML paper: a MAML
//! initialisation adapts to a new sinusoid in one gradient step on 10 points; joint training on
//! all tasks ("pretrained") does not. Also MAML-RL, PEARL, RL² and unsupervised meta-RL on DIAYN
//! skills (§19.4).

use deeprl_algos::meta::maml::{MamlConfig, MetaMethod, meta_train};
use deeprl_algos::meta::sinusoid::SinusoidTasks;

fn run(method: MetaMethod) -> Vec<f64> {
    let config = MamlConfig { method, iterations: 1000, eval_tasks: 200, eval_steps: 3, ..MamlConfig::default() };
    meta_train(&config, &SinusoidTasks, 0, &mut |_, _| {}).expect("meta-training runs").curve.mse
}

#[test]
fn maml_adapts_to_a_new_sinusoid_in_one_step_where_joint_training_does_not() {
    // Seed 0, 1,000 meta-updates (the paper runs 70,000): MAML 3.2 -> 1.2 after one step, the
    // joint-training baseline 3.2 -> 3.3 (it learns the mean curve, ~0, and one step barely moves it).
    let maml = run(MetaMethod::Maml);
    let pretrained = run(MetaMethod::Pretrained);
    assert!(maml[1] < 1.5 && maml[1] < 0.5 * maml[0], "MAML before/after one step: {maml:?}");
    assert!(maml[1] < 0.5 * pretrained[1], "MAML {maml:?} against pretrained {pretrained:?}");
    assert!(maml[3] < maml[1], "more steps keep improving: {maml:?}");
}

#[test]
fn maml_rl_walks_to_a_new_goal_after_one_policy_gradient_step() {
    // Seed 0, 40 meta-updates of 10 goals: MAML goes from about −44 to −18 after one step on 20
    // episodes of a new goal; multi-task training with the same budget to about −29 (it needs
    // three steps to reach −19).
    use deeprl_algos::meta::maml_rl::{MamlRlConfig, meta_train_navigation};
    let run = |method| {
        let config = MamlRlConfig { method, iterations: 40, eval_tasks: 20, eval_steps: 1, ..MamlRlConfig::default() };
        meta_train_navigation(&config, 0, &mut |_, _| {}).expect("meta-training runs").curve.returns
    };
    let maml = run(MetaMethod::Maml);
    let pretrained = run(MetaMethod::Pretrained);
    assert!(maml[1] > maml[0] + 15.0 && maml[1] > -25.0, "MAML before/after one step: {maml:?}");
    assert!(maml[1] > pretrained[1] + 5.0, "MAML {maml:?} against multi-task training {pretrained:?}");
}

#[test]
fn pearl_infers_a_new_goal_from_one_episode_of_context() {
    // Seed 0, 40 rounds of 100 gradient steps on 40 goals of the semicircle: the first episode
    // on a fresh goal (z from the prior) scores about −48 (standing still: −50); after one
    // episode of context about −24, after two about −16.
    use deeprl_algos::meta::pearl::{PearlConfig, meta_train_pearl};
    let config = PearlConfig { iterations: 40, ..PearlConfig::default() };
    let returns = meta_train_pearl(&config, 0, &mut |_, _| {}).expect("meta-training runs").returns;
    assert!(returns[1] > returns[0] + 15.0, "no adaptation from one episode of context: {returns:?}");
    assert!(returns[2] > -25.0, "after two episodes of context: {returns:?}");
}

#[test]
fn rl2_learns_to_explore_new_bandits_better_than_thompson_sampling() {
    // Notes §15 item 3a (RNN-based meta-learning; Duan et al. 2016's 5 arms, 10 pulls).
    // Seed 0, 100 PPO iterations of 128 trials: RL² 2.12 mean regret per trial on 1,000 fresh
    // bandits, Thompson sampling 2.46, UCB1 2.61, uniform pulls 3.33.
    use deeprl_algos::meta::rl2::{Rl2Config, meta_train};
    deeprl_nn::retain_freed_memory();
    let config = Rl2Config { iterations: 100, trials_per_batch: 128, eval_trials: 1000, ..Rl2Config::bandit() };
    let (_, outcome) = meta_train(&config, 0, &mut |_, _| {}).expect("RL² trains");
    let regret = |s: &str| outcome.final_regret(s).expect("every strategy is evaluated");
    let (rl2, thompson, ucb, uniform) = (regret("rl2"), regret("thompson"), regret("ucb"), regret("uniform"));
    assert!(rl2 < 0.95 * thompson && rl2 < ucb, "RL² {rl2:.3}, Thompson {thompson:.3}, UCB1 {ucb:.3}");
    assert!(rl2 < 0.7 * uniform, "RL² {rl2:.3} against uniform pulls {uniform:.3}");
    let first = outcome.training_regret.first().expect("progress").1;
    let last = outcome.training_regret.last().expect("progress").1;
    assert!(last < first - 0.5, "training regret {first:.3} → {last:.3}");
    // The same seed gives the same policy, bit for bit.
    let short = Rl2Config { iterations: 3, trials_per_batch: 16, eval_trials: 50, ..Rl2Config::bandit() };
    let curves = || meta_train(&short, 7, &mut |_, _| {}).expect("RL² trains").1.curves;
    assert_eq!(curves(), curves());
}

#[test]
fn rl2_adapts_within_a_trial_of_a_new_tabular_mdp() {
    // Random MDPs of 3 states and 2 actions, trials of 10 episodes of 3 steps. Seed 0, 200 PPO
    // iterations of 64 trials: RL² 4.07 regret per trial on 500 fresh MDPs, uniform actions 5.27,
    // PSRL 3.13; RL²'s regret per episode falls from 0.51 in the first episode to about 0.39
    // once it has seen the MDP (uniform: 0.53 throughout).
    use deeprl_algos::meta::rl2::{Rl2Config, meta_train};
    deeprl_nn::retain_freed_memory();
    let config = Rl2Config { iterations: 200, trials_per_batch: 64, eval_trials: 500, ..Rl2Config::tabular_mdp() };
    let (_, outcome) = meta_train(&config, 0, &mut |_, _| {}).expect("RL² trains");
    let curve = |s: &str| outcome.curves.iter().find(|c| c.strategy == s).expect("evaluated").regret.clone();
    let (rl2, psrl, uniform) = (curve("rl2"), curve("psrl"), curve("uniform"));
    let total = |c: &[f64]| c.last().copied().unwrap_or(f64::NAN);
    assert!(total(&rl2) < 0.85 * total(&uniform), "RL² {rl2:?} against uniform {uniform:?}");
    assert!(total(&psrl) < total(&uniform), "PSRL learns within the trial too: {psrl:?}");
    let later = (total(&rl2) - rl2[0]) / (rl2.len() - 1) as f64;
    assert!(later < 0.85 * rl2[0], "regret per episode: first {:.3}, later {later:.3}", rl2[0]);
}

#[test]
fn unsupervised_meta_rl_on_diayn_skills_adapts_to_new_goals_better_than_no_meta_training() {
    // Notes §19.4 (Gupta et al. 2018): skills found by DIAYN on the reward-free walled point
    // (8 skills, 10k steps) are the only meta-training tasks (r_z = log q(z|s') + ln 8);
    // MAML on them (40 meta-updates of 10 skill tasks) is then evaluated on 20 goals it never
    // saw: about −34 after one policy-gradient step, where the same initialisation without
    // meta-training gets −55 (MAML meta-trained on the goals themselves: −14).
    use deeprl_algos::harness::{AlgoConfig, ProgressMode};
    use deeprl_algos::meta::maml_rl::{MamlRlConfig, TaskSource, meta_train_navigation};
    use deeprl_algos::registry::{TrainRequest, train_request};
    crate::common::one_thread();
    let dir = std::env::temp_dir().join(format!("deeprl-uml-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut request = TrainRequest::new("diayn", "Navigation2D-v0");
    request.env_options =
        deeprl_envs::options::EnvOptions::from_pairs(&[("arena", "1"), ("reward_free", "true")]).unwrap();
    request.overrides = vec!["skills=8".into()];
    request.steps = Some(10_000);
    request.eval_every = 0;
    request.runs_dir = dir.clone();
    request.progress = ProgressMode::Silent;
    let skills_run = train_request(&request).expect("DIAYN trains").run_dir;
    let base = MamlRlConfig { arena: 1.0, eval_tasks: 20, eval_steps: 1, ..MamlRlConfig::default() };
    let unsupervised = MamlRlConfig {
        tasks: TaskSource::Skills,
        skills_run: skills_run.to_string_lossy().into_owned(),
        iterations: 40,
        ..base.clone()
    };
    let uml = meta_train_navigation(&unsupervised, 0, &mut |_, _| {}).expect("meta-trains on skills").curve.returns;
    let scratch = meta_train_navigation(&MamlRlConfig { iterations: 0, ..base }, 0, &mut |_, _| {})
        .expect("evaluates the initialisation")
        .curve
        .returns;
    eprintln!("after one step on a new goal: unsupervised {uml:?}, no meta-training {scratch:?}");
    assert!(uml[1] > scratch[1] + 12.0, "unsupervised meta-RL {uml:?} against no meta-training {scratch:?}");
    // Skill tasks without a DIAYN run are refused with what to give.
    let err = MamlRlConfig { tasks: TaskSource::Skills, ..MamlRlConfig::default() }.validate().unwrap_err();
    assert!(err.contains("skills_run"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
