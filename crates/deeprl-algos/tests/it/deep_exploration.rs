//! Deep exploration on DeepSea (notes §17.2): bootstrapped DQN with randomised priors (the ensemble
//! targets and the masked loss against hand-computed values, determinism and checkpoints) and RND
//! (novelty falling where it was trained, the reward normaliser), each solving DeepSea-10 where
//! ε-greedy DQN or plain PPO never does.

use crate::common;

use common::{one_thread, quiet};
use deeprl_algos::common::EnvFn;
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::value::boot_dqn::{BootDqn, BootDqnConfig, RowLayout, ensemble_targets, masked_loss_and_grad};
use deeprl_algos::value::dqn::{Dqn, DqnConfig};
use deeprl_core::Env;
use deeprl_core::buffers::Batch;

fn deep_sea(size: usize) -> Box<dyn Env> {
    deeprl_envs::registry::make_with("DeepSea-v0", &[("size", &size.to_string())]).unwrap()
}

/// Two transitions, two members, two actions: rows `[a, m0, m1, p(s) 2×2, p(s') 2×2]`.
fn toy_batch() -> (Batch, RowLayout) {
    let layout = RowLayout { heads: 2, n_actions: 2 };
    let mut batch = Batch::new();
    (batch.obs_dim, batch.action_dim) = (1, layout.width());
    batch.obs.extend([0.0, 1.0]);
    batch.next_obs.extend([1.0, 0.0]);
    #[rustfmt::skip]
    batch.actions.extend([
        1.0, 1.0, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, -0.5, 1.0, 0.0,
        0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 2.0, 0.0, 0.0,
    ]);
    batch.rewards.extend([1.0, 0.5]);
    batch.terminated.extend([0.0, 1.0]);
    batch.truncated.extend([0.0, 0.0]);
    batch.weights.extend([1.0, 1.0]);
    (batch, layout)
}

#[test]
fn ensemble_targets_add_the_prior_before_the_max_and_stop_at_termination() {
    let (batch, layout) = toy_batch();
    // The target network's outputs for the two members (shared torso: both heads in one row).
    let next_f = [0.2f32, 0.1, -1.0, 0.0, 9.0, 9.0, 9.0, 9.0];
    let mut y = [0.0f32; 4];
    ensemble_targets(&batch, layout, 0, &next_f, 2.0, 0.9, &mut y);
    // Row 0, member 0: max(0.2 + 2·0.5, 0.1 + 2·(−0.5)) = 1.2 → 1 + 0.9·1.2.
    assert!((y[0] - (1.0 + 0.9 * 1.2)).abs() < 1e-6, "{y:?}");
    // Row 0, member 1: max(−1 + 2·1, 0 + 0) = 1 → 1 + 0.9.
    assert!((y[1] - 1.9).abs() < 1e-6, "{y:?}");
    // Row 1 terminated: the reward alone, whatever the target network says.
    assert_eq!(&y[2..], &[0.5, 0.5]);
    // One member per network: member 1's network sees only its own head.
    let mut y1 = [0.0f32; 2];
    ensemble_targets(&batch, layout, 1, &[-1.0, 0.0, 9.0, 9.0], 2.0, 0.9, &mut y1);
    assert!((y1[0] - 1.9).abs() < 1e-6 && y1[1] == 0.5, "{y1:?}");
}

#[test]
fn the_masked_loss_counts_only_each_members_resample_and_its_gradient_is_exact() {
    let (batch, layout) = toy_batch();
    let f = [0.0f32, 0.3, 0.5, 0.5, 0.7, 0.1, 0.2, 0.2];
    let y = [1.0f32, 2.0, 0.5, 0.5];
    let mut grad = [0.0f32; 8];
    let loss = masked_loss_and_grad(&batch, layout, 0, &f, &y, 2.0, &mut grad);
    // Row 0 took action 1, mask (1, 0): only member 0 counts. Q_0 = 0.3 + 2·0.2 = 0.7, δ = −0.3.
    // Row 1 took action 0, mask (1, 1): Q_0 = 0.7 + 0 = 0.7, δ = 0.2; Q_1 = 0.2 + 0 = 0.2, δ = −0.3.
    // L = (0.09 + 0.04 + 0.09) / (B·K = 4).
    assert!((loss - 0.22 / 4.0).abs() < 1e-6, "{loss}");
    let want = [0.0, 2.0 * -0.3 / 4.0, 0.0, 0.0, 2.0 * 0.2 / 4.0, 0.0, 2.0 * -0.3 / 4.0, 0.0];
    for (g, w) in grad.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{grad:?} vs {want:?}");
    }
    // Finite differences of L in each output agree with the gradient.
    for i in 0..8 {
        let (mut up, mut down) = (f, f);
        up[i] += 1e-3;
        down[i] -= 1e-3;
        let mut scratch = [0.0f32; 8];
        let fd = (masked_loss_and_grad(&batch, layout, 0, &up, &y, 2.0, &mut scratch)
            - masked_loss_and_grad(&batch, layout, 0, &down, &y, 2.0, &mut scratch))
            / 2e-3;
        assert!((fd - f64::from(grad[i])).abs() < 1e-3, "output {i}: {fd} vs {}", grad[i]);
    }
}

#[test]
fn bad_configs_and_spaces_are_refused_naming_the_key() {
    let err = BootDqn::new(BootDqnConfig { n_heads: 0, ..BootDqnConfig::default() }, deep_sea(5), 0).unwrap_err();
    assert!(err.to_string().contains("n_heads"), "{err}");
    let err = BootDqn::new(BootDqnConfig { mask_prob: 0.0, ..BootDqnConfig::default() }, deep_sea(5), 0).unwrap_err();
    assert!(err.to_string().contains("mask_prob"), "{err}");
    let err = BootDqn::new(BootDqnConfig::default(), deeprl_envs::make("Pendulum-v1").unwrap(), 0).unwrap_err();
    assert!(err.to_string().contains("discrete"), "{err}");
}

#[test]
fn same_seed_gives_identical_runs_and_checkpoints_round_trip() {
    one_thread();
    let config = BootDqnConfig { n_heads: 4, learning_starts: 50, ..BootDqnConfig::default() };
    let run = || {
        let mut agent = BootDqn::new(config.clone(), deep_sea(6), 3).unwrap();
        agent.learn(600, &mut quiet(600)).unwrap();
        agent
    };
    let (mut a, mut b) = (run(), run());
    let mut obs = vec![0.0f32; 36];
    obs[7] = 1.0;
    assert!(a.updates() > 500);
    let q = a.member_q_values(&obs).unwrap();
    assert_eq!(q, b.member_q_values(&obs).unwrap());
    // The members disagree (priors and bootstrap), which is what makes sampling one explore.
    assert!(q.chunks(2).any(|m| m != &q[..2]), "{q:?}");
    let dir = std::env::temp_dir().join(format!("deeprl-boot-dqn-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    a.save(&dir).unwrap();
    let mut loaded = BootDqn::load(&dir, deep_sea(6)).unwrap();
    assert_eq!((loaded.steps(), loaded.updates(), loaded.active_head()), (600, a.updates(), a.active_head()));
    assert_eq!(loaded.member_q_values(&obs).unwrap(), q);
    assert_eq!(loaded.act(&obs, true).unwrap(), a.act(&obs, true).unwrap());
    let err = BootDqn::load(&dir, deeprl_envs::make("CartPole-v1").unwrap()).unwrap_err();
    assert!(err.to_string().contains("DeepSea-v0") || err.to_string().contains("shape"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bootstrapped_dqn_with_priors_solves_deep_sea_where_epsilon_greedy_dqn_never_finds_the_treasure() {
    one_thread();
    // 300 episodes of DeepSea-10. Seed 0 with the defaults (bsuite's agent) first reaches the
    // treasure in episode 67 and, by bsuite's measure, has solved the task by episode 102
    // (fewer than 90 % of episodes so far missed it); the last 100 episodes all reach it.
    let steps = 3000;
    let mut agent = BootDqn::new(BootDqnConfig::default(), deep_sea(10), 0).unwrap();
    let mut ctx = quiet(steps);
    agent.learn(steps, &mut ctx).unwrap();
    let recent = ctx.episodes().mean_return().unwrap();
    let report = evaluate_agent(deep_sea(10).as_mut(), &mut agent, 5, 10_001).unwrap();
    eprintln!("boot_dqn DeepSea-10 {steps} steps: recent return {recent:.3}, eval {:.3}", report.mean);
    assert!(recent > 0.8, "mean return of the last episodes {recent}: the treasure is not found reliably");
    assert!(report.mean > 0.9, "greedy return {} (optimal 0.99)", report.mean);

    // DQN with SB3's schedule (ε from 1 to 0.05 over the first 10 %) on the same budget: the
    // treasure needs 10 right moves in a row, about 2^-10 per episode under dithering.
    let mut dqn = Dqn::new(DqnConfig::default(), deep_sea(10), 0).unwrap();
    let mut ctx = quiet(steps);
    dqn.learn(steps, &mut ctx).unwrap();
    let recent = ctx.episodes().mean_return().unwrap();
    let report = evaluate_agent(deep_sea(10).as_mut(), &mut dqn, 5, 10_001).unwrap();
    assert!(recent < 0.1 && report.mean < 0.5, "ε-greedy DQN: recent {recent}, eval {}", report.mean);
}

/// DQN with `bonus` on DeepSea-10 for `steps` (the zoo preset's settings: ε at 0 from step
/// 600, the bonus annealed to 0 by step 4,000), seed `seed`: the greedy return and whether
/// `loss_key` was logged.
/// DQN's DeepSea preset with `bonus`: ε at 0 after 600 steps, the bonus annealed by step 4,000.
fn deep_sea_dqn(bonus: deeprl_algos::nets::bonus::ExplorationBonus) -> DqnConfig {
    DqnConfig {
        exploration_bonus: bonus,
        intrinsic_coef: 0.1,
        intrinsic_anneal_steps: 4000,
        learning_rate: 1e-3,
        learning_starts: 100,
        train_freq: 1,
        target_update_interval: 100,
        exploration_fraction: 0.1,
        exploration_final_eps: 0.0,
        ..DqnConfig::default()
    }
}

fn dqn_on_deep_sea_10(
    bonus: deeprl_algos::nets::bonus::ExplorationBonus,
    seed: u64,
    steps: u64,
    loss_key: &str,
) -> (f64, bool) {
    let mut dqn = Dqn::new(deep_sea_dqn(bonus), deep_sea(10), seed).unwrap();
    let mut ctx = quiet(steps);
    dqn.learn(steps, &mut ctx).unwrap();
    let logged = ctx.logger().latest(loss_key).is_some_and(f64::is_finite);
    (evaluate_agent(deep_sea(10).as_mut(), &mut dqn, 5, 10_001).unwrap().mean, logged)
}

#[test]
fn dqn_with_density_pseudo_counts_solves_deep_sea_where_the_same_dqn_without_the_bonus_does_not() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    one_thread();
    // DeepSea-10, 6,000 steps, the RND test's settings, seed 1: the mixture's pseudo-counts
    // (notes §17.2.2) lead DQN to the treasure path (seeds 1 and 2 of `deeprl bench
    // exploration`; seed 0 not); without a bonus it never takes it.
    let steps = 6000;
    let (with_density, logged) = dqn_on_deep_sea_10(ExplorationBonus::Density, 1, steps, "train/density_nll");
    let (without, _) = dqn_on_deep_sea_10(ExplorationBonus::None, 1, steps, "train/density_nll");
    eprintln!(
        "DQN DeepSea-10 {steps} steps, seed 1: with density pseudo-counts {with_density:.3}, without {without:.3}"
    );
    assert!(with_density > 0.9, "DQN + density greedy return {with_density}");
    assert!(without < 0.5, "DQN without a bonus: greedy return {without}");
    assert!(logged, "the density model's negative log-likelihood is not logged");
}

#[test]
fn dqn_with_rnd_solves_deep_sea_where_the_same_dqn_without_the_bonus_never_does() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    one_thread();
    // DeepSea-10, 6,000 steps (600 episodes), the zoo preset's settings: ε reaches 0 at step
    // 600, so only the bonus explores. With RND seeds 0-2 end on the treasure path; with SimHash
    // counts seeds 0 and 1; without a bonus none of them ever takes it.
    let steps = 6000;
    let (with_rnd, rnd_logged) = dqn_on_deep_sea_10(ExplorationBonus::Rnd, 0, steps, "train/rnd_loss");
    let (without, _) = dqn_on_deep_sea_10(ExplorationBonus::None, 0, steps, "train/rnd_loss");
    eprintln!("DQN DeepSea-10 {steps} steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "DQN + RND greedy return {with_rnd}");
    assert!(without < 0.5, "DQN without a bonus: greedy return {without}");
    assert!(rnd_logged, "RND's distillation loss is not logged");
    let bad = DqnConfig { exploration_bonus: ExplorationBonus::Rnd, intrinsic_coef: -1.0, ..DqnConfig::default() };
    let err = Dqn::new(bad, deep_sea(5), 0).unwrap_err();
    assert!(err.to_string().contains("intrinsic_coef"), "{err}");
}

#[test]
fn soft_q_with_rnd_solves_deep_sea_where_its_boltzmann_policy_alone_does_not() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::value::soft_q::{SoftQ, SoftQConfig};
    one_thread();
    // DeepSea-10, 6,000 steps, the zoo preset's settings (α = 0.01): seed 1 takes the treasure
    // path with RND (seeds 0 and 2 too) and never without it (seed 0 finds it by luck there).
    let steps = 6000;
    let run = |bonus| {
        let config = SoftQConfig {
            exploration_bonus: bonus,
            intrinsic_anneal_steps: 4000,
            alpha_initial: 0.01,
            alpha_final: 0.01,
            learning_rate: 1e-3,
            learning_starts: 100,
            train_freq: 1,
            target_update_interval: 100,
            ..SoftQConfig::default()
        };
        let mut agent = SoftQ::new(config, deep_sea(10), 1).unwrap();
        let mut ctx = quiet(steps);
        agent.learn(steps, &mut ctx).unwrap();
        evaluate_agent(deep_sea(10).as_mut(), &mut agent, 5, 10_001).unwrap().mean
    };
    let (with_rnd, without) = (run(ExplorationBonus::Rnd), run(ExplorationBonus::None));
    eprintln!("soft Q DeepSea-10 {steps} steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "soft Q + RND greedy return {with_rnd}");
    assert!(without < 0.5, "soft Q without a bonus: greedy return {without}");
}

// ---------------------------------------------------------------------------------------------
// Random network distillation, the other bonus on DeepSea (notes §17.2).

#[test]
fn rnd_novelty_falls_on_the_states_it_was_trained_on_and_stays_high_elsewhere() {
    use deeprl_algos::nets::bonus::{BonusSettings, ExplorationBonus, Rnd};
    let settings = BonusSettings {
        kind: ExplorationBonus::Rnd,
        intrinsic_coef: 1.0,
        extrinsic_coef: 2.0,
        gamma: 0.99,
        output_dim: 16,
        hidden: &[32, 32],
        learning_rate: 1e-3,
        count_bits: 16,
    };
    let mut rng = deeprl_core::seeding::SeedSequence::new(0).rng("test");
    let mut rnd = Rnd::new(25, &settings, 64, &mut rng).unwrap();
    // One-hot states of a 5x5 grid: the first 10 are visited, the other 15 never.
    let one_hot = |cells: std::ops::Range<usize>| -> Vec<f32> {
        cells.flat_map(|c| (0..25).map(move |i| f32::from(u8::from(i == c)))).collect()
    };
    let (seen, unseen) = (one_hot(0..10), one_hot(10..25));
    let mut all = seen.clone();
    all.extend(&unseen);
    rnd.observe(&all);
    let mean = |rnd: &mut Rnd, x: &[f32]| {
        let mut out = vec![0.0; x.len() / 25];
        rnd.bonus(x, &mut out).unwrap();
        out.iter().sum::<f32>() / out.len() as f32
    };
    let (seen_before, unseen_before) = (mean(&mut rnd, &seen), mean(&mut rnd, &unseen));
    for _ in 0..300 {
        rnd.train(&seen).unwrap();
    }
    let (seen_after, unseen_after) = (mean(&mut rnd, &seen), mean(&mut rnd, &unseen));
    assert!(seen_after < 0.05 * seen_before, "visited states: {seen_before} → {seen_after}");
    assert!(unseen_after > 5.0 * seen_after, "novel {unseen_after} vs visited {seen_after} (before: {unseen_before})");

    // The rollout's bonuses are divided by their standard deviation: {1, 3} has std 1.
    let mut rewards = vec![1.0f32, 3.0, 1.0, 3.0];
    Rnd::normalize_rewards(&mut rewards);
    assert_eq!(rewards, [1.0, 3.0, 1.0, 3.0]);
    let mut rewards = vec![0.5f32, 1.5];
    Rnd::normalize_rewards(&mut rewards);
    assert_eq!(rewards, [1.0, 3.0]);
    let mut constant = vec![2.0f32; 3];
    Rnd::normalize_rewards(&mut constant);
    assert_eq!(constant, [2.0; 3], "no spread: left as it is");
}

#[test]
fn ppo_with_rnd_solves_deep_sea_14_and_plain_ppo_does_not() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::pg::ppo::{Ppo, PpoConfig};
    one_thread();
    // DeepSea-14, seed 0, 200k steps (about 14,000 episodes, 12 s here): with RND the greedy
    // policy takes the treasure path (0.99; seeds 1 and 2 too); without a bonus PPO settles on
    // the free left moves (0 on seeds 0-2). On DeepSea-10 plain PPO's dithering finds the
    // treasure by luck on one seed of three, so the test uses 14.
    let steps = 200_000;
    let run = |bonus| {
        let config = PpoConfig { exploration_bonus: bonus, ..PpoConfig::default() };
        let mut agent = Ppo::new(config, deep_sea(14), 0).unwrap();
        let mut ctx = quiet(steps);
        agent.learn(steps, &mut ctx).unwrap();
        evaluate_agent(deep_sea(14).as_mut(), &mut agent, 5, 10_001).unwrap().mean
    };
    let with_rnd = run(ExplorationBonus::Rnd);
    let without = run(ExplorationBonus::None);
    eprintln!("PPO DeepSea-14 {steps} steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "PPO + RND greedy return {with_rnd}");
    assert!(without < 0.5, "plain PPO greedy return {without}");
    let bad = PpoConfig { exploration_bonus: ExplorationBonus::Rnd, intrinsic_gamma: 1.0, ..PpoConfig::default() };
    let Err(err) = Ppo::new(bad, deep_sea(5), 0) else { panic!("intrinsic_gamma = 1 was accepted") };
    assert!(err.to_string().contains("intrinsic_gamma"), "{err}");
}

#[test]
fn a2c_with_rnd_solves_deep_sea_14_and_plain_a2c_does_not() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::pg::a2c::{A2c, A2cConfig};
    one_thread();
    // DeepSea-14, seed 0, 200k steps (3 s here), SB3's A2C with PPO's RND settings: 0.99 with
    // the bonus (seeds 1 and 2 too); without it A2C settles on the free left moves (0 on seeds
    // 0-2), as it does with SimHash counts.
    let steps = 200_000;
    let run = |bonus| {
        let config = A2cConfig { exploration_bonus: bonus, ..A2cConfig::default() };
        let mut agent = A2c::new(config, deep_sea(14), 0).unwrap();
        let mut ctx = quiet(steps);
        agent.learn(steps, &mut ctx).unwrap();
        let logged = ctx.logger().latest("train/rnd_loss").is_some_and(f64::is_finite);
        (evaluate_agent(deep_sea(14).as_mut(), &mut agent, 5, 10_001).unwrap().mean, logged)
    };
    let (with_rnd, logged) = run(ExplorationBonus::Rnd);
    let (without, _) = run(ExplorationBonus::None);
    eprintln!("A2C DeepSea-14 {steps} steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "A2C + RND greedy return {with_rnd}");
    assert!(without < 0.5, "plain A2C greedy return {without}");
    assert!(logged, "RND's distillation loss is not logged");
    let bad = A2cConfig { exploration_bonus: ExplorationBonus::Rnd, intrinsic_epochs: 0, ..A2cConfig::default() };
    let Err(err) = A2c::new(bad, deep_sea(5), 0) else { panic!("intrinsic_epochs = 0 was accepted") };
    assert!(err.to_string().contains("intrinsic_epochs"), "{err}");
}

#[test]
fn reinforce_with_counts_solves_deep_sea_14_and_plain_reinforce_does_not() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::pg::reinforce::{Reinforce, ReinforceConfig};
    one_thread();
    // DeepSea-14, seed 0, 200k steps (about 8 s here), the CartPole REINFORCE (8 envs, batches of
    // 4,000 steps, a value baseline) with SimHash counts as an intrinsic return-to-go: 0.99 (seeds
    // 1 and 2 too); plain REINFORCE 0 on seeds 0-2. RND did not help it (−0.01 on seed 0). In
    // batches of 280 whole episodes (about 4,000 steps) the same: 0.99 with counts on seeds 0-2
    // (6 s), 0 without, −0.01 with RND.
    let steps = 200_000;
    let run = |bonus, episodes_per_batch| {
        let config = ReinforceConfig { exploration_bonus: bonus, episodes_per_batch, ..ReinforceConfig::default() };
        let make: EnvFn = std::sync::Arc::new(|| Ok(deep_sea(14)));
        let mut agent = Reinforce::new(config, &make, 0).unwrap();
        let mut ctx = quiet(steps);
        agent.learn(steps, &mut ctx).unwrap();
        let logged = ctx.logger().latest("train/intrinsic_reward").is_some_and(f64::is_finite);
        (evaluate_agent(deep_sea(14).as_mut(), &mut agent, 5, 10_001).unwrap().mean, logged)
    };
    let (with_counts, logged) = run(ExplorationBonus::Counts, 0);
    let (without, _) = run(ExplorationBonus::None, 0);
    let (episodes_with_counts, episodes_logged) = run(ExplorationBonus::Counts, 280);
    eprintln!(
        "REINFORCE DeepSea-14 {steps} steps: with counts {with_counts:.3}, without {without:.3}; \
         batches of 280 episodes with counts {episodes_with_counts:.3}"
    );
    assert!(with_counts > 0.9, "REINFORCE + counts greedy return {with_counts}");
    assert!(without < 0.5, "plain REINFORCE greedy return {without}");
    assert!(
        episodes_with_counts > 0.9,
        "REINFORCE + counts on batches of episodes: greedy return {episodes_with_counts}"
    );
    assert!(logged && episodes_logged, "the intrinsic reward is not logged");
}

#[test]
fn trpo_with_rnd_solves_deep_sea_14_and_plain_trpo_does_not() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::pg::trpo::{Trpo, TrpoConfig};
    one_thread();
    // DeepSea-14, seed 1, 200k steps (about 16 s here), sb3-contrib's TRPO with the bonus of
    // PPO and A2C joining the surrogate's advantages: 0.99 (seeds 0 and 2 too); plain TRPO 0.
    // On this seed plain TRPO's advantages become ~0 everywhere, a gradient within CG's
    // tolerance of 0: a step of nothing, not a "Fisher not positive definite" error.
    let steps = 200_000;
    let run = |bonus| {
        let config = TrpoConfig { exploration_bonus: bonus, ..TrpoConfig::default() };
        let mut agent = Trpo::new(config, deep_sea(14), 1).unwrap();
        let mut ctx = quiet(steps);
        agent.learn(steps, &mut ctx).unwrap();
        let logged = ctx.logger().latest("train/intrinsic_reward").is_some_and(f64::is_finite);
        (evaluate_agent(deep_sea(14).as_mut(), &mut agent, 5, 10_001).unwrap().mean, logged)
    };
    let (with_rnd, logged) = run(ExplorationBonus::Rnd);
    let (without, _) = run(ExplorationBonus::None);
    eprintln!("TRPO DeepSea-14 {steps} steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "TRPO + RND greedy return {with_rnd}");
    assert!(without < 0.5, "plain TRPO greedy return {without}");
    assert!(logged, "the intrinsic reward is not logged");
    let bad = TrpoConfig { exploration_bonus: ExplorationBonus::Rnd, intrinsic_epochs: 0, ..TrpoConfig::default() };
    let Err(err) = Trpo::new(bad, deep_sea(5), 0) else { panic!("intrinsic_epochs = 0 was accepted") };
    assert!(err.to_string().contains("intrinsic_epochs"), "{err}");
}

#[test]
fn ppo_with_rnd_or_counts_reaches_the_sparse_mountain_car_flag_where_plain_ppo_never_does() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::pg::ppo::{Ppo, PpoConfig};
    one_thread();
    // Seed 1, 300k steps (about 1,900 episodes, 11 s here): with RND the car first reaches the
    // flag in episode 528 and the greedy policy drives there every time; plain PPO never sees
    // the reward on this seed (seed 0 it does, seed 2 not; RND: all three).
    let steps = 300_000;
    let run = |bonus| {
        let config = PpoConfig { exploration_bonus: bonus, ..PpoConfig::default() };
        let mut agent = Ppo::new(config, deeprl_envs::make("MountainCarSparse-v0").unwrap(), 1).unwrap();
        agent.learn(steps, &mut quiet(steps)).unwrap();
        let mut env = deeprl_envs::make("MountainCarSparse-v0").unwrap();
        evaluate_agent(env.as_mut(), &mut agent, 5, 10_001).unwrap().mean
    };
    let with_rnd = run(ExplorationBonus::Rnd);
    let with_counts = run(ExplorationBonus::Counts);
    let without = run(ExplorationBonus::None);
    eprintln!(
        "PPO MountainCarSparse {steps} steps: with RND {with_rnd:.2}, counts {with_counts:.2}, without {without:.2}"
    );
    assert!(with_rnd > 0.9, "PPO + RND greedy return {with_rnd}");
    // SimHash counts of 16 bits: the flag in episode 1176 on this seed (seed 2 too, not seed 0).
    assert!(with_counts > 0.9, "PPO + counts greedy return {with_counts}");
    assert!(without < 0.5, "plain PPO greedy return {without}");
}

/// Cells of the 64 × 64 visitation map SAC covers in `steps` on the U maze, with `bonus`.
fn maze_coverage(algo: &str, sets: &[&str], bonus: &str, steps: u64, runs: &std::path::Path) -> (usize, u64) {
    use deeprl_algos::harness::ProgressMode;
    use deeprl_algos::registry::{TrainRequest, train_request};
    let mut request = TrainRequest::new(algo, "PointMaze-v0");
    (request.steps, request.runs_dir, request.progress) = (Some(steps), runs.to_path_buf(), ProgressMode::Silent);
    (request.eval_every, request.checkpoint_every, request.eval_episodes) = (0, 0, 1);
    // The algorithms' defaults, not SAC's PointMaze preset (its own test below).
    request.use_zoo = false;
    request.record_visits = true;
    request.overrides = sets
        .iter()
        .chain(&["intrinsic_coef=1"])
        .map(|s| s.to_string())
        .chain([format!("exploration_bonus={bonus}")])
        .collect();
    let run = train_request(&request).unwrap().run_dir;
    assert!(run.join("visitation.png").exists(), "no heatmap in {}", run.display());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("visitation.json")).unwrap()).unwrap();
    (json["covered_cells"].as_u64().unwrap() as usize, json["total"].as_u64().unwrap())
}

#[test]
fn sac_with_rnd_covers_more_of_the_point_maze_than_plain_sac_and_writes_its_heatmap() {
    one_thread();
    let runs = std::env::temp_dir().join(format!("deeprl-maze-coverage-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&runs);
    let steps = 10_000;
    let sets = ["actor_hidden=[64, 64]", "critic_hidden=[64, 64]"];
    let (with_rnd, visits) = maze_coverage("sac", &sets, "rnd", steps, &runs);
    let (without, _) = maze_coverage("sac", &sets, "none", steps, &runs);
    eprintln!("SAC on the U maze, {steps} steps: {with_rnd} cells with RND, {without} without (of 4096)");
    // Every step and reset is counted: 10k steps, at least 100 episodes (more if some reach the goal).
    assert!((steps + 100..steps + 200).contains(&visits), "{visits} visits");
    // 946 and 812 cells here (20k steps: 1041 and 839).
    assert!(with_rnd as f64 > 1.1 * without as f64, "RND {with_rnd} cells, plain SAC {without}");
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn sac_with_rnd_learns_to_reach_the_point_maze_goal_and_holds_it() {
    use deeprl_algos::harness::ProgressMode;
    use deeprl_algos::registry::{TrainRequest, train_request};
    one_thread();
    // SAC's PointMaze-v0 preset (RND annealed to 0 by 20k steps, γ = 0.95), seed 0, 40k steps
    // (about 60 s here): the greedy policy reaches the goal behind the wall in 5 of 5 episodes
    // (seeds 1 and 2 too). The same SAC without the bonus never reaches it in training on seeds
    // 0 and 1 (BENCHMARKS.md); with γ = 0.99 the bonus's stream, which the goal cuts, made SAC
    // find the goal and then avoid it.
    let runs = std::env::temp_dir().join(format!("deeprl-maze-goal-{}", std::process::id()));
    let mut request = TrainRequest::new("sac", "PointMaze-v0");
    (request.runs_dir, request.progress) = (runs.clone(), ProgressMode::Silent);
    (request.eval_every, request.checkpoint_every, request.eval_episodes) = (0, 0, 5);
    let outcome = train_request(&request).unwrap();
    let (mean, steps) = (outcome.eval.mean, outcome.summary.steps);
    eprintln!("SAC preset on the U maze, {steps} steps: greedy return {mean}");
    assert_eq!(steps, 40_000, "the preset's budget");
    assert!(mean >= 0.9, "SAC + RND on the U maze: greedy return {mean}");
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn naf_and_cem_q_with_rnd_or_ex2_cover_more_of_the_point_maze_than_without() {
    one_thread();
    let runs = std::env::temp_dir().join(format!("deeprl-naf-maze-coverage-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&runs);
    // The replay bonuses through the off-policy core, in 10k steps: NAF 577 cells with RND, 643
    // with EX2's exemplar model, 371 without; CEM-Q 1023 with RND, 800 without.
    let (naf_without, _) = maze_coverage("naf", &[], "none", 10_000, &runs);
    for (algo, bonus, ratio) in [("naf", "rnd", 1.2), ("naf", "ex2", 1.3), ("cem_q", "rnd", 1.15)] {
        let (with_bonus, _) = maze_coverage(algo, &[], bonus, 10_000, &runs);
        let without = if algo == "naf" { naf_without } else { maze_coverage(algo, &[], "none", 10_000, &runs).0 };
        eprintln!("{algo} on the U maze: {with_bonus} cells with {bonus}, {without} without (of 4096)");
        assert!(with_bonus as f64 > ratio * without as f64, "{algo}: {bonus} {with_bonus} cells, without {without}");
    }
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn dqn_with_rnd_solves_deep_sea_from_pixels_where_the_same_dqn_without_the_bonus_never_does() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    one_thread();
    // DeepSea-10 seen as its 20×20 grey render (`pixels=20`: each cell 2×2 pixels, the agent
    // white, the treasure yellow, the sea blue; 400 inputs instead of the one-hot grid), 6,000
    // steps with the same DQN as above: RND's predictor runs on the pixels too.
    let pixel_sea = || deeprl_envs::registry::make_with("DeepSea-v0", &[("size", "10"), ("pixels", "20")]).unwrap();
    let run = |bonus| {
        let mut dqn = Dqn::new(deep_sea_dqn(bonus), pixel_sea(), 0).unwrap();
        assert_eq!(pixel_sea().observation_space().flat_dim(), 400);
        dqn.learn(6000, &mut quiet(6000)).unwrap();
        evaluate_agent(pixel_sea().as_mut(), &mut dqn, 5, 10_001).unwrap().mean
    };
    let (with_rnd, without) = (run(ExplorationBonus::Rnd), run(ExplorationBonus::None));
    eprintln!("DQN on DeepSea-10 pixels, 6k steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "DQN + RND from pixels: greedy return {with_rnd}");
    assert!(without < 0.5, "DQN from pixels without a bonus: greedy return {without}");
}

#[test]
fn online_actor_critic_with_rnd_solves_deep_sea_where_it_never_does_alone() {
    use deeprl_algos::nets::bonus::ExplorationBonus;
    use deeprl_algos::pg::online_ac::{OnlineAc, OnlineAcConfig};
    one_thread();
    // DeepSea-10, 20,000 one-step updates (2,000 episodes): with RND on each step's reward,
    // annealed to 0 by step 10,000, seeds 0-2 end on the treasure path (SimHash counts too);
    // without a bonus the softmax policy never finds it.
    let run = |bonus| {
        let config =
            OnlineAcConfig { exploration_bonus: bonus, intrinsic_anneal_steps: 10_000, ..OnlineAcConfig::default() };
        let mut agent = OnlineAc::new(config, deep_sea(10), 0).unwrap();
        let mut ctx = quiet(20_000);
        agent.learn(20_000, &mut ctx).unwrap();
        let logged = ctx.logger().latest("train/rnd_loss").is_some_and(f64::is_finite);
        (evaluate_agent(deep_sea(10).as_mut(), &mut agent, 5, 10_001).unwrap().mean, logged)
    };
    let ((with_rnd, logged), (without, _)) = (run(ExplorationBonus::Rnd), run(ExplorationBonus::None));
    eprintln!("online AC on DeepSea-10, 20k steps: with RND {with_rnd:.3}, without {without:.3}");
    assert!(with_rnd > 0.9, "online AC + RND: greedy return {with_rnd}");
    assert!(without < 0.5, "online AC without a bonus: greedy return {without}");
    assert!(logged, "RND's distillation loss is not logged");
    let bad =
        OnlineAcConfig { exploration_bonus: ExplorationBonus::Rnd, intrinsic_coef: -1.0, ..OnlineAcConfig::default() };
    assert!(OnlineAc::new(bad, deep_sea(5), 0).err().unwrap().to_string().contains("intrinsic_coef"));
}
