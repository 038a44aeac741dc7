//! `FrozenLake-v1`: cross a frozen lake from start (S) to goal (G) over frozen tiles (F)
//! without falling into a hole (H); slippery ice may move the agent sideways.

use rand::RngExt;

use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_core::{CoreError, Env, EnvSpec, Result};

use super::{TabularEnv, forward_tabular_env, paint_agent, paint_cell};

/// Gymnasium's predefined 4x4 map (`map_name="4x4"`).
pub const MAP_4X4: [&str; 4] = ["SFFF", "FHFH", "FFFH", "HFFG"];

/// Gymnasium's predefined 8x8 map (`map_name="8x8"`).
pub const MAP_8X8: [&str; 8] =
    ["SFFFFFFF", "FFFFFFFF", "FFFHFFFF", "FFFFFHFF", "FFFHFFFF", "FHHFFFHF", "FHFFHFHF", "FFFHFFFG"];

const LEFT: usize = 0;
const DOWN: usize = 1;
const RIGHT: usize = 2;
const UP: usize = 3;

/// Options of `FrozenLake-v1`, with Gymnasium's defaults (the 4x4 map, slippery, success
/// rate 1/3, rewards `(goal, hole, frozen) = (1, 0, 0)`).
#[derive(Clone, Debug, PartialEq)]
pub struct FrozenLakeConfig {
    /// The map, one string per row, letters `S`, `F`, `H`, `G`.
    pub desc: Vec<String>,
    /// Whether moves may slip to the perpendicular directions.
    pub is_slippery: bool,
    /// Probability of moving in the intended direction when slippery; each perpendicular
    /// direction gets half of the rest.
    pub success_rate: f64,
    /// Rewards for entering a goal, a hole and a frozen (or start) tile.
    pub reward_schedule: [f64; 3],
}

impl Default for FrozenLakeConfig {
    fn default() -> Self {
        Self::custom(MAP_4X4.iter().map(|r| r.to_string()).collect())
    }
}

impl FrozenLakeConfig {
    /// The predefined map `"4x4"` or `"8x8"` with the default options.
    pub fn map_name(name: &str) -> Result<Self> {
        let rows: &[&str] = match name {
            "4x4" => &MAP_4X4,
            "8x8" => &MAP_8X8,
            other => {
                return Err(CoreError::InvalidArgument(format!(
                    "FrozenLake-v1: unknown map_name {other:?} (expected \"4x4\" or \"8x8\")"
                )));
            }
        };
        Ok(Self::custom(rows.iter().map(|r| r.to_string()).collect()))
    }

    /// A custom map (Gymnasium's `desc`) with the default options.
    pub fn custom(desc: Vec<String>) -> Self {
        Self { desc, is_slippery: true, success_rate: 1.0 / 3.0, reward_schedule: [1.0, 0.0, 0.0] }
    }

    /// Sets `is_slippery`.
    pub fn slippery(mut self, is_slippery: bool) -> Self {
        self.is_slippery = is_slippery;
        self
    }
}

/// Gymnasium's `FrozenLake-v1` with its exact transition table.
///
/// Actions: 0 left, 1 down, 2 right, 3 up. Observation: `row * ncol + col`.
#[derive(Clone, Debug)]
pub struct FrozenLake {
    core: TabularEnv,
    desc: Vec<Vec<u8>>,
    nrow: usize,
    ncol: usize,
}

impl FrozenLake {
    /// Builds the lake; errors on an empty or ragged map, an unknown letter, a map
    /// without a start tile, or a success rate outside `[0, 1]`.
    pub fn new(config: &FrozenLakeConfig) -> Result<Self> {
        let bad = |reason: String| CoreError::InvalidArgument(format!("FrozenLake-v1: {reason}"));
        let desc: Vec<Vec<u8>> = config.desc.iter().map(|r| r.as_bytes().to_vec()).collect();
        let nrow = desc.len();
        let ncol = desc.first().map_or(0, Vec::len);
        if nrow == 0 || ncol == 0 {
            return Err(bad("desc must have at least one row and one column".into()));
        }
        for (r, row) in desc.iter().enumerate() {
            if row.len() != ncol {
                return Err(bad(format!("desc row {r} has {} tiles, row 0 has {ncol}", row.len())));
            }
            if let Some(c) = row.iter().position(|b| !b"SFHG".contains(b)) {
                return Err(bad(format!(
                    "desc row {r} column {c}: unknown tile {:?} (expected S, F, H or G)",
                    row[c] as char
                )));
            }
        }
        if !(0.0..=1.0).contains(&config.success_rate) {
            return Err(bad(format!("success_rate {} is outside [0, 1]", config.success_rate)));
        }
        let starts = desc.iter().flatten().filter(|&&b| b == b'S').count();
        if starts == 0 {
            return Err(bad("desc has no start tile 'S'".into()));
        }
        let mdp = build_mdp(&desc, config);
        let spec = EnvSpec { id: "FrozenLake-v1".into(), max_episode_steps: Some(100), reward_threshold: Some(0.70) };
        Ok(Self { core: TabularEnv::new(spec, mdp)?, desc, nrow, ncol })
    }

    /// Gymnasium's `FrozenLake8x8-v1`: the 8x8 map with its time limit (200) and reward
    /// threshold (0.85). (`FrozenLake-v1` with `map_name="8x8"` keeps 100 and 0.70, as in
    /// Gymnasium's registration.)
    pub fn eight_by_eight(is_slippery: bool) -> Result<Self> {
        let lake = Self::new(&FrozenLakeConfig::map_name("8x8")?.slippery(is_slippery))?;
        Ok(lake.with_spec(EnvSpec {
            id: "FrozenLake8x8-v1".into(),
            max_episode_steps: Some(200),
            reward_threshold: Some(0.85),
        }))
    }

    /// Replaces the spec (id, time limit, reward threshold).
    pub fn with_spec(mut self, spec: EnvSpec) -> Self {
        self.core.set_spec(spec);
        self
    }

    /// Number of rows of the map.
    pub fn nrow(&self) -> usize {
        self.nrow
    }

    /// Number of columns of the map.
    pub fn ncol(&self) -> usize {
        self.ncol
    }

    /// The tile letter (`b'S'`, `b'F'`, `b'H'` or `b'G'`) at `(row, col)`, if inside the map.
    pub fn tile(&self, row: usize, col: usize) -> Option<u8> {
        self.desc.get(row).and_then(|r| r.get(col)).copied()
    }
}

fn build_mdp(desc: &[Vec<u8>], config: &FrozenLakeConfig) -> TabularMdp {
    let (nrow, ncol) = (desc.len(), desc[0].len());
    let n_states = nrow * ncol;
    let fail_rate = (1.0 - config.success_rate) / 2.0;
    let moved = |row: usize, col: usize, a: usize| match a {
        LEFT => (row, col.saturating_sub(1)),
        DOWN => ((row + 1).min(nrow - 1), col),
        RIGHT => (row, (col + 1).min(ncol - 1)),
        UP => (row.saturating_sub(1), col),
        _ => (row, col),
    };
    let outcome = |prob: f64, row: usize, col: usize, a: usize| {
        let (r, c) = moved(row, col, a);
        let letter = desc[r][c];
        let reward = match letter {
            b'G' => config.reward_schedule[0],
            b'H' => config.reward_schedule[1],
            _ => config.reward_schedule[2],
        };
        Transition { prob, next_state: r * ncol + c, reward, terminated: letter == b'G' || letter == b'H' }
    };
    let mut transitions = Vec::with_capacity(n_states);
    for (row, tiles) in desc.iter().enumerate() {
        for (col, &letter) in tiles.iter().enumerate() {
            let s = row * ncol + col;
            let actions = (0..4)
                .map(|a| {
                    if matches!(letter, b'G' | b'H') {
                        vec![Transition { prob: 1.0, next_state: s, reward: 0.0, terminated: true }]
                    } else if config.is_slippery {
                        // Gymnasium's order: the direction counter-clockwise of `a`, `a`, then clockwise.
                        [(a + 3) % 4, a, (a + 1) % 4]
                            .into_iter()
                            .map(|b| outcome(if b == a { config.success_rate } else { fail_rate }, row, col, b))
                            .collect()
                    } else {
                        vec![outcome(1.0, row, col, a)]
                    }
                })
                .collect();
            transitions.push(actions);
        }
    }
    let starts = desc.iter().flatten().filter(|&&b| b == b'S').count() as f64;
    let initial = desc.iter().flatten().map(|&b| if b == b'S' { 1.0 / starts } else { 0.0 }).collect();
    TabularMdp { n_states, n_actions: 4, transitions, initial, state_features: None }
}

/// A random `size` x `size` map with frozen tiles with probability `p`, start at the top
/// left and goal at the bottom right, redrawn until a path from start to goal exists
/// (Gymnasium's `generate_random_map`, drawn from our generator).
pub fn generate_random_map(size: usize, p: f64, rng: &mut DeepRng) -> Result<Vec<String>> {
    if size == 0 {
        return Err(CoreError::InvalidArgument("generate_random_map: size must be at least 1".into()));
    }
    if p.is_nan() || p <= 0.0 {
        return Err(CoreError::InvalidArgument(format!(
            "generate_random_map: frozen probability {p} must be positive (no path could exist)"
        )));
    }
    let p = p.min(1.0);
    loop {
        let mut board: Vec<Vec<u8>> =
            (0..size).map(|_| (0..size).map(|_| if rng.random::<f64>() < p { b'F' } else { b'H' }).collect()).collect();
        board[0][0] = b'S';
        board[size - 1][size - 1] = b'G';
        if has_path(&board) {
            return Ok(board.into_iter().map(|r| r.into_iter().map(char::from).collect()).collect());
        }
    }
}

fn has_path(board: &[Vec<u8>]) -> bool {
    let n = board.len();
    if n == 1 {
        return true;
    }
    let mut seen = vec![false; n * n];
    let mut frontier = vec![(0usize, 0usize)];
    while let Some((r, c)) = frontier.pop() {
        if std::mem::replace(&mut seen[r * n + c], true) {
            continue;
        }
        let neighbours = [(r + 1, c), (r, c + 1), (r.wrapping_sub(1), c), (r, c.wrapping_sub(1))];
        for (nr, nc) in neighbours {
            if nr >= n || nc >= n {
                continue;
            }
            match board[nr][nc] {
                b'G' => return true,
                b'H' => {}
                _ => frontier.push((nr, nc)),
            }
        }
    }
    false
}

const ICE: Rgb = [204, 230, 255];
const HOLE: Rgb = [25, 45, 95];
const GOAL: Rgb = [255, 200, 40];
const START: Rgb = [160, 120, 80];
const GRID: Rgb = [180, 200, 230];
const AGENT: Rgb = [220, 40, 40];
const AGENT_IN_HOLE: Rgb = [110, 20, 20];

impl Env for FrozenLake {
    forward_tabular_env!(core);

    /// The lake as coloured cells (ice, hole, goal, start) with the agent as a red disc
    /// (dark red when it fell into a hole); 64-pixel cells, at most 512 pixels a side.
    fn render(&self) -> Option<RgbFrame> {
        let (width, height) = ((64 * self.ncol).min(512), (64 * self.nrow).min(512));
        let cell = ((width / self.ncol).max(1), (height / self.nrow).max(1));
        let mut frame = RgbFrame::new(width, height, ICE);
        for (r, row) in self.desc.iter().enumerate() {
            for (c, &tile) in row.iter().enumerate() {
                let colour = match tile {
                    b'H' => HOLE,
                    b'G' => GOAL,
                    b'S' => START,
                    _ => ICE,
                };
                paint_cell(&mut frame, r, c, cell, colour, GRID);
            }
        }
        let s = self.core.state_index();
        let (r, c) = (s / self.ncol, s % self.ncol);
        let colour = if self.desc[r][c] == b'H' { AGENT_IN_HOLE } else { AGENT };
        paint_agent(&mut frame, r, c, cell, colour);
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
    use deeprl_core::seeding::rng_from_seed;

    #[test]
    fn custom_maps_are_validated() {
        let cfg = |rows: &[&str]| FrozenLakeConfig::custom(rows.iter().map(|r| r.to_string()).collect());
        assert!(FrozenLake::new(&cfg(&["SF", "FG"])).is_ok());
        let err = FrozenLake::new(&cfg(&["SF", "F"])).unwrap_err().to_string();
        assert!(err.contains("row 1 has 1 tiles"), "{err}");
        let err = FrozenLake::new(&cfg(&["SX", "FG"])).unwrap_err().to_string();
        assert!(err.contains("unknown tile 'X'"), "{err}");
        let err = FrozenLake::new(&cfg(&["FF", "FG"])).unwrap_err().to_string();
        assert!(err.contains("no start"), "{err}");
        assert!(FrozenLakeConfig::map_name("5x5").is_err());
    }

    #[test]
    fn random_maps_have_a_path_and_are_reproducible() {
        let a = generate_random_map(8, 0.6, &mut rng_from_seed(3)).unwrap();
        let b = generate_random_map(8, 0.6, &mut rng_from_seed(3)).unwrap();
        assert_eq!(a, b);
        let board: Vec<Vec<u8>> = a.iter().map(|r| r.as_bytes().to_vec()).collect();
        assert!(has_path(&board));
        assert!(a[0].starts_with('S') && a[7].ends_with('G'));
        assert!(!has_path(&[b"SH".to_vec(), b"HG".to_vec()]));
    }

    #[test]
    fn render_marks_agent_and_tiles() {
        let mut lake = FrozenLake::new(&FrozenLakeConfig::default()).unwrap();
        lake.reset(Some(0)).unwrap();
        let frame = lake.render().unwrap();
        assert_eq!((frame.width, frame.height), (256, 256));
        assert_eq!(frame.get(32, 32), Some(AGENT));
        assert_eq!(frame.get(64 + 5, 64 + 5), Some(HOLE));
        assert_eq!(frame.get(3 * 64 + 5, 3 * 64 + 5), Some(GOAL));
    }
}
