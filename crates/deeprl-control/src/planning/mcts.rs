//! Monte Carlo tree search with UCT (notes §9.3) over a discrete-action
//! [`DynamicsModel`] (typically a [`SimulatorModel`](super::SimulatorModel) of a clonable
//! environment): TreePolicy descends by the UCT score and expands one untried action,
//! DefaultPolicy rolls out from the new leaf, and the return is backed up into `Q` and
//! `N` along the path; the root action is the most visited one.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Result};
use rand::{RngExt, SeedableRng};

use super::dynamics::DynamicsModel;

/// The default (rollout) policy of MCTS.
pub trait RolloutPolicy {
    /// An action index in `0..n_actions` for `state`.
    fn action(&mut self, state: &[f64], n_actions: usize, rng: &mut DeepRng) -> usize;
}

/// Uniformly random rollouts.
#[derive(Clone, Copy, Debug, Default)]
pub struct UniformRollout;

impl RolloutPolicy for UniformRollout {
    fn action(&mut self, _state: &[f64], n_actions: usize, rng: &mut DeepRng) -> usize {
        rng.random_range(0..n_actions)
    }
}

impl<F: FnMut(&[f64], usize, &mut DeepRng) -> usize> RolloutPolicy for F {
    fn action(&mut self, state: &[f64], n_actions: usize, rng: &mut DeepRng) -> usize {
        self(state, n_actions, rng)
    }
}

/// Settings of [`Mcts`].
#[derive(Clone, Debug, PartialEq)]
pub struct MctsOptions {
    /// Simulations (select–expand–rollout–backup) per decision.
    pub simulations: usize,
    /// Maximum steps of each rollout from a new leaf.
    pub rollout_depth: usize,
    /// The constant `C` of the UCT score `Q/N + 2C √(2 ln N(parent) / N)`.
    pub exploration: f64,
    /// Discount `γ` of rewards inside the search.
    pub discount: f64,
    /// Seed of the rollouts and tie-breaking.
    pub seed: u64,
}

impl Default for MctsOptions {
    fn default() -> Self {
        Self { simulations: 100, rollout_depth: 50, exploration: 1.0, discount: 1.0, seed: 0 }
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    /// Reward of the edge from the parent into this node.
    reward: f64,
    /// This node's state is terminal.
    done: bool,
    /// `N(s)`.
    visits: f64,
    /// Sum of returns from this node's state onward (`Q(s) · N(s)`).
    value_sum: f64,
    /// Index of the first of `n_actions` child slots (`usize::MAX` until expanded).
    first_child: usize,
    /// Children created so far (actions `0..tried`).
    tried: usize,
}

impl Node {
    fn new(reward: f64, done: bool) -> Self {
        Self { reward, done, visits: 0.0, value_sum: 0.0, first_child: usize::MAX, tried: 0 }
    }
}

/// UCT search; the tree is rebuilt for every decision (the arena keeps its capacity).
#[derive(Clone, Debug)]
pub struct Mcts<P = UniformRollout> {
    options: MctsOptions,
    policy: P,
    n_actions: usize,
    nodes: Vec<Node>,
    states: Vec<f64>,
    path: Vec<usize>,
    state: Vec<f64>,
    next: Vec<f64>,
    rng: DeepRng,
    root_visits: Vec<f64>,
}

impl Mcts<UniformRollout> {
    /// A search over `n_actions` discrete actions with uniformly random rollouts.
    pub fn new(n_actions: usize, options: MctsOptions) -> Result<Self> {
        Self::with_policy(n_actions, options, UniformRollout)
    }
}

impl<P: RolloutPolicy> Mcts<P> {
    /// A search with a custom default policy.
    pub fn with_policy(n_actions: usize, options: MctsOptions, policy: P) -> Result<Self> {
        let o = &options;
        if n_actions == 0
            || o.simulations == 0
            || !(o.exploration >= 0.0 && o.exploration.is_finite())
            || !(0.0..=1.0).contains(&o.discount)
        {
            return Err(CoreError::InvalidArgument(format!(
                "MCTS needs n_actions ≥ 1, simulations ≥ 1, finite exploration ≥ 0 and discount in [0, 1] \
                 (got n_actions={n_actions}, {o:?})"
            )));
        }
        Ok(Self {
            rng: DeepRng::seed_from_u64(options.seed),
            options,
            policy,
            n_actions,
            nodes: Vec::new(),
            states: Vec::new(),
            path: Vec::new(),
            state: Vec::new(),
            next: Vec::new(),
            root_visits: vec![0.0; n_actions],
        })
    }

    /// Visit counts of the root's actions after the last search.
    pub fn root_visits(&self) -> &[f64] {
        &self.root_visits
    }

    /// Searches from `root` and returns the most visited root action.
    pub fn plan<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, root: &[f64]) -> Result<usize> {
        let n = model.state_dim();
        let model_actions = model.action_space().n();
        if model_actions != Some(self.n_actions) {
            return Err(CoreError::InvalidArgument(format!(
                "MCTS was built for Discrete({}) actions; the model's action space is {}",
                self.n_actions,
                model.action_space()
            )));
        }
        if root.len() != n {
            return Err(CoreError::Shape(format!("MCTS root state has {} values, the model {n}", root.len())));
        }
        self.nodes.clear();
        self.states.clear();
        self.state.resize(n, 0.0);
        self.next.resize(n, 0.0);
        self.nodes.push(Node::new(0.0, false));
        self.states.extend_from_slice(root);
        for _ in 0..self.options.simulations {
            self.simulate(model, n)?;
        }
        let root = self.nodes[0];
        self.root_visits.iter_mut().for_each(|v| *v = 0.0);
        for a in 0..root.tried {
            self.root_visits[a] = self.nodes[root.first_child + a].visits;
        }
        // Most visited; ties go to the higher action value.
        let mut best = 0;
        for a in 1..root.tried {
            let (va, vb) = (self.root_visits[a], self.root_visits[best]);
            if va > vb
                || (va == vb && self.action_value(root.first_child + a) > self.action_value(root.first_child + best))
            {
                best = a;
            }
        }
        Ok(best)
    }

    /// `r(s, a) + γ Q(s')/N(s')` of a child.
    fn action_value(&self, child: usize) -> f64 {
        let c = &self.nodes[child];
        c.reward + self.options.discount * if c.visits > 0.0 { c.value_sum / c.visits } else { 0.0 }
    }

    fn simulate<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, n: usize) -> Result<()> {
        self.path.clear();
        let mut node = 0;
        self.path.push(node);
        // TreePolicy: descend by UCT until a node with an untried action (expand it) or a terminal.
        loop {
            let cur = self.nodes[node];
            if cur.done {
                break;
            }
            if cur.tried < self.n_actions {
                node = self.expand(model, node, n)?;
                self.path.push(node);
                break;
            }
            node = self.select_child(node);
            self.path.push(node);
        }
        // DefaultPolicy: roll out from the leaf.
        let mut value = 0.0;
        if !self.nodes[node].done {
            self.state.copy_from_slice(&self.states[node * n..(node + 1) * n]);
            let mut scale = 1.0;
            for _ in 0..self.options.rollout_depth {
                let a = self.policy.action(&self.state, self.n_actions, &mut self.rng).min(self.n_actions - 1);
                let tr = model.step(&self.state, &[a as f64], &mut self.next)?;
                value += scale * tr.reward;
                scale *= self.options.discount;
                std::mem::swap(&mut self.state, &mut self.next);
                if tr.done {
                    break;
                }
            }
        }
        // Backup of Q and N along the path.
        for &i in self.path.iter().rev() {
            let nd = &mut self.nodes[i];
            nd.visits += 1.0;
            nd.value_sum += value;
            value = nd.reward + self.options.discount * value;
        }
        Ok(())
    }

    fn expand<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, parent: usize, n: usize) -> Result<usize> {
        if self.nodes[parent].first_child == usize::MAX {
            self.nodes[parent].first_child = self.nodes.len();
            for _ in 0..self.n_actions {
                self.nodes.push(Node::new(0.0, false));
            }
            self.states.resize(self.nodes.len() * n, 0.0);
        }
        let p = self.nodes[parent];
        let a = p.tried;
        let child = p.first_child + a;
        self.state.copy_from_slice(&self.states[parent * n..(parent + 1) * n]);
        let tr = model.step(&self.state, &[a as f64], &mut self.next)?;
        self.states[child * n..(child + 1) * n].copy_from_slice(&self.next);
        self.nodes[child] = Node::new(tr.reward, tr.done);
        self.nodes[parent].tried += 1;
        Ok(child)
    }

    fn select_child(&self, node: usize) -> usize {
        let p = &self.nodes[node];
        let ln_n = p.visits.max(1.0).ln();
        let mut best = p.first_child;
        let mut best_score = f64::NEG_INFINITY;
        for a in 0..self.n_actions {
            let c = p.first_child + a;
            let nc = self.nodes[c].visits.max(1.0);
            // §9.3 UCT: Score = Q/N + 2C √(2 ln N(parent) / N(child)).
            let score = self.action_value(c) + 2.0 * self.options.exploration * (2.0 * ln_n / nc).sqrt();
            if score > best_score {
                best_score = score;
                best = c;
            }
        }
        best
    }
}
