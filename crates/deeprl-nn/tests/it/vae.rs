//! The VAE (notes §12) against closed forms: the analytic KL against Monte Carlo, the ELBO's
//! gradient against finite differences, a linear-Gaussian VAE against the probabilistic-PCA
//! maximum-likelihood solution (Tipping & Bishop, 1999) with its ELBO below the exact
//! log-likelihood, the importance-sampled log-likelihood against a linear VAE's exact marginal,
//! and a conditional VAE sampling the right mode of a bimodal toy.

use deeprl_core::seeding::DeepRng;
use deeprl_nn::vae::{Decoder, Vae, VaeConfig, gaussian_log_density, kl_to_standard_normal, normals};
use rand::SeedableRng;

fn rng(seed: u64) -> DeepRng {
    DeepRng::seed_from_u64(seed)
}

#[test]
fn analytic_kl_matches_monte_carlo() {
    let (mu, log_std) = ([0.7f32, -1.2, 0.1], [-0.5f32, 0.3, 0.0]);
    let exact = kl_to_standard_normal(&mu, &log_std);
    // E_q[log q(z) − log p(z)] over 200k draws of z = μ + σ ε.
    let mut r = rng(1);
    let n = 200_000;
    let eps = normals(&mut r, n * 3);
    let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
    for e in eps.chunks_exact(3) {
        let z: Vec<f32> = (0..3).map(|k| mu[k] + log_std[k].exp() * e[k]).collect();
        let v = gaussian_log_density(&z, &mu, &log_std) - gaussian_log_density(&z, &[0.0; 3], &[0.0]);
        sum += v;
        sum_sq += v * v;
    }
    let mean = sum / n as f64;
    let se = ((sum_sq / n as f64 - mean * mean) / n as f64).sqrt();
    // By hand: Σ ½(μ² + σ² − 1) − log σ.
    let by_hand: f64 = mu
        .iter()
        .zip(&log_std)
        .map(|(&m, &s)| 0.5 * (f64::from(m).powi(2) + (2.0 * f64::from(s)).exp() - 1.0) - f64::from(s))
        .sum();
    assert!((exact - by_hand).abs() < 1e-9, "{exact} vs {by_hand}");
    assert!((mean - exact).abs() < 4.0 * se, "Monte Carlo {mean} ± {se}, analytic {exact}");
    assert_eq!(kl_to_standard_normal(&[0.0, 0.0], &[0.0, 0.0]), 0.0, "KL(p ‖ p) = 0");
}

/// Loss of `vae` on a fixed batch and noise.
fn neg_elbo(vae: &mut Vae, x: &[f32], c: &[f32], rows: usize, eps: &[f32]) -> f64 {
    -vae.loss_and_grads(x, c, rows, eps).unwrap().elbo
}

#[test]
fn elbo_gradients_match_finite_differences() {
    for decoder in [Decoder::GaussianShared, Decoder::GaussianPerDim, Decoder::Bernoulli] {
        let config = VaeConfig {
            cond_dim: 2,
            decoder,
            activation: deeprl_nn::Activation::Tanh,
            init_log_std: -0.3,
            ..VaeConfig::new(3, 2, &[5])
        };
        let mut vae = Vae::new(config, &mut rng(4)).unwrap();
        let rows = 4;
        let mut r = rng(5);
        let x: Vec<f32> = if decoder == Decoder::Bernoulli {
            (0..rows * 3).map(|i| (i % 3 == 0) as u8 as f32).collect()
        } else {
            normals(&mut r, rows * 3)
        };
        let c = normals(&mut r, rows * 2);
        let eps = normals(&mut r, rows * 2);
        vae.loss_and_grads(&x, &c, rows, &eps).unwrap();
        let (ge, gd, gs) = vae.grads();
        let (ge, gd, gs) = (ge.to_vec(), gd.to_vec(), gs.to_vec());
        let h = 1e-2f32;
        let mut check = |which: usize, i: usize, analytic: f32| {
            let bump = |vae: &mut Vae, delta: f32| {
                let (enc, dec, ls) = vae.params_mut();
                match which {
                    0 => enc.params_mut()[i] += delta,
                    1 => dec.params_mut()[i] += delta,
                    _ => ls[i] += delta,
                }
            };
            bump(&mut vae, h);
            let up = neg_elbo(&mut vae, &x, &c, rows, &eps);
            bump(&mut vae, -2.0 * h);
            let down = neg_elbo(&mut vae, &x, &c, rows, &eps);
            bump(&mut vae, h);
            let numeric = (up - down) / (2.0 * f64::from(h));
            let err = (numeric - f64::from(analytic)).abs();
            assert!(err < 2e-3 + 2e-2 * numeric.abs(), "{decoder:?} part {which} param {i}: {analytic} vs {numeric}");
        };
        for i in (0..ge.len()).step_by(3) {
            check(0, i, ge[i]);
        }
        for i in (0..gd.len()).step_by(2) {
            check(1, i, gd[i]);
        }
        for (i, &g) in gs.iter().enumerate() {
            check(2, i, g);
        }
    }
}

/// Eigenvalues of a symmetric matrix (cyclic Jacobi rotations), largest first.
fn symmetric_eigenvalues(mut a: Vec<Vec<f64>>) -> Vec<f64> {
    let n = a.len();
    for _ in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j].powi(2))
            .sum();
        if off < 1e-22 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (row_p, row_q) = (a[p].clone(), a[q].clone());
                for (k, (&apk, &aqk)) in row_p.iter().zip(&row_q).enumerate() {
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
            }
        }
    }
    let mut eig: Vec<f64> = (0..n).map(|i| a[i][i]).collect();
    eig.sort_by(|x, y| y.total_cmp(x));
    eig
}

/// Mean log N(x; b, C) over the rows, by Cholesky.
fn gaussian_mean_log_likelihood(x: &[f64], d: usize, b: &[f64], cov: &[Vec<f64>]) -> f64 {
    let mut l = vec![vec![0.0; d]; d];
    for i in 0..d {
        for j in 0..=i {
            let s = cov[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            l[i][j] = if i == j { s.sqrt() } else { s / l[j][j] };
        }
    }
    let log_det: f64 = 2.0 * (0..d).map(|i| l[i][i].ln()).sum::<f64>();
    let rows = x.len() / d;
    let mut total = 0.0;
    for row in x.chunks_exact(d) {
        // Solve L y = x − b; the Mahalanobis term is |y|².
        let mut y = vec![0.0; d];
        for i in 0..d {
            y[i] = (row[i] - b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
        }
        total += -0.5 * (y.iter().map(|v| v * v).sum::<f64>() + log_det + d as f64 * (2.0 * std::f64::consts::PI).ln());
    }
    total / rows as f64
}

#[test]
fn linear_gaussian_vae_recovers_probabilistic_pca() {
    // Data from a PPCA model: x = W z + b + ε, z ~ N(0, I₂), ε ~ N(0, 0.3² I₅).
    let (d, q, n) = (5, 2, 2_000);
    let w_true = [[1.5, 0.2], [-0.8, 1.0], [0.3, -1.2], [1.0, 0.9], [0.0, 0.5]];
    let b_true = [0.5, -1.0, 0.0, 2.0, 1.0];
    let mut r = rng(11);
    let (z, noise) = (normals(&mut r, n * q), normals(&mut r, n * d));
    let mut x = vec![0.0f32; n * d];
    for i in 0..n {
        for j in 0..d {
            let wz: f64 = (0..q).map(|k| w_true[j][k] * f64::from(z[i * q + k])).sum();
            x[i * d + j] = (wz + b_true[j] + 0.3 * f64::from(noise[i * d + j])) as f32;
        }
    }
    // The maximum-likelihood PPCA solution from the sample covariance S: its top q eigenvalues
    // are kept, σ² is the mean of the others (Tipping & Bishop, eq. 8).
    let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
    let mean: Vec<f64> = (0..d).map(|j| (0..n).map(|i| x64[i * d + j]).sum::<f64>() / n as f64).collect();
    let cov = |i: usize, j: usize| {
        (0..n).map(|r| (x64[r * d + i] - mean[i]) * (x64[r * d + j] - mean[j])).sum::<f64>() / n as f64
    };
    let s: Vec<Vec<f64>> = (0..d).map(|i| (0..d).map(|j| cov(i, j)).collect()).collect();
    let lambda = symmetric_eigenvalues(s);
    let sigma2_ml = lambda[q..].iter().sum::<f64>() / (d - q) as f64;
    let mut c_ml_eig = lambda[..q].to_vec();
    c_ml_eig.extend(std::iter::repeat_n(sigma2_ml, d - q));
    let ll_ml = -0.5
        * (d as f64 * (2.0 * std::f64::consts::PI).ln()
            + lambda[..q].iter().map(|l| l.ln()).sum::<f64>()
            + (d - q) as f64 * sigma2_ml.ln()
            + d as f64);

    // A linear VAE: linear encoder and decoder, one shared decoder σ, full-batch Adam.
    let config = VaeConfig { learning_rate: 1e-2, ..VaeConfig::new(d, q, &[]) };
    let mut vae = Vae::new(config, &mut rng(12)).unwrap();
    let mut train_rng = rng(13);
    for _ in 0..4_000 {
        vae.train_step(&x, &[], n, &mut train_rng).unwrap();
    }
    let sigma2 = f64::from(vae.decoder_log_std()[0]).exp().powi(2);
    let (weights, bias) = vae.decoder().layer(0).unwrap();
    let w: Vec<Vec<f64>> = (0..d).map(|j| (0..q).map(|k| f64::from(weights[j * q + k])).collect()).collect();
    let model_cov: Vec<Vec<f64>> = (0..d)
        .map(|i| {
            (0..d).map(|j| (0..q).map(|k| w[i][k] * w[j][k]).sum::<f64>() + if i == j { sigma2 } else { 0.0 }).collect()
        })
        .collect();
    let model_eig = symmetric_eigenvalues(model_cov.clone());
    eprintln!("σ² learned {sigma2:.4}, ML {sigma2_ml:.4}; eigenvalues {model_eig:.3?} vs ML {c_ml_eig:.3?}");
    assert!((sigma2 - sigma2_ml).abs() < 0.05 * sigma2_ml, "σ² {sigma2} vs {sigma2_ml}");
    for (got, want) in model_eig.iter().zip(&c_ml_eig) {
        assert!((got - want).abs() < 0.05 * want, "model covariance eigenvalues {model_eig:?} vs {c_ml_eig:?}");
    }
    // The exact log-likelihood of the learned linear model, and the ELBO below it (§12.3):
    // at the optimum the bound is tight up to Monte-Carlo noise.
    let b: Vec<f64> = bias.iter().map(|&v| f64::from(v)).collect();
    let ll_model = gaussian_mean_log_likelihood(&x64, d, &b, &model_cov);
    let elbo = vae.elbo(&x, &[], n, 20, &mut rng(14)).unwrap().elbo;
    eprintln!("mean log-likelihood: PPCA ML {ll_ml:.4}, learned model {ll_model:.4}, ELBO {elbo:.4}");
    assert!(ll_model <= ll_ml + 1e-6, "the ML solution maximises the likelihood");
    assert!(ll_model > ll_ml - 0.01, "the VAE's model is the ML model: {ll_model} vs {ll_ml}");
    assert!(elbo <= ll_model + 0.005, "ELBO {elbo} above log p(x) {ll_model}");
    assert!(elbo > ll_model - 0.05, "the linear VAE's bound is nearly tight: {elbo} vs {ll_model}");
}

#[test]
fn importance_sampled_log_likelihood_approaches_the_exact_marginal() {
    // A linear VAE part-way through training: its decoder defines the Gaussian marginal
    // N(b, W Wᵀ + σ² I) exactly, while its encoder is not yet the true posterior, so the ELBO
    // sits well below log p(x) and the importance-weighted estimate closes the gap.
    let (d, q, n) = (3, 1, 200);
    let mut r = rng(21);
    let (z, noise) = (normals(&mut r, n * q), normals(&mut r, n * d));
    let x: Vec<f32> = (0..n * d).map(|i| [1.2f32, -0.7, 0.4][i % d] * z[i / d] + 0.2 * noise[i]).collect();
    let config = VaeConfig { learning_rate: 1e-2, ..VaeConfig::new(d, q, &[]) };
    let mut vae = Vae::new(config, &mut rng(22)).unwrap();
    let mut train_rng = rng(23);
    for _ in 0..60 {
        vae.train_step(&x, &[], n, &mut train_rng).unwrap();
    }
    let sigma2 = f64::from(vae.decoder_log_std()[0]).exp().powi(2);
    let (weights, bias) = vae.decoder().layer(0).unwrap();
    let w: Vec<f64> = weights.iter().map(|&v| f64::from(v)).collect();
    let cov: Vec<Vec<f64>> =
        (0..d).map(|i| (0..d).map(|j| w[i] * w[j] + if i == j { sigma2 } else { 0.0 }).collect()).collect();
    let b: Vec<f64> = bias.iter().map(|&v| f64::from(v)).collect();
    let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
    let exact = gaussian_mean_log_likelihood(&x64, d, &b, &cov);
    let mean_ll = |vae: &mut Vae, k: usize| {
        let mut out = vec![0.0; n];
        vae.log_likelihood(&x, &[], n, k, &mut rng(24), &mut out).unwrap();
        out.iter().sum::<f64>() / n as f64
    };
    let (one, many) = (mean_ll(&mut vae, 1), mean_ll(&mut vae, 2_000));
    let elbo = vae.elbo(&x, &[], n, 50, &mut rng(25)).unwrap().elbo;
    eprintln!("exact {exact:.4}, IW K=2000 {many:.4}, K=1 {one:.4}, ELBO {elbo:.4}");
    assert!(exact - elbo > 0.015, "the test needs a loose ELBO: {elbo} vs {exact}");
    assert!((one - elbo).abs() < 0.03, "one importance sample is the ELBO: {one} vs {elbo}");
    assert!((many - exact).abs() < 0.1 * (exact - elbo), "K = 2000 estimate {many} vs exact {exact}");
    assert!(many <= exact + 0.01, "the estimate is a lower bound in expectation: {many} vs {exact}");
}

#[test]
fn conditional_vae_samples_the_conditioned_mode() {
    // x ∈ R²: c = (1, 0) puts x near (+2, +2), c = (0, 1) near (−2, −2); the marginal is bimodal.
    let n = 1_000;
    let mut r = rng(21);
    let noise = normals(&mut r, n * 2);
    let (mut x, mut c) = (Vec::new(), Vec::new());
    for i in 0..n {
        let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
        x.extend([2.0 * sign + 0.3 * noise[2 * i], 2.0 * sign + 0.3 * noise[2 * i + 1]]);
        c.extend(if sign > 0.0 { [1.0, 0.0] } else { [0.0, 1.0] });
    }
    let config = VaeConfig { cond_dim: 2, learning_rate: 3e-3, ..VaeConfig::new(2, 1, &[32]) };
    let mut vae = Vae::new(config, &mut rng(22)).unwrap();
    let mut train_rng = rng(23);
    for _ in 0..2_000 {
        vae.train_step(&x, &c, n, &mut train_rng).unwrap();
    }
    let m = 500;
    for (cond, target) in [([1.0f32, 0.0], 2.0f32), ([0.0, 1.0], -2.0)] {
        let conds: Vec<f32> = cond.repeat(m);
        let mut out = vec![0.0f32; m * 2];
        vae.sample(&conds, m, &mut rng(24), &mut out).unwrap();
        let near = out.chunks_exact(2).filter(|p| (p[0] - target).abs() < 1.0 && (p[1] - target).abs() < 1.0).count();
        assert!(near as f64 >= 0.95 * m as f64, "condition {cond:?}: {near} of {m} samples near {target}");
    }
}

#[test]
fn bad_batches_are_refused() {
    let mut vae =
        Vae::new(VaeConfig { decoder: Decoder::Bernoulli, ..VaeConfig::new(2, 1, &[4]) }, &mut rng(0)).unwrap();
    let eps = [0.0f32; 2];
    let err = vae.loss_and_grads(&[0.0, 1.0, 0.0], &[], 2, &eps).unwrap_err().to_string();
    assert!(err.contains("3 data values") && err.contains("want 4"), "{err}");
    let err = vae.loss_and_grads(&[0.0, 1.0, 2.0, 0.0], &[], 2, &eps).unwrap_err().to_string();
    assert!(err.contains("[0, 1]"), "{err}");
    let err = vae.loss_and_grads(&[0.0, f32::NAN, 1.0, 0.0], &[], 2, &eps).unwrap_err().to_string();
    assert!(err.contains("non-finite"), "{err}");
    assert!(Vae::new(VaeConfig::new(0, 1, &[]), &mut rng(0)).is_err());
}
