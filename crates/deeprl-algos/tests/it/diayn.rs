//! DIAYN (notes §19.3): with no reward at all, the skills of a fixed-seed run on the U maze end
//! in distinct places and the discriminator tells them apart from the states they visit; a
//! registry run writes the skill map; config checks and refusals.

use crate::common::{one_thread, quiet};

use deeprl_algos::continuous::{Diayn, DiaynConfig};
use deeprl_algos::harness::{Agent, AlgoConfig, ProgressMode};
use deeprl_algos::registry::{TrainRequest, train_request};
use deeprl_core::Env;

fn maze() -> Box<dyn Env> {
    deeprl_envs::make("PointMaze-v0").unwrap()
}

#[test]
fn diayn_skills_end_apart_and_the_discriminator_tells_them_apart() {
    one_thread();
    let config = DiaynConfig { skills: 4, ..DiaynConfig::default() };
    let mut agent = Diayn::new(config, maze(), 0).unwrap();
    agent.learn(12_000, &mut quiet(12_000)).unwrap();
    let reports = agent.skill_reports(maze().as_mut(), 3).unwrap();
    for r in &reports {
        // The discriminator, shown the states skill z visits, names z.
        assert!(r.discriminator_confidence > 0.6, "skill {}: mean q(z|s) {}", r.skill, r.discriminator_confidence);
    }
    for a in &reports {
        for b in reports.iter().filter(|b| b.skill > a.skill) {
            let d = ((a.mean_end[0] - b.mean_end[0]).powi(2) + (a.mean_end[1] - b.mean_end[1]).powi(2)).sqrt();
            assert!(
                d > 0.3,
                "skills {} and {} end {d} cells apart: {:?} {:?}",
                a.skill,
                b.skill,
                a.mean_end,
                b.mean_end
            );
        }
    }
}

#[test]
fn a_diayn_run_writes_its_skill_map() {
    one_thread();
    let dir = std::env::temp_dir().join(format!("deeprl-diayn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut request = TrainRequest::new("diayn", "PointMaze-v0");
    request.steps = Some(600);
    request.runs_dir = dir.clone();
    request.progress = ProgressMode::Silent;
    request.overrides = vec!["sac.learning_starts=300".into()];
    let outcome = train_request(&request).unwrap();
    assert!(outcome.run_dir.join("skills.png").exists());
    let skills: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(outcome.run_dir.join("skills.json")).unwrap()).unwrap();
    let skills = skills.as_array().unwrap();
    assert_eq!(skills.len(), 4);
    assert!(skills.iter().all(|s| s["cells"].as_u64().unwrap() >= 1 && s["mean_end"].as_array().unwrap().len() == 2));
    std::fs::remove_dir_all(&dir).ok();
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
