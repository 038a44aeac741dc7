//! What guided policy search and PLATO share (notes §11.3): a known model of the environment
//! for iLQR, the map from a model state to the observation the policy sees, the cost a
//! trajectory optimiser pays for straying from the policy, and the policy itself, distilled by
//! regression onto the optimiser's controls.
//!
//! The straying cost is the notes' augmented Lagrangian term
//! `λ_tᵀ(π_θ(x_t) − u_t) + ρ/2 ‖π_θ(x_t) − u_t‖²` (§11.3) — with `λ = 0` it is PLATO's KL to a
//! Gaussian policy of fixed covariance, `ρ/2 ‖u − π_θ(x)‖²` (§11.3.1). iLQR sees it through its
//! Gauss-Newton derivatives: the policy is linearised, `π(x + δx) ≈ π(x) + J δx` with `J` by
//! central differences, and its curvature dropped.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Space};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};

use crate::harness::{HarnessError, Result};
use crate::nets::actor_critic::shuffle;
use crate::nets::critic;
use crate::planning::{
    CostDerivatives, DifferentiableDynamics, DynamicsModel, FiniteDifference, LinearQuadraticModel, Mat,
    SimulatorModel, Transition,
};

/// The environment's own dynamics as iLQR's model: the exact linear model on
/// `LinearGaussian-v0` (its process noise would make finite differences meaningless), a copy
/// of the simulator with finite-difference derivatives elsewhere (as `deeprl plan ilqr`).
pub enum KnownDynamics {
    /// `x' = A x + B u` with quadratic cost.
    Linear(Box<LinearQuadraticModel>),
    /// A private copy of the environment, stepped from any state.
    Simulator(Box<FiniteDifference<SimulatorModel>>),
}

impl KnownDynamics {
    /// The model of `env` (which must expose and accept its physical state).
    pub fn of(env: &dyn Env, algo: &str) -> Result<Self> {
        let id = &env.spec().id;
        let unsupported = |e: deeprl_core::CoreError| {
            HarnessError::InvalidArgument(format!("{algo} plans with the environment's own dynamics: {e}"))
        };
        if id == "LinearGaussian-v0" {
            return Ok(Self::Linear(Box::new(crate::planning::linear_gaussian_model().map_err(unsupported)?)));
        }
        let simulator = SimulatorModel::from_env(env).map_err(unsupported)?;
        Ok(Self::Simulator(Box::new(FiniteDifference::new(simulator))))
    }

    fn inner(&mut self) -> &mut dyn DifferentiableDynamics {
        match self {
            Self::Linear(m) => m.as_mut(),
            Self::Simulator(m) => m.as_mut(),
        }
    }
}

impl DynamicsModel for KnownDynamics {
    fn state_dim(&self) -> usize {
        match self {
            Self::Linear(m) => m.state_dim(),
            Self::Simulator(m) => m.state_dim(),
        }
    }
    fn action_space(&self) -> &Space {
        match self {
            Self::Linear(m) => m.action_space(),
            Self::Simulator(m) => m.action_space(),
        }
    }
    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> deeprl_core::Result<Transition> {
        self.inner().step(state, action, next_state)
    }
}

impl DifferentiableDynamics for KnownDynamics {
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> deeprl_core::Result<()> {
        self.inner().dynamics_jacobians(x, u, fx, fu)
    }
    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> deeprl_core::Result<()> {
        self.inner().cost_derivatives(x, u, d)
    }
}

/// The action box of `env` for a learner named `algo`: its bounds as the policy clamps them
/// (infinite where unbounded) and, when every coordinate is bounded, as iLQR's control limits.
/// Errors unless observations and actions are `Box`es.
#[allow(clippy::type_complexity)]
pub fn action_box(env: &dyn Env, algo: &str) -> Result<(Vec<f32>, Vec<f32>, Option<(Vec<f64>, Vec<f64>)>)> {
    let id = &env.spec().id;
    if env.observation_space().as_box().is_none() {
        return Err(HarnessError::InvalidArgument(format!(
            "{algo} needs Box observations; {id} has {}",
            env.observation_space()
        )));
    }
    let Space::Box(b) = env.action_space() else {
        return Err(HarnessError::InvalidArgument(format!(
            "{algo} needs Box actions; {id} has {}",
            env.action_space()
        )));
    };
    let bounds = b
        .is_bounded()
        .then(|| (b.low.iter().map(|v| f64::from(*v)).collect(), b.high.iter().map(|v| f64::from(*v)).collect()));
    Ok((b.low.clone(), b.high.clone(), bounds))
}

/// `o(x)`: the observation the environment shows in physical state `x` (a private copy of it,
/// put into the state).
pub struct StateObserver {
    env: Box<dyn Env>,
}

impl StateObserver {
    /// An observer over a copy of `env`.
    pub fn of(env: &dyn Env, algo: &str) -> Result<Self> {
        let env = env.boxed_clone().ok_or_else(|| {
            HarnessError::InvalidArgument(format!("{algo} needs an environment it can copy ({})", env.spec().id))
        })?;
        Ok(Self { env })
    }

    /// Writes `o(x)` into `obs`.
    pub fn observe(&mut self, x: &[f64], obs: &mut [f32]) -> Result<()> {
        Ok(self.env.set_state(x, obs)?)
    }
}

/// The global policy `π_θ(o)`: an MLP with a linear output (no hidden layers: a linear policy),
/// clamped into the action box when it acts, trained by regression.
pub struct DistilledPolicy {
    net: FastMlp,
    adam: fast::Adam,
    /// Layers the regression leaves as they are (`frozen_layers`, for fine-tuning).
    frozen: critic::FrozenLayers,
    ws: Workspace,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl DistilledPolicy {
    /// A fresh policy from `obs_dim` observations to the `low`/`high` action box.
    pub fn new(
        obs_dim: usize,
        hidden: &[usize],
        low: Vec<f32>,
        high: Vec<f32>,
        lr: f64,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        Self::with_frozen(obs_dim, hidden, (low, high), lr, &[], rng)
    }

    /// [`new`](Self::new) with the layers `frozen` (`["policy.0"]`) left as they are by
    /// [`fit`](Self::fit), for fine-tuning a transferred policy (notes §15.1).
    pub fn with_frozen(
        obs_dim: usize,
        hidden: &[usize],
        (low, high): (Vec<f32>, Vec<f32>),
        lr: f64,
        frozen: &[String],
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let cfg = critic::relu_mlp(obs_dim, hidden, low.len(), Activation::Identity);
        let net = critic::build_net(&cfg, "policy", rng)?;
        let adam = fast::Adam::new(net.num_params(), AdamConfig { lr, ..AdamConfig::default() })
            .map_err(|e| HarnessError::algorithm("policy Adam", e))?;
        let frozen = critic::FrozenLayers::new(frozen, &[("policy", &net)])?;
        Ok(Self { ws: critic::workspace(&net, 1, "policy")?, net, adam, frozen, low, high })
    }

    /// The network.
    pub fn net(&self) -> &FastMlp {
        &self.net
    }

    /// The network, mutable (loading a checkpoint).
    pub fn net_mut(&mut self) -> &mut FastMlp {
        &mut self.net
    }

    /// Its optimiser.
    pub fn adam(&self) -> &fast::Adam {
        &self.adam
    }

    /// Its optimiser, mutable (loading a checkpoint).
    pub fn adam_mut(&mut self) -> &mut fast::Adam {
        &mut self.adam
    }

    /// `π_θ(o)`, unclamped.
    pub fn mean(&mut self, obs: &[f32]) -> Result<&[f32]> {
        critic::forward(&self.net, obs, 1, &mut self.ws, "policy")
    }

    /// The action for `obs` in the box, into `out`.
    pub fn act(&mut self, obs: &[f32], out: &mut [f32]) -> Result<()> {
        let mean = critic::forward(&self.net, obs, 1, &mut self.ws, "policy")?;
        for (j, o) in out.iter_mut().enumerate() {
            *o = mean[j].clamp(self.low[j], self.high[j]);
        }
        Ok(())
    }

    /// The agent's action for `obs` (`algo` on `env_id` names a wrong observation width).
    pub fn act_on(&mut self, obs: &[f32], algo: &str, env_id: &str) -> Result<deeprl_core::Action> {
        let want = self.net.input_dim();
        if obs.len() != want {
            return Err(HarnessError::InvalidArgument(format!(
                "{algo}: observation of {} values, the policy expects {want} ({env_id})",
                obs.len()
            )));
        }
        let mut action = vec![0.0f32; self.low.len()];
        self.act(obs, &mut action)?;
        Ok(deeprl_core::Action::Continuous(action))
    }

    /// `epochs` passes of minibatch Adam on `mean ‖π_θ(o_i) − y_i‖²` over the rows of `obs`
    /// and `targets`, shuffled by `rng`; returns the last epoch's mean loss.
    pub fn fit(&mut self, obs: &[f32], targets: &[f32], epochs: usize, batch: usize, rng: &mut DeepRng) -> Result<f64> {
        let (d, m) = (self.net.input_dim(), self.net.output_dim());
        let rows = obs.len() / d.max(1);
        if rows == 0 || obs.len() != rows * d || targets.len() != rows * m {
            return Err(HarnessError::InvalidArgument(format!(
                "policy regression on {} observation and {} target values for {d} inputs and {m} outputs",
                obs.len(),
                targets.len()
            )));
        }
        let batch = batch.min(rows);
        let mut ws = critic::workspace(&self.net, batch, "policy")?;
        let (mut x, mut y) = (vec![0.0f32; batch * d], vec![0.0f32; batch * m]);
        let (mut grad_out, mut grads) = (vec![0.0f32; batch * m], self.net.zero_grads());
        let mut order: Vec<usize> = (0..rows).collect();
        let mut last = 0.0;
        for _ in 0..epochs {
            shuffle(&mut order, rng);
            let (mut sum, mut count) = (0.0, 0usize);
            for chunk in order.chunks_exact(batch) {
                for (r, &i) in chunk.iter().enumerate() {
                    x[r * d..(r + 1) * d].copy_from_slice(&obs[i * d..(i + 1) * d]);
                    y[r * m..(r + 1) * m].copy_from_slice(&targets[i * m..(i + 1) * m]);
                }
                let out = critic::forward(&self.net, &x, batch, &mut ws, "policy")?;
                sum += critic::mse_and_grad(out, &y, 1.0, &mut grad_out);
                count += 1;
                critic::backward(&self.net, &mut ws, &grad_out, &mut grads, "policy")?;
                self.frozen.zero(0, &mut grads);
                critic::adam_step(&mut self.adam, &mut self.net, &grads, "policy")?;
            }
            last = sum / count.max(1) as f64;
        }
        Ok(last)
    }
}

/// A model whose cost adds the straying term of the module docs: `reward = r(x, u) −
/// [λ_tᵀ(π(x) − u) + ρ/2 ‖π(x) − u‖²]`. With per-step multipliers (`duals`, `T × m`) the time
/// step rides along as one more state coordinate, `t' = t + 1`, so that iLQR, which knows
/// nothing of time, sees a time-varying cost; without them the cost is stationary.
pub struct PolicyPenalty<'a> {
    model: &'a mut KnownDynamics,
    observer: &'a mut StateObserver,
    policy: &'a mut DistilledPolicy,
    rho: f64,
    duals: Option<&'a [f64]>,
    n: usize,
    m: usize,
    obs: Vec<f32>,
    base: CostDerivatives,
    fx: Mat,
    fu: Mat,
    xp: Vec<f64>,
    jac: Vec<f64>,
    mean: Vec<f64>,
}

/// Step of the central differences that give the policy's Jacobian (the network is f32).
const JACOBIAN_STEP: f64 = 1e-3;

impl<'a> PolicyPenalty<'a> {
    /// The penalised model; `duals`, if given, holds `λ_t` for `t < T` and adds the time
    /// coordinate.
    pub fn new(
        model: &'a mut KnownDynamics,
        observer: &'a mut StateObserver,
        policy: &'a mut DistilledPolicy,
        rho: f64,
        duals: Option<&'a [f64]>,
    ) -> Self {
        let (n, m) = (model.state_dim(), model.action_dim());
        let obs = vec![0.0; policy.net.input_dim()];
        let (base, fx, fu) = (CostDerivatives::zeros(n, m), Mat::zeros(n, n), Mat::zeros(n, m));
        Self {
            model,
            observer,
            policy,
            rho,
            duals,
            n,
            m,
            obs,
            base,
            fx,
            fu,
            xp: vec![0.0; n],
            jac: vec![0.0; m * n],
            mean: vec![0.0; m],
        }
    }

    /// The state dimension iLQR sees (one more with `duals`: the time step).
    pub fn planning_dim(&self) -> usize {
        self.n + usize::from(self.duals.is_some())
    }

    /// `λ_t` at the time coordinate of `state` (zero without duals).
    fn dual(&self, state: &[f64], j: usize) -> f64 {
        match self.duals {
            Some(l) => {
                let steps = l.len() / self.m;
                let t = (state[self.n].max(0.0) as usize).min(steps.saturating_sub(1));
                l[t * self.m + j]
            }
            None => 0.0,
        }
    }

    /// `π(o(x))` into `self.mean`.
    fn policy_mean(&mut self, x: &[f64]) -> Result<()> {
        self.observer.observe(x, &mut self.obs)?;
        let out = self.policy.mean(&self.obs)?;
        self.mean.iter_mut().zip(out).for_each(|(d, &v)| *d = f64::from(v));
        Ok(())
    }

    /// `J = ∂π(o(x))/∂x` (`m × n`, row-major) by central differences, into `self.jac`.
    fn policy_jacobian(&mut self, x: &[f64]) -> Result<()> {
        let n = self.n;
        for k in 0..n {
            self.xp.copy_from_slice(x);
            self.xp[k] += JACOBIAN_STEP;
            let xp = std::mem::take(&mut self.xp);
            self.policy_mean(&xp)?;
            let plus = self.mean.clone();
            let mut xm = xp;
            xm[k] -= 2.0 * JACOBIAN_STEP;
            self.policy_mean(&xm)?;
            self.xp = xm;
            for (j, (p, q)) in plus.iter().zip(&self.mean).enumerate() {
                self.jac[j * n + k] = (p - q) / (2.0 * JACOBIAN_STEP);
            }
        }
        Ok(())
    }
}

fn core_err(e: HarnessError) -> deeprl_core::CoreError {
    match e {
        HarnessError::Env(c) => c,
        other => deeprl_core::CoreError::InvalidArgument(other.to_string()),
    }
}

impl DynamicsModel for PolicyPenalty<'_> {
    fn state_dim(&self) -> usize {
        self.planning_dim()
    }
    fn action_space(&self) -> &Space {
        self.model.action_space()
    }
    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> deeprl_core::Result<Transition> {
        let n = self.n;
        let tr = self.model.step(&state[..n], action, &mut next_state[..n])?;
        if self.duals.is_some() {
            next_state[n] = state[n] + 1.0;
        }
        self.policy_mean(&state[..n]).map_err(core_err)?;
        let mut penalty = 0.0;
        for (j, &u) in action.iter().enumerate() {
            let e = self.mean[j] - u;
            penalty += self.dual(state, j) * e + 0.5 * self.rho * e * e;
        }
        Ok(Transition { reward: tr.reward - penalty, done: tr.done })
    }
}

impl DifferentiableDynamics for PolicyPenalty<'_> {
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> deeprl_core::Result<()> {
        let n = self.n;
        self.model.dynamics_jacobians(&x[..n], u, &mut self.fx, &mut self.fu)?;
        fx.fill_zero();
        fu.fill_zero();
        fx.set_block(0, 0, &self.fx);
        fu.set_block(0, 0, &self.fu);
        if self.duals.is_some() {
            fx[(n, n)] = 1.0;
        }
        Ok(())
    }

    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> deeprl_core::Result<()> {
        let (n, m, rho) = (self.n, self.m, self.rho);
        self.model.cost_derivatives(&x[..n], u, &mut self.base)?;
        self.policy_mean(&x[..n]).map_err(core_err)?;
        self.policy_jacobian(&x[..n]).map_err(core_err)?;
        d.lx.iter_mut().for_each(|v| *v = 0.0);
        d.lu.iter_mut().for_each(|v| *v = 0.0);
        d.lxx.fill_zero();
        d.luu.fill_zero();
        d.lux.fill_zero();
        d.lx[..n].copy_from_slice(&self.base.lx);
        d.lu.copy_from_slice(&self.base.lu);
        d.lxx.set_block(0, 0, &self.base.lxx);
        d.luu.copy_from(&self.base.luu);
        d.lux.set_block(0, 0, &self.base.lux);
        // Gauss-Newton terms of λᵀe + ρ/2 ‖e‖², e = π(x) − u, π linearised by J.
        let jac = &self.jac;
        for j in 0..m {
            let g = self.dual(x, j) + rho * (self.mean[j] - u[j]);
            d.lu[j] -= g;
            d.luu[(j, j)] += rho;
            for i in 0..n {
                d.lx[i] += jac[j * n + i] * g;
                d.lux[(j, i)] -= rho * jac[j * n + i];
                for k in 0..n {
                    d.lxx[(i, k)] += rho * jac[j * n + i] * jac[j * n + k];
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::SeedSequence;

    fn pendulum() -> Box<dyn Env> {
        deeprl_envs::registry::make_unwrapped("Pendulum-v1").unwrap()
    }

    /// The penalised cost's derivatives against central differences of its own `step` (the
    /// policy is linear, so Gauss-Newton is exact up to the pendulum's own finite differences).
    #[test]
    fn penalty_derivatives_match_finite_differences_of_the_penalised_cost() {
        let env = pendulum();
        let mut model = KnownDynamics::of(env.as_ref(), "test").unwrap();
        let mut observer = StateObserver::of(env.as_ref(), "test").unwrap();
        let mut rng = SeedSequence::new(3).rng("policy");
        let mut policy = DistilledPolicy::new(3, &[], vec![-2.0], vec![2.0], 1e-3, &mut rng).unwrap();
        let duals = [0.3, -0.7, 0.2];
        let mut penalised = PolicyPenalty::new(&mut model, &mut observer, &mut policy, 0.8, Some(&duals));
        assert_eq!(penalised.planning_dim(), 3);
        let (x, u) = ([0.7, -0.4, 1.0], [0.25]);
        let mut d = CostDerivatives::zeros(3, 1);
        penalised.cost_derivatives(&x, &u, &mut d).unwrap();
        let mut next = [0.0; 3];
        let mut cost = |x: &[f64], u: &[f64]| -penalised.step(x, u, &mut next).unwrap().reward;
        let h = 1e-4;
        for i in 0..2 {
            let (mut xp, mut xm) = (x, x);
            xp[i] += h;
            xm[i] -= h;
            let fd = (cost(&xp, &u) - cost(&xm, &u)) / (2.0 * h);
            assert!((fd - d.lx[i]).abs() < 2e-3 * (1.0 + fd.abs()), "l_x[{i}]: {} vs {fd}", d.lx[i]);
        }
        let fd_u = (cost(&x, &[u[0] + h]) - cost(&x, &[u[0] - h])) / (2.0 * h);
        assert!((fd_u - d.lu[0]).abs() < 2e-3 * (1.0 + fd_u.abs()), "l_u: {} vs {fd_u}", d.lu[0]);
        // The time coordinate: t = 1 reads λ_1, and t' = t + 1.
        let lu_t1 = d.lu[0];
        let c0 = cost(&[0.7, -0.4, 0.0], &u);
        let c1 = cost(&x, &u);
        let c2 = cost(&[0.7, -0.4, 2.0], &u);
        assert!(c0 != c1 && c1 != c2, "the multiplier follows the time coordinate");
        assert!(lu_t1.is_finite());
        penalised.step(&x, &u, &mut next).unwrap();
        assert_eq!(next[2], 2.0);
    }

    /// Regression recovers a linear map exactly enough, and the clamp holds the box.
    #[test]
    fn a_linear_policy_fits_a_linear_map_and_acts_inside_the_box() {
        let mut rng = SeedSequence::new(0).rng("policy");
        let mut policy = DistilledPolicy::new(2, &[], vec![-1.0], vec![1.0], 1e-2, &mut rng).unwrap();
        let obs: Vec<f32> = (0..400).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let targets: Vec<f32> = obs.chunks(2).map(|o| 0.5 * o[0] - 0.25 * o[1] + 0.1).collect();
        let loss = policy.fit(&obs, &targets, 300, 32, &mut rng).unwrap();
        assert!(loss < 1e-5, "loss {loss}");
        let mut a = [0.0f32];
        policy.act(&[0.4, 0.8], &mut a).unwrap();
        assert!((a[0] - 0.1).abs() < 1e-2, "{a:?}");
        policy.act(&[40.0, 0.0], &mut a).unwrap();
        assert_eq!(a[0], 1.0);
        assert!(policy.fit(&obs[..3], &targets, 1, 8, &mut rng).is_err());
    }
}
