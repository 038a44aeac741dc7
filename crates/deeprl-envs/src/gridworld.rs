//! `GridWorld`: a configurable tabular MDP on a `width x height` grid, for dynamic
//! programming, inverse RL (state features) and exploration experiments.
//!
//! Cells are `(row, col)` with row 0 at the top; the state index is `row * width + col`.
//! Actions are FrozenLake's: 0 left, 1 down, 2 right, 3 up. A move into a wall or off the
//! grid leaves the agent where it is. With slip probability `p` the move goes, with
//! probability `p / 3` each, in one of the three other directions.
//!
//! The reward of a transition is the per-step reward plus the reward of the cell entered
//! (goal cells end the episode; reward cells do not). Goal cells are absorbing with
//! reward 0, as FrozenLake's holes and goal; wall cells are unreachable self-loops.

use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_core::{CoreError, Env, EnvSpec, Result};

use crate::options::{EnvOption, EnvOptions, finish};
use crate::toy_text::{TabularEnv, forward_tabular_env, paint_agent, paint_cell};

const LEFT: usize = 0;
const DOWN: usize = 1;
const RIGHT: usize = 2;

#[derive(Clone, Debug, PartialEq)]
enum Start {
    Cell(usize, usize),
    Distribution(Vec<f64>),
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct RewardCell {
    row: usize,
    col: usize,
    reward: f64,
    terminal: bool,
}

/// Builds a [`GridWorld`], checking every option in [`build`](GridWorldBuilder::build).
#[derive(Clone, Debug, PartialEq)]
pub struct GridWorldBuilder {
    width: usize,
    height: usize,
    walls: Vec<(usize, usize)>,
    cells: Vec<RewardCell>,
    step_reward: f64,
    slip: f64,
    start: Start,
    features: Option<Vec<Vec<f64>>>,
    spec: EnvSpec,
}

impl GridWorldBuilder {
    /// Adds a wall at `(row, col)`.
    pub fn wall(mut self, row: usize, col: usize) -> Self {
        self.walls.push((row, col));
        self
    }

    /// Adds walls at each `(row, col)`.
    pub fn walls(mut self, cells: impl IntoIterator<Item = (usize, usize)>) -> Self {
        self.walls.extend(cells);
        self
    }

    /// Adds a terminal goal at `(row, col)` paying `reward` on entry.
    pub fn goal(mut self, row: usize, col: usize, reward: f64) -> Self {
        self.cells.push(RewardCell { row, col, reward, terminal: true });
        self
    }

    /// Adds a non-terminal cell at `(row, col)` paying `reward` each time it is entered.
    pub fn reward_cell(mut self, row: usize, col: usize, reward: f64) -> Self {
        self.cells.push(RewardCell { row, col, reward, terminal: false });
        self
    }

    /// Reward added to every move from a non-goal cell (e.g. `-0.01`; default 0).
    pub fn step_reward(mut self, reward: f64) -> Self {
        self.step_reward = reward;
        self
    }

    /// Probability that a move goes in one of the three other directions (default 0).
    pub fn slip(mut self, probability: f64) -> Self {
        self.slip = probability;
        self
    }

    /// Every episode starts at `(row, col)` (default `(0, 0)`).
    pub fn start(mut self, row: usize, col: usize) -> Self {
        self.start = Start::Cell(row, col);
        self
    }

    /// Episodes start in a state drawn from `distribution` (one probability per state).
    pub fn start_distribution(mut self, distribution: Vec<f64>) -> Self {
        self.start = Start::Distribution(distribution);
        self
    }

    /// One feature vector per state (all of one length); default: the one-hot vector of
    /// the cell (`width * height` values per state).
    pub fn features(mut self, features: Vec<Vec<f64>>) -> Self {
        self.features = Some(features);
        self
    }

    /// The time limit recorded in the spec (default 100; `None` for none).
    pub fn max_episode_steps(mut self, steps: Option<usize>) -> Self {
        self.spec.max_episode_steps = steps;
        self
    }

    /// The id recorded in the spec (default `GridWorld-v0`).
    pub fn id(mut self, id: impl Into<String>) -> Self {
        self.spec.id = id.into();
        self
    }

    /// Checks the options and builds the grid world. Errors name the offending option:
    /// an empty grid, a wall, goal or start outside the grid, a goal or start on a wall,
    /// a start on a goal, two rewards for one cell, no goal or reward cell at all, a slip
    /// probability outside `[0, 1]`, a start distribution of the wrong length, with
    /// negative entries, mass on walls or goals or not summing to one, or features of the
    /// wrong count or ragged or not finite.
    pub fn build(self) -> Result<GridWorld> {
        let id = self.spec.id.clone();
        let bad = |reason: String| CoreError::InvalidArgument(format!("{id}: {reason}"));
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 {
            return Err(bad(format!("the grid must be at least 1x1, got {w}x{h}")));
        }
        let n = w * h;
        let inside = |r: usize, c: usize| r < h && c < w;
        let mut is_wall = vec![false; n];
        for &(r, c) in &self.walls {
            if !inside(r, c) {
                return Err(bad(format!("wall ({r}, {c}) is outside the {h}-row, {w}-column grid")));
            }
            is_wall[r * w + c] = true;
        }
        if self.cells.is_empty() {
            return Err(bad("no goal: add at least one goal or reward cell".into()));
        }
        let mut cell_reward = vec![0.0; n];
        let mut is_goal = vec![false; n];
        let mut has_reward = vec![false; n];
        for cell in &self.cells {
            let (r, c) = (cell.row, cell.col);
            if !inside(r, c) {
                return Err(bad(format!("goal ({r}, {c}) is outside the {h}-row, {w}-column grid")));
            }
            let s = r * w + c;
            if is_wall[s] {
                return Err(bad(format!("goal ({r}, {c}) is on a wall")));
            }
            if !cell.reward.is_finite() {
                return Err(bad(format!("goal ({r}, {c}) has a non-finite reward {}", cell.reward)));
            }
            if std::mem::replace(&mut has_reward[s], true) {
                return Err(bad(format!("cell ({r}, {c}) is given a reward twice")));
            }
            cell_reward[s] = cell.reward;
            is_goal[s] = cell.terminal;
        }
        if !self.step_reward.is_finite() {
            return Err(bad(format!("step reward {} is not finite", self.step_reward)));
        }
        if !(0.0..=1.0).contains(&self.slip) {
            return Err(bad(format!("slip probability {} is outside [0, 1]", self.slip)));
        }
        let initial = match &self.start {
            Start::Cell(r, c) => {
                let (r, c) = (*r, *c);
                if !inside(r, c) {
                    return Err(bad(format!("start ({r}, {c}) is outside the {h}-row, {w}-column grid")));
                }
                if is_wall[r * w + c] || is_goal[r * w + c] {
                    return Err(bad(format!("start ({r}, {c}) is on a wall or goal")));
                }
                let mut p = vec![0.0; n];
                p[r * w + c] = 1.0;
                p
            }
            Start::Distribution(p) => {
                if p.len() != n {
                    return Err(bad(format!("start distribution has {} entries for {n} states", p.len())));
                }
                if let Some(s) = p.iter().position(|x| !x.is_finite() || *x < 0.0) {
                    return Err(bad(format!("start probability {} of state {s} is not a probability", p[s])));
                }
                if let Some(s) = (0..n).find(|&s| p[s] > 0.0 && (is_wall[s] || is_goal[s])) {
                    return Err(bad(format!("start distribution puts mass on state {s}, a wall or goal")));
                }
                let total: f64 = p.iter().sum();
                if (total - 1.0).abs() > 1e-9 {
                    return Err(bad(format!("start distribution sums to {total}, not 1")));
                }
                p.clone()
            }
        };
        let features = match self.features {
            None => (0..n).map(|s| (0..n).map(|i| if i == s { 1.0 } else { 0.0 }).collect()).collect(),
            Some(f) => {
                if f.len() != n {
                    return Err(bad(format!("{} feature vectors for {n} states", f.len())));
                }
                let dim = f[0].len();
                if let Some(s) = f.iter().position(|v| v.len() != dim) {
                    return Err(bad(format!(
                        "feature vector of state {s} has {} values, state 0 has {dim}",
                        f[s].len()
                    )));
                }
                if let Some(s) = f.iter().position(|v| v.iter().any(|x| !x.is_finite())) {
                    return Err(bad(format!("feature vector of state {s} has a non-finite value")));
                }
                f
            }
        };

        let moved = |r: usize, c: usize, a: usize| {
            let (nr, nc) = match a {
                LEFT => (r, c.wrapping_sub(1)),
                DOWN => (r + 1, c),
                RIGHT => (r, c + 1),
                _ => (r.wrapping_sub(1), c),
            };
            if inside(nr, nc) && !is_wall[nr * w + nc] { nr * w + nc } else { r * w + c }
        };
        let outcome = |prob: f64, next_state: usize| Transition {
            prob,
            next_state,
            reward: self.step_reward + cell_reward[next_state],
            terminated: is_goal[next_state],
        };
        let mut transitions = Vec::with_capacity(n);
        for s in 0..n {
            let (r, c) = (s / w, s % w);
            let row = (0..4)
                .map(|a| {
                    if is_goal[s] || is_wall[s] {
                        vec![Transition { prob: 1.0, next_state: s, reward: 0.0, terminated: is_goal[s] }]
                    } else if self.slip == 0.0 {
                        vec![outcome(1.0, moved(r, c, a))]
                    } else {
                        // The intended move first, then the other directions in action order.
                        std::iter::once(outcome(1.0 - self.slip, moved(r, c, a)))
                            .chain((0..4).filter(|&b| b != a).map(|b| outcome(self.slip / 3.0, moved(r, c, b))))
                            .collect()
                    }
                })
                .collect();
            transitions.push(row);
        }
        let mdp = TabularMdp { n_states: n, n_actions: 4, transitions, initial, state_features: Some(features) };
        Ok(GridWorld { core: TabularEnv::new(self.spec, mdp)?, width: w, height: h, is_wall, is_goal, cell_reward })
    }
}

/// A configurable grid-world MDP (see the [module docs](self)); build it with
/// [`GridWorld::builder`].
#[derive(Clone, Debug)]
pub struct GridWorld {
    core: TabularEnv,
    width: usize,
    height: usize,
    is_wall: Vec<bool>,
    is_goal: Vec<bool>,
    cell_reward: Vec<f64>,
}

impl GridWorld {
    /// A builder for a `width`-column, `height`-row grid, starting at `(0, 0)`, with no
    /// slip, no step reward and a time limit of 100.
    pub fn builder(width: usize, height: usize) -> GridWorldBuilder {
        GridWorldBuilder {
            width,
            height,
            walls: Vec::new(),
            cells: Vec::new(),
            step_reward: 0.0,
            slip: 0.0,
            start: Start::Cell(0, 0),
            features: None,
            spec: EnvSpec { id: "GridWorld-v0".into(), max_episode_steps: Some(100), reward_threshold: None },
        }
    }

    /// The `GridWorld-v0` instance: 5x5, start top left, goal +1 bottom right, a -1 pit
    /// (terminal) in the middle, walls at (1, 1), (1, 3) and (3, 1), step reward -0.01,
    /// slip 0.1, time limit 100.
    pub fn v0() -> Result<Self> {
        Self::v0_builder().build()
    }

    /// The builder of [`GridWorld::v0`], to change some of its options.
    pub fn v0_builder() -> GridWorldBuilder {
        Self::builder(5, 5)
            .walls([(1, 1), (1, 3), (3, 1)])
            .goal(4, 4, 1.0)
            .goal(2, 2, -1.0)
            .step_reward(-0.01)
            .slip(0.1)
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The state index of `(row, col)`, if inside the grid.
    pub fn state_of(&self, row: usize, col: usize) -> Option<usize> {
        (row < self.height && col < self.width).then_some(row * self.width + col)
    }

    /// The `(row, col)` of a state index, if it is one.
    pub fn cell_of(&self, state: usize) -> Option<(usize, usize)> {
        (state < self.width * self.height).then_some((state / self.width, state % self.width))
    }

    /// Whether state `s` is a wall.
    pub fn is_wall(&self, s: usize) -> bool {
        self.is_wall.get(s).copied().unwrap_or(false)
    }

    /// Whether state `s` is a terminal goal.
    pub fn is_goal(&self, s: usize) -> bool {
        self.is_goal.get(s).copied().unwrap_or(false)
    }

    /// The reward for entering state `s` (without the per-step reward).
    pub fn cell_reward(&self, s: usize) -> f64 {
        self.cell_reward.get(s).copied().unwrap_or(0.0)
    }
}

const FREE: Rgb = [245, 245, 245];
const WALL: Rgb = [60, 60, 60];
const GOOD: Rgb = [70, 190, 90];
const BAD: Rgb = [210, 70, 60];
const START: Rgb = [200, 170, 120];
const GRID: Rgb = [190, 190, 190];
const AGENT: Rgb = [40, 90, 220];

impl Env for GridWorld {
    forward_tabular_env!(core);

    /// The grid: walls dark, positive-reward cells green, negative ones red, start cells
    /// tan, the agent a blue disc; 32-pixel cells (smaller for grids over 16 cells a side).
    fn render(&self) -> Option<RgbFrame> {
        let side = (512 / self.width.max(self.height)).clamp(1, 32);
        let mut frame = RgbFrame::new(self.width * side, self.height * side, FREE);
        let initial = &self.core.table().initial;
        for (s, &start_prob) in initial.iter().enumerate() {
            let colour = if self.is_wall[s] {
                WALL
            } else if self.cell_reward[s] > 0.0 {
                GOOD
            } else if self.cell_reward[s] < 0.0 {
                BAD
            } else if start_prob > 0.0 {
                START
            } else {
                FREE
            };
            paint_cell(&mut frame, s / self.width, s % self.width, (side, side), colour, GRID);
        }
        let s = self.core.state_index();
        paint_agent(&mut frame, s / self.width, s % self.width, (side, side), AGENT);
        Some(frame)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.core.save_snapshot(out)
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.core.load_snapshot(input)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

/// Options of `GridWorld-v0` in the registry.
pub(crate) const GRIDWORLD_OPTIONS: &[EnvOption] = &[
    EnvOption::new("slip", "0.1", "probability that a move goes in one of the other three directions"),
    EnvOption::new("step_reward", "-0.01", "reward added to every move"),
];

/// Registry builder of `GridWorld-v0`.
pub(crate) fn build_gridworld(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let builder =
        GridWorld::v0_builder().slip(options.f64_or("slip", 0.1)?).step_reward(options.f64_or("step_reward", -0.01)?);
    Ok(finish(builder.build()?, time_limit))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_colours_cells() {
        let mut g = GridWorld::v0().unwrap();
        g.reset(Some(0)).unwrap();
        let f = g.render().unwrap();
        assert_eq!((f.width, f.height), (160, 160));
        assert_eq!(f.get(16, 16), Some(AGENT));
        assert_eq!(f.get(32 + 5, 32 + 5), Some(WALL));
        assert_eq!(f.get(4 * 32 + 5, 4 * 32 + 5), Some(GOOD));
        assert_eq!(f.get(2 * 32 + 5, 2 * 32 + 5), Some(BAD));
    }
}
