//! PPO with the shapes of the Hopper-v5 preset (RL-Zoo: separate ReLU [256, 256] networks,
//! torch's init, log-std −2, minibatches of 32): the acting and training passes agree, and the
//! hand-written backward pass of the whole loss matches finite differences on these widths.

use deeprl_algos::common::rollout::RolloutPolicy;
use deeprl_algos::harness::Result;
use deeprl_algos::nets::actor_critic::{
    ActorCritic, LossCoefs, LossGrads, MinibatchView, NetOutputs, NetSpec, PolicyHead, PolicyObjective,
    actor_critic_gradients,
};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::fast::FastMlp;
use rand::RngExt;

const OBS_DIM: usize = 11;
const ACT_DIM: usize = 3;
const BATCH: usize = 32;

fn hopper_net(seed: u64) -> Result<ActorCritic> {
    let spec = NetSpec {
        hidden: vec![256, 256],
        activation: deeprl_nn::Activation::Relu,
        ortho_init: false,
        log_std_init: -2.0,
        shared: false,
    };
    ActorCritic::new(OBS_DIM, PolicyHead::Gaussian { dim: ACT_DIM }, &spec, &mut rng_from_seed(seed), 1, BATCH)
}

/// Normalised-looking observations: uniform in [−2, 2].
fn observations(rows: usize, seed: u64) -> Vec<f32> {
    let mut rng = rng_from_seed(seed);
    (0..rows * OBS_DIM).map(|_| rng.random_range(-2.0f32..2.0)).collect()
}

#[test]
fn one_row_acting_and_minibatch_training_passes_give_the_same_log_probs() -> Result<()> {
    // The collector acts one row at a time (n_envs = 1) and stores log π(a|s); the update
    // recomputes it with minibatch-sized passes. Any disagreement shows up as a ratio ≠ 1 before
    // the first gradient step, which the clipped objective would then fight.
    let mut net = hopper_net(1)?;
    let rows = 3 * BATCH + 5;
    let obs = observations(rows, 2);
    let mut rng = rng_from_seed(3);
    let (mut actions, mut stored, mut values) = (vec![0.0f32; rows * ACT_DIM], vec![0.0f32; rows], vec![0.0f32; rows]);
    for r in 0..rows {
        net.act_and_value(
            &obs[r * OBS_DIM..(r + 1) * OBS_DIM],
            1,
            &mut rng,
            &mut actions[r * ACT_DIM..(r + 1) * ACT_DIM],
            &mut stored[r..r + 1],
            &mut values[r..r + 1],
        )?;
    }
    let mut recomputed = vec![0.0f32; rows];
    net.log_probs(&obs, &actions, &mut recomputed)?;
    for (r, (s, n)) in stored.iter().zip(&recomputed).enumerate() {
        assert!((s - n).abs() < 1e-4, "row {r}: log-prob at collection {s}, in training {n}");
    }
    // σ = e^−2: a sample's log-density is near Σ(−log σ − ½ log 2π) = 3 × 1.0811 = 3.24.
    let mean_lp = stored.iter().sum::<f32>() / rows as f32;
    assert!((mean_lp - (3.0 * (2.0 - 0.918_938_5) - 1.5)).abs() < 0.5, "mean log-prob {mean_lp}");
    // The value pass in minibatches gives the one-row values too.
    let mut batched = vec![0.0f32; rows];
    net.values(&obs, rows, &mut batched)?;
    for (r, (a, b)) in values.iter().zip(&batched).enumerate() {
        assert!((a - b).abs() < 1e-4 * (1.0 + a.abs()), "row {r}: value {a} acting, {b} batched");
    }
    Ok(())
}

/// An f64 reference of a ReLU MLP (identity output): the forward activations of each layer.
fn reference_forward(net: &FastMlp, x: &[f32], batch: usize) -> Vec<Vec<f64>> {
    let mut acts = vec![x.iter().map(|&v| f64::from(v)).collect::<Vec<f64>>()];
    let last = net.layers().len() - 1;
    for (l, layout) in net.layers().iter().enumerate() {
        let (w, b) =
            (&net.params()[layout.weight_offset..layout.bias_offset], &net.params()[layout.bias_offset..layout.end()]);
        let h = &acts[l];
        let mut z = vec![0.0f64; batch * layout.out_dim];
        for r in 0..batch {
            for o in 0..layout.out_dim {
                let mut s = f64::from(b[o]);
                for i in 0..layout.in_dim {
                    s += f64::from(w[o * layout.in_dim + i]) * h[r * layout.in_dim + i];
                }
                z[r * layout.out_dim + o] = if l < last { s.max(0.0) } else { s };
            }
        }
        acts.push(z);
    }
    acts
}

/// The f64 reference gradient of `Σ d_out ⊙ output` with respect to the flat parameters.
fn reference_backward(net: &FastMlp, acts: &[Vec<f64>], d_out: &[f32], batch: usize) -> Vec<f64> {
    let mut grads = vec![0.0f64; net.num_params()];
    let mut dh: Vec<f64> = d_out.iter().map(|&v| f64::from(v)).collect();
    for (l, layout) in net.layers().iter().enumerate().rev() {
        let w = &net.params()[layout.weight_offset..layout.bias_offset];
        let (h_in, h_out) = (&acts[l], &acts[l + 1]);
        if l + 1 < net.layers().len() {
            for (d, h) in dh.iter_mut().zip(h_out) {
                if *h <= 0.0 {
                    *d = 0.0;
                }
            }
        }
        let mut d_in = vec![0.0f64; batch * layout.in_dim];
        for r in 0..batch {
            for o in 0..layout.out_dim {
                let dz = dh[r * layout.out_dim + o];
                grads[layout.bias_offset + o] += dz;
                for i in 0..layout.in_dim {
                    grads[layout.weight_offset + o * layout.in_dim + i] += dz * h_in[r * layout.in_dim + i];
                    d_in[r * layout.in_dim + i] += dz * f64::from(w[o * layout.in_dim + i]);
                }
            }
        }
        dh = d_in;
    }
    grads
}

#[test]
fn hand_backward_of_the_ppo_loss_matches_an_f64_reference_on_the_hopper_networks() -> Result<()> {
    let mut net = hopper_net(5)?;
    let obs = observations(BATCH, 6);
    let mut rng = rng_from_seed(7);
    let actions: Vec<f32> = (0..BATCH * ACT_DIM).map(|_| rng.random_range(-0.4f32..0.4)).collect();
    let mut old_log_probs = vec![0.0f32; BATCH];
    net.log_probs(&obs, &actions, &mut old_log_probs)?;
    // Old log-probs a little off the current ones: ratios near 1, inside the clip range.
    for lp in &mut old_log_probs {
        *lp += rng.random_range(-0.05f32..0.05);
    }
    let advantages: Vec<f32> = (0..BATCH).map(|_| rng.random_range(-1.5f32..1.5)).collect();
    let returns: Vec<f32> = (0..BATCH).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let old_values = vec![0.0f32; BATCH];
    let view = MinibatchView {
        actions: &actions,
        old_log_probs: &old_log_probs,
        advantages: &advantages,
        old_values: &old_values,
        returns: &returns,
    };
    let objective = PolicyObjective::Clipped { clip: 0.2 };
    let coefs = LossCoefs { vf_coef: 0.835_671, ent_coef: 0.002_295_19, clip_range_vf: None };
    // The reference: f64 forward passes, the (separately tested) head gradients, f64 backward.
    let (pi, vf) = (&net.nets()[0], &net.nets()[1]);
    let (pi_acts, vf_acts) = (reference_forward(pi, &obs, BATCH), reference_forward(vf, &obs, BATCH));
    let head: Vec<f32> = pi_acts[pi_acts.len() - 1].iter().map(|&v| v as f32).collect();
    let values: Vec<f32> = vf_acts[vf_acts.len() - 1].iter().map(|&v| v as f32).collect();
    let (mut d_head, mut d_log_std, mut d_values) =
        (vec![0.0f32; BATCH * ACT_DIM], vec![0.0f32; ACT_DIM], vec![0.0f32; BATCH]);
    actor_critic_gradients(
        PolicyHead::Gaussian { dim: ACT_DIM },
        NetOutputs { head: &head, log_std: net.log_std(), values: &values },
        &view,
        objective,
        &coefs,
        LossGrads { head: &mut d_head, log_std: &mut d_log_std, values: &mut d_values },
    )?;
    let want = [
        reference_backward(pi, &pi_acts, &d_head, BATCH),
        reference_backward(vf, &vf_acts, &d_values, BATCH),
        d_log_std.iter().map(|&v| f64::from(v)).collect(),
    ];
    net.loss_and_grads(&obs, &view, objective, &coefs)?;
    let mut got = Vec::new();
    net.for_each_param(|_, _, g| {
        got.push(g.to_vec());
        Ok(())
    })?;
    assert_eq!(got.len(), 3, "policy, value and log-std buffers");
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.len(), w.len(), "buffer {k} length");
        let scale = w.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(scale > 1e-3, "buffer {k}: reference gradient is all but zero ({scale})");
        let mut bad = 0;
        for (i, (a, b)) in g.iter().zip(w).enumerate() {
            if (f64::from(*a) - b).abs() > 1e-4 * scale + 1e-3 * b.abs() {
                if bad < 5 {
                    eprintln!("buffer {k}[{i}]: hand {a}, f64 reference {b}");
                }
                bad += 1;
            }
        }
        assert_eq!(bad, 0, "buffer {k}: {bad} of {} gradients differ from the f64 reference", g.len());
    }
    Ok(())
}
