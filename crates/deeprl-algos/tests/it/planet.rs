//! PlaNet (notes §10.4): it refuses what it cannot learn from, and with a fixed seed it learns to
//! reach a goal seen only through 32×32 grey frames.

use crate::common;

use std::time::Instant;

use common::{one_thread, quiet};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::model_based::{Planet, PlanetConfig};
use deeprl_envs::registry::{EnvOptions, make_with_options};

/// The point-mass reach task as images: Navigation2D's point inside walls at ±0.5, drawn as a
/// disc of radius 32 (of the 256-pixel render) so a 16×16 frame shows it, goal at (0.25, 0.25).
fn reach_from_pixels() -> Box<dyn deeprl_core::Env> {
    let options = EnvOptions::from_pairs(&[("pixels", "16"), ("marker", "32"), ("arena", "0.5")]).unwrap();
    make_with_options("Navigation2D-v0", &options).unwrap()
}

#[test]
fn planet_refuses_state_observations_and_unbounded_or_discrete_actions() {
    let err = Planet::new(PlanetConfig::default(), deeprl_envs::make("Pendulum-v1").unwrap(), 0).unwrap_err();
    assert!(err.to_string().contains("--option pixels=32"), "{err}");
    let options = EnvOptions::from_pairs(&[("pixels", "16")]).unwrap();
    let cartpole = make_with_options("CartPole-v1", &options).unwrap();
    let err = Planet::new(PlanetConfig::default(), cartpole, 0).unwrap_err();
    assert!(err.to_string().contains("bounded Box actions"), "{err}");
    let err = Planet::new(PlanetConfig { sequence_length: 1, ..Default::default() }, reach_from_pixels(), 0);
    assert!(err.unwrap_err().to_string().contains("sequence_length"));
}

#[test]
fn planet_reaches_a_goal_it_sees_only_in_pixels() {
    one_thread();
    let steps: u64 = std::env::var("PLANET_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(2_000);
    let seed: u64 = std::env::var("PLANET_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    // The zoo preset for Navigation2D-v0.
    let config = PlanetConfig {
        action_repeat: 2,
        sequence_length: 16,
        learning_rate: 3e-3,
        updates_per_episode: 200,
        ..Default::default()
    };
    let mut agent = Planet::new(config, reach_from_pixels(), seed).unwrap();
    let start = Instant::now();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let train_secs = start.elapsed().as_secs_f64();
    let mut env = reach_from_pixels();
    let report = evaluate_agent(env.as_mut(), &mut agent, 3, 10_001).unwrap();
    eprintln!(
        "planet reach-from-pixels {steps} steps seed {seed}: train {train_secs:.1} s, eval {:.1} ± {:.1} {:?} ({} updates)",
        report.mean,
        report.std,
        report.returns,
        agent.updates()
    );
    // Standing still at the start scores −35.4 (100 steps at distance 0.354); uniform random
    // actions −42.0 ± 17.5 (`deeprl env Navigation2D-v0 -o arena=0.5 --episodes 20`); walking
    // straight to the goal and staying about −1.
    // Seed 0 measured −8.1 ± 8.3 (−0.9, −3.8, −19.7: two of three reach the goal) in 116 s.
    assert!(report.mean >= -20.0, "PlaNet reach-from-pixels evaluation {} after {steps} steps", report.mean);
    // The open-loop picture: the model's frames against the episode's, filtered then imagined.
    // Measured (seed 0): the 15 imagined frames' squared error 0.0074 against 0.0134 for a
    // blank frame of the background (the point left out); the 5 filtered ones, at the start
    // of the episode where the data are thinnest, 0.0155 (blurred).
    let prediction = agent.open_loop().unwrap().expect("a finished episode");
    let frames = prediction.truth.len() / 256;
    let blank: Vec<f64> = prediction
        .truth
        .chunks_exact(256)
        .map(|f| {
            let mut sorted = f.to_vec();
            sorted.sort_by(f32::total_cmp);
            let background = sorted[128];
            f.iter().map(|v| f64::from(v - background).powi(2)).sum::<f64>() / 256.0
        })
        .collect();
    let err = &prediction.squared_error;
    assert!(frames > 5 && err.len() == frames, "{frames} frames, {} errors", err.len());
    let (imagined, blank) = (mean(&err[5..]), mean(&blank[5..]));
    eprintln!(
        "open loop: imagined {imagined:.5}, a blank background frame {blank:.5}, filtered {:.5}",
        mean(&err[..5])
    );
    assert!(imagined < 0.8 * blank, "imagined frames {imagined} against a blank frame's {blank}");
    let dir = std::env::temp_dir().join(format!("deeprl-planet-open-loop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    assert!(agent.write_open_loop(&dir).unwrap(), "square frames give a picture");
    let png = image::open(dir.join("open_loop.png")).unwrap();
    // The frames of 16 + 2 pixels, two rows, each pixel 4 × 4.
    assert_eq!((png.width() as usize, png.height()), (frames * 18 * 4, 2 * 18 * 4));
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("open_loop.json")).unwrap()).unwrap();
    assert_eq!(json["context"], 5);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}
