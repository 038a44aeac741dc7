//! Posterior sampling for finite-horizon tabular MDPs (PSRL; Osband et al. 2013; notes §17.2.5,
//! the MDP form of §17.1.2's Thompson sampling): at the start of each episode draw an MDP from
//! the posterior — Dirichlet(1 + N(s, a, ·)) over next states, Beta(1 + wins, 1 + losses) over
//! Bernoulli reward means — solve it by backward induction and follow its optimal policy for the
//! episode. On a one-state MDP with one-step episodes it is Thompson sampling on a bandit.

use deeprl_core::seeding::{DeepRng, SeedSequence};
use rand::RngExt;
use rand_distr::{Beta, Distribution, Gamma};

use super::{Result, invalid_option};

/// A finite MDP with dense transition probabilities and Bernoulli rewards.
#[derive(Clone, Debug, PartialEq)]
pub struct FiniteMdp {
    /// Number of states.
    pub states: usize,
    /// Number of actions.
    pub actions: usize,
    /// `P(s' | s, a)` at `[(s * actions + a) * states + s']`.
    pub transitions: Vec<f64>,
    /// The mean of the Bernoulli reward of `(s, a)` at `[s * actions + a]`.
    pub reward_means: Vec<f64>,
}

impl FiniteMdp {
    /// A random MDP: each `P(· | s, a)` from a flat Dirichlet, each reward mean from U(0, 1).
    pub fn random(states: usize, actions: usize, rng: &mut DeepRng) -> Result<Self> {
        if states == 0 || actions == 0 {
            return Err(invalid_option("states/actions", "an MDP needs at least one state and one action"));
        }
        let mut transitions = vec![0.0; states * actions * states];
        let ones = vec![0.0; states];
        for row in transitions.chunks_mut(states) {
            dirichlet_into(&ones, row, rng)?;
        }
        let reward_means = (0..states * actions).map(|_| rng.random::<f64>()).collect();
        Ok(Self { states, actions, transitions, reward_means })
    }

    /// `P(· | s, a)`.
    pub fn next_state_probs(&self, s: usize, a: usize) -> &[f64] {
        let at = (s * self.actions + a) * self.states;
        &self.transitions[at..at + self.states]
    }

    /// Backward induction over `horizon` steps: `(values, policy)` with `values[h * S + s]` the
    /// optimal expected return of `h` steps left from `s` (`h` = 0 ..= horizon) and
    /// `policy[(h − 1) * S + s]` the action to take with `h` steps left.
    pub fn plan(&self, horizon: usize) -> (Vec<f64>, Vec<usize>) {
        let s_n = self.states;
        let mut values = vec![0.0; (horizon + 1) * s_n];
        let mut policy = vec![0; horizon * s_n];
        for h in 1..=horizon {
            let (done, todo) = values.split_at_mut(h * s_n);
            let next = &done[(h - 1) * s_n..];
            for s in 0..s_n {
                let mut best = (0, f64::NEG_INFINITY);
                for a in 0..self.actions {
                    // Q_h(s, a) = r(s, a) + Σ_s' P(s'|s, a) V_{h−1}(s')  (the Bellman backup, §6)
                    let future: f64 = self.next_state_probs(s, a).iter().zip(next).map(|(p, v)| p * v).sum();
                    let q = self.reward_means[s * self.actions + a] + future;
                    if q > best.1 {
                        best = (a, q);
                    }
                }
                todo[s] = best.1;
                policy[(h - 1) * s_n + s] = best.0;
            }
        }
        (values, policy)
    }

    /// A next state drawn from `P(· | s, a)`.
    pub fn sample_next(&self, s: usize, a: usize, rng: &mut DeepRng) -> usize {
        let probs = self.next_state_probs(s, a);
        let u = rng.random::<f64>();
        let mut cumulative = 0.0;
        for (next, p) in probs.iter().enumerate() {
            cumulative += p;
            if u < cumulative {
                return next;
            }
        }
        probs.len() - 1
    }
}

/// A draw from Dirichlet(1 + counts) into `out` (normalised Gamma draws).
fn dirichlet_into(counts: &[f64], out: &mut [f64], rng: &mut DeepRng) -> Result<()> {
    for (o, c) in out.iter_mut().zip(counts) {
        let gamma = Gamma::new(1.0 + c, 1.0).map_err(|e| invalid_option("dirichlet", e.to_string()))?;
        *o = gamma.sample(rng);
    }
    let total: f64 = out.iter().sum();
    out.iter_mut().for_each(|o| *o /= total);
    Ok(())
}

/// PSRL's posterior and the plan of the MDP it drew for the current episode.
#[derive(Clone, Debug)]
pub struct PsrlAgent {
    horizon: usize,
    /// `N(s, a, s')`, laid out like [`FiniteMdp::transitions`].
    transition_counts: Vec<f64>,
    /// Rewards of 1 and pulls of each `(s, a)`.
    wins: Vec<f64>,
    pulls: Vec<f64>,
    sampled: FiniteMdp,
    policy: Vec<usize>,
    rng: DeepRng,
}

impl PsrlAgent {
    /// An agent with a flat prior over `states × actions` MDPs of episodes of `horizon` steps.
    pub fn new(states: usize, actions: usize, horizon: usize, seed: u64) -> Result<Self> {
        if horizon == 0 {
            return Err(invalid_option("horizon", "episodes need at least one step"));
        }
        let mut rng = SeedSequence::new(seed).rng("psrl");
        let sampled = FiniteMdp::random(states, actions, &mut rng)?;
        let n = states * actions;
        Ok(Self {
            horizon,
            transition_counts: vec![0.0; n * states],
            wins: vec![0.0; n],
            pulls: vec![0.0; n],
            sampled,
            policy: Vec::new(),
            rng,
        })
    }

    /// Draws an MDP from the posterior and plans for it (call at the start of every episode).
    pub fn begin_episode(&mut self) -> Result<()> {
        let (states, actions) = (self.sampled.states, self.sampled.actions);
        for (i, row) in self.sampled.transitions.chunks_mut(states).enumerate() {
            dirichlet_into(&self.transition_counts[i * states..(i + 1) * states], row, &mut self.rng)?;
        }
        for i in 0..states * actions {
            let beta = Beta::new(1.0 + self.wins[i], 1.0 + self.pulls[i] - self.wins[i])
                .map_err(|e| invalid_option("beta posterior", e.to_string()))?;
            self.sampled.reward_means[i] = beta.sample(&mut self.rng);
        }
        self.policy = self.sampled.plan(self.horizon).1;
        Ok(())
    }

    /// The sampled MDP's optimal action in `state` at step `t` of the episode (0-based).
    pub fn act(&self, state: usize, t: usize) -> usize {
        let left = self.horizon.saturating_sub(t).max(1);
        self.policy.get((left - 1) * self.sampled.states + state).copied().unwrap_or(0)
    }

    /// Updates the posterior with one transition (`reward` is 0 or 1).
    pub fn observe(&mut self, state: usize, action: usize, reward: f64, next_state: usize) {
        let i = state * self.sampled.actions + action;
        self.pulls[i] += 1.0;
        self.wins[i] += reward;
        self.transition_counts[i * self.sampled.states + next_state] += 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    fn chain() -> FiniteMdp {
        // Two states, two actions: action 1 moves 0 → 1, where action 0 pays 0.9 and stays.
        FiniteMdp {
            states: 2,
            actions: 2,
            transitions: vec![1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0],
            reward_means: vec![0.5, 0.0, 0.9, 0.1],
        }
    }

    #[test]
    fn backward_induction_matches_a_hand_solved_chain() {
        // From 0 with 3 steps: move (0), then 0.9 twice = 1.8, against staying 0.5 × 3 = 1.5.
        let (values, policy) = chain().plan(3);
        assert!((values[3 * 2] - 1.8).abs() < 1e-12, "{values:?}");
        assert_eq!(policy[2 * 2], 1, "3 steps left in state 0: move");
        // With one step left, take the 0.5 now.
        assert_eq!(policy[0], 0);
        assert!((values[2] - 0.5).abs() < 1e-12 && (values[3] - 0.9).abs() < 1e-12);
    }

    #[test]
    fn random_mdps_have_distributions_for_rows() {
        let mdp = FiniteMdp::random(4, 3, &mut rng_from_seed(1)).unwrap();
        for row in mdp.transitions.chunks(4) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12 && row.iter().all(|p| *p >= 0.0));
        }
        assert!(mdp.reward_means.iter().all(|m| (0.0..1.0).contains(m)));
    }

    #[test]
    fn psrl_learns_the_chain() {
        // After enough episodes the posterior concentrates and the agent moves, then collects.
        let mdp = chain();
        let mut agent = PsrlAgent::new(2, 2, 3, 0).unwrap();
        let mut rng = rng_from_seed(2);
        let mut last_returns = 0.0;
        for episode in 0..200 {
            agent.begin_episode().unwrap();
            let mut s = 0;
            for t in 0..3 {
                let a = agent.act(s, t);
                let r = f64::from(u8::from(rng.random::<f64>() < mdp.reward_means[s * 2 + a]));
                let next = mdp.sample_next(s, a, &mut rng);
                agent.observe(s, a, r, next);
                if episode >= 150 {
                    last_returns += mdp.reward_means[s * 2 + a];
                }
                s = next;
            }
        }
        assert!(last_returns / 50.0 > 1.7, "mean expected return of the last 50 episodes {}", last_returns / 50.0);
        assert!(PsrlAgent::new(2, 2, 0, 0).is_err());
    }
}
