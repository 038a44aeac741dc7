//! Dyna-Q: Q-learning on real transitions and on transitions simulated by a learned model
//! (notes §11.4.1, "Dyna"; Sutton, 1990).
//!
//! Each real step (§11.4.1 steps 1–4):
//! 1. act with the exploration policy around `Q`;
//! 2. observe `(s, a, r, s')` and apply the Q-learning update `Q(s, a) ← Q(s, a) + η (y − Q(s, a))`,
//!    `y = r + γ max_{a'} Q(s', a')` (no bootstrap after termination, notes §6.3.2);
//! 3. update the model `p̂(s', r | s, a)`: the empirical distribution of the outcomes seen
//!    after `(s, a)` (for a deterministic environment, the one outcome seen);
//! 4. `planning_steps` times: pick a visited `(s, a)` uniformly, sample `(s', r)` from `p̂`
//!    and apply the same update to that simulated transition.
//!
//! The simulated transitions are one step long, the "short rollouts" §11.4.1 recommends, so
//! model error never compounds. With `planning_steps = 0` this is exactly
//! [`q_learning`](super::q_learning::q_learning).

use std::collections::HashMap;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use rand::RngExt;

use super::td::{TdOptions, TdResult, current_state, run_seeds, tabular_shape};
use super::{QTable, Result};

/// One outcome seen after a state-action pair and how often.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Outcome {
    next_state: usize,
    reward: f64,
    terminated: bool,
    count: u64,
}

/// The empirical model `p̂(s', r | s, a)` of every visited pair.
#[derive(Clone, Debug, Default)]
pub struct EmpiricalModel {
    outcomes: HashMap<(usize, usize), (u64, Vec<Outcome>)>,
    /// Visited pairs in first-visit order (so sampling them is deterministic).
    visited: Vec<(usize, usize)>,
}

impl EmpiricalModel {
    /// Records one real transition.
    pub fn record(&mut self, s: usize, a: usize, reward: f64, next_state: usize, terminated: bool) {
        let entry = self.outcomes.entry((s, a)).or_insert_with(|| {
            self.visited.push((s, a));
            (0, Vec::new())
        });
        entry.0 += 1;
        let same = |o: &&mut Outcome| o.next_state == next_state && o.reward == reward && o.terminated == terminated;
        match entry.1.iter_mut().find(|o| same(o)) {
            Some(o) => o.count += 1,
            None => entry.1.push(Outcome { next_state, reward, terminated, count: 1 }),
        }
    }

    /// Number of distinct visited pairs.
    pub fn visited_pairs(&self) -> usize {
        self.visited.len()
    }

    /// `p̂(s', r, terminated | s, a)` of one outcome (0 if never seen).
    pub fn probability(&self, s: usize, a: usize, next_state: usize, reward: f64, terminated: bool) -> f64 {
        self.outcomes.get(&(s, a)).map_or(0.0, |(total, list)| {
            list.iter()
                .find(|o| o.next_state == next_state && o.reward == reward && o.terminated == terminated)
                .map_or(0.0, |o| o.count as f64 / *total as f64)
        })
    }

    /// A visited pair drawn uniformly and an outcome drawn from its empirical distribution;
    /// `None` before any visit.
    fn sample(&self, rng: &mut DeepRng) -> Option<Step> {
        if self.visited.is_empty() {
            return None;
        }
        let (s, a) = self.visited[rng.random_range(0..self.visited.len())];
        let (total, list) = self.outcomes.get(&(s, a))?;
        let mut pick = rng.random_range(0..*total);
        for o in list {
            if pick < o.count {
                return Some(Step { s, a, reward: o.reward, next: o.next_state, terminated: o.terminated });
            }
            pick -= o.count;
        }
        None
    }
}

/// One transition, real or simulated.
#[derive(Clone, Copy, Debug)]
struct Step {
    s: usize,
    a: usize,
    reward: f64,
    next: usize,
    terminated: bool,
}

/// The Q-learning update of one transition with step size `lr`.
fn q_update(q: &mut QTable, t: Step, gamma: f64, lr: f64) {
    let target = if t.terminated { t.reward } else { t.reward + gamma * q.max_value(t.next) };
    let old = q.get(t.s, t.a);
    q.set(t.s, t.a, old + lr * (target - old));
}

/// Trains Dyna-Q on `env` (tabular states, `Discrete` actions) with `planning_steps`
/// simulated updates per real step. Deterministic for a given `options.seed`.
pub fn dyna_q<E: Env + ?Sized>(env: &mut E, options: &TdOptions, planning_steps: usize) -> Result<TdResult> {
    options.validate()?;
    let shape = tabular_shape(env)?;
    let n_a = shape.n_actions;
    let (first_seed, mut rng) = run_seeds(options.seed);
    // A stream of its own, so exploration draws the same actions as Q-learning's would.
    let mut planning_rng = SeedSequence::new(options.seed).rng("tabular-dyna-planning");
    let mut q = QTable::new(shape.n_states, n_a, options.initial_q);
    let mut visits = vec![0u64; shape.n_states * n_a];
    let mut model = EmpiricalModel::default();
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut episode_returns = Vec::with_capacity(options.episodes);
    let mut episode_lengths = Vec::with_capacity(options.episodes);
    let mut total_steps = 0;
    for episode in 0..options.episodes {
        env.reset_into(if episode == 0 { Some(first_seed) } else { None }, &mut obs)?;
        let mut s = current_state(env, &shape)?;
        let (mut ret, mut len) = (0.0, 0);
        loop {
            let a = options.exploration.select(q.row(s), episode, &mut rng);
            let outcome = env.step_into(&Action::Discrete(a), &mut obs)?;
            let s_next = current_state(env, &shape)?;
            len += 1;
            ret += outcome.reward;
            visits[s * n_a + a] += 1;
            let lr = options.learning_rate.value(episode, visits[s * n_a + a]);
            // Direct RL from the real transition, then the model update (§11.4.1 steps 2–3).
            let real = Step { s, a, reward: outcome.reward, next: s_next, terminated: outcome.terminated };
            q_update(&mut q, real, options.gamma, lr);
            model.record(s, a, outcome.reward, s_next, outcome.terminated);
            // Planning: Q-learning on simulated one-step transitions (§11.4.1 step 4).
            for _ in 0..planning_steps {
                if let Some(simulated) = model.sample(&mut planning_rng) {
                    let lr = options.learning_rate.value(episode, visits[simulated.s * n_a + simulated.a]);
                    q_update(&mut q, simulated, options.gamma, lr);
                }
            }
            if outcome.done() || len >= options.max_steps_per_episode {
                break;
            }
            s = s_next;
        }
        total_steps += len;
        episode_returns.push(ret);
        episode_lengths.push(len);
    }
    let policy = q.greedy_policy();
    Ok(TdResult { q, policy, episode_returns, episode_lengths, total_steps })
}
