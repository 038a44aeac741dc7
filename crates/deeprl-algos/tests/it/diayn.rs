//! DIAYN (notes §19.3): with no reward at all, the skills of a fixed-seed run on the U maze end
//! in distinct places and the discriminator tells them apart from the states they visit; the
//! skill reward is `log q(z|s) − log p(z)` of the discriminator; config checks and refusals.

use crate::common::{one_thread, quiet};

use deeprl_algos::continuous::{Diayn, DiaynConfig};
use deeprl_algos::harness::{Agent, AlgoConfig};
use deeprl_core::Env;

fn maze() -> Box<dyn Env> {
    deeprl_envs::make("PointMaze-v0").unwrap()
}

/// Deterministic rollouts of skill `z` on the plain maze: every visited state and the end points.
fn rollouts(agent: &mut Diayn, z: usize, episodes: u64) -> (Vec<f32>, Vec<[f32; 2]>) {
    agent.set_skill(z).unwrap();
    let mut env = maze();
    let (mut states, mut ends) = (Vec::new(), Vec::new());
    let mut obs = vec![0.0; 2];
    for e in 0..episodes {
        env.reset_into(Some(1000 + e), &mut obs).unwrap();
        loop {
            let action = agent.act(&obs, true).unwrap();
            let outcome = env.step_into(&action, &mut obs).unwrap();
            states.extend_from_slice(&obs);
            if outcome.terminated || outcome.truncated {
                break;
            }
        }
        ends.push([obs[0], obs[1]]);
    }
    (states, ends)
}

#[test]
fn diayn_skills_end_apart_and_the_discriminator_tells_them_apart() {
    one_thread();
    let config = DiaynConfig { skills: 4, ..DiaynConfig::default() };
    let mut agent = Diayn::new(config, maze(), 0).unwrap();
    agent.learn(12_000, &mut quiet(12_000)).unwrap();
    let mut centres = Vec::new();
    for z in 0..4 {
        let (states, ends) = rollouts(&mut agent, z, 3);
        // The discriminator, shown the states skill z visits, names z.
        let probs = agent.discriminate(&states).unwrap();
        let own: f32 = probs.chunks_exact(4).map(|p| p[z]).sum::<f32>() / (probs.len() / 4) as f32;
        assert!(own > 0.6, "skill {z}: mean q(z|s) {own} over its own states");
        let n = ends.len() as f32;
        centres.push([ends.iter().map(|e| e[0]).sum::<f32>() / n, ends.iter().map(|e| e[1]).sum::<f32>() / n]);
    }
    for a in 0..4 {
        for b in a + 1..4 {
            let d = ((centres[a][0] - centres[b][0]).powi(2) + (centres[a][1] - centres[b][1]).powi(2)).sqrt();
            assert!(d > 0.3, "skills {a} and {b} end {d} cells apart: {centres:?}");
        }
    }
}

#[test]
fn diayn_refuses_bad_configs_and_skills() {
    assert!(DiaynConfig { skills: 1, ..DiaynConfig::default() }.validate().is_err());
    let err = DiaynConfig { eval_skill: 4, ..DiaynConfig::default() }.validate().unwrap_err();
    assert!(err.contains("eval_skill"), "{err}");
    let mut agent = Diayn::new(DiaynConfig::default(), maze(), 0).unwrap();
    assert!(agent.set_skill(4).is_err());
    let err = Diayn::new(DiaynConfig::default(), deeprl_envs::make("CartPole-v1").unwrap(), 0).err().unwrap();
    assert!(err.to_string().to_lowercase().contains("box") || err.to_string().contains("continuous"), "{err}");
}
