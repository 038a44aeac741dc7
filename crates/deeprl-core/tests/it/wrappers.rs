//! Wrapper behaviour against hand-derived values on a tiny deterministic environment.

use deeprl_core::env::check_action;
use deeprl_core::wrappers::{
    EnvExt, FlattenObservation, FramePadding, FrameStack, NormalizeObservation, NormalizeReward, OneHot,
    RecordEpisodeStatistics, RescaleAction, RunningMeanStd, TimeLimit,
};
use deeprl_core::{Action, BoxSpace, CoreError, Env, EnvSpec, Result, Space, StepOutcome};

/// Observation after `t` steps from base `b`: `[b + t, t²/2]`; reward of step `t` is `t`;
/// the last action received is reported by `state()`.
#[derive(Clone, Debug)]
struct Probe {
    spec: EnvSpec,
    obs_space: Space,
    act_space: Space,
    base: f32,
    t: usize,
    terminate_at: Option<usize>,
    last_action: Vec<f64>,
    cloneable: bool,
}

impl Probe {
    fn new(terminate_at: Option<usize>) -> Self {
        Self {
            spec: EnvSpec::new("Probe-v0"),
            obs_space: Space::Box(BoxSpace::new(vec![-1000.0, 0.0], vec![1000.0, 1e6])),
            act_space: Space::Box(BoxSpace::new(vec![-1.0, 0.0], vec![1.0, 2.0])),
            base: 0.0,
            t: 0,
            terminate_at,
            last_action: Vec::new(),
            cloneable: true,
        }
    }

    fn write_obs(&self, obs: &mut [f32]) {
        let t = self.t as f32;
        obs[0] = self.base + t;
        obs[1] = 0.5 * t * t;
    }
}

impl Env for Probe {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        if let Some(s) = seed {
            self.base = s as f32 * 100.0;
        }
        self.t = 0;
        self.write_obs(obs);
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.spec.id, &self.act_space, action)?;
        let mut flat = vec![0.0; action.flat_len()];
        action.write_flat(&mut flat);
        self.last_action = flat.iter().map(|v| f64::from(*v)).collect();
        self.t += 1;
        self.write_obs(obs);
        Ok(StepOutcome { reward: self.t as f64, terminated: self.terminate_at == Some(self.t), truncated: false })
    }
    fn state(&self) -> Option<Vec<f64>> {
        Some(self.last_action.clone())
    }
    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        self.cloneable.then(|| Box::new(self.clone()) as Box<dyn Env>)
    }
}

/// A discrete-observation environment: the observation is the step count modulo `n`.
#[derive(Clone, Debug)]
struct Ring {
    spec: EnvSpec,
    obs_space: Space,
    act_space: Space,
    t: usize,
}

impl Ring {
    fn new(n: usize) -> Self {
        Self { spec: EnvSpec::new("Ring-v0"), obs_space: Space::Discrete(n), act_space: Space::Discrete(2), t: 0 }
    }
}

impl Env for Ring {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset_into(&mut self, _seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.t = 0;
        obs[0] = 0.0;
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.spec.id, &self.act_space, action)?;
        self.t += 1;
        obs[0] = (self.t % self.obs_space.one_hot_dim()) as f32;
        Ok(StepOutcome { reward: 0.0, terminated: false, truncated: false })
    }
    fn tabular_state(&self) -> Option<usize> {
        Some(self.t % self.obs_space.one_hot_dim())
    }
}

fn act(a: f32, b: f32) -> Action {
    Action::Continuous(vec![a, b])
}

#[test]
fn time_limit_truncates_at_the_limit_and_restarts_on_reset() -> Result<()> {
    let mut env = TimeLimit::new(Probe::new(None), 3);
    assert_eq!(env.spec().max_episode_steps, Some(3));
    assert_eq!(env.spec().id, "Probe-v0");
    env.reset(Some(0))?;
    assert_eq!(env.elapsed_steps(), Some(0));
    let flags: Vec<(bool, bool)> =
        (0..3).map(|_| env.step(&act(0.0, 0.0)).map(|s| (s.terminated, s.truncated))).collect::<Result<_>>()?;
    assert_eq!(flags, vec![(false, false), (false, false), (false, true)]);
    assert_eq!(env.elapsed_steps(), Some(3));
    env.reset(None)?;
    assert_eq!(env.elapsed_steps(), Some(0));
    assert!(!env.step(&act(0.0, 0.0))?.truncated);

    // A termination on the limit step keeps both flags, as Gymnasium.
    let mut env = Probe::new(Some(2)).time_limit(2);
    env.reset(None)?;
    env.step(&act(0.0, 0.0))?;
    let last = env.step(&act(0.0, 0.0))?;
    assert!(last.terminated && last.truncated);
    Ok(())
}

#[test]
fn record_episode_statistics_sums_rewards_and_keeps_a_bounded_history() -> Result<()> {
    // Rewards 1, 2, 3 then termination: return 6, length 3. A limit of 2 gives 1 + 2 = 3.
    let mut env = RecordEpisodeStatistics::with_history(Probe::new(Some(3)), 2);
    assert_eq!(env.last_episode(), None);
    env.reset(None)?;
    for _ in 0..3 {
        env.step(&act(0.0, 0.0))?;
    }
    assert_eq!(env.last_episode(), Some((6.0, 3)));
    env.reset(None)?;
    env.step(&act(0.0, 0.0))?;
    assert_eq!(env.current_return(), 1.0);
    assert_eq!(env.current_length(), 1);
    assert_eq!(env.last_episode(), Some((6.0, 3)), "a running episode does not replace the last one");

    let mut limited = Probe::new(None).time_limit(2).record_stats();
    for _ in 0..3 {
        limited.reset(None)?;
        limited.step(&act(0.0, 0.0))?;
        limited.step(&act(0.0, 0.0))?;
    }
    assert_eq!(limited.last_episode(), Some((3.0, 2)));
    assert_eq!(limited.episode_count(), 3);
    assert_eq!(limited.elapsed_steps(), Some(2), "elapsed_steps is forwarded from the TimeLimit inside");

    for _ in 0..3 {
        env.reset(None)?;
        for _ in 0..3 {
            env.step(&act(0.0, 0.0))?;
        }
    }
    assert_eq!(env.episode_count(), 4);
    assert_eq!(env.recent().len(), 2, "history is bounded by its capacity");
    assert!(env.recent().all(|s| s.episode_return == 6.0 && s.length == 3));
    Ok(())
}

#[test]
fn clip_action_clips_to_the_bounds_and_still_rejects_nan() -> Result<()> {
    let mut env = Probe::new(None).clip_action()?;
    let space = env.action_space().as_box().cloned().ok_or(CoreError::Shape("no box".into()))?;
    assert!(space.low.iter().all(|v| *v == f32::NEG_INFINITY) && space.high.iter().all(|v| *v == f32::INFINITY));
    env.reset(None)?;
    env.step(&act(3.0, -5.0))?;
    assert_eq!(env.state(), Some(vec![1.0, 0.0]));
    env.step(&act(-0.25, 1.5))?;
    assert_eq!(env.state(), Some(vec![-0.25, 1.5]), "actions inside the bounds pass unchanged");
    let err = env.step(&act(f32::NAN, 0.0)).unwrap_err();
    assert!(matches!(err, CoreError::InvalidAction { .. }), "{err}");
    assert!(err.to_string().contains("not finite"), "{err}");
    assert!(Ring::new(3).clip_action().is_err(), "a Discrete action space cannot be clipped");
    Ok(())
}

#[test]
fn rescale_action_maps_the_new_box_affinely_onto_the_inner_bounds() -> Result<()> {
    // Inner bounds [-1, 1] x [0, 2]; outer [-1, 1]^2 in the first case, [0, 10] x [-4, 4] in the second.
    let mut env = RescaleAction::new(Probe::new(None), -1.0, 1.0)?;
    env.reset(None)?;
    for (a, expected) in
        [([-1.0, -1.0], [-1.0, 0.0]), ([1.0, 1.0], [1.0, 2.0]), ([0.0, 0.0], [0.0, 1.0]), ([0.5, -0.5], [0.5, 0.5])]
    {
        env.step(&act(a[0], a[1]))?;
        let got = env.state().unwrap_or_default();
        assert!((got[0] - expected[0]).abs() < 1e-6 && (got[1] - expected[1]).abs() < 1e-6, "{a:?} -> {got:?}");
    }
    let mut env = RescaleAction::with_bounds(Probe::new(None), vec![0.0, -4.0], vec![10.0, 4.0])?;
    assert_eq!(env.action_space(), &Space::Box(BoxSpace::new(vec![0.0, -4.0], vec![10.0, 4.0])));
    env.reset(None)?;
    // x: -1 + 2 * 7.5 / 10 = 0.5; y: 0 + 2 * (2 + 4) / 8 = 1.5.
    env.step(&act(7.5, 2.0))?;
    let got = env.state().unwrap_or_default();
    assert!((got[0] - 0.5).abs() < 1e-6 && (got[1] - 1.5).abs() < 1e-6, "{got:?}");
    assert!(env.step(&act(f32::INFINITY, 0.0)).is_err());
    assert!(RescaleAction::with_bounds(Probe::new(None), vec![1.0, 0.0], vec![1.0, 1.0]).is_err(), "empty range");
    assert!(RescaleAction::with_bounds(Probe::new(None), vec![0.0], vec![1.0]).is_err(), "wrong dimension");
    Ok(())
}

/// Mean and population variance of `rows` pooled with Gymnasium's prior pseudo-sample
/// (mean 0, variance 1, weight 1e-4), computed directly from the sums.
fn pooled_stats(rows: &[Vec<f32>], dim: usize) -> (Vec<f64>, Vec<f64>) {
    let c0 = RunningMeanStd::INITIAL_COUNT;
    let n = rows.len() as f64 + c0;
    let mut means = Vec::new();
    let mut vars = Vec::new();
    for j in 0..dim {
        let mean = rows.iter().map(|r| f64::from(r[j])).sum::<f64>() / n;
        let m2 = c0 * (1.0 + mean * mean) + rows.iter().map(|r| (f64::from(r[j]) - mean).powi(2)).sum::<f64>();
        means.push(mean);
        vars.push(m2 / n);
    }
    (means, vars)
}

/// Runs `steps` steps (episodes of 7 steps, reset seeds 1, 2, ...) and returns the raw
/// observations seen, reset observations included.
fn drive(env: &mut impl Env, steps: usize) -> Result<Vec<Vec<f32>>> {
    let mut seen = vec![env.reset(Some(1))?];
    let mut episode = 1;
    for _ in 0..steps {
        let s = env.step(&act(0.0, 0.0))?;
        seen.push(s.obs);
        if s.terminated || s.truncated {
            episode += 1;
            seen.push(env.reset(Some(episode))?);
        }
    }
    Ok(seen)
}

#[test]
fn normalize_observation_statistics_equal_a_direct_computation() -> Result<()> {
    let raw = drive(&mut Probe::new(Some(7)), 50)?;
    let mut env = NormalizeObservation::new(Probe::new(Some(7)))?;
    let normalized = drive(&mut env, 50)?;
    let (mean, var) = pooled_stats(&raw, 2);
    let rms = env.obs_rms();
    assert!((rms.count - (raw.len() as f64 + 1e-4)).abs() < 1e-9);
    for j in 0..2 {
        assert!((rms.mean[j] - mean[j]).abs() < 1e-6, "mean[{j}] {} vs {}", rms.mean[j], mean[j]);
        assert!((rms.var[j] - var[j]).abs() < 1e-6 * var[j].max(1.0), "var[{j}] {} vs {}", rms.var[j], var[j]);
    }
    // The last observation was normalised with the statistics that include it.
    let last_raw = &raw[raw.len() - 1];
    let last = &normalized[normalized.len() - 1];
    for j in 0..2 {
        let expected = (f64::from(last_raw[j]) - mean[j]) / (var[j] + 1e-8).sqrt();
        assert!((f64::from(last[j]) - expected).abs() < 1e-5, "obs[{j}] {} vs {expected}", last[j]);
    }
    assert!(NormalizeObservation::new(Ring::new(3)).is_err());
    Ok(())
}

#[test]
fn normalize_observation_freezes_and_round_trips_its_statistics() -> Result<()> {
    let mut env = Probe::new(Some(7)).normalize_obs()?.with_clip(1.5)?;
    drive(&mut env, 30)?;
    env.set_training(false);
    let frozen = env.obs_rms().clone();
    let evaluated = drive(&mut env, 30)?;
    assert_eq!(env.obs_rms(), &frozen, "frozen statistics do not move");
    assert!(evaluated.iter().flatten().all(|v| v.abs() <= 1.5), "observations are clipped");
    assert!(evaluated.iter().flatten().any(|v| v.abs() == 1.5), "the clip is reached");

    let json =
        serde_json::to_string(&frozen).map_err(|e| CoreError::Parse { path: "rms".into(), reason: e.to_string() })?;
    let loaded: RunningMeanStd =
        serde_json::from_str(&json).map_err(|e| CoreError::Parse { path: "rms".into(), reason: e.to_string() })?;
    assert_eq!(loaded, frozen);
    let mut restored = Probe::new(Some(7)).normalize_obs()?.with_clip(1.5)?;
    restored.set_obs_rms(loaded)?;
    restored.set_training(false);
    assert_eq!(drive(&mut restored, 30)?, evaluated, "loaded statistics normalise identically");

    assert!(restored.set_obs_rms(RunningMeanStd::new(3)).is_err(), "wrong dimension");
    let bad = RunningMeanStd { mean: vec![0.0, 0.0], var: vec![-1.0, 1.0], count: 2.0 };
    assert!(restored.set_obs_rms(bad).is_err(), "negative variance");
    Ok(())
}

#[test]
fn normalize_reward_matches_a_hand_computation() -> Result<()> {
    // Rewards 1, 2, 3 with termination at step 3 and gamma 0.5: discounted returns
    // G = 1, 0.5 * 1 + 2 = 2.5, 0 + 3 = 3 (termination zeroes the carried part).
    // Pooled with the prior (mean 0, var 1, weight 1e-4) the variances are
    // 1.99970004e-4, 0.562674984, 0.722387952, so the scaled rewards are
    // 1 / sqrt(var1 + 1e-8), 2 / sqrt(var2 + 1e-8), 3 / sqrt(var3 + 1e-8):
    let expected = [70.71421321062337, 2.66625196379214, 3.5296854487502602];
    let mut env = NormalizeReward::new(Probe::new(Some(3)), 0.5)?;
    env.reset(None)?;
    for (k, want) in expected.iter().enumerate() {
        let got = env.step(&act(0.0, 0.0))?.reward;
        assert!((got - want).abs() < 1e-9 * want, "step {k}: {got} vs {want}");
    }
    assert_eq!(env.discounted_return(), 3.0);
    assert!((env.return_rms().var[0] - 0.7223879522227539).abs() < 1e-12);

    // Frozen: statistics stay, G keeps accumulating (not reset by reset, as Gymnasium).
    env.set_training(false);
    let before = env.return_rms().clone();
    env.reset(None)?;
    let r = env.step(&act(0.0, 0.0))?.reward;
    assert_eq!(env.return_rms(), &before);
    assert!((r - 1.0 / (0.7223879522227539f64 + 1e-8).sqrt()).abs() < 1e-9);
    assert_eq!(env.discounted_return(), 3.0 * 0.5 + 1.0);

    let mut clipped = Probe::new(Some(3)).normalize_reward(0.5)?.with_clip(10.0)?;
    clipped.reset(None)?;
    assert_eq!(clipped.step(&act(0.0, 0.0))?.reward, 10.0);
    assert!(NormalizeReward::new(Probe::new(None), 1.5).is_err());
    Ok(())
}

#[test]
fn frame_stack_orders_oldest_first_and_pads_with_the_reset_frame() -> Result<()> {
    let mut env = FrameStack::new(Probe::new(None), 3)?;
    let space = env.observation_space().as_box().cloned().ok_or(CoreError::Shape("no box".into()))?;
    assert_eq!(space.shape, vec![3, 2]);
    assert_eq!(space.low, vec![-1000.0, 0.0, -1000.0, 0.0, -1000.0, 0.0]);
    // Reset with seed 1: base 100, frames [100 + t, t²/2].
    assert_eq!(env.reset(Some(1))?, vec![100.0, 0.0, 100.0, 0.0, 100.0, 0.0]);
    assert_eq!(env.step(&act(0.0, 0.0))?.obs, vec![100.0, 0.0, 100.0, 0.0, 101.0, 0.5]);
    assert_eq!(env.step(&act(0.0, 0.0))?.obs, vec![100.0, 0.0, 101.0, 0.5, 102.0, 2.0]);
    assert_eq!(env.step(&act(0.0, 0.0))?.obs, vec![101.0, 0.5, 102.0, 2.0, 103.0, 4.5]);
    assert_eq!(env.step(&act(0.0, 0.0))?.obs, vec![102.0, 2.0, 103.0, 4.5, 104.0, 8.0]);
    // A reset forgets the old episode.
    assert_eq!(env.reset(Some(2))?, vec![200.0, 0.0, 200.0, 0.0, 200.0, 0.0]);

    let mut zero = FrameStack::new(Probe::new(None), 3)?.with_padding(FramePadding::Zero);
    assert_eq!(zero.reset(Some(1))?, vec![0.0, 0.0, 0.0, 0.0, 100.0, 0.0]);
    assert_eq!(zero.step(&act(0.0, 0.0))?.obs, vec![0.0, 0.0, 100.0, 0.0, 101.0, 0.5]);

    let mut single = Probe::new(None).frame_stack(1)?;
    single.reset(Some(1))?;
    assert_eq!(single.step(&act(0.0, 0.0))?.obs, vec![101.0, 0.5]);
    assert!(FrameStack::new(Probe::new(None), 0).is_err());
    assert!(FrameStack::new(Ring::new(3), 2).is_err());
    let mut short = [0.0; 4];
    assert!(matches!(env.reset_into(None, &mut short), Err(CoreError::Shape(_))));
    Ok(())
}

#[test]
fn one_hot_and_flatten_encode_discrete_observations() -> Result<()> {
    let mut env = OneHot::new(Ring::new(3))?;
    assert_eq!(env.observation_space(), &Space::Box(BoxSpace::uniform(0.0, 1.0, &[3])));
    assert_eq!(env.reset(None)?, vec![1.0, 0.0, 0.0]);
    assert_eq!(env.step(&Action::Discrete(0))?.obs, vec![0.0, 1.0, 0.0]);
    assert_eq!(env.step(&Action::Discrete(1))?.obs, vec![0.0, 0.0, 1.0]);
    assert_eq!(env.step(&Action::Discrete(1))?.obs, vec![1.0, 0.0, 0.0]);
    assert_eq!(env.tabular_state(), Some(0), "tabular_state is forwarded");
    assert!(OneHot::new(Probe::new(None)).is_err(), "a Box observation cannot be one-hot encoded");

    let mut flat = FlattenObservation::new(Ring::new(4));
    assert_eq!(flat.observation_space().flat_dim(), 4);
    flat.reset(None)?;
    assert_eq!(flat.step(&Action::Discrete(0))?.obs, vec![0.0, 1.0, 0.0, 0.0]);

    // A Box keeps its values and bounds with a flat shape.
    let mut probe = Probe::new(None);
    probe.obs_space = Space::Box(BoxSpace { low: vec![-1.0, -2.0], high: vec![1.0, 2.0], shape: vec![2, 1] });
    let mut flat = probe.flatten_obs();
    assert_eq!(flat.observation_space(), &Space::Box(BoxSpace::new(vec![-1.0, -2.0], vec![1.0, 2.0])));
    assert_eq!(flat.reset(Some(1))?, vec![100.0, 0.0]);
    Ok(())
}

#[test]
fn transform_wrappers_apply_their_closures() -> Result<()> {
    let mut env =
        Probe::new(None).transform_obs(|o| o.iter_mut().for_each(|v| *v *= 2.0)).transform_reward(|r| r - 0.5);
    assert_eq!(env.reset(Some(1))?, vec![200.0, 0.0]);
    let s = env.step(&act(0.0, 0.0))?;
    assert_eq!(s.obs, vec![202.0, 1.0]);
    assert_eq!(s.reward, 0.5);
    let mut copy = env.clone();
    assert_eq!(copy.step(&act(0.0, 0.0))?, env.step(&act(0.0, 0.0))?, "clones share the closures");
    Ok(())
}

#[test]
fn wrappers_forward_state_and_clone_with_the_inner_env() -> Result<()> {
    let build = |probe: Probe| -> Result<Box<dyn Env>> {
        Ok(probe
            .time_limit(4)
            .record_stats()
            .rescale_action(-1.0, 1.0)?
            .clip_action()?
            .normalize_obs()?
            .normalize_reward(0.9)?
            .frame_stack(2)?
            .flatten_obs()
            .transform_reward(|r| 2.0 * r)
            .boxed())
    };
    let mut env = build(Probe::new(None))?;
    assert_eq!(env.spec().max_episode_steps, Some(4));
    env.reset(Some(3))?;
    env.step(&act(1.0, 1.0))?;
    assert_eq!(env.state(), Some(vec![1.0, 2.0]), "state() reaches the innermost env");
    assert_eq!(env.elapsed_steps(), Some(1));
    let mut copy = env.boxed_clone().ok_or(CoreError::Shape("no clone".into()))?;
    for _ in 0..3 {
        let (a, b) = (env.step(&act(0.2, -0.3))?, copy.step(&act(0.2, -0.3))?);
        assert_eq!(a, b, "the clone continues identically");
    }
    assert_eq!(env.last_episode(), Some((10.0, 4)), "1 + 2 + 3 + 4 from RecordEpisodeStatistics");
    assert_eq!(copy.last_episode(), env.last_episode());

    let mut uncloneable = Probe::new(None);
    uncloneable.cloneable = false;
    assert!(build(uncloneable)?.boxed_clone().is_none(), "no clone when the inner env has none");
    assert!(Probe::new(None).set_state(&[0.0], &mut [0.0; 2]).is_err());
    Ok(())
}

#[test]
fn running_mean_std_batch_update_equals_sequential_updates() {
    let rows: Vec<Vec<f32>> = (0..9).map(|k| vec![k as f32 * 0.5 - 1.0, (k * k) as f32, 3.0]).collect();
    let mut sequential = RunningMeanStd::new(3);
    rows.iter().for_each(|r| sequential.update(r));
    let mut batched = RunningMeanStd::new(3);
    // Two batches of 4 and 5 rows, merged with the parallel formula.
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    batched.update_batch(&flat[..12]);
    batched.update_batch(&flat[12..]);
    let (mean, var) = pooled_stats(&rows, 3);
    for j in 0..3 {
        assert!((sequential.mean[j] - mean[j]).abs() < 1e-9 && (batched.mean[j] - mean[j]).abs() < 1e-9);
        assert!((sequential.var[j] - var[j]).abs() < 1e-9 && (batched.var[j] - var[j]).abs() < 1e-9);
    }
    assert!((batched.count - 9.0001).abs() < 1e-12);
    let mut scalar = RunningMeanStd::new(1);
    [1.0, 2.5, 3.0].iter().for_each(|g| scalar.update_scalar(*g));
    assert!((scalar.var[0] - 0.7223879522227539).abs() < 1e-12);
}
