//! Time per control step of each planner (run with `cargo bench -p deeprl-control --bench planning`).

use std::f64::consts::PI;
use std::time::Instant;

use deeprl_control::planning::lqr::{LqrProblem, LqrStage};
use deeprl_control::planning::models::{CartPoleSwingUp, PendulumModel};
use deeprl_control::planning::{
    Cem, CemOptions, FiniteDifference, IlqrMpc, IlqrOptions, Mat, Mcts, MctsOptions, Mpc, Mppi, MppiOptions,
    RandomShooting, RandomShootingOptions, SimulatorModel,
};
use deeprl_core::Result;

/// Runs `steps` closed-loop steps of `act` on `plant` dynamics and prints the mean time per step.
fn time_steps(label: &str, steps: usize, mut step: impl FnMut() -> Result<()>) -> Result<()> {
    let start = Instant::now();
    for _ in 0..steps {
        step()?;
    }
    let per = start.elapsed().as_secs_f64() / steps as f64;
    println!("{label:<58} {:>10.1} µs/step", per * 1e6);
    Ok(())
}

fn pendulum_sim() -> Result<SimulatorModel> {
    SimulatorModel::new(deeprl_envs::registry::make_unwrapped("Pendulum-v1")?)
}

fn main() -> Result<()> {
    let space = deeprl_core::Space::Box(deeprl_core::BoxSpace::uniform(-2.0, 2.0, &[1]));
    let mut plant = PendulumModel::new();
    let mut next = [0.0; 2];

    for (label, analytic) in [("analytic model", true), ("simulator model", false)] {
        let mut x = [PI, 0.0];
        let mut sim = pendulum_sim()?;
        let mut model = PendulumModel::new();
        let opts = RandomShootingOptions { horizon: 25, population: 400, seed: 0 };
        let mut mpc = Mpc::new(RandomShooting::new(&space, opts)?);
        time_steps(&format!("random shooting H=25 N=400, Pendulum, {label}"), 200, || {
            let u = if analytic { mpc.act(&mut model, &x)?[0] } else { mpc.act(&mut sim, &x)?[0] };
            deeprl_control::planning::DynamicsModel::step(&mut plant, &x, &[u], &mut next)?;
            x = next;
            Ok(())
        })?;

        let mut x = [PI, 0.0];
        let opts = CemOptions { horizon: 25, population: 100, iterations: 4, ..Default::default() };
        let mut mpc = Mpc::new(Cem::new(&space, opts)?);
        time_steps(&format!("CEM H=25 N=100 I=4, Pendulum, {label}"), 200, || {
            let u = if analytic { mpc.act(&mut model, &x)?[0] } else { mpc.act(&mut sim, &x)?[0] };
            deeprl_control::planning::DynamicsModel::step(&mut plant, &x, &[u], &mut next)?;
            x = next;
            Ok(())
        })?;

        let mut x = [PI, 0.0];
        let opts = MppiOptions { horizon: 25, samples: 400, ..Default::default() };
        let mut mpc = Mpc::new(Mppi::new(&space, opts)?);
        time_steps(&format!("MPPI H=25 K=400, Pendulum, {label}"), 200, || {
            let u = if analytic { mpc.act(&mut model, &x)?[0] } else { mpc.act(&mut sim, &x)?[0] };
            deeprl_control::planning::DynamicsModel::step(&mut plant, &x, &[u], &mut next)?;
            x = next;
            Ok(())
        })?;
    }

    let mut x = [PI, 0.0];
    let mut model = PendulumModel::new();
    let opts = IlqrOptions {
        horizon: 60,
        control_bounds: Some((vec![-2.0], vec![2.0])),
        restarts: 8,
        seed: 1,
        ..Default::default()
    };
    let mut mpc = IlqrMpc::new(2, 1, opts, 3)?;
    mpc.act(&mut model, &x)?;
    time_steps("iLQR-MPC H=60, 3 it/step, Pendulum, analytic derivatives", 200, || {
        let u = mpc.act(&mut model, &x)?[0];
        deeprl_control::planning::DynamicsModel::step(&mut plant, &x, &[u], &mut next)?;
        x = next;
        Ok(())
    })?;

    let mut cart = CartPoleSwingUp::new();
    let mut fd = FiniteDifference::new(CartPoleSwingUp::new());
    let mut xc = CartPoleSwingUp::hanging_down().to_vec();
    let mut nc = vec![0.0; 4];
    let opts = IlqrOptions {
        horizon: 80,
        control_bounds: Some((vec![-10.0], vec![10.0])),
        restarts: 8,
        seed: 1,
        ..Default::default()
    };
    let mut mpc = IlqrMpc::new(4, 1, opts, 3)?;
    mpc.act(&mut fd, &xc)?;
    time_steps("iLQR-MPC H=80, 3 it/step, cart-pole swing-up, FD derivatives", 300, || {
        let u = mpc.act(&mut fd, &xc)?[0];
        deeprl_control::planning::DynamicsModel::step(&mut cart, &xc, &[u], &mut nc)?;
        std::mem::swap(&mut xc, &mut nc);
        Ok(())
    })?;

    let mut env = deeprl_envs::make("CartPole-v1")?;
    let mut sim = SimulatorModel::new(deeprl_envs::registry::make_unwrapped("CartPole-v1")?)?;
    let opts = MctsOptions { simulations: 64, rollout_depth: 100, exploration: 20.0, discount: 1.0, seed: 0 };
    let mut mcts = Mcts::new(2, opts)?;
    env.reset(Some(0))?;
    time_steps("MCTS 64 simulations, rollout depth 100, CartPole simulator", 200, || {
        let x = env.state().unwrap_or_default();
        let a = mcts.plan(&mut sim, &x)?;
        let step = env.step(&deeprl_core::Action::Discrete(a))?;
        if step.terminated || step.truncated {
            env.reset(None)?;
        }
        Ok(())
    })?;

    let a = Mat::from_rows(&[&[1.0, 0.1], &[0.0, 1.0]])?;
    let mut f = Mat::zeros(2, 3);
    f.set_block(0, 0, &a);
    f.set_block(0, 2, &Mat::column(&[0.005, 0.1]));
    let stage = LqrStage {
        f_mat: f,
        f_vec: vec![0.0; 2],
        c_mat: Mat::diag(&[1.0, 1.0, 0.1]),
        c_vec: vec![0.0; 3],
        noise_cov: None,
    };
    let problem = LqrProblem::time_invariant(2, 1, stage, 1000)?;
    time_steps("LQR backward pass, T=1000, n=2, m=1 (per solve)", 50, || problem.solve().map(|_| ()))?;
    Ok(())
}
