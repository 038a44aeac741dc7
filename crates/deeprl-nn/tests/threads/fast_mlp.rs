//! The hand-written MLP path against candle autograd, an f64 finite-difference reference and
//! hand-computed optimiser steps.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor, Var};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::checkpoint::{tensors_from_safetensors, tensors_to_safetensors};
use deeprl_nn::fast::gemm::{Mat, matmul, matmul_reference, matvec};
use deeprl_nn::fast::{self, FastMlp};
use deeprl_nn::init::standard_normal_f64;
use deeprl_nn::optim::AdamConfig;
use deeprl_nn::{Activation, Mlp, MlpConfig, ParamStore};

fn normal_f32(seed: u64, n: usize) -> Vec<f32> {
    standard_normal_f64(&mut rng_from_seed(seed), n).into_iter().map(|v| v as f32).collect()
}

/// max |got − want| ≤ rel · max |want| (a relative error in the max norm, so values that
/// cancel to near zero are not held to a relative bound of their own).
fn assert_close(what: &str, got: &[f32], want: &[f32], rel: f64) {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    let scale = want.iter().fold(0.0f64, |m, &w| m.max(f64::from(w).abs())).max(1e-30);
    let (worst, at) = got
        .iter()
        .zip(want)
        .enumerate()
        .map(|(i, (&g, &w))| ((f64::from(g) - f64::from(w)).abs(), i))
        .fold((0.0, 0), |best, x| if x.0 > best.0 { x } else { best });
    assert!(
        worst <= rel * scale,
        "{what}: |got - want| = {worst:e} at {at} (got {}, want {}) exceeds {rel:e} x max|want| {scale:e}",
        got[at],
        want[at]
    );
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn candle_act(x: &Tensor, act: Activation) -> Tensor {
    match act {
        Activation::Tanh => x.tanh().unwrap(),
        Activation::Relu => x.relu().unwrap(),
        Activation::Elu => x.elu(1.0).unwrap(),
        Activation::Identity => x.clone(),
    }
}

/// Forward, parameter gradients and input gradient of `L = Σ output ⊙ g` against candle autograd
/// on the same weights.
fn check_against_candle(hidden: Activation, output: Activation, batch: usize, seed: u64) {
    let config = MlpConfig::new(7, &[64, 48], 5).activation(hidden).output_activation(output).orthogonal(1.4, 0.7);
    let mut net = FastMlp::new(&config, &mut rng_from_seed(seed)).unwrap();
    // Orthogonal init has zero biases; give them values so the bias paths are exercised.
    for i in 0..net.layers().len() {
        let (_, b) = net.layer_mut(i).unwrap();
        let noise = normal_f32(seed + 100 + i as u64, b.len());
        b.iter_mut().zip(noise).for_each(|(b, n)| *b = 0.3 * n);
    }
    let x = normal_f32(seed + 1, batch * 7);
    let g = normal_f32(seed + 2, batch * 5);

    let mut ws = net.workspace(batch.max(2)).unwrap();
    let mut out = vec![0.0; batch * 5];
    net.forward(&x, batch, &mut ws, &mut out).unwrap();
    let mut grads = net.zero_grads();
    let mut grad_x = vec![0.0; batch * 7];
    net.backward(&mut ws, &g, &mut grads, Some(&mut grad_x)).unwrap();

    let store = net.to_param_store("net").unwrap();
    let xv = Var::from_tensor(&Tensor::from_slice(&x, (batch, 7), &Device::Cpu).unwrap()).unwrap();
    let gt = Tensor::from_slice(&g, (batch, 5), &Device::Cpu).unwrap();
    let mut h = xv.as_tensor().clone();
    let n_layers = net.layers().len();
    for i in 0..n_layers {
        let w = store.require(&format!("net.{i}.weight")).unwrap();
        let b = store.require(&format!("net.{i}.bias")).unwrap();
        let z = h.matmul(&w.t().unwrap()).unwrap().broadcast_add(b.as_tensor()).unwrap();
        h = candle_act(&z, if i + 1 == n_layers { output } else { hidden });
    }
    let what = format!("{hidden:?}/{output:?} batch {batch}");
    assert_close(&format!("{what} forward"), &out, &to_vec(&h), 1e-5);
    let loss = (h * &gt).unwrap().sum_all().unwrap();
    let candle_grads = loss.backward().unwrap();
    for (i, layout) in net.layers().iter().enumerate() {
        for (kind, range) in
            [("weight", layout.weight_offset..layout.bias_offset), ("bias", layout.bias_offset..layout.end())]
        {
            let var = store.require(&format!("net.{i}.{kind}")).unwrap();
            let want = to_vec(candle_grads.get(var.as_tensor()).unwrap());
            assert_close(&format!("{what} d layer {i} {kind}"), &grads[range], &want, 1e-5);
        }
    }
    let want_x = to_vec(candle_grads.get(xv.as_tensor()).unwrap());
    assert_close(&format!("{what} d input"), &grad_x, &want_x, 1e-5);
}

#[test]
fn tanh_net_matches_candle_autograd_at_batch_1_and_64() {
    check_against_candle(Activation::Tanh, Activation::Identity, 1, 1);
    check_against_candle(Activation::Tanh, Activation::Identity, 64, 2);
}

#[test]
fn relu_net_matches_candle_autograd_at_batch_1_and_64() {
    check_against_candle(Activation::Relu, Activation::Identity, 1, 3);
    check_against_candle(Activation::Relu, Activation::Identity, 64, 4);
}

#[test]
fn elu_net_and_tanh_output_match_candle_autograd() {
    check_against_candle(Activation::Elu, Activation::Identity, 64, 5);
    check_against_candle(Activation::Relu, Activation::Tanh, 64, 6);
}

#[test]
fn init_draws_the_same_weights_as_the_candle_mlp() {
    let config = MlpConfig::new(6, &[32, 16], 3).orthogonal(2f64.sqrt(), 0.01);
    let fast = FastMlp::new(&config, &mut rng_from_seed(11)).unwrap();
    let mut store = ParamStore::cpu();
    let mlp = Mlp::new(&mut store, "pi", &config, &mut rng_from_seed(11)).unwrap();
    let mut loaded = FastMlp::zeros(&[6, 32, 16, 3], Activation::Tanh, Activation::Identity).unwrap();
    loaded.load_from_store(&store, "pi").unwrap();
    assert_eq!(loaded.params(), fast.params());
    // Orthogonal rows: W₀ is 32x6 (tall), so its columns are orthonormal times √2.
    let (w0, b0) = fast.layer(0).unwrap();
    let col_dot =
        |a: usize, b: usize| (0..32).map(|r| f64::from(w0[r * 6 + a]) * f64::from(w0[r * 6 + b])).sum::<f64>();
    assert!((col_dot(0, 0) - 2.0).abs() < 1e-5 && col_dot(0, 1).abs() < 1e-5);
    assert!(b0.iter().all(|&b| b == 0.0));

    let x = normal_f32(12, 4 * 6);
    let mut ws = fast.workspace(4).unwrap();
    let mut out = vec![0.0; 4 * 3];
    fast.forward(&x, 4, &mut ws, &mut out).unwrap();
    let want = mlp.forward(&Tensor::from_slice(&x, (4, 6), &Device::Cpu).unwrap()).unwrap();
    assert_close("forward vs deeprl_nn::Mlp", &out, &to_vec(&want), 1e-5);
    // And the weights go back into a candle store.
    let mut other = FastMlp::new(&config, &mut rng_from_seed(99)).unwrap();
    other.write_to_store(&store, "pi").unwrap();
    loaded.load_from_store(&store, "pi").unwrap();
    assert_eq!(loaded.params(), other.params());
    other.params_mut()[0] += 1.0;
    assert_ne!(loaded.params(), other.params());
}

/// f64 reference forward with exact tanh, from the same flat f32 parameters.
fn forward_f64(net: &FastMlp, params: &[f64], x: &[f64]) -> Vec<f64> {
    let mut h = x.to_vec();
    let n_layers = net.layers().len();
    for (i, l) in net.layers().iter().enumerate() {
        let mut z = vec![0.0; l.out_dim];
        for (o, zo) in z.iter_mut().enumerate() {
            let row = &params[l.weight_offset + o * l.in_dim..l.weight_offset + (o + 1) * l.in_dim];
            *zo = params[l.bias_offset + o] + row.iter().zip(&h).map(|(w, x)| w * x).sum::<f64>();
            if i + 1 < n_layers {
                *zo = match net.activation() {
                    Activation::Tanh => zo.tanh(),
                    Activation::Elu if *zo <= 0.0 => zo.exp_m1(),
                    _ => *zo,
                };
            }
        }
        h = z;
    }
    h
}

#[test]
fn gradients_match_f64_central_differences() {
    for act in [Activation::Tanh, Activation::Elu] {
        let config = MlpConfig::new(3, &[5, 4], 2).activation(act);
        let net = FastMlp::new(&config, &mut rng_from_seed(21)).unwrap();
        let batch = 3;
        let x = normal_f32(22, batch * 3);
        let g = normal_f32(23, batch * 2);
        let mut ws = net.workspace(batch).unwrap();
        net.forward_ws(&x, batch, &mut ws).unwrap();
        let mut grads = net.zero_grads();
        let mut grad_x = vec![0.0; batch * 3];
        net.backward(&mut ws, &g, &mut grads, Some(&mut grad_x)).unwrap();

        // L(θ, x) = Σ_rows g · f(x_row), in f64.
        let loss = |params: &[f64], x: &[f64]| -> f64 {
            (0..batch)
                .map(|r| {
                    let y = forward_f64(&net, params, &x[r * 3..(r + 1) * 3]);
                    y.iter().zip(&g[r * 2..(r + 1) * 2]).map(|(y, &g)| y * f64::from(g)).sum::<f64>()
                })
                .sum()
        };
        let theta: Vec<f64> = net.params().iter().map(|&p| f64::from(p)).collect();
        let xs: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let step = 1e-6;
        let central = |f: &dyn Fn(f64) -> f64| (f(step) - f(-step)) / (2.0 * step);
        for i in 0..theta.len() {
            let numeric = central(&|h| {
                let mut t = theta.clone();
                t[i] += h;
                loss(&t, &xs)
            });
            assert!(
                (f64::from(grads[i]) - numeric).abs() < 1e-5 * (1.0 + numeric.abs()),
                "{act:?} dθ[{i}]: {} vs {numeric}",
                grads[i]
            );
        }
        for i in 0..xs.len() {
            let numeric = central(&|h| {
                let mut xp = xs.clone();
                xp[i] += h;
                loss(&theta, &xp)
            });
            assert!(
                (f64::from(grad_x[i]) - numeric).abs() < 1e-5 * (1.0 + numeric.abs()),
                "{act:?} dx[{i}]: {} vs {numeric}",
                grad_x[i]
            );
        }
    }
}

#[test]
fn backward_accumulate_adds_and_backward_can_rerun() {
    let net = FastMlp::new(&MlpConfig::new(4, &[16], 3), &mut rng_from_seed(31)).unwrap();
    let x = normal_f32(32, 8 * 4);
    let g = normal_f32(33, 8 * 3);
    let mut ws = net.workspace(8).unwrap();
    net.forward_ws(&x, 8, &mut ws).unwrap();
    let mut once = vec![f32::NAN; net.num_params()];
    net.backward(&mut ws, &g, &mut once, None).unwrap();
    assert!(once.iter().all(|v| v.is_finite()), "backward must overwrite, not read, the gradient");
    let mut twice = once.clone();
    net.backward_accumulate(&mut ws, &g, &mut twice, None).unwrap();
    for (t, o) in twice.iter().zip(&once) {
        assert!((t - 2.0 * o).abs() <= 1e-6 * o.abs().max(1e-3), "{t} vs 2 x {o}");
    }
}

#[test]
fn batch_one_path_agrees_with_the_batched_path_and_is_deterministic() {
    let net = FastMlp::new(&MlpConfig::new(8, &[64, 64], 4), &mut rng_from_seed(41)).unwrap();
    let x = normal_f32(42, 5 * 8);
    let mut ws = net.workspace(5).unwrap();
    let batched = net.forward_ws(&x, 5, &mut ws).unwrap().to_vec();
    let mut ws1 = net.workspace(1).unwrap();
    for r in 0..5 {
        let mut out = [0.0f32; 4];
        net.forward(&x[r * 8..(r + 1) * 8], 1, &mut ws1, &mut out).unwrap();
        assert_close(&format!("row {r}"), &out, &batched[r * 4..(r + 1) * 4], 1e-6);
    }
    let again = net.forward_ws(&x, 5, &mut ws).unwrap().to_vec();
    assert_eq!(batched, again);
    assert_eq!(FastMlp::new(&MlpConfig::new(8, &[64, 64], 4), &mut rng_from_seed(41)).unwrap(), net);
}

#[test]
fn bad_shapes_are_errors_not_panics() {
    let net = FastMlp::new(&MlpConfig::new(3, &[4], 2), &mut rng_from_seed(0)).unwrap();
    let mut ws = net.workspace(2).unwrap();
    let mut grads = net.zero_grads();
    assert!(net.backward(&mut ws, &[0.0; 4], &mut grads, None).is_err(), "backward before forward");
    assert!(net.forward_ws(&[0.0; 9], 3, &mut ws).is_err(), "batch above max_batch");
    assert!(net.forward_ws(&[0.0; 5], 2, &mut ws).is_err(), "input length");
    assert!(net.forward_ws(&[], 0, &mut ws).is_err(), "empty batch");
    let mut out = [0.0; 3];
    assert!(net.forward(&[0.0; 6], 2, &mut ws, &mut out).is_err(), "output length");
    net.forward_ws(&[0.0; 6], 2, &mut ws).unwrap();
    assert!(net.backward(&mut ws, &[0.0; 3], &mut grads, None).is_err(), "grad_out length");
    assert!(net.backward(&mut ws, &[0.0; 4], &mut grads[1..], None).is_err(), "grads length");
    assert!(net.backward(&mut ws, &[0.0; 4], &mut grads, Some(&mut [0.0; 5])).is_err(), "grad_input length");
    let other = FastMlp::new(&MlpConfig::new(3, &[5], 2), &mut rng_from_seed(0)).unwrap();
    assert!(other.forward_ws(&[0.0; 6], 2, &mut ws).is_err(), "workspace of another shape");
    assert!(net.workspace(0).is_err());
    assert!(FastMlp::zeros(&[3], Activation::Tanh, Activation::Identity).is_err());
    assert!(FastMlp::zeros(&[3, 0, 2], Activation::Tanh, Activation::Identity).is_err());
}

#[test]
fn gemm_matches_the_reference_for_every_transpose() {
    // Shapes around the kernel's 12-row and 16/32-column tiles, and a k past a few hundred.
    let shapes =
        [(1usize, 1usize, 1usize), (7, 5, 3), (1, 33, 17), (33, 1, 9), (40, 65, 70), (13, 16, 5), (25, 47, 300)];
    for &(m, n, k) in &shapes {
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let a = normal_f32(51, m * k);
            let b = normal_f32(52, k * n);
            let c0 = normal_f32(53, m * n);
            let a_mat = if ta { Mat::new(&a, k, m).unwrap().t() } else { Mat::new(&a, m, k).unwrap() };
            let b_mat = if tb { Mat::new(&b, n, k).unwrap().t() } else { Mat::new(&b, k, n).unwrap() };
            for (alpha, beta) in [(1.0, 0.0), (0.5, 1.0), (-2.0, 0.25)] {
                let (mut got, mut want) = (c0.clone(), c0.clone());
                matmul(alpha, a_mat, b_mat, beta, &mut got).unwrap();
                matmul_reference(alpha, a_mat, b_mat, beta, &mut want).unwrap();
                assert_close(&format!("{m}x{n}x{k} ta {ta} tb {tb} alpha {alpha} beta {beta}"), &got, &want, 1e-5);
            }
            if n == 1 || m == 1 {
                // A matrix–vector product is the same thing.
                let (mut got, mut want) = (c0.clone(), c0.clone());
                if n == 1 {
                    matvec(0.5, a_mat, &b, 1.0, &mut got).unwrap();
                    matmul_reference(0.5, a_mat, b_mat, 1.0, &mut want).unwrap();
                    assert_close(&format!("matvec {m}x{k} ta {ta}"), &got, &want, 1e-5);
                }
            }
        }
    }
    // β = 0 ignores what C held, NaN included.
    let mut c = vec![f32::NAN; 4];
    matmul(1.0, Mat::new(&[1.0, 2.0], 2, 1).unwrap(), Mat::new(&[3.0, 4.0], 1, 2).unwrap(), 0.0, &mut c).unwrap();
    assert_eq!(c, [3.0, 4.0, 6.0, 8.0]);
    assert!(Mat::new(&[0.0; 5], 2, 3).is_err());
    let a = Mat::new(&[0.0; 6], 2, 3).unwrap();
    assert!(matmul(1.0, a, a, 0.0, &mut [0.0; 4]).is_err(), "inner dimensions 3 and 2");
    assert!(matmul(1.0, a, a.t(), 0.0, &mut [0.0; 3]).is_err(), "C too small");
    assert!(fast::gemm::set_threads(0).is_err());
}

#[test]
fn blocked_kernel_matches_the_reference_and_is_bit_identical_on_one_and_two_threads() {
    // Tile edges (12 rows, 16/32 columns), every transpose, accumulation; then a product large
    // enough to be split between threads, over column panels of C and never over k.
    for &(m, n, k) in &[(7usize, 5usize, 3usize), (13, 16, 5), (25, 47, 300), (12, 33, 1)] {
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let a = normal_f32(71, m * k);
            let b = normal_f32(72, k * n);
            let c0 = normal_f32(73, m * n);
            let a_mat = if ta { Mat::new(&a, k, m).unwrap().t() } else { Mat::new(&a, m, k).unwrap() };
            let b_mat = if tb { Mat::new(&b, n, k).unwrap().t() } else { Mat::new(&b, k, n).unwrap() };
            for (alpha, beta) in [(1.0, 0.0), (-2.0, 0.25)] {
                let (mut got, mut want) = (c0.clone(), c0.clone());
                fast::gemm::matmul_blocked(alpha, a_mat, b_mat, beta, &mut got, 1).unwrap();
                matmul_reference(alpha, a_mat, b_mat, beta, &mut want).unwrap();
                assert_close(&format!("blocked {m}x{n}x{k} ta {ta} tb {tb} beta {beta}"), &got, &want, 1e-5);
            }
        }
    }
    let (m, n, k) = (100, 300, 400);
    let a = normal_f32(61, m * k);
    let b = normal_f32(62, n * k);
    let c0 = normal_f32(63, m * n);
    let (a_mat, b_mat) = (Mat::new(&a, m, k).unwrap(), Mat::new(&b, n, k).unwrap().t());
    let (mut one, mut two) = (c0.clone(), c0.clone());
    fast::gemm::matmul_blocked(1.0, a_mat, b_mat, 0.5, &mut one, 1).unwrap();
    fast::gemm::matmul_blocked(1.0, a_mat, b_mat, 0.5, &mut two, 2).unwrap();
    let mut want = c0.clone();
    matmul_reference(1.0, a_mat, b_mat, 0.5, &mut want).unwrap();
    assert_close("two threads", &two, &want, 1e-5);
    assert_eq!(one, two, "one and two threads differ");
    assert!(fast::gemm::matmul_blocked(1.0, a_mat, b_mat, 0.5, &mut two, 0).is_err());
}

#[test]
fn flush_subnormals_guard_sets_and_restores_the_mode() {
    // The guard nests: an inner guard leaves flushing on for the outer one.
    let before = fast::FlushSubnormals::active();
    {
        let _outer = fast::FlushSubnormals::new();
        {
            let _inner = fast::FlushSubnormals::new();
        }
        #[cfg(target_arch = "x86_64")]
        {
            assert!(fast::FlushSubnormals::active());
            // A subnormal product is flushed to zero while the guard lives.
            let tiny = std::hint::black_box(1e-30f32);
            assert_eq!(std::hint::black_box(tiny * 1e-10), 0.0);
        }
    }
    assert_eq!(fast::FlushSubnormals::active(), before);
}

#[test]
fn adam_two_steps_match_hand_computation() {
    let (lr, beta1, beta2, eps) = (0.1, 0.9, 0.999, 1e-8);
    let mut adam = fast::Adam::new(3, AdamConfig { lr, beta1, beta2, eps, weight_decay: 0.0 }).unwrap();
    let mut theta = [1.0f32, -2.0, 0.5];
    let g1 = [0.5f32, -0.2, 0.0];
    let g2 = [0.1f32, 0.4, -1.0];
    adam.step(&mut theta, &g1).unwrap();
    // Step 1: m̂ = g, v̂ = g², so θ moves by lr·g/(|g| + ε) = lr·sign(g) (0 where g = 0).
    let step1 = [1.0 - 0.1, -2.0 + 0.1, 0.5];
    for (t, e) in theta.iter().zip(step1) {
        assert!((f64::from(*t) - e).abs() < 1e-6, "step 1: {t} vs {e}");
    }
    adam.step(&mut theta, &g2).unwrap();
    // Step 2 by hand: m = 0.9·0.1·g1 + 0.1·g2, v = 0.999·0.001·g1² + 0.001·g2²,
    // m̂ = m/(1 − 0.81) = m/0.19, v̂ = v/(1 − 0.998001) = v/0.001999.
    for i in 0..3 {
        let (a, b) = (f64::from(g1[i]), f64::from(g2[i]));
        let m = 0.09 * a + 0.1 * b;
        let v = 0.000999 * a * a + 0.001 * b * b;
        let expected = step1[i] - lr * (m / 0.19) / ((v / 0.001999).sqrt() + eps);
        assert!((f64::from(theta[i]) - expected).abs() < 2e-6, "step 2 [{i}]: {} vs {expected}", theta[i]);
    }
    assert_eq!(adam.steps(), 2);
    // Third component: step 1 had g = 0, so step 2 moves it by −lr·(−0.1/0.19)/√(0.001/0.001999) ≈ +0.0744.
    assert!((f64::from(theta[2]) - (0.5 + 0.1 * (0.1 / 0.19) / (0.001f64 / 0.001999).sqrt())).abs() < 2e-6);

    // Weight decay adds λθ to the gradient: with g = 0 the first step is −lr·sign(θ).
    let mut decayed = fast::Adam::new(2, AdamConfig { lr: 0.01, weight_decay: 0.5, ..AdamConfig::default() }).unwrap();
    let mut p = [2.0f32, -3.0];
    decayed.step(&mut p, &[0.0, 0.0]).unwrap();
    assert!((p[0] - 1.99).abs() < 1e-6 && (p[1] + 2.99).abs() < 1e-6, "{p:?}");
    assert!(decayed.step(&mut p, &[0.0]).is_err());
    assert!(fast::Adam::new(2, AdamConfig { beta1: 1.0, ..AdamConfig::default() }).is_err());
    assert!(fast::Adam::new(2, AdamConfig { lr: f64::NAN, ..AdamConfig::default() }).is_err());
}

#[test]
fn sgd_with_and_without_momentum() {
    let mut plain = fast::Sgd::new(2, 0.5, 0.0, false).unwrap();
    let mut p = [1.0f32, 2.0];
    plain.step(&mut p, &[0.2, -0.4]).unwrap();
    assert_eq!(p, [0.9, 2.2]);
    // Momentum 0.5: b₁ = g₁ = 1, b₂ = 0.5 + 1 = 1.5; θ = 0 − 0.1·1 − 0.1·1.5 = −0.25.
    let mut heavy = fast::Sgd::new(1, 0.1, 0.5, false).unwrap();
    let mut q = [0.0f32];
    heavy.step(&mut q, &[1.0]).unwrap();
    heavy.step(&mut q, &[1.0]).unwrap();
    assert!((q[0] + 0.25).abs() < 1e-7, "{q:?}");
    // Nesterov: θ −= lr·(g + μb): −0.1·1.5, then −0.1·(1 + 0.75) → −0.325.
    let mut nesterov = fast::Sgd::new(1, 0.1, 0.5, true).unwrap();
    let mut r = [0.0f32];
    nesterov.step(&mut r, &[1.0]).unwrap();
    nesterov.step(&mut r, &[1.0]).unwrap();
    assert!((r[0] + 0.325).abs() < 1e-7, "{r:?}");
    assert!(fast::Sgd::new(1, 0.1, 0.0, true).is_err());
}

#[test]
fn clipping_scales_the_norm_to_exactly_max() {
    let mut g: Vec<f32> = (0..1000).map(|i| ((i % 7) as f32 - 3.0) * 0.37).collect();
    let before: f64 = g.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>().sqrt();
    let reported = fast::clip_grad_norm(&mut g, 1.5).unwrap();
    assert!((reported - before).abs() < 1e-9 * before);
    assert!((fast::grad_norm(&g) - 1.5).abs() < 1e-6, "clipped norm {}", fast::grad_norm(&g));
    let mut small = vec![0.3f32, 0.4];
    assert!((fast::clip_grad_norm(&mut small, 1.0).unwrap() - 0.5).abs() < 1e-7);
    assert_eq!(small, [0.3, 0.4], "a norm under max is left alone");
    assert!(fast::clip_grad_norm(&mut small, 0.0).is_err());
    assert!(fast::clip_grad_norm(&mut small, f64::INFINITY).is_err());
}

#[test]
fn polyak_and_hard_updates() {
    let config = MlpConfig::new(3, &[4], 2);
    let source = FastMlp::new(&config, &mut rng_from_seed(61)).unwrap();
    let mut target = FastMlp::new(&config, &mut rng_from_seed(62)).unwrap();
    let old = target.params().to_vec();
    fast::polyak_update(&mut target, &source, 0.25).unwrap();
    for ((t, o), s) in target.params().iter().zip(&old).zip(source.params()) {
        assert!((t - (0.75 * o + 0.25 * s)).abs() < 1e-6);
    }
    fast::hard_update(&mut target, &source).unwrap();
    assert_eq!(target.params(), source.params());
    let mut wider = FastMlp::new(&MlpConfig::new(3, &[5], 2), &mut rng_from_seed(0)).unwrap();
    assert!(fast::hard_update(&mut wider, &source).is_err());
    assert!(fast::polyak_update(&mut target, &source, 1.5).is_err());
}

#[test]
fn weights_round_trip_through_safetensors_by_layer_name() {
    let config = MlpConfig::new(5, &[8, 8], 3).activation(Activation::Relu);
    let net = FastMlp::new(&config, &mut rng_from_seed(71)).unwrap();
    let tensors = net.to_tensors("layers").unwrap();
    let names: Vec<&str> = tensors.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        ["layers.0.weight", "layers.0.bias", "layers.1.weight", "layers.1.bias", "layers.2.weight", "layers.2.bias"]
    );
    assert_eq!(tensors[2].1.dims(), [8, 8]);
    assert_eq!(tensors[4].1.dims(), [3, 8]);
    assert_eq!(to_vec(&tensors[4].1), net.layer(2).unwrap().0);
    let bytes = tensors_to_safetensors(&tensors, None).unwrap();
    let map = tensors_from_safetensors(&bytes, std::path::Path::new("memory"), &Device::Cpu).unwrap();
    let mut loaded = FastMlp::zeros(&[5, 8, 8, 3], Activation::Relu, Activation::Identity).unwrap();
    loaded.load_tensors("layers", &map).unwrap();
    assert_eq!(loaded, net);

    // A missing or misshapen tensor is an error and leaves the weights untouched.
    let mut partial: BTreeMap<String, Tensor> = map.clone();
    partial.remove("layers.1.bias");
    let mut fresh = FastMlp::zeros(&[5, 8, 8, 3], Activation::Relu, Activation::Identity).unwrap();
    let err = fresh.load_tensors("layers", &partial).unwrap_err().to_string();
    assert!(err.contains("layers.1.bias"), "{err}");
    assert!(fresh.params().iter().all(|&p| p == 0.0));
    let mut wrong = map;
    wrong.insert("layers.0.weight".into(), Tensor::zeros((5, 8), candle_core::DType::F32, &Device::Cpu).unwrap());
    let err = fresh.load_tensors("layers", &wrong).unwrap_err().to_string();
    assert!(err.contains("layers.0.weight") && err.contains("[8, 5]"), "{err}");
}
