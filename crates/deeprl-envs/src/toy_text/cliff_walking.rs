//! `CliffWalking-v1` (Sutton & Barto, Example 6.6): walk along a 4x12 grid from the
//! bottom-left start to the bottom-right goal; stepping onto the cliff between them costs
//! -100 and sends the walker back to the start (the episode goes on).

use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_core::{Env, EnvSpec, Result};

use super::{TabularEnv, forward_tabular_env, paint_agent, paint_cell};

const NROW: usize = 4;
const NCOL: usize = 12;
const START: usize = 3 * NCOL;
const GOAL: usize = NROW * NCOL - 1;

/// Gymnasium's `CliffWalking-v1` with its exact transition table.
///
/// Actions: 0 up, 1 right, 2 down, 3 left. Observation: `row * 12 + col`. Every step
/// costs -1; the cliff costs -100 and teleports to the start without ending the episode;
/// entering the goal terminates. With `is_slippery` the walker moves in the intended or
/// either perpendicular direction with probability 1/3 each. No time limit is registered.
#[derive(Clone, Debug)]
pub struct CliffWalking {
    core: TabularEnv,
}

fn is_cliff(row: usize, col: usize) -> bool {
    row == NROW - 1 && (1..NCOL - 1).contains(&col)
}

impl CliffWalking {
    /// The cliff walk, slippery or not (Gymnasium's default is not slippery).
    pub fn new(is_slippery: bool) -> Result<Self> {
        let spec = EnvSpec::new("CliffWalking-v1");
        Ok(Self { core: TabularEnv::new(spec, build_mdp(is_slippery))? })
    }

    /// Replaces the spec (id, time limit, reward threshold), e.g. `CliffWalkingSlippery-v1`.
    pub fn with_spec(mut self, spec: EnvSpec) -> Self {
        self.core.set_spec(spec);
        self
    }
}

fn build_mdp(is_slippery: bool) -> TabularMdp {
    // (row, col) offsets of up, right, down, left.
    const DELTAS: [(isize, isize); 4] = [(-1, 0), (0, 1), (1, 0), (0, -1)];
    let n_states = NROW * NCOL;
    let mut transitions = Vec::with_capacity(n_states);
    for s in 0..n_states {
        let (row, col) = (s / NCOL, s % NCOL);
        let actions = (0..4)
            .map(|a| {
                let moves: &[usize] = if is_slippery { &[(a + 3) % 4, a, (a + 1) % 4] } else { &[a] };
                let prob = 1.0 / moves.len() as f64;
                moves
                    .iter()
                    .map(|&m| {
                        let (dr, dc) = DELTAS[m];
                        let r = row.saturating_add_signed(dr).min(NROW - 1);
                        let c = col.saturating_add_signed(dc).min(NCOL - 1);
                        if is_cliff(r, c) {
                            Transition { prob, next_state: START, reward: -100.0, terminated: false }
                        } else {
                            let next_state = r * NCOL + c;
                            Transition { prob, next_state, reward: -1.0, terminated: next_state == GOAL }
                        }
                    })
                    .collect()
            })
            .collect();
        transitions.push(actions);
    }
    let mut initial = vec![0.0; n_states];
    initial[START] = 1.0;
    TabularMdp { n_states, n_actions: 4, transitions, initial, state_features: None }
}

const CELL: (usize, usize) = (60, 60);
const GRASS_LIGHT: Rgb = [150, 200, 110];
const GRASS_DARK: Rgb = [130, 180, 95];
const CLIFF: Rgb = [90, 60, 40];
const START_TILE: Rgb = [160, 120, 80];
const GOAL_TILE: Rgb = [255, 200, 40];
const GRID: Rgb = [100, 120, 90];
const AGENT: Rgb = [220, 40, 40];

impl Env for CliffWalking {
    forward_tabular_env!(core);

    /// The grid (checkered grass, brown cliff, start and goal tiles) with the walker as
    /// a red disc; 60-pixel cells.
    fn render(&self) -> Option<RgbFrame> {
        let mut frame = RgbFrame::new(NCOL * CELL.0, NROW * CELL.1, GRASS_LIGHT);
        for s in 0..NROW * NCOL {
            let (r, c) = (s / NCOL, s % NCOL);
            let colour = if is_cliff(r, c) {
                CLIFF
            } else if s == START {
                START_TILE
            } else if s == GOAL {
                GOAL_TILE
            } else if (r + c) % 2 == 1 {
                GRASS_DARK
            } else {
                GRASS_LIGHT
            };
            paint_cell(&mut frame, r, c, CELL, colour, GRID);
        }
        let s = self.core.state_index();
        paint_agent(&mut frame, s / NCOL, s % NCOL, CELL, AGENT);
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

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::Action;

    #[test]
    fn cliff_sends_back_to_start_without_ending() {
        let mut env = CliffWalking::new(false).unwrap();
        assert_eq!(env.reset(Some(1)).unwrap(), vec![36.0]);
        let step = env.step(&Action::Discrete(1)).unwrap();
        assert_eq!((step.obs[0], step.reward, step.terminated), (36.0, -100.0, false));
        env.step(&Action::Discrete(0)).unwrap();
        for _ in 0..11 {
            env.step(&Action::Discrete(1)).unwrap();
        }
        let last = env.step(&Action::Discrete(2)).unwrap();
        assert_eq!((last.obs[0], last.reward, last.terminated), (47.0, -1.0, true));
    }

    #[test]
    fn render_has_cliff_and_agent() {
        let mut env = CliffWalking::new(false).unwrap();
        env.reset(Some(0)).unwrap();
        let f = env.render().unwrap();
        assert_eq!((f.width, f.height), (720, 240));
        assert_eq!(f.get(30, 3 * 60 + 30), Some(AGENT));
        assert_eq!(f.get(5 * 60 + 30, 3 * 60 + 30), Some(CLIFF));
    }
}
