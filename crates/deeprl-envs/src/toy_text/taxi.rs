//! `Taxi-v4` (Dietterich's MAXQ taxi): drive to the passenger on a 5x5 grid with walls,
//! pick them up, and drop them off at their destination (one of four coloured stands).

use rand::RngExt;

use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, StepOutcome};

use super::{TabularEnv, paint_cell};

/// The map; `:` is an open passage between two cells, `|` a wall.
const MAP: [&[u8; 11]; 7] =
    [b"+---------+", b"|R: | : :G|", b"| : | : : |", b"| : : : : |", b"| | : | : |", b"|Y| : |B: |", b"+---------+"];
/// Stands Red, Green, Yellow, Blue as `(row, col)`.
const LOCS: [(usize, usize); 4] = [(0, 0), (0, 4), (4, 0), (4, 3)];
const LOC_COLOURS: [Rgb; 4] = [[255, 0, 0], [0, 255, 0], [255, 255, 0], [0, 0, 255]];
const MAX_ROW: usize = 4;
const MAX_COL: usize = 4;
const N_STATES: usize = 500;
const N_ACTIONS: usize = 6;
/// Passenger index meaning "in the taxi".
const IN_TAXI: usize = 4;

/// Options of `Taxi-v4`, with Gymnasium's defaults (dry roads, a decided passenger).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaxiConfig {
    /// Moves go in the intended direction with `rainy_probability`, otherwise to either
    /// side with equal probability.
    pub is_rainy: bool,
    /// On the first move with the passenger aboard, they may change their destination.
    pub fickle_passenger: bool,
    /// Probability of moving as intended when rainy.
    pub rainy_probability: f64,
    /// Probability that a fickle passenger changes their mind in an episode.
    pub fickle_probability: f64,
}

impl Default for TaxiConfig {
    fn default() -> Self {
        Self { is_rainy: false, fickle_passenger: false, rainy_probability: 0.8, fickle_probability: 0.3 }
    }
}

/// Gymnasium's `Taxi-v4` with its exact transition table.
///
/// Actions: 0 south, 1 north, 2 east, 3 west, 4 pick up, 5 drop off. Observation:
/// `((taxi_row * 5 + taxi_col) * 5 + passenger) * 4 + destination`, passenger 0-3 a stand,
/// 4 in the taxi. Rewards: -1 a step, +20 for delivering (terminates), -10 for an illegal
/// pick-up or drop-off.
#[derive(Clone, Debug)]
pub struct Taxi {
    core: TabularEnv,
    config: TaxiConfig,
    /// Whether this episode's fickle passenger will still change their mind.
    fickle_step: bool,
}

/// Whether the map has an open passage at map row `1 + row`, column `map_col`.
fn open(row: usize, map_col: usize) -> bool {
    MAP[1 + row][map_col] == b':'
}

fn pickup(taxi: (usize, usize), pass: usize, reward: f64) -> (usize, f64) {
    if pass < 4 && taxi == LOCS[pass] { (IN_TAXI, reward) } else { (pass, -10.0) }
}

fn dropoff(taxi: (usize, usize), pass: usize, dest: usize, reward: f64) -> (usize, f64, bool) {
    if taxi == LOCS[dest] && pass == IN_TAXI {
        (dest, 20.0, true)
    } else if pass == IN_TAXI
        && let Some(stand) = LOCS.iter().position(|&l| l == taxi)
    {
        (stand, reward, false)
    } else {
        (pass, -10.0, false)
    }
}

fn dry_transition(row: usize, col: usize, pass: usize, dest: usize, action: usize) -> Transition {
    let (mut new_row, mut new_col, mut new_pass) = (row, col, pass);
    let mut reward = -1.0;
    let mut terminated = false;
    match action {
        0 => new_row = (row + 1).min(MAX_ROW),
        1 => new_row = row.saturating_sub(1),
        2 if open(row, 2 * col + 2) => new_col = (col + 1).min(MAX_COL),
        3 if open(row, 2 * col) => new_col = col.saturating_sub(1),
        4 => (new_pass, reward) = pickup((row, col), pass, reward),
        5 => (new_pass, reward, terminated) = dropoff((row, col), pass, dest, reward),
        _ => {}
    }
    Transition { prob: 1.0, next_state: Taxi::encode(new_row, new_col, new_pass, dest), reward, terminated }
}

/// Position after a lateral drift by `(dr, dc)`: clamped to the grid, blocked by walls.
fn drift(row: usize, col: usize, (dr, dc): (isize, isize)) -> (usize, usize) {
    let new_row = row.saturating_add_signed(dr).min(MAX_ROW);
    let new_col = col.saturating_add_signed(dc).min(MAX_COL);
    if (dc == 1 && !open(new_row, 2 * new_col)) || (dc == -1 && !open(new_row, 2 * new_col + 2)) {
        (row, col)
    } else {
        (new_row, new_col)
    }
}

fn rainy_transitions(
    row: usize,
    col: usize,
    pass: usize,
    dest: usize,
    action: usize,
    config: &TaxiConfig,
) -> Vec<Transition> {
    // (forward, left, right) per heading: south, north, east, west.
    const MOVES: [[(isize, isize); 3]; 4] =
        [[(1, 0), (0, 1), (0, -1)], [(-1, 0), (0, -1), (0, 1)], [(0, 1), (-1, 0), (1, 0)], [(0, -1), (1, 0), (-1, 0)]];
    if action >= 4 {
        return vec![dry_transition(row, col, pass, dest, action)];
    }
    let possible = match action {
        0 => row < MAX_ROW,
        1 => row > 0,
        2 => open(row, 2 * col + 2),
        _ => open(row, 2 * col),
    };
    // A blocked move does not drift either: all three outcomes stay put.
    let (forward, left, right) = if possible {
        let [f, l, r] = MOVES[action];
        let forward = (row.saturating_add_signed(f.0).min(MAX_ROW), col.saturating_add_signed(f.1).min(MAX_COL));
        (forward, drift(row, col, l), drift(row, col, r))
    } else {
        ((row, col), (row, col), (row, col))
    };
    let lateral = (1.0 - config.rainy_probability) / 2.0;
    [(config.rainy_probability, forward), (lateral, left), (lateral, right)]
        .into_iter()
        .map(|(prob, (r, c))| Transition {
            prob,
            next_state: Taxi::encode(r, c, pass, dest),
            reward: -1.0,
            terminated: false,
        })
        .collect()
}

fn build_mdp(config: &TaxiConfig) -> TabularMdp {
    let mut transitions = vec![Vec::new(); N_STATES];
    let mut initial = vec![0.0; N_STATES];
    for row in 0..=MAX_ROW {
        for col in 0..=MAX_COL {
            for pass in 0..=IN_TAXI {
                for dest in 0..4 {
                    let s = Taxi::encode(row, col, pass, dest);
                    if pass < 4 && pass != dest {
                        initial[s] += 1.0;
                    }
                    transitions[s] = (0..N_ACTIONS)
                        .map(|a| {
                            if config.is_rainy {
                                rainy_transitions(row, col, pass, dest, a, config)
                            } else {
                                vec![dry_transition(row, col, pass, dest, a)]
                            }
                        })
                        .collect();
                }
            }
        }
    }
    let total: f64 = initial.iter().sum();
    initial.iter_mut().for_each(|p| *p /= total);
    TabularMdp { n_states: N_STATES, n_actions: N_ACTIONS, transitions, initial, state_features: None }
}

impl Taxi {
    /// The taxi world; errors if a probability lies outside `[0, 1]`.
    pub fn new(config: TaxiConfig) -> Result<Self> {
        for (name, p) in
            [("rainy_probability", config.rainy_probability), ("fickle_probability", config.fickle_probability)]
        {
            if !(0.0..=1.0).contains(&p) {
                return Err(CoreError::InvalidArgument(format!("Taxi-v4: {name} {p} is outside [0, 1]")));
            }
        }
        let spec = EnvSpec { id: "Taxi-v4".into(), max_episode_steps: Some(200), reward_threshold: Some(8.0) };
        Ok(Self { core: TabularEnv::new(spec, build_mdp(&config))?, config, fickle_step: false })
    }

    /// Replaces the spec (id, time limit, reward threshold).
    pub fn with_spec(mut self, spec: EnvSpec) -> Self {
        self.core.set_spec(spec);
        self
    }

    /// The state index of taxi position, passenger (0-3 a stand, 4 in the taxi) and
    /// destination (0-3).
    pub fn encode(taxi_row: usize, taxi_col: usize, passenger: usize, destination: usize) -> usize {
        ((taxi_row * 5 + taxi_col) * 5 + passenger) * 4 + destination
    }

    /// `(taxi_row, taxi_col, passenger, destination)` of a state index below 500.
    pub fn decode(state: usize) -> (usize, usize, usize, usize) {
        (state / 100, (state / 20) % 5, (state / 4) % 5, state % 4)
    }

    /// Gymnasium's `action_mask`: which actions change the state in `state`.
    pub fn action_mask(state: usize) -> [bool; 6] {
        let (row, col, pass, dest) = Self::decode(state);
        let taxi = (row, col);
        [
            row < MAX_ROW,
            row > 0,
            col < MAX_COL && open(row, 2 * col + 2),
            col > 0 && open(row, 2 * col),
            pass < 4 && taxi == LOCS[pass],
            pass == IN_TAXI && (taxi == LOCS[dest] || LOCS.contains(&taxi)),
        ]
    }

    /// The options this taxi world was built with.
    pub fn config(&self) -> &TaxiConfig {
        &self.config
    }
}

const ROAD: Rgb = [230, 230, 230];
const GRID: Rgb = [200, 200, 200];
const WALL: Rgb = [40, 40, 40];
const TAXI: Rgb = [250, 170, 20];
const CELL: usize = 64;

impl Env for Taxi {
    fn spec(&self) -> &EnvSpec {
        self.core.spec()
    }
    fn observation_space(&self) -> &deeprl_core::Space {
        self.core.observation_space()
    }
    fn action_space(&self) -> &deeprl_core::Space {
        self.core.action_space()
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.core.reset_index(seed);
        // Gymnasium draws the fickle coin only when the passenger can be fickle.
        self.fickle_step =
            self.config.fickle_passenger && self.core.rng_mut().random::<f64>() < self.config.fickle_probability;
        self.core.write_obs(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let before = self.core.state_index();
        let t = self.core.step_index(action)?;
        let (prev_row, prev_col, prev_pass, prev_dest) = Self::decode(before);
        let (row, col, pass, _) = Self::decode(t.next_state);
        if self.config.fickle_passenger
            && self.fickle_step
            && prev_pass == IN_TAXI
            && (row, col) != (prev_row, prev_col)
        {
            self.fickle_step = false;
            // A uniformly chosen destination other than the current one.
            let k = self.core.rng_mut().random_range(0..3usize);
            let dest = if k >= prev_dest { k + 1 } else { k };
            self.core.redirect(Self::encode(row, col, pass, dest));
        }
        self.core.write_obs(obs)?;
        Ok(StepOutcome { reward: t.reward, terminated: t.terminated, truncated: false })
    }

    fn state(&self) -> Option<Vec<f64>> {
        self.core.state()
    }

    /// Puts the taxi world into a state index; a fickle passenger's pending change of
    /// mind is cleared (it is not part of the state index).
    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.fickle_step = false;
        self.core.set_state(state, obs)
    }

    /// The 5x5 grid: walls as dark bars, the four stands in their colours, the
    /// destination outlined in its colour, the taxi as an orange square and the passenger
    /// as a disc in their stand's colour (small and inside the taxi when aboard).
    fn render(&self) -> Option<RgbFrame> {
        let size = 5 * CELL;
        let mut frame = RgbFrame::new(size, size, ROAD);
        for r in 0..5 {
            for c in 0..5 {
                paint_cell(&mut frame, r, c, (CELL, CELL), ROAD, GRID);
            }
        }
        let (row, col, pass, dest) = Self::decode(self.core.state_index());
        let cell_origin = |(r, c): (usize, usize)| ((c * CELL) as f64, (r * CELL) as f64);
        for (i, &loc) in LOCS.iter().enumerate() {
            let (x, y) = cell_origin(loc);
            let inset = if i == dest { 0.0 } else { 6.0 };
            frame.fill_rect(x + inset, y + inset, x + CELL as f64 - inset, y + CELL as f64 - inset, LOC_COLOURS[i]);
            if i == dest {
                // Destination: a ring of its colour around a lighter centre.
                frame.fill_rect(
                    x + 8.0,
                    y + 8.0,
                    x + CELL as f64 - 8.0,
                    y + CELL as f64 - 8.0,
                    lighten(LOC_COLOURS[i]),
                );
            }
        }
        let (tx, ty) = cell_origin((row, col));
        let half = CELL as f64 / 2.0;
        frame.fill_rect(tx + 14.0, ty + 14.0, tx + CELL as f64 - 14.0, ty + CELL as f64 - 14.0, TAXI);
        if pass == IN_TAXI {
            frame.fill_circle(tx + half, ty + half, 7.0, LOC_COLOURS[dest]);
        } else {
            let (px, py) = cell_origin(LOCS[pass]);
            frame.fill_circle(px + half, py + half, 10.0, WALL);
            frame.fill_circle(px + half, py + half, 8.0, LOC_COLOURS[pass]);
        }
        for (r, line) in MAP[1..6].iter().enumerate() {
            for c in 1..5 {
                if line[2 * c] == b'|' {
                    let x = (c * CELL) as f64;
                    frame.fill_rect(x - 3.0, (r * CELL) as f64, x + 3.0, ((r + 1) * CELL) as f64, WALL);
                }
            }
        }
        let s = size as f64;
        for (x0, y0, x1, y1) in [(0.0, 0.0, s, 3.0), (0.0, s - 3.0, s, s), (0.0, 0.0, 3.0, s), (s - 3.0, 0.0, s, s)] {
            frame.fill_rect(x0, y0, x1, y1, WALL);
        }
        Some(frame)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.core.save_snapshot(out)?;
        out.bool(self.fickle_step);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.core.load_snapshot(input)?;
        self.fickle_step = input.bool()?;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
    fn mdp(&self) -> Option<&TabularMdp> {
        self.core.mdp()
    }
    fn tabular_state(&self) -> Option<usize> {
        self.core.tabular_state()
    }
}

fn lighten(c: Rgb) -> Rgb {
    c.map(|v| ((u16::from(v) + 255) / 2) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_decode_round_trip() {
        for s in 0..N_STATES {
            let (r, c, p, d) = Taxi::decode(s);
            assert_eq!(Taxi::encode(r, c, p, d), s);
        }
        assert_eq!(Taxi::decode(Taxi::encode(3, 1, 2, 0)), (3, 1, 2, 0));
    }

    #[test]
    fn action_mask_matches_table() {
        let taxi = Taxi::new(TaxiConfig::default()).unwrap();
        let mdp = taxi.mdp().unwrap();
        for s in 0..N_STATES {
            let mask = Taxi::action_mask(s);
            for (a, &allowed) in mask.iter().enumerate() {
                let moves = mdp.transitions[s][a][0].next_state != s;
                assert_eq!(allowed, moves, "state {s} action {a}");
            }
        }
    }

    #[test]
    fn rainy_table_is_a_distribution_with_three_outcomes_per_move() {
        let taxi = Taxi::new(TaxiConfig { is_rainy: true, ..TaxiConfig::default() }).unwrap();
        let mdp = taxi.mdp().unwrap();
        assert!(mdp.validate().is_ok());
        // Taxi at (2, 2) heading south: forward (3, 2), left drift east (2, 3), right drift west (2, 1).
        let s = Taxi::encode(2, 2, 0, 1);
        let next: Vec<(f64, usize)> = mdp.transitions[s][0].iter().map(|t| (t.prob, t.next_state)).collect();
        let lateral = (1.0 - 0.8) / 2.0;
        assert_eq!(
            next,
            vec![
                (0.8, Taxi::encode(3, 2, 0, 1)),
                (lateral, Taxi::encode(2, 3, 0, 1)),
                (lateral, Taxi::encode(2, 1, 0, 1))
            ]
        );
        // Blocked east at (0, 1) (wall): all three outcomes stay.
        let s = Taxi::encode(0, 1, 0, 1);
        assert!(mdp.transitions[s][2].iter().all(|t| t.next_state == s));
    }

    #[test]
    fn fickle_passenger_changes_destination_once() {
        let config = TaxiConfig { fickle_passenger: true, fickle_probability: 1.0, ..TaxiConfig::default() };
        let mut taxi = Taxi::new(config).unwrap();
        taxi.reset(Some(5)).unwrap();
        let mut obs = [0.0];
        // Passenger aboard at (2, 2), heading to Blue.
        taxi.set_state(&[Taxi::encode(2, 2, IN_TAXI, 3) as f64], &mut obs).unwrap();
        taxi.fickle_step = true;
        taxi.step_into(&Action::Discrete(0), &mut obs).unwrap();
        let (r, c, p, d) = Taxi::decode(obs[0] as usize);
        assert_eq!((r, c, p), (3, 2, IN_TAXI));
        assert_ne!(d, 3, "the destination changed");
        taxi.step_into(&Action::Discrete(1), &mut obs).unwrap();
        assert_eq!(Taxi::decode(obs[0] as usize), (2, 2, IN_TAXI, d), "only once");
    }
}
