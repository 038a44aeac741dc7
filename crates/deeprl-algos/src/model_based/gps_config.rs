//! Settings of guided policy search ([`super::gps`]).

use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;

/// Hyperparameters of [`Gps`](super::gps::Gps); the defaults learn Pendulum-v1's swing-up (BENCHMARKS.md,
/// `deeprl bench model-based`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpsConfig {
    /// Step budget when the command line gives none (the policy's own episodes, one per
    /// condition per iteration).
    pub total_steps: u64,
    /// Training conditions (start states).
    pub conditions: usize,
    /// Steps of each trajectory; 0 takes the environment's episode length.
    pub horizon: usize,
    /// iLQR iterations per condition per GPS iteration.
    pub ilqr_iterations: usize,
    /// Planning horizon of the iLQR-MPC run that gives each condition its first trajectory
    /// (0: a full-horizon iLQR solve with random restarts instead). On Pendulum-v1 a
    /// 200-step iLQR solve stays in a local optimum that never swings up (cost 860–990 from
    /// every start tried, with up to 8 restarts), where MPC's receding 40-step plans swing up
    /// (120–240) and full-horizon iLQR then keeps and refines that trajectory.
    pub init_mpc_horizon: usize,
    /// `λ` of the first trajectories' pull towards the policy fitted on the conditions before
    /// (0: each condition planned on its own). On Pendulum-v1 independent first trajectories
    /// swing up in contradicting directions, and with 16 conditions the regression never fitted
    /// them (loss 0.5–0.7; fresh-start evaluation about −1,150 on seeds 0 and 1); with the pull,
    /// −247 / −309 / −206 on seeds 0–2 (24 conditions: −265 / −765 / −214).
    pub init_kl_weight: f64,
    /// Random restarts of the first solve of each condition (it finds local optima).
    pub restarts: usize,
    /// The penalty weight `ρ` of the first iteration.
    pub rho_init: f64,
    /// Factor by which `ρ` grows each iteration.
    pub rho_growth: f64,
    /// Largest `ρ`.
    pub rho_max: f64,
    /// Noisy rollouts of each condition's local controller `û_t + K_t (x − x̂_t)` (in the
    /// model) whose states join the regression.
    pub samples: usize,
    /// Standard deviation of the Gaussian noise on those rollouts' actions. On Pendulum-v1
    /// (seed 0) 0.1–0.2 gave the policy the trajectories' returns from every condition (0
    /// gave it −230 to −390 from half of them); 0.3 pushed rollouts round the other way, and
    /// their labels contradicted the rest (regression loss 0.4, the policy never swung up).
    pub sample_std: f64,
    /// Label the noisy rollouts with the feedback gains of the penalised problem (`true`) or
    /// of the task's cost alone. The penalised gains tend to the policy's own as `ρ` grows, so
    /// those rows confirm the policy: on the LQ task that settles 40% above the optimal cost
    /// (the task's gains reach LQR's to 0.1%); on Pendulum-v1 they are what lets the policy
    /// reproduce the swing-ups (seeds 0/1, fresh starts: −236 / −412 against −620 / −958 with
    /// the task's gains, which overcorrect).
    pub surrogate_gains: bool,
    /// Hidden widths of the policy (empty: a linear policy).
    pub policy_hidden: Vec<usize>,
    /// Adam learning rate of the policy.
    pub learning_rate: f64,
    /// Regression passes over the conditions' states per iteration.
    pub epochs: usize,
    /// Regression minibatch.
    pub batch_size: usize,
    /// Policy layers the regression leaves as they are (`["policy.0"]`, or the whole
    /// `"policy"`), for fine-tuning a transferred policy (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
}

impl Default for GpsConfig {
    fn default() -> Self {
        Self {
            total_steps: 64_000,
            conditions: 16,
            horizon: 0,
            ilqr_iterations: 30,
            init_mpc_horizon: 40,
            init_kl_weight: 1.0,
            restarts: 4,
            rho_init: 0.1,
            rho_growth: 1.5,
            rho_max: 100.0,
            samples: 4,
            sample_std: 0.2,
            surrogate_gains: true,
            policy_hidden: vec![64, 64],
            learning_rate: 1e-3,
            epochs: 20,
            batch_size: 64,
            frozen_layers: Vec::new(),
        }
    }
}

impl AlgoConfig for GpsConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("conditions", self.conditions),
            ("ilqr_iterations", self.ilqr_iterations),
            ("epochs", self.epochs),
            ("batch_size", self.batch_size),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if !(self.init_kl_weight.is_finite() && self.init_kl_weight >= 0.0) {
            return Err(format!("init_kl_weight must be finite and ≥ 0, got {}", self.init_kl_weight));
        }
        for (name, v) in [("rho_init", self.rho_init), ("rho_max", self.rho_max), ("learning_rate", self.learning_rate)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        if !(self.rho_growth.is_finite() && self.rho_growth >= 1.0) {
            return Err(format!("rho_growth must be finite and ≥ 1, got {}", self.rho_growth));
        }
        if !(self.sample_std.is_finite() && self.sample_std >= 0.0) {
            return Err(format!("sample_std must be finite and ≥ 0, got {}", self.sample_std));
        }
        if self.policy_hidden.contains(&0) {
            return Err("policy_hidden widths must be at least 1".into());
        }
        Ok(())
    }
}
