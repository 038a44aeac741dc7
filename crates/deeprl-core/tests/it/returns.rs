//! Return math against hand-derived values and closed forms.

use deeprl_core::CoreError;
use deeprl_core::returns::{
    Rollout, VTraceConfig, discounted_return, gae, n_step_targets, normalize_advantages, reward_to_go, vtrace,
};
use deeprl_core::seeding::rng_from_seed;
use rand::RngExt;

fn assert_close(got: &[f32], expected: &[f32], what: &str) {
    assert_eq!(got.len(), expected.len(), "{what}: length");
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        assert!((g - e).abs() <= 1e-5 * (1.0 + e.abs()), "{what}[{i}]: got {g}, expected {e}");
    }
}

// The hand rollout: T = 4 steps, 2 environments, time-major, γ = 0.5.
// env 0: r = [1, 2, 3, 4], V = [1, 2, 1, 2], terminated at t = 1, last value 4.
// env 1: r = [2, 0, 1, 3], V = [2, 4, 2, 1], truncated at t = 2 with final value 6, last value 2.
const REWARDS: [f32; 8] = [1.0, 2.0, 2.0, 0.0, 3.0, 1.0, 4.0, 3.0];
const VALUES: [f32; 8] = [1.0, 2.0, 2.0, 4.0, 1.0, 2.0, 2.0, 1.0];
const TERMINATED: [bool; 8] = [false, false, true, false, false, false, false, false];
const TRUNCATED: [bool; 8] = [false, false, false, false, false, true, false, false];
// Only index 5 (t = 2, env 1) is truncated; the 99s must be ignored.
const FINAL_VALUES: [f32; 8] = [99.0, 99.0, 99.0, 99.0, 99.0, 6.0, 99.0, 99.0];
const LAST_VALUES: [f32; 2] = [4.0, 2.0];

fn hand_rollout() -> Rollout<'static> {
    Rollout {
        num_envs: 2,
        rewards: &REWARDS,
        values: &VALUES,
        terminated: &TERMINATED,
        truncated: &TRUNCATED,
        final_values: &FINAL_VALUES,
        last_values: &LAST_VALUES,
    }
}

#[test]
fn discounted_return_and_reward_to_go_match_hand_values() {
    // 1 + 0.5·2 + 0.25·3 = 2.75
    assert!((discounted_return(&[1.0, 2.0, 3.0], 0.5).unwrap() - 2.75).abs() < 1e-6);
    // Episodes [1, 2] and [3, 4, 5] with γ = 0.5:
    // t1 = 2, t0 = 1 + 0.5·2 = 2; t4 = 5, t3 = 4 + 2.5 = 6.5, t2 = 3 + 3.25 = 6.25.
    let rtg = reward_to_go(&[1.0, 2.0, 3.0, 4.0, 5.0], &[false, true, false, false, false], 0.5).unwrap();
    assert_close(&rtg, &[2.0, 2.0, 6.25, 6.5, 5.0], "reward_to_go");
    // γ = 1: plain causal sums (eq. 19).
    let rtg = reward_to_go(&[1.0, 2.0, 3.0], &[false, false, false], 1.0).unwrap();
    assert_close(&rtg, &[6.0, 5.0, 3.0], "reward_to_go γ=1");
}

#[test]
fn gae_matches_hand_values_across_terminated_and_truncated_steps() {
    // γ = 0.5, λ = 0.5, so γλ = 0.25.
    // env 0: t3 δ = 4 + 0.5·4 − 2 = 4, A = 4; t2 δ = 3 + 0.5·2 − 1 = 3, A = 3 + 0.25·4 = 4;
    //        t1 terminated: δ = 2 − 2 = 0, A = 0; t0 δ = 1 + 0.5·2 − 1 = 1, A = 1 + 0.25·0 = 1.
    // env 1: t3 δ = 3 + 0.5·2 − 1 = 3, A = 3; t2 truncated: δ = 1 + 0.5·6 − 2 = 2, A = 2 (no carry);
    //        t1 δ = 0 + 0.5·2 − 4 = −3, A = −3 + 0.25·2 = −2.5;
    //        t0 δ = 2 + 0.5·4 − 2 = 2, A = 2 + 0.25·(−2.5) = 1.375.
    let est = gae(&hand_rollout(), 0.5, 0.5).unwrap();
    assert_close(&est.advantages, &[1.0, 1.375, 0.0, -2.5, 4.0, 2.0, 4.0, 3.0], "advantages");
    // returns = advantages + values
    assert_close(&est.returns, &[2.0, 3.375, 2.0, 1.5, 5.0, 4.0, 6.0, 4.0], "returns");
}

#[test]
fn gae_lambda_zero_is_the_one_step_td_error() {
    // The δ values derived above: env 0 [1, 0, 3, 4], env 1 [2, −3, 2, 3], interleaved time-major.
    let est = gae(&hand_rollout(), 0.5, 0.0).unwrap();
    assert_close(&est.advantages, &[1.0, 2.0, 0.0, -3.0, 3.0, 2.0, 4.0, 3.0], "λ=0 advantages");
    // And one-step targets minus values are the same δ.
    let targets = n_step_targets(&hand_rollout(), 0.5, 1).unwrap();
    let deltas: Vec<f32> = targets.iter().zip(&VALUES).map(|(y, v)| y - v).collect();
    assert_close(&deltas, &est.advantages, "1-step targets − V");
}

#[test]
fn gae_lambda_one_is_monte_carlo_return_minus_value() {
    let mut rng = rng_from_seed(7);
    let (rows, num_envs, gamma) = (50, 3, 0.9);
    let len = rows * num_envs;
    let rewards: Vec<f32> = (0..len).map(|_| rng.random_range(-1.0..1.0)).collect();
    let values: Vec<f32> = (0..len).map(|_| rng.random_range(-2.0..2.0)).collect();
    let terminated: Vec<bool> = (0..len).map(|_| rng.random::<f32>() < 0.1).collect();
    let truncated = vec![false; len];
    let last_values = vec![0.0; num_envs];
    let rollout = Rollout {
        num_envs,
        rewards: &rewards,
        values: &values,
        terminated: &terminated,
        truncated: &truncated,
        final_values: &[],
        last_values: &last_values,
    };
    let est = gae(&rollout, gamma, 1.0).unwrap();
    for e in 0..num_envs {
        let column = |x: &[f32]| (0..rows).map(|t| x[t * num_envs + e]).collect::<Vec<f32>>();
        let ends: Vec<bool> = (0..rows).map(|t| terminated[t * num_envs + e]).collect();
        let mc = reward_to_go(&column(&rewards), &ends, gamma).unwrap();
        let expected: Vec<f32> = mc.iter().zip(column(&values)).map(|(g, v)| g - v).collect();
        assert_close(&column(&est.advantages), &expected, "λ=1 advantages");
        assert_close(&column(&est.returns), &mc, "λ=1 returns");
    }
}

#[test]
fn terminated_wins_over_truncated_on_the_same_step() {
    // One step, both flags: no bootstrap, so A = r − V = 1 − 0.5.
    let rollout = Rollout {
        num_envs: 1,
        rewards: &[1.0],
        values: &[0.5],
        terminated: &[true],
        truncated: &[true],
        final_values: &[],
        last_values: &[100.0],
    };
    assert_close(&gae(&rollout, 0.9, 0.9).unwrap().advantages, &[0.5], "advantage");
}

#[test]
fn n_step_targets_match_hand_values() {
    // n = 2, γ = 0.5.
    // env 0: y0 = 1 + 0.5·2 (t1 terminated, no bootstrap) = 2; y1 = 2;
    //        y2 = 3 + 0.5·4 + 0.25·last 4 = 6; y3 = 4 + 0.5·last 4 = 6.
    // env 1: y0 = 2 + 0.5·0 + 0.25·V2 (= 2) = 2.5; y1 = 0 + 0.5·1 + 0.25·final 6 = 2;
    //        y2 = 1 + 0.5·final 6 = 4; y3 = 3 + 0.5·last 2 = 4.
    let targets = n_step_targets(&hand_rollout(), 0.5, 2).unwrap();
    assert_close(&targets, &[2.0, 2.5, 2.0, 2.0, 6.0, 4.0, 6.0, 4.0], "2-step targets");
    // n ≥ T gives the λ = 1 returns.
    let long = n_step_targets(&hand_rollout(), 0.5, 10).unwrap();
    assert_close(&long, &gae(&hand_rollout(), 0.5, 1.0).unwrap().returns, "∞-step targets");
}

#[test]
fn vtrace_on_policy_equals_lambda_one_returns() {
    let config = VTraceConfig { gamma: 0.5, rho_bar: 1.0, c_bar: 1.0 };
    let out = vtrace(&hand_rollout(), &[0.0; 8], &config).unwrap();
    let est = gae(&hand_rollout(), 0.5, 1.0).unwrap();
    assert_close(&out.vs, &est.returns, "vs");
    assert_close(&out.pg_advantages, &est.advantages, "pg advantages");
    assert_close(&out.vs, &n_step_targets(&hand_rollout(), 0.5, 4).unwrap(), "vs vs n-step");
}

#[test]
fn vtrace_clips_importance_weights_by_hand() {
    // One env, γ = 0.5, r = [1, 1, 1], V = [1, 2, 1], last value 2, ratios π/μ = [2, 0.5, 1].
    let log_rhos = [2f32.ln(), 0.5f32.ln(), 0.0];
    let rollout = Rollout {
        num_envs: 1,
        rewards: &[1.0, 1.0, 1.0],
        values: &[1.0, 2.0, 1.0],
        terminated: &[false; 3],
        truncated: &[false; 3],
        final_values: &[],
        last_values: &[2.0],
    };
    // ρ̄ = c̄ = 1: ρ = c = [1, 0.5, 1].
    // t2: δ = 1·(1 + 0.5·2 − 1) = 1, vs2 = 2, pg2 = 1·(1 + 0.5·2 − 1) = 1.
    // t1: δ = 0.5·(1 + 0.5·1 − 2) = −0.25, vs1 − V1 = −0.25 + 0.5·0.5·(2 − 1) = 0, vs1 = 2,
    //     pg1 = 0.5·(1 + 0.5·2 − 2) = 0.
    // t0: δ = 1·(1 + 0.5·2 − 1) = 1, vs0 − V0 = 1 + 0.5·1·0 = 1, vs0 = 2, pg0 = 1·(1 + 0.5·2 − 1) = 1.
    let out = vtrace(&rollout, &log_rhos, &VTraceConfig { gamma: 0.5, rho_bar: 1.0, c_bar: 1.0 }).unwrap();
    assert_close(&out.vs, &[2.0, 2.0, 2.0], "vs");
    assert_close(&out.pg_advantages, &[1.0, 0.0, 1.0], "pg");
    // c̄ = 0.25: c = [0.25, 0.25, 0.25], ρ unchanged.
    // t1: vs1 − V1 = −0.25 + 0.5·0.25·1 = −0.125, vs1 = 1.875; pg1 = 0.5·(1 + 1 − 2) = 0.
    // t0: vs0 − V0 = 1 + 0.5·0.25·(−0.125) = 0.984375, vs0 = 1.984375; pg0 = 1 + 0.5·1.875 − 1 = 0.9375.
    let out = vtrace(&rollout, &log_rhos, &VTraceConfig { gamma: 0.5, rho_bar: 1.0, c_bar: 0.25 }).unwrap();
    assert_close(&out.vs, &[1.984375, 1.875, 2.0], "vs c̄=0.25");
    assert_close(&out.pg_advantages, &[0.9375, 0.0, 1.0], "pg c̄=0.25");
}

#[test]
fn normalize_advantages_uses_unbiased_std() {
    // mean 2.5, unbiased variance (2.25 + 0.25 + 0.25 + 2.25) / 3 = 5/3, std = 1.2909944.
    let mut adv = [1.0, 2.0, 3.0, 4.0];
    normalize_advantages(&mut adv, 0.0).unwrap();
    assert_close(&adv, &[-1.161895, -0.387298, 0.387298, 1.161895], "normalised");
    let mut single = [3.0];
    normalize_advantages(&mut single, 1e-8).unwrap();
    assert_eq!(single, [0.0]);
    assert!(matches!(normalize_advantages(&mut [], 1e-8), Err(CoreError::Shape(_))));
}

#[test]
fn shape_and_argument_errors_are_reported() {
    let mut rollout = hand_rollout();
    rollout.values = &VALUES[..7];
    assert!(matches!(gae(&rollout, 0.5, 0.5), Err(CoreError::Shape(m)) if m.contains("values")));
    let mut rollout = hand_rollout();
    rollout.final_values = &[];
    // Step 2 of env 1 is truncated, so its final value is required.
    assert!(matches!(gae(&rollout, 0.5, 0.5), Err(CoreError::Shape(m)) if m.contains("step 2 of env 1")));
    let mut rollout = hand_rollout();
    rollout.last_values = &[1.0];
    assert!(matches!(n_step_targets(&rollout, 0.5, 2), Err(CoreError::Shape(_))));
    let mut rollout = hand_rollout();
    rollout.num_envs = 3;
    assert!(matches!(gae(&rollout, 0.5, 0.5), Err(CoreError::Shape(_))));
    assert!(matches!(gae(&hand_rollout(), 1.5, 0.5), Err(CoreError::InvalidArgument(_))));
    assert!(matches!(n_step_targets(&hand_rollout(), 0.5, 0), Err(CoreError::InvalidArgument(_))));
    assert!(matches!(vtrace(&hand_rollout(), &[0.0; 7], &VTraceConfig::default()), Err(CoreError::Shape(_))));
    assert!(matches!(
        reward_to_go(&[1.0, 2.0], &[false], 0.9),
        Err(CoreError::Shape(m)) if m.contains("episode_ends")
    ));
}
