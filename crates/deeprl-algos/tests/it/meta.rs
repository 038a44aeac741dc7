//! Meta-learning (notes §15, §18) on the sinusoid regression tasks of the MAML paper: a MAML
//! initialisation adapts to a new sinusoid in one gradient step on 10 points; joint training on
//! all tasks ("pretrained") does not.

use deeprl_algos::meta::maml::{MamlConfig, MetaMethod, meta_train};
use deeprl_algos::meta::sinusoid::SinusoidTasks;

fn run(method: MetaMethod) -> Vec<f64> {
    let config = MamlConfig { method, iterations: 1000, eval_tasks: 200, eval_steps: 3, ..MamlConfig::default() };
    meta_train(&config, &SinusoidTasks, 0, &mut |_, _| {}).expect("meta-training runs").curve.mse
}

#[test]
fn maml_adapts_to_a_new_sinusoid_in_one_step_where_joint_training_does_not() {
    // Seed 0, 1,000 meta-updates (the paper runs 70,000): MAML 3.2 -> 1.2 after one step, the
    // joint-training baseline 3.2 -> 3.3 (it learns the mean curve, ~0, and one step barely moves it).
    let maml = run(MetaMethod::Maml);
    let pretrained = run(MetaMethod::Pretrained);
    assert!(maml[1] < 1.5 && maml[1] < 0.5 * maml[0], "MAML before/after one step: {maml:?}");
    assert!(maml[1] < 0.5 * pretrained[1], "MAML {maml:?} against pretrained {pretrained:?}");
    assert!(maml[3] < maml[1], "more steps keep improving: {maml:?}");
}

#[test]
fn maml_rl_walks_to_a_new_goal_after_one_policy_gradient_step() {
    // Seed 0, 40 meta-updates of 10 goals: MAML goes from about −44 to −18 after one step on 20
    // episodes of a new goal; multi-task training with the same budget to about −29 (it needs
    // three steps to reach −19).
    use deeprl_algos::meta::maml_rl::{MamlRlConfig, meta_train_navigation};
    let run = |method| {
        let config = MamlRlConfig { method, iterations: 40, eval_tasks: 20, eval_steps: 1, ..MamlRlConfig::default() };
        meta_train_navigation(&config, 0, &mut |_, _| {}).expect("meta-training runs").curve.returns
    };
    let maml = run(MetaMethod::Maml);
    let pretrained = run(MetaMethod::Pretrained);
    assert!(maml[1] > maml[0] + 15.0 && maml[1] > -25.0, "MAML before/after one step: {maml:?}");
    assert!(maml[1] > pretrained[1] + 5.0, "MAML {maml:?} against multi-task training {pretrained:?}");
}
