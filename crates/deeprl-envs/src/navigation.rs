//! `Navigation2D-v0`: the 2-D navigation tasks of MAML's RL experiments (Finn et al. 2017, §5.3)
//! and of PEARL's point robot: a point starts at the origin and must walk to a goal in the unit
//! square `[−0.5, 0.5]²`; each goal is one task of the family (notes §15, §18).
//!
//! The observation is the position; an action is a velocity, clipped to `[−0.1, 0.1]` on each
//! axis and added to the position; the reward is the negative distance to the goal; an episode
//! ends on arriving within 0.01 of the goal (on both axes) or after 100 steps.
//!
//! Two options serve unsupervised skill discovery and meta-RL (§19.3–19.4): `arena = b` walls
//! the plane in at `[−b, b]²` (a step into a wall stops there), and `reward_free = true` drops
//! the goal (reward 0, no arrival), so a DIAYN run sees only the dynamics.

use deeprl_core::env::{check_action, check_state};
use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, Space, StepOutcome};

use crate::classic::check_obs_len;
use crate::options::{EnvOption, EnvOptions, finish};

/// The options of `Navigation2D-v0`.
pub const NAVIGATION_OPTIONS: &[EnvOption] = &[
    EnvOption::new("goal_x", "0.25", "the goal's x, in [-0.5, 0.5]"),
    EnvOption::new("goal_y", "0.25", "the goal's y, in [-0.5, 0.5]"),
    EnvOption::new("arena", "0", "walls at [-arena, arena] on both axes (0: the open plane)"),
    EnvOption::new("reward_free", "false", "no goal: reward 0 and no arrival (skill discovery)"),
    EnvOption::new("marker", "4", "radius of the point's disc in the 256x256 render, in pixels (learning from pixels)"),
];

/// Largest velocity along each axis.
pub const MAX_VELOCITY: f64 = 0.1;
/// Radius of the point's disc in the 256×256 render (pixels).
pub const DEFAULT_MARKER: f64 = 4.0;
/// Distance on both axes within which the goal counts as reached.
pub const ARRIVAL: f64 = 0.01;

/// The registry's builder for `Navigation2D-v0`.
pub fn build_navigation(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let mut env = Navigation2D::new((options.f64_or("goal_x", 0.25)?, options.f64_or("goal_y", 0.25)?))?;
    let arena = options.f64_or("arena", 0.0)?;
    if arena != 0.0 {
        env = env.with_arena(arena)?;
    }
    if options.bool_or("reward_free", false)? {
        env = env.reward_free();
    }
    env = env.with_marker(options.f64_or("marker", DEFAULT_MARKER)?)?;
    Ok(finish(env, time_limit))
}

/// The point and its goal; see the module documentation.
#[derive(Clone, Debug)]
pub struct Navigation2D {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    goal: (f64, f64),
    /// Half-width of the walled square, if any.
    arena: Option<f64>,
    /// Whether the goal counts (reward and arrival).
    rewarded: bool,
    /// Radius of the point's disc when rendered.
    marker: f64,
    pos: (f64, f64),
    ready: bool,
}

impl Navigation2D {
    /// A task with goal `goal` (each coordinate in `[−0.5, 0.5]`).
    pub fn new(goal: (f64, f64)) -> Result<Self> {
        let inside = |v: f64| v.is_finite() && (-0.5..=0.5).contains(&v);
        if !(inside(goal.0) && inside(goal.1)) {
            return Err(CoreError::InvalidArgument(format!(
                "Navigation2D-v0: goal ({}, {}) outside [-0.5, 0.5]²",
                goal.0, goal.1
            )));
        }
        Ok(Self {
            spec: EnvSpec { id: "Navigation2D-v0".into(), max_episode_steps: Some(100), reward_threshold: None },
            observation_space: Space::Box(BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &[2])),
            action_space: Space::Box(BoxSpace::uniform(-MAX_VELOCITY as f32, MAX_VELOCITY as f32, &[2])),
            goal,
            arena: None,
            rewarded: true,
            marker: DEFAULT_MARKER,
            pos: (0.0, 0.0),
            ready: false,
        })
    }

    /// The same task inside walls at `[−half_width, half_width]²` (at least 0.5, so every goal
    /// of the family stays reachable).
    pub fn with_arena(mut self, half_width: f64) -> Result<Self> {
        if !(half_width.is_finite() && half_width >= 0.5) {
            return Err(CoreError::InvalidArgument(format!(
                "Navigation2D-v0: arena {half_width} must be at least 0.5 (or 0 for none)"
            )));
        }
        self.arena = Some(half_width);
        Ok(self)
    }

    /// The same task rendered with the point as a disc of `radius` pixels (in `(0, 64]`), so
    /// that downsampled frames show where it is (a 32×32 frame of the default disc holds it in
    /// under one pixel).
    pub fn with_marker(mut self, radius: f64) -> Result<Self> {
        if !(radius.is_finite() && radius > 0.0 && radius <= 64.0) {
            return Err(CoreError::InvalidArgument(format!("Navigation2D-v0: marker {radius} must lie in (0, 64]")));
        }
        self.marker = radius;
        Ok(self)
    }

    /// The dynamics alone: reward 0 and no arrival, for skill discovery.
    pub fn reward_free(mut self) -> Self {
        self.rewarded = false;
        self
    }

    /// The goal.
    pub fn goal(&self) -> (f64, f64) {
        self.goal
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.pos.0 as f32;
        obs[1] = self.pos.1 as f32;
    }
}

impl Env for Navigation2D {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, _seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.spec.id, obs, 2)?;
        self.pos = (0.0, 0.0);
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_obs_len(&self.spec.id, obs, 2)?;
        let Action::Continuous(a) = action else {
            return Err(check_action(&self.spec.id, &self.action_space, action)
                .err()
                .unwrap_or_else(|| CoreError::InvalidArgument("Navigation2D-v0: a continuous action".into())));
        };
        if a.len() != 2 || a.iter().any(|v| !v.is_finite()) {
            check_action(&self.spec.id, &self.action_space, action)?;
        }
        if !self.ready {
            return Err(CoreError::NeedsReset {
                env: self.spec.id.clone(),
                reason: "step before reset or after arriving; call reset".into(),
            });
        }
        // Out-of-range velocities are clipped, as the MAML point environment does.
        self.pos.0 += f64::from(a[0]).clamp(-MAX_VELOCITY, MAX_VELOCITY);
        self.pos.1 += f64::from(a[1]).clamp(-MAX_VELOCITY, MAX_VELOCITY);
        if let Some(b) = self.arena {
            self.pos = (self.pos.0.clamp(-b, b), self.pos.1.clamp(-b, b));
        }
        self.write_obs(obs);
        if !self.rewarded {
            return Ok(StepOutcome { reward: 0.0, terminated: false, truncated: false });
        }
        let (dx, dy) = (self.pos.0 - self.goal.0, self.pos.1 - self.goal.1);
        let arrived = dx.abs() < ARRIVAL && dy.abs() < ARRIVAL;
        self.ready = !arrived;
        Ok(StepOutcome { reward: -(dx * dx + dy * dy).sqrt(), terminated: arrived, truncated: false })
    }

    fn render(&self) -> Option<RgbFrame> {
        const FLOOR: Rgb = [240, 240, 235];
        const GOAL: Rgb = [240, 190, 40];
        const AGENT: Rgb = [200, 40, 40];
        let (size, scale) = (256usize, 128.0);
        let to_px = |v: f64| (v + 1.0) * scale;
        let mut frame = RgbFrame::new(size, size, FLOOR);
        frame.fill_circle(to_px(self.goal.0), to_px(-self.goal.1), 6.0, GOAL);
        frame.fill_circle(to_px(self.pos.0), to_px(-self.pos.1), self.marker, AGENT);
        Some(frame)
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(vec![self.pos.0, self.pos.1])
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(&self.spec.id, state, 2)?;
        check_obs_len(&self.spec.id, obs, 2)?;
        self.pos = (state[0], state[1]);
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("Navigation2D-v0");
        out.f64s(&[self.pos.0, self.pos.1]);
        out.bool(self.ready);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("Navigation2D-v0")?;
        let pos = input.f64s()?;
        input.check_len(pos.len(), 2, "the position")?;
        self.pos = (pos[0], pos[1]);
        self.ready = input.bool()?;
        Ok(())
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        vec![("goal_x", self.goal.0), ("goal_y", self.goal.1)]
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
        // The goal is a task, not a physical constant: any value in the unit square.
        let slot = match name {
            "goal_x" => &mut self.goal.0,
            "goal_y" => &mut self.goal.1,
            _ => {
                return Err(CoreError::InvalidArgument(format!(
                    "Navigation2D-v0 has no parameter `{name}` (it has: goal_x, goal_y)"
                )));
            }
        };
        if !(value.is_finite() && (-0.5..=0.5).contains(&value)) {
            return Err(CoreError::InvalidArgument(format!(
                "Navigation2D-v0: {name} = {value} is outside [-0.5, 0.5]"
            )));
        }
        *slot = value;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walls_stop_the_point_and_a_reward_free_point_never_arrives() {
        let mut env = Navigation2D::new((0.1, 0.0)).unwrap().with_arena(0.5).unwrap().reward_free();
        let mut obs = [0.0f32; 2];
        env.reset_into(None, &mut obs).unwrap();
        for t in 0..8 {
            let o = env.step_into(&Action::Continuous(vec![0.1, -0.1]), &mut obs).unwrap();
            assert_eq!((o.reward, o.terminated), (0.0, false), "step {t}: no goal, no reward");
        }
        // 8 steps of 0.1 from the origin: the walls at ±0.5 hold it.
        assert_eq!(obs, [0.5, -0.5]);
        assert!(Navigation2D::new((0.0, 0.0)).unwrap().with_arena(0.4).is_err(), "goals must stay inside");
        let opts = EnvOptions::from_pairs(&[("arena", "1"), ("reward_free", "true")]).unwrap();
        let mut built = build_navigation(&opts, true).unwrap();
        built.reset_into(None, &mut obs).unwrap();
        for _ in 0..20 {
            built.step_into(&Action::Continuous(vec![-0.1, 0.1]), &mut obs).unwrap();
        }
        assert_eq!(obs, [-1.0, 1.0]);
    }

    #[test]
    fn the_point_walks_clipped_steps_pays_minus_the_distance_and_stops_at_the_goal() {
        let mut env = Navigation2D::new((0.2, -0.1)).unwrap();
        let mut obs = [9.0f32; 2];
        env.reset_into(None, &mut obs).unwrap();
        assert_eq!(obs, [0.0, 0.0]);
        // A velocity of (0.5, -0.05) is clipped to (0.1, -0.05).
        let o = env.step_into(&Action::Continuous(vec![0.5, -0.05]), &mut obs).unwrap();
        assert_eq!(obs, [0.1, -0.05]);
        assert!((o.reward + (0.01f64 + 0.0025).sqrt()).abs() < 1e-7 && !o.terminated, "{o:?}");
        let o = env.step_into(&Action::Continuous(vec![0.1, -0.05]), &mut obs).unwrap();
        assert!(o.terminated && o.reward.abs() < 1e-7, "arrived: {o:?}");
        assert!(env.step_into(&Action::Continuous(vec![0.0, 0.0]), &mut obs).is_err(), "needs a reset");
        assert!(Navigation2D::new((0.7, 0.0)).is_err());
        assert!(env.step_into(&Action::Discrete(1), &mut obs).is_err());
        env.reset_into(None, &mut obs).unwrap();
        assert!(env.step_into(&Action::Continuous(vec![f32::NAN, 0.0]), &mut obs).is_err());
    }
}
