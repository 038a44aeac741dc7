//! Tabular MDPs: the explicit transition table that toy-text environments and
//! `GridWorld` expose, for dynamic programming and inverse RL.

use serde::{Deserialize, Serialize};

/// One possible outcome of taking an action in a state (Gymnasium's `P[s][a]` entries).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Probability of this outcome.
    pub prob: f64,
    /// Next state.
    pub next_state: usize,
    /// Reward received.
    pub reward: f64,
    /// Whether the next state ends the episode.
    pub terminated: bool,
}

/// A finite MDP given by its transition table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TabularMdp {
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// `transitions[s][a]`: outcomes of action `a` in state `s`, in Gymnasium's order
    /// (duplicates kept, as Gymnasium lists them).
    pub transitions: Vec<Vec<Vec<Transition>>>,
    /// Initial state distribution.
    pub initial: Vec<f64>,
    /// Optional feature vector per state (for linear rewards in inverse RL).
    pub state_features: Option<Vec<Vec<f64>>>,
}

impl TabularMdp {
    /// Expected immediate reward `r(s, a)`.
    pub fn expected_reward(&self, s: usize, a: usize) -> f64 {
        self.transitions[s][a].iter().map(|t| t.prob * t.reward).sum()
    }

    /// Transition probabilities `p(s' | s, a)` as a dense vector (duplicates summed).
    pub fn next_state_probs(&self, s: usize, a: usize) -> Vec<f64> {
        let mut p = vec![0.0; self.n_states];
        for t in &self.transitions[s][a] {
            p[t.next_state] += t.prob;
        }
        p
    }

    /// Checks the table's shape and that every `p(· | s, a)` and the initial
    /// distribution sum to one (within `1e-9`).
    pub fn validate(&self) -> Result<(), String> {
        if self.transitions.len() != self.n_states {
            return Err(format!("{} state rows for {} states", self.transitions.len(), self.n_states));
        }
        if self.initial.len() != self.n_states {
            return Err(format!(
                "initial distribution has {} entries for {} states",
                self.initial.len(),
                self.n_states
            ));
        }
        for (s, row) in self.transitions.iter().enumerate() {
            if row.len() != self.n_actions {
                return Err(format!("state {s} has {} actions, expected {}", row.len(), self.n_actions));
            }
            for (a, outs) in row.iter().enumerate() {
                let total: f64 = outs.iter().map(|t| t.prob).sum();
                if (total - 1.0).abs() > 1e-9 {
                    return Err(format!("p(.|s={s}, a={a}) sums to {total}"));
                }
                if let Some(t) = outs.iter().find(|t| t.next_state >= self.n_states) {
                    return Err(format!("s={s}, a={a} leads to state {} out of range", t.next_state));
                }
            }
        }
        let total: f64 = self.initial.iter().sum();
        if (total - 1.0).abs() > 1e-9 {
            return Err(format!("initial distribution sums to {total}"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_state() -> TabularMdp {
        let t = |prob, next_state, reward| Transition { prob, next_state, reward, terminated: false };
        TabularMdp {
            n_states: 2,
            n_actions: 1,
            transitions: vec![vec![vec![t(0.25, 0, 1.0), t(0.5, 1, 3.0), t(0.25, 1, 3.0)]], vec![vec![t(1.0, 1, 0.0)]]],
            initial: vec![1.0, 0.0],
            state_features: None,
        }
    }

    #[test]
    fn expected_reward_and_probs() {
        let m = two_state();
        assert!((m.expected_reward(0, 0) - 2.5).abs() < 1e-12);
        assert_eq!(m.next_state_probs(0, 0), vec![0.25, 0.75]);
        assert!(m.validate().is_ok());
        let mut bad = m.clone();
        bad.transitions[1][0][0].prob = 0.5;
        assert!(bad.validate().unwrap_err().contains("sums to 0.5"));
    }
}
