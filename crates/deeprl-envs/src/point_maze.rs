//! `PointMaze-v0`: a point mass in a 2-D maze with continuous actions and a sparse reward
//! (notes §17: a task where undirected exploration rarely finds the only reward).
//!
//! The maze is a grid of unit cells (`#` wall, `S` start, `G` goal, `.` free). The state is the
//! point's position `(x, y)` in cell units (x to the right, y downwards, the top-left corner at
//! the origin), which is also the observation. An action `a ∈ [−1, 1]²` moves the point by
//! `max_speed · a`, one axis at a time: a move along an axis that would end inside a wall is
//! dropped, so the point slides along walls (a move is shorter than a cell, so it never
//! tunnels through one). Each episode starts at the start cell's centre plus uniform noise of
//! ±0.1 on each axis; reaching within `goal_radius` of the goal cell's centre pays `+1` and
//! ends the episode; every other step pays 0. With `goal=false` nothing pays and only the
//! time limit ends an episode (a maze to learn in without rewards, notes §19).
//!
//! Layouts (`layout=`): `u` (the goal behind one wall, 6 cells of corridor, 100 steps) and
//! `snake` (a corridor of 16 cells folded twice, 300 steps), where a uniform random policy
//! almost never arrives.

use deeprl_core::env::check_action;
use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, Space, StepOutcome};
use rand::{RngExt, SeedableRng};

use crate::classic::check_obs_len;
use crate::options::{EnvOption, EnvOptions, finish};

/// The options of `PointMaze-v0`.
pub const POINT_MAZE_OPTIONS: &[EnvOption] = &[
    EnvOption::new("layout", "u", "the maze: u (one wall, 100 steps) or snake (two folds, 300 steps)"),
    EnvOption::new("max_speed", "0.2", "cells moved per step at full action (0 < speed < 1)"),
    EnvOption::new(
        "goal_radius",
        "0.5",
        "distance from the goal cell's centre that counts as arriving (0.5: entering its half of the cell)",
    ),
    EnvOption::new(
        "goal",
        "true",
        "false: no goal (reward 0, episodes end only at the time limit), for learning without rewards (§19)",
    ),
];

/// The `u` layout.
pub const U_MAZE: &[&str] = &["#####", "#S..#", "###.#", "#G..#", "#####"];

/// The `snake` layout.
pub const SNAKE_MAZE: &[&str] = &["#######", "#S....#", "#####.#", "#.....#", "#.#####", "#....G#", "#######"];

/// The registry's builder for `PointMaze-v0`.
pub fn build_point_maze(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let (map, limit) = match options.str_or("layout", "u") {
        "u" => (U_MAZE, 100),
        "snake" => (SNAKE_MAZE, 300),
        other => {
            return Err(CoreError::InvalidArgument(format!(
                "PointMaze-v0: unknown layout {other:?} (known: u, snake)"
            )));
        }
    };
    let mut env = PointMaze::new(map, options.f64_or("max_speed", 0.2)?, options.f64_or("goal_radius", 0.5)?, limit)?;
    if !options.bool_or("goal", true)? {
        env = env.without_goal();
    }
    Ok(finish(env, time_limit))
}

/// The point maze; see the module documentation.
#[derive(Clone, Debug)]
pub struct PointMaze {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    /// `wall[row * width + col]`.
    wall: Vec<bool>,
    width: usize,
    height: usize,
    start: (f64, f64),
    goal: (f64, f64),
    max_speed: f64,
    goal_radius: f64,
    /// Whether arriving at the goal pays and ends the episode (`goal=false`: never).
    has_goal: bool,
    pos: (f64, f64),
    ready: bool,
    rng: DeepRng,
}

impl PointMaze {
    /// A maze from its rows (`#`, `.`, one `S`, one `G`, enclosed by walls), with episodes of at
    /// most `max_episode_steps`; errors name the problem.
    pub fn new(map: &[&str], max_speed: f64, goal_radius: f64, max_episode_steps: usize) -> Result<Self> {
        let bad = |reason: String| CoreError::InvalidArgument(format!("PointMaze-v0: {reason}"));
        if !(max_speed > 0.0 && max_speed < 1.0) {
            return Err(bad(format!("max_speed must lie in (0, 1), got {max_speed}")));
        }
        if !(goal_radius > 0.0 && goal_radius <= 0.5) {
            return Err(bad(format!("goal_radius must lie in (0, 0.5], got {goal_radius}")));
        }
        let height = map.len();
        let width = map.first().map_or(0, |r| r.len());
        if height < 3 || width < 3 || map.iter().any(|r| r.len() != width) {
            return Err(bad("the map must be a rectangle of at least 3 x 3 cells".into()));
        }
        let (mut wall, mut start, mut goal) = (Vec::with_capacity(width * height), None, None);
        for (row, line) in map.iter().enumerate() {
            for (col, c) in line.bytes().enumerate() {
                let border = row == 0 || col == 0 || row == height - 1 || col == width - 1;
                let centre = Some((col as f64 + 0.5, row as f64 + 0.5));
                match c {
                    b'#' => {}
                    _ if border => return Err(bad(format!("cell ({row}, {col}) on the border must be a wall"))),
                    b'.' => {}
                    b'S' if start.is_none() => start = centre,
                    b'G' if goal.is_none() => goal = centre,
                    b'S' | b'G' => return Err(bad(format!("a second {:?} at ({row}, {col})", c as char))),
                    _ => return Err(bad(format!("unknown cell {:?} at ({row}, {col})", c as char))),
                }
                wall.push(c == b'#');
            }
        }
        let (Some(start), Some(goal)) = (start, goal) else {
            return Err(bad("the map needs one S and one G".into()));
        };
        let mut spec = EnvSpec::new("PointMaze-v0");
        spec.max_episode_steps = Some(max_episode_steps);
        // Arriving is the only reward: a policy that arrives in 9 of 10 episodes passes.
        spec.reward_threshold = Some(0.9);
        let (w, h) = (width as f32, height as f32);
        Ok(Self {
            spec,
            observation_space: Space::Box(BoxSpace::new(vec![0.0, 0.0], vec![w, h])),
            action_space: Space::Box(BoxSpace::uniform(-1.0, 1.0, &[2])),
            wall,
            width,
            height,
            start,
            goal,
            max_speed,
            goal_radius,
            has_goal: true,
            pos: start,
            ready: false,
            rng: DeepRng::seed_from_u64(0),
        })
    }

    /// The maze without its goal: every step pays 0 and only the time limit ends an episode.
    pub fn without_goal(mut self) -> Self {
        self.has_goal = false;
        self.spec.reward_threshold = None;
        self
    }

    /// The centre of the goal cell.
    pub fn goal(&self) -> (f64, f64) {
        self.goal
    }

    /// The maze's size in cells, `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Whether the point `(x, y)` lies inside a wall (or outside the maze).
    pub fn is_wall(&self, x: f64, y: f64) -> bool {
        if !(x >= 0.0 && y >= 0.0) {
            return true;
        }
        let (col, row) = (x as usize, y as usize);
        col >= self.width || row >= self.height || self.wall[row * self.width + col]
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.pos.0 as f32;
        obs[1] = self.pos.1 as f32;
    }

    fn arrived(&self) -> bool {
        if !self.has_goal {
            return false;
        }
        let (dx, dy) = (self.pos.0 - self.goal.0, self.pos.1 - self.goal.1);
        dx * dx + dy * dy <= self.goal_radius * self.goal_radius
    }
}

impl Env for PointMaze {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.spec.id, obs, 2)?;
        if let Some(seed) = seed {
            self.rng = DeepRng::seed_from_u64(seed);
        }
        let dx = self.rng.random_range(-0.1..0.1);
        let dy = self.rng.random_range(-0.1..0.1);
        self.pos = (self.start.0 + dx, self.start.1 + dy);
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.spec.id, &self.action_space, action)?;
        check_obs_len(&self.spec.id, obs, 2)?;
        let Action::Continuous(a) = action else { unreachable!("check_action admits only a Box action") };
        if !self.ready {
            return Err(CoreError::NeedsReset {
                env: self.spec.id.clone(),
                reason: "step before reset or after the goal; call reset".into(),
            });
        }
        let step = |v: f32| self.max_speed * f64::from(v).clamp(-1.0, 1.0);
        // One axis at a time, so the point slides along a wall it runs into.
        let x = self.pos.0 + step(a[0]);
        if !self.is_wall(x, self.pos.1) {
            self.pos.0 = x;
        }
        let y = self.pos.1 + step(a[1]);
        if !self.is_wall(self.pos.0, y) {
            self.pos.1 = y;
        }
        self.write_obs(obs);
        let arrived = self.arrived();
        self.ready = !arrived;
        Ok(StepOutcome { reward: if arrived { 1.0 } else { 0.0 }, terminated: arrived, truncated: false })
    }

    fn render(&self) -> Option<RgbFrame> {
        const FLOOR: Rgb = [235, 235, 225];
        const WALL: Rgb = [70, 70, 80];
        const GOAL: Rgb = [240, 190, 40];
        const AGENT: Rgb = [200, 40, 40];
        let cell = 32.0;
        let mut frame = RgbFrame::new(self.width * 32, self.height * 32, FLOOR);
        for row in 0..self.height {
            for col in 0..self.width {
                if self.wall[row * self.width + col] {
                    let (x, y) = (col as f64 * cell, row as f64 * cell);
                    frame.fill_rect(x, y, x + cell, y + cell, WALL);
                }
            }
        }
        if self.has_goal {
            frame.fill_circle(self.goal.0 * cell, self.goal.1 * cell, self.goal_radius * cell, GOAL);
        }
        frame.fill_circle(self.pos.0 * cell, self.pos.1 * cell, 0.15 * cell, AGENT);
        Some(frame)
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(vec![self.pos.0, self.pos.1])
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        deeprl_core::env::check_state(&self.spec.id, state, 2)?;
        check_obs_len(&self.spec.id, obs, 2)?;
        if self.is_wall(state[0], state[1]) {
            return Err(CoreError::InvalidArgument(format!(
                "PointMaze-v0: ({}, {}) is inside a wall or outside the maze",
                state[0], state[1]
            )));
        }
        self.pos = (state[0], state[1]);
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("PointMaze-v0");
        out.f64(self.pos.0);
        out.f64(self.pos.1);
        out.bool(self.ready);
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("PointMaze-v0")?;
        let (x, y) = (input.f64()?, input.f64()?);
        let ready = input.bool()?;
        if self.is_wall(x, y) {
            return Err(CoreError::InvalidArgument(format!("PointMaze-v0 snapshot: ({x}, {y}) is inside a wall")));
        }
        (self.pos, self.ready, self.rng) = ((x, y), ready, input.rng()?);
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maze(layout: &str) -> Box<dyn Env> {
        build_point_maze(&EnvOptions::from_pairs(&[("layout", layout)]).unwrap(), true).unwrap()
    }

    fn go(env: &mut dyn Env, dx: f32, dy: f32, steps: usize) -> (f64, bool, Vec<f32>) {
        let (mut ret, mut obs) = (0.0, vec![0.0; 2]);
        for _ in 0..steps {
            let out = env.step_into(&Action::Continuous(vec![dx, dy]), &mut obs).unwrap();
            ret += out.reward;
            if out.terminated {
                return (ret, true, obs);
            }
        }
        (ret, false, obs)
    }

    #[test]
    fn the_corridor_of_the_u_maze_leads_to_the_goal_and_pays_one() {
        let mut env = maze("u");
        let mut obs = vec![0.0; 2];
        env.reset_into(Some(3), &mut obs).unwrap();
        assert!((obs[0] - 1.5).abs() <= 0.1 && (obs[1] - 1.5).abs() <= 0.1, "start {obs:?}");
        // Right along the top corridor until the wall stops x at the right cell (x < 4).
        let (r, done, o) = go(env.as_mut(), 1.0, 0.0, 20);
        assert_eq!((r, done), (0.0, false));
        assert!(o[0] > 3.79 && o[0] < 4.0, "slid to the wall at x = {}", o[0]);
        let (r, done, o) = go(env.as_mut(), 0.0, 1.0, 20);
        assert_eq!((r, done), (0.0, false));
        assert!(o[1] > 3.79 && o[1] < 4.0, "down the right corridor to y = {}", o[1]);
        let (r, done, _) = go(env.as_mut(), -1.0, -0.2, 40);
        assert_eq!((r, done), (1.0, true), "left along the bottom corridor into the goal");
        assert!(env.step_into(&Action::Continuous(vec![0.0, 0.0]), &mut obs).is_err(), "needs a reset");
    }

    #[test]
    fn without_its_goal_the_maze_pays_nothing_and_runs_to_the_time_limit() {
        let options = EnvOptions::from_pairs(&[("goal", "false")]).unwrap();
        let mut env = build_point_maze(&options, true).unwrap();
        assert_eq!(env.spec().reward_threshold, None);
        let mut obs = vec![0.0; 2];
        env.reset_into(Some(3), &mut obs).unwrap();
        // The route that arrives with the goal on (the test above) passes through it here.
        let mut path = vec![(1.0, 0.0, 20), (0.0, 1.0, 20), (-1.0, -0.2, 40)];
        path.push((0.0, 0.0, 19));
        let (mut total, mut steps) = (0.0, 0);
        for (dx, dy, n) in path {
            for _ in 0..n {
                let out = env.step_into(&Action::Continuous(vec![dx, dy]), &mut obs).unwrap();
                total += out.reward;
                steps += 1;
                assert!(!out.terminated, "no goal to arrive at");
                if out.truncated {
                    assert_eq!(steps, 100, "the U maze's time limit");
                }
            }
        }
        assert_eq!(total, 0.0);
        assert!(obs[0] < 2.0 && obs[1] > 3.0, "the point went through the goal cell: {obs:?}");
        assert!(build_point_maze(&EnvOptions::from_pairs(&[("goal", "maybe")]).unwrap(), true).is_err());
    }

    #[test]
    fn walls_stop_the_point_and_it_slides_along_them() {
        let mut env = maze("u");
        let mut obs = vec![0.0; 2];
        env.reset_into(Some(0), &mut obs).unwrap();
        env.set_state(&[1.5, 1.5], &mut obs).unwrap();
        // Down into the wall below row 1: y stays, x moves.
        let (_, _, o) = go(env.as_mut(), 0.5, 1.0, 1);
        assert!((o[0] - 1.6).abs() < 1e-6 && (o[1] - 1.7).abs() < 1e-6, "{o:?}");
        let (_, _, o) = go(env.as_mut(), 0.5, 1.0, 5);
        assert!(o[1] < 2.0 && (o[0] - 2.1).abs() < 1e-5, "y never enters the wall: {o:?}");
        assert!(env.set_state(&[1.5, 2.5], &mut obs).is_err(), "inside a wall");
    }

    #[test]
    fn a_uniform_random_policy_rarely_crosses_the_snake() {
        let mut env = maze("snake");
        let mut rng = DeepRng::seed_from_u64(1);
        let mut obs = vec![0.0; 2];
        let (mut arrived, mut furthest) = (0, 0.0f32);
        for episode in 0..20 {
            env.reset_into(Some(episode), &mut obs).unwrap();
            loop {
                let a = vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
                let out = env.step_into(&Action::Continuous(a), &mut obs).unwrap();
                furthest = furthest.max(obs[1]);
                if out.terminated || out.truncated {
                    arrived += usize::from(out.terminated);
                    break;
                }
            }
        }
        assert_eq!(arrived, 0, "uniform actions reached the goal");
        assert!(furthest < 3.0, "uniform actions left the first corridor: y = {furthest}");
    }

    #[test]
    fn a_snapshot_restores_the_episode_and_bad_maps_are_refused() {
        let mut env = maze("snake");
        let mut obs = vec![0.0; 2];
        env.reset_into(Some(7), &mut obs).unwrap();
        go(env.as_mut(), 1.0, 0.3, 7);
        let mut snap = SnapshotWriter::new();
        env.save_snapshot(&mut snap).unwrap();
        let bytes = snap.into_bytes();
        let (_, _, a) = go(env.as_mut(), 0.3, -1.0, 5);
        env.load_snapshot(&mut SnapshotReader::new(&bytes)).unwrap();
        let (_, _, b) = go(env.as_mut(), 0.3, -1.0, 5);
        assert_eq!(a, b);
        for (map, what) in [
            (&["###", "#S#", "###"][..], "needs one S and one G"),
            (&["####", "#SG.", "####"][..], "border"),
            (&["#####", "#SxG#", "#####"][..], "unknown cell"),
        ] {
            let err = PointMaze::new(map, 0.2, 0.3, 10).unwrap_err().to_string();
            assert!(err.contains(what), "{err}");
        }
        let spiral = build_point_maze(&EnvOptions::from_pairs(&[("layout", "spiral")]).unwrap(), true);
        assert!(spiral.is_err_and(|e| e.to_string().contains("unknown layout")));
        assert!(PointMaze::new(U_MAZE, 1.5, 0.3, 10).is_err(), "a step as long as a cell could tunnel");
    }
}
