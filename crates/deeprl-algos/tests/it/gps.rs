//! Guided policy search and PLATO (notes §11.3): on the linear-quadratic task GPS's distilled
//! linear policy's cost matches LQR's on the same noisy episodes; on Pendulum-v1 GPS's neural
//! policy reproduces its guiding swing-ups from its training conditions and PLATO's swings up
//! from fresh starts acting alone; config refusals and the checkpoint round trips.

use crate::common;

use common::{check_rejects_discrete_actions, one_thread, quiet};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::model_based::{Gps, GpsConfig, Plato, PlatoConfig};
use deeprl_core::{Action, Env};

fn lq_env() -> Box<dyn Env> {
    deeprl_envs::make("LinearGaussian-v0").unwrap()
}

fn lq_config() -> GpsConfig {
    // The zoo preset (zoo/gps.toml).
    GpsConfig { policy_hidden: vec![], learning_rate: 1e-2, epochs: 50, surrogate_gains: false, ..GpsConfig::default() }
}

/// Mean return of `act(t, obs, state)` over the episodes of `seeds` on `LinearGaussian-v0`
/// (process noise on: both controllers see the same noise draws).
/// A controller `(t, observation, state) -> action`.
type Controller<'a> = dyn FnMut(usize, &[f32], &[f64]) -> Vec<f32> + 'a;

fn lq_return(seeds: std::ops::Range<u64>, act: &mut Controller<'_>) -> f64 {
    let mut env = lq_env();
    let mut total = 0.0;
    for seed in seeds.clone() {
        let mut obs = env.reset(Some(seed)).unwrap();
        for t in 0.. {
            let state = env.state().unwrap();
            let step = env.step(&Action::Continuous(act(t, &obs, &state))).unwrap();
            total += step.reward;
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    total / seeds.count() as f64
}

#[test]
fn gps_on_the_linear_quadratic_task_matches_the_lqr_cost() {
    one_thread();
    let steps = 16_000;
    let mut agent = Gps::new(lq_config(), lq_env(), 0).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let lqr = deeprl_algos::planning::linear_gaussian_model().unwrap().lqr_problem(100, None).unwrap().solve().unwrap();
    let lqr_return = lq_return(1000..1030, &mut |t, _, x| lqr.control(t, x).iter().map(|v| *v as f32).collect());
    let gps_return = lq_return(1000..1030, &mut |_, obs, _| match agent.act(obs, true).unwrap() {
        Action::Continuous(a) => a,
        other => panic!("{other:?}"),
    });
    eprintln!("LQ task: GPS {gps_return:.3}, LQR {lqr_return:.3} after {} iterations", agent.iterations());
    assert!(gps_return >= 1.005 * lqr_return, "GPS {gps_return} against LQR {lqr_return}");
}

fn pendulum() -> Box<dyn Env> {
    deeprl_envs::make("Pendulum-v1").unwrap()
}

/// GPS's policy acting alone from its training conditions reproduces its guiding trajectories,
/// and swings up from most fresh starts too (BENCHMARKS.md).
#[test]
fn gps_distils_the_pendulum_swing_up_from_its_training_conditions() {
    one_thread();
    let steps = 64_000;
    let mut agent = Gps::new(GpsConfig::default(), pendulum(), 0).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let mut env = pendulum();
    let mut returns = Vec::new();
    for start in agent.conditions().to_vec() {
        let mut obs = env.reset(Some(0)).unwrap();
        env.set_state(&start, &mut obs).unwrap();
        let mut total = 0.0;
        loop {
            let step = env.step(&agent.act(&obs, true).unwrap()).unwrap();
            total += step.reward;
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        returns.push(total);
    }
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    eprintln!("GPS Pendulum-v1 from its conditions: {returns:.0?}, mean {mean:.1}");
    // Measured −183 (the trajectories' own returns); hanging still scores about −1,200.
    assert!(mean >= -250.0, "GPS policy from its training conditions: {returns:?}");
    let fresh = evaluate_agent(pendulum().as_mut(), &mut agent, 10, 10_001).unwrap();
    eprintln!("GPS Pendulum-v1 from fresh starts: {:.1} ± {:.1}", fresh.mean, fresh.std);
    // Measured −182 (seeds 1 and 2 in BENCHMARKS.md); 8 independently planned conditions gave −284.
    assert!(fresh.mean >= -300.0, "GPS policy from fresh starts: {}", fresh.mean);
}

#[test]
fn plato_learns_the_pendulum_swing_up_acting_alone() {
    one_thread();
    let steps = 4_000;
    let mut agent = Plato::new(PlatoConfig::default(), pendulum(), 0).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    assert_eq!(agent.labels(), 4_000, "one teacher label per step");
    let mut env = pendulum();
    let report = evaluate_agent(env.as_mut(), &mut agent, 10, 10_001).unwrap();
    eprintln!("PLATO Pendulum-v1 {steps} steps: the policy alone {:.1} ± {:.1}", report.mean, report.std);
    // Measured about −215 on seed 0 (−167 and −213 on seeds 1 and 2; a random policy −1,200).
    assert!(report.mean >= -250.0, "PLATO Pendulum-v1 evaluation {}", report.mean);
}

#[test]
fn gps_and_plato_refuse_bad_settings_and_round_trip_their_checkpoints() {
    one_thread();
    check_rejects_discrete_actions("gps", |env| Gps::new(GpsConfig::default(), env, 0));
    check_rejects_discrete_actions("plato", |env| Plato::new(PlatoConfig::default(), env, 0));
    for (config, key) in [
        (GpsConfig { conditions: 0, ..GpsConfig::default() }, "conditions"),
        (GpsConfig { rho_growth: 0.5, ..GpsConfig::default() }, "rho_growth"),
        (GpsConfig { sample_std: f64::NAN, ..GpsConfig::default() }, "sample_std"),
    ] {
        let err = Gps::new(config, pendulum(), 0).err().expect("refused").to_string();
        assert!(err.contains(key), "{key}: {err}");
    }
    let err = Plato::new(PlatoConfig { kl_weight: -1.0, ..PlatoConfig::default() }, pendulum(), 0).err();
    assert!(err.expect("refused").to_string().contains("kl_weight"));
    let dir = std::env::temp_dir().join(format!("deeprl-gps-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let small =
        GpsConfig { conditions: 2, ilqr_iterations: 2, init_mpc_horizon: 10, samples: 1, epochs: 1, ..lq_config() };
    let mut gps = Gps::new(small, lq_env(), 4).unwrap();
    gps.learn(300, &mut quiet(300)).unwrap();
    gps.save(&dir).unwrap();
    let mut loaded = Gps::load(&dir, lq_env()).unwrap();
    let obs = [0.3f32, -0.9];
    assert_eq!(loaded.act(&obs, true).unwrap(), gps.act(&obs, true).unwrap());
    assert_eq!((loaded.iterations(), loaded.conditions()), (gps.iterations(), gps.conditions()));
    assert!(gps.act(&[0.0; 3], true).is_err(), "a wrong observation width is refused");
    assert!(Plato::load(&dir, pendulum()).is_err(), "a GPS checkpoint is not PLATO's");
    std::fs::remove_dir_all(&dir).unwrap();
    let small = PlatoConfig { fit_every: 50, mpc_horizon: 10, mpc_iterations: 2, epochs: 1, ..PlatoConfig::default() };
    let mut plato = Plato::new(small, pendulum(), 2).unwrap();
    plato.learn(120, &mut quiet(120)).unwrap();
    plato.save(&dir).unwrap();
    let mut loaded = Plato::load(&dir, pendulum()).unwrap();
    let obs = [0.3f32, -0.9, 0.5];
    assert_eq!(loaded.act(&obs, true).unwrap(), plato.act(&obs, true).unwrap());
    assert_eq!(loaded.labels(), 120);
    std::fs::remove_dir_all(&dir).unwrap();
}
