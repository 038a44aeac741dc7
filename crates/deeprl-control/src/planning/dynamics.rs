//! Dynamics models the planners take (notes §9.1–9.2): `s' = f(s, a)` with a reward,
//! either a simulator ([`SimulatorModel`]), an analytic model, or (later) a learned one.
//! [`DifferentiableDynamics`] adds the Jacobians and cost derivatives iLQR needs, and
//! [`FiniteDifference`] supplies them for any model.

use deeprl_core::{Action, CoreError, Env, Result, Space};

use super::linalg::Mat;

/// Reward and termination of one model transition.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Transition {
    /// Reward `r(s, a)` of the transition.
    pub reward: f64,
    /// The next state is terminal (the MDP ended; time limits are not terminal).
    pub done: bool,
}

/// A (possibly learned) model of the environment: `step(s, a) -> (s', r, done)`.
///
/// States are flat `f64` vectors of [`state_dim`](DynamicsModel::state_dim) values; actions
/// are flat `f64` vectors of [`action_dim`](DynamicsModel::action_dim) values (a discrete
/// action is one value holding its index). Methods take `&mut self` so that simulators
/// and learned models may use scratch buffers.
pub trait DynamicsModel {
    /// Number of state values.
    fn state_dim(&self) -> usize;

    /// The action space (bounds for continuous planners, the count for discrete ones).
    fn action_space(&self) -> &Space;

    /// Number of flat action values.
    fn action_dim(&self) -> usize {
        self.action_space().flat_dim()
    }

    /// Writes `f(state, action)` into `next_state` and returns the reward and the
    /// terminal flag.
    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition>;

    /// Steps a batch of `n` states (`n × state_dim`, row-major) with `n` actions; models
    /// that evaluate batches faster (a network on a GPU) override this.
    fn step_batch(
        &mut self,
        states: &[f64],
        actions: &[f64],
        next_states: &mut [f64],
        transitions: &mut [Transition],
    ) -> Result<()> {
        let (sd, ad) = (self.state_dim(), self.action_dim());
        let n = transitions.len();
        if states.len() != n * sd || next_states.len() != n * sd || actions.len() != n * ad {
            return Err(CoreError::Shape(format!(
                "step_batch of {n}: states {} (want {}), actions {} (want {}), next states {} (want {})",
                states.len(),
                n * sd,
                actions.len(),
                n * ad,
                next_states.len(),
                n * sd
            )));
        }
        for (i, t) in transitions.iter_mut().enumerate() {
            *t = self.step(
                &states[i * sd..(i + 1) * sd],
                &actions[i * ad..(i + 1) * ad],
                &mut next_states[i * sd..(i + 1) * sd],
            )?;
        }
        Ok(())
    }
}

impl<M: DynamicsModel + ?Sized> DynamicsModel for &mut M {
    fn state_dim(&self) -> usize {
        (**self).state_dim()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition> {
        (**self).step(state, action, next_state)
    }
}

/// First and second derivatives of the cost `l(x, u) = −r(x, u)` at one point (§9.4,
/// eq. 67), with `x` of `n` and `u` of `m` values.
#[derive(Clone, Debug, PartialEq)]
pub struct CostDerivatives {
    /// `∂l/∂x` (`n`).
    pub lx: Vec<f64>,
    /// `∂l/∂u` (`m`).
    pub lu: Vec<f64>,
    /// `∂²l/∂x²` (`n × n`).
    pub lxx: Mat,
    /// `∂²l/∂u²` (`m × m`).
    pub luu: Mat,
    /// `∂²l/∂u∂x` (`m × n`).
    pub lux: Mat,
}

impl CostDerivatives {
    /// All-zero derivatives for `n` states and `m` controls.
    pub fn zeros(n: usize, m: usize) -> Self {
        Self { lx: vec![0.0; n], lu: vec![0.0; m], lxx: Mat::zeros(n, n), luu: Mat::zeros(m, m), lux: Mat::zeros(m, n) }
    }
}

/// A deterministic model with derivatives: the Jacobians `f_x`, `f_u` of the dynamics
/// (§9.4, eq. 66) and the derivatives of the cost `l = −r` (eq. 67), as iLQR needs.
/// Continuous actions only.
pub trait DifferentiableDynamics: DynamicsModel {
    /// Writes `f_x = ∂f/∂x` (`n × n`) and `f_u = ∂f/∂u` (`n × m`) at `(x, u)`.
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> Result<()>;

    /// Writes the derivatives of the running cost `l(x, u) = −r(x, u)` at `(x, u)`.
    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> Result<()>;

    /// A terminal cost `l_T(x_T)` added after the last control (zero by default).
    fn terminal_cost(&mut self, _x: &[f64]) -> f64 {
        0.0
    }

    /// Writes `∂l_T/∂x` and `∂²l_T/∂x²` of the terminal cost (zero by default).
    fn terminal_cost_derivatives(&mut self, _x: &[f64], lx: &mut [f64], lxx: &mut Mat) {
        lx.iter_mut().for_each(|v| *v = 0.0);
        lxx.fill_zero();
    }
}

impl<M: DifferentiableDynamics + ?Sized> DifferentiableDynamics for &mut M {
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> Result<()> {
        (**self).dynamics_jacobians(x, u, fx, fu)
    }
    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> Result<()> {
        (**self).cost_derivatives(x, u, d)
    }
    fn terminal_cost(&mut self, x: &[f64]) -> f64 {
        (**self).terminal_cost(x)
    }
    fn terminal_cost_derivatives(&mut self, x: &[f64], lx: &mut [f64], lxx: &mut Mat) {
        (**self).terminal_cost_derivatives(x, lx, lxx)
    }
}

/// Derivatives of any [`DynamicsModel`] by central finite differences: step `eps` for
/// Jacobians and gradients, `sqrt(eps)`-scaled second differences for Hessians.
#[derive(Clone, Debug)]
pub struct FiniteDifference<M> {
    model: M,
    eps: f64,
    hessian_eps: f64,
    xp: Vec<f64>,
    up: Vec<f64>,
    fp: Vec<f64>,
    fm: Vec<f64>,
}

impl<M: DynamicsModel> FiniteDifference<M> {
    /// Wraps `model` with the default steps (1e-5 for first, 1e-4 for second derivatives).
    pub fn new(model: M) -> Self {
        Self::with_steps(model, 1e-5, 1e-4)
    }

    /// Wraps `model` with explicit difference steps.
    pub fn with_steps(model: M, eps: f64, hessian_eps: f64) -> Self {
        let (n, m) = (model.state_dim(), model.action_dim());
        Self { model, eps, hessian_eps, xp: vec![0.0; n], up: vec![0.0; m], fp: vec![0.0; n], fm: vec![0.0; n] }
    }

    /// The wrapped model.
    pub fn inner(&self) -> &M {
        &self.model
    }

    /// The wrapped model, mutable.
    pub fn inner_mut(&mut self) -> &mut M {
        &mut self.model
    }

    /// The cost `−r` at `(x, u)` with coordinate `i` of the stacked `[x; u]` moved by `di`
    /// and coordinate `j` by `dj`.
    fn shifted_cost(&mut self, x: &[f64], u: &[f64], i: usize, di: f64, j: usize, dj: f64) -> Result<f64> {
        let n = x.len();
        self.xp.copy_from_slice(x);
        self.up.copy_from_slice(u);
        for (k, d) in [(i, di), (j, dj)] {
            if k < n {
                self.xp[k] += d;
            } else {
                self.up[k - n] += d;
            }
        }
        let t = self.model.step(&self.xp, &self.up, &mut self.fp)?;
        Ok(-t.reward)
    }
}

impl<M: DynamicsModel> DynamicsModel for FiniteDifference<M> {
    fn state_dim(&self) -> usize {
        self.model.state_dim()
    }
    fn action_space(&self) -> &Space {
        self.model.action_space()
    }
    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition> {
        self.model.step(state, action, next_state)
    }
}

impl<M: DynamicsModel> DifferentiableDynamics for FiniteDifference<M> {
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> Result<()> {
        let (n, m) = (x.len(), u.len());
        let h = self.eps;
        for j in 0..n + m {
            self.xp.copy_from_slice(x);
            self.up.copy_from_slice(u);
            if j < n {
                self.xp[j] += h;
            } else {
                self.up[j - n] += h;
            }
            self.model.step(&self.xp, &self.up, &mut self.fp)?;
            if j < n {
                self.xp[j] -= 2.0 * h;
            } else {
                self.up[j - n] -= 2.0 * h;
            }
            self.model.step(&self.xp, &self.up, &mut self.fm)?;
            for r in 0..n {
                let d = (self.fp[r] - self.fm[r]) / (2.0 * h);
                if j < n {
                    fx[(r, j)] = d;
                } else {
                    fu[(r, j - n)] = d;
                }
            }
        }
        Ok(())
    }

    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> Result<()> {
        let (n, m) = (x.len(), u.len());
        let h = self.eps;
        for i in 0..n + m {
            let g = (self.shifted_cost(x, u, i, h, i, 0.0)? - self.shifted_cost(x, u, i, -h, i, 0.0)?) / (2.0 * h);
            if i < n {
                d.lx[i] = g;
            } else {
                d.lu[i - n] = g;
            }
        }
        let h = self.hessian_eps;
        let c0 = self.shifted_cost(x, u, 0, 0.0, 0, 0.0)?;
        for i in 0..n + m {
            for j in i..n + m {
                let hij = if i == j {
                    (self.shifted_cost(x, u, i, h, i, 0.0)? - 2.0 * c0 + self.shifted_cost(x, u, i, -h, i, 0.0)?)
                        / (h * h)
                } else {
                    (self.shifted_cost(x, u, i, h, j, h)?
                        - self.shifted_cost(x, u, i, h, j, -h)?
                        - self.shifted_cost(x, u, i, -h, j, h)?
                        + self.shifted_cost(x, u, i, -h, j, -h)?)
                        / (4.0 * h * h)
                };
                match (i < n, j < n) {
                    (true, true) => {
                        d.lxx[(i, j)] = hij;
                        d.lxx[(j, i)] = hij;
                    }
                    (true, false) => d.lux[(j - n, i)] = hij,
                    (false, false) => {
                        d.luu[(i - n, j - n)] = hij;
                        d.luu[(j - n, i - n)] = hij;
                    }
                    (false, true) => d.lux[(i - n, j)] = hij,
                }
            }
        }
        Ok(())
    }
}

/// A [`DynamicsModel`] backed by a copy of an environment: `step(s, a)` puts the copy into
/// state `s` with [`Env::set_state`] and steps it. The environment's own reward is the
/// model's reward; `done` is the environment's `terminated` (time limits are ignored, as
/// they are no part of the MDP).
pub struct SimulatorModel {
    env: Box<dyn Env>,
    action_space: Space,
    state_dim: usize,
    action: Action,
    obs: Vec<f32>,
}

impl SimulatorModel {
    /// A model from a copy of `env` (taken with [`Env::boxed_clone`]); errors if the
    /// environment cannot be copied or does not expose its state.
    pub fn from_env(env: &dyn Env) -> Result<Self> {
        let copy = env.boxed_clone().ok_or_else(|| CoreError::Unsupported {
            env: env.spec().id.clone(),
            what: "copying the environment (boxed_clone), needed by a simulator model".into(),
        })?;
        Self::new(copy)
    }

    /// A model that owns `env` (already a private copy); resets it once and checks that
    /// it exposes its state.
    pub fn new(mut env: Box<dyn Env>) -> Result<Self> {
        let id = env.spec().id.clone();
        let mut obs = vec![0.0; env.observation_space().flat_dim()];
        let state = match env.state() {
            Some(s) => s,
            None => {
                env.reset_into(Some(0), &mut obs)?;
                env.state().ok_or_else(|| CoreError::Unsupported {
                    env: id.clone(),
                    what: "reading the physical state (state()), needed by a simulator model".into(),
                })?
            }
        };
        let action_space = env.action_space().clone();
        let action = match &action_space {
            Space::Discrete(_) => Action::Discrete(0),
            Space::Box(b) => Action::Continuous(vec![0.0; b.dim()]),
            other => {
                return Err(CoreError::Unsupported { env: id, what: format!("planning with a {other} action space") });
            }
        };
        // Probe set_state so an unsupported simulator fails here, not mid-plan.
        env.set_state(&state, &mut obs)?;
        Ok(Self { env, action_space, state_dim: state.len(), action, obs })
    }

    /// The environment inside.
    pub fn env(&self) -> &dyn Env {
        self.env.as_ref()
    }

    fn load_action(&mut self, action: &[f64]) -> Result<()> {
        match &mut self.action {
            Action::Discrete(a) => {
                let n = self.action_space.n().unwrap_or(0);
                let v = action.first().copied().unwrap_or(f64::NAN);
                if !(v >= 0.0 && v.fract() == 0.0 && (v as usize) < n) {
                    return Err(CoreError::InvalidArgument(format!(
                        "{}: discrete model action {v} is not an index in 0..{n}",
                        self.env.spec().id
                    )));
                }
                *a = v as usize;
            }
            Action::Continuous(v) => {
                if action.len() != v.len() {
                    return Err(CoreError::Shape(format!(
                        "{}: model action has {} values, the action space {}",
                        self.env.spec().id,
                        action.len(),
                        v.len()
                    )));
                }
                v.iter_mut().zip(action).for_each(|(o, a)| *o = *a as f32);
            }
            _ => {}
        }
        Ok(())
    }
}

impl DynamicsModel for SimulatorModel {
    fn state_dim(&self) -> usize {
        self.state_dim
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition> {
        self.load_action(action)?;
        self.env.set_state(state, &mut self.obs)?;
        let outcome = match self.env.step_into(&self.action, &mut self.obs) {
            Ok(o) => o,
            // A wrapper (time limit, "step after done" guard) may refuse further steps:
            // start a fresh episode and retry from the same state.
            Err(_) => {
                self.env.reset_into(None, &mut self.obs)?;
                self.env.set_state(state, &mut self.obs)?;
                self.env.step_into(&self.action, &mut self.obs)?
            }
        };
        let s = self.env.state().ok_or_else(|| CoreError::Unsupported {
            env: self.env.spec().id.clone(),
            what: "reading the physical state (state())".into(),
        })?;
        if s.len() != next_state.len() {
            return Err(CoreError::Shape(format!(
                "{}: state has {} values, the model buffer {}",
                self.env.spec().id,
                s.len(),
                next_state.len()
            )));
        }
        next_state.copy_from_slice(&s);
        Ok(Transition { reward: outcome.reward, done: outcome.terminated })
    }
}
