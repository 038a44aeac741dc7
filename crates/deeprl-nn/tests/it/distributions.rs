//! Distributions against closed forms (hand-computed log-probs, entropies, KLs) and seeded
//! Monte-Carlo estimates.

use candle_core::{DType, Device, Tensor, Var};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::distributions::softplus;
use deeprl_nn::{
    ActionDistribution, Bernoulli, Categorical, DiagGaussian, Distribution, GaussianMixture, TanhGaussian,
};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

fn t1(v: &[f32]) -> Tensor {
    Tensor::new(v, &Device::Cpu).unwrap()
}

fn t2(rows: &[&[f32]]) -> Tensor {
    let data: Vec<Vec<f32>> = rows.iter().map(|r| r.to_vec()).collect();
    Tensor::new(data, &Device::Cpu).unwrap()
}

fn v1(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).unwrap().to_vec1().unwrap()
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() < tol, "{what}: {a} vs {b}");
}

fn repeat_rows(row: &[f32], n: usize) -> Tensor {
    t2(&vec![row; n])
}

#[test]
fn categorical_log_prob_entropy_mode_and_kl_match_closed_forms() {
    let p: [f64; 3] = [1.0 / 6.0, 2.0 / 6.0, 3.0 / 6.0];
    // logits = ln p + 5 (a shift must not matter); second row uniform.
    let d = Categorical::from_logits(&t2(&[
        &[(p[0] as f32).ln() + 5.0, (p[1] as f32).ln() + 5.0, (p[2] as f32).ln() + 5.0],
        &[0.0, 0.0, 0.0],
    ]))
    .unwrap();
    let lp = v1(&d.log_prob(&Tensor::new(&[2u32, 0], &Device::Cpu).unwrap()).unwrap());
    close(lp[0], 0.5f64.ln(), 1e-6, "log p(2)");
    close(lp[1], -(3f64.ln()), 1e-6, "uniform log p");
    let h = v1(&d.entropy().unwrap());
    let h0: f64 = -p.iter().map(|x| x * x.ln()).sum::<f64>();
    close(h[0], h0, 1e-6, "entropy");
    close(h[1], 3f64.ln(), 1e-6, "uniform entropy");
    assert_eq!(d.mode().unwrap().to_vec1::<u32>().unwrap(), vec![2, 0]);
    let q = Categorical::from_logits(&t2(&[&[0.0, 0.0, 0.0], &[0.0, 0.0, 0.0]])).unwrap();
    let kl = v1(&d.kl(&q).unwrap());
    let kl0: f64 = p.iter().map(|x| x * (x * 3.0).ln()).sum();
    close(kl[0], kl0, 1e-6, "kl");
    close(kl[1], 0.0, 1e-7, "kl of equal");
    // Float action indices are accepted; out-of-range ones are not.
    close(v1(&d.log_prob(&t1(&[1.0, 1.0])).unwrap())[0], (1.0f64 / 3.0).ln(), 1e-6, "f32 index");
    assert!(d.log_prob(&Tensor::new(&[3u32, 0], &Device::Cpu).unwrap()).is_err());
    assert!(d.log_prob(&Tensor::new(&[0u32], &Device::Cpu).unwrap()).is_err());
}

#[test]
fn categorical_samples_follow_the_probabilities_and_are_seeded() {
    let n = 12_000;
    let logits = repeat_rows(&[(1f32 / 6.0).ln(), (2f32 / 6.0).ln(), (3f32 / 6.0).ln()], n);
    let d = Categorical::from_logits(&logits).unwrap();
    let s = d.sample(&mut rng_from_seed(7)).unwrap().to_vec1::<u32>().unwrap();
    assert_eq!(s, d.sample(&mut rng_from_seed(7)).unwrap().to_vec1::<u32>().unwrap());
    for (k, p) in [1.0 / 6.0, 2.0 / 6.0, 0.5].iter().enumerate() {
        let freq = s.iter().filter(|&&x| x as usize == k).count() as f64 / n as f64;
        close(freq, *p, 0.015, &format!("frequency of {k}"));
    }
}

#[test]
fn categorical_kl_matches_monte_carlo() {
    let n = 20_000;
    let p = Categorical::from_logits(&repeat_rows(&[1.0, -0.5, 0.3, 2.0], n)).unwrap();
    let q = Categorical::from_logits(&repeat_rows(&[0.0, 0.5, -1.0, 1.0], n)).unwrap();
    let x = p.sample(&mut rng_from_seed(11)).unwrap();
    let mc =
        v1(&(p.log_prob(&x).unwrap() - q.log_prob(&x).unwrap()).unwrap().mean_all().unwrap().unsqueeze(0).unwrap())[0];
    let exact = v1(&p.kl(&q).unwrap())[0];
    close(mc, exact, 0.02, "categorical KL vs MC");
}

#[test]
fn diag_gaussian_matches_closed_forms() {
    // μ = [0.5, −1], σ = [2, 1], x = [1.5, 0]: z = [0.5, 1].
    let d = DiagGaussian::new(&t2(&[&[0.5, -1.0]]), &t1(&[2f32.ln(), 0.0])).unwrap();
    let lp = v1(&d.log_prob(&t2(&[&[1.5, 0.0]])).unwrap())[0];
    close(lp, -0.625 - 2f64.ln() - LN_2PI, 1e-6, "log_prob");
    let h = v1(&d.entropy().unwrap())[0];
    close(h, LN_2PI + 1.0 + 2f64.ln(), 1e-6, "entropy");
    assert_eq!(d.mode().unwrap().to_vec2::<f32>().unwrap(), vec![vec![0.5, -1.0]]);
    // KL(N(0.5, 2²) ‖ N(0, 1)) + KL(N(−1, 1) ‖ N(1, 0.5²)), each from the scalar formula.
    let q = DiagGaussian::new(&t2(&[&[0.0, 1.0]]), &t2(&[&[0.0, 0.5f32.ln()]])).unwrap();
    let k1 = 0.0 - 2f64.ln() + (4.0 + 0.25) / 2.0 - 0.5;
    let k2 = 0.5f64.ln() - 0.0 + (1.0 + 4.0) / (2.0 * 0.25) - 0.5;
    close(v1(&d.kl(&q).unwrap())[0], k1 + k2, 1e-5, "kl");
    assert!(DiagGaussian::new(&t2(&[&[0.0, 0.0]]), &t1(&[0.0, 0.0, 0.0])).is_err());
}

#[test]
fn diag_gaussian_kl_and_moments_match_monte_carlo() {
    let n = 20_000;
    let p = DiagGaussian::new(&repeat_rows(&[0.3, -0.2], n), &t1(&[-0.5, 0.2])).unwrap();
    let q = DiagGaussian::new(&repeat_rows(&[0.0, 0.4], n), &t1(&[0.1, -0.3])).unwrap();
    let x = p.sample(&mut rng_from_seed(5)).unwrap();
    let mean: Vec<f32> = x.mean(0).unwrap().to_vec1().unwrap();
    close(mean[0] as f64, 0.3, 0.01, "sample mean");
    let mc =
        (p.log_prob(&x).unwrap() - q.log_prob(&x).unwrap()).unwrap().mean_all().unwrap().to_scalar::<f32>().unwrap();
    let exact = v1(&p.kl(&q).unwrap())[0];
    close(mc as f64, exact, 0.02, "gaussian KL vs MC");
}

#[test]
fn diag_gaussian_rsample_carries_gradients_to_mean_and_log_std() {
    let mean = Var::new(&[[0.5f32, -1.0]], &Device::Cpu).unwrap();
    let log_std = Var::new(&[0.3f32, -0.2], &Device::Cpu).unwrap();
    let d = DiagGaussian::new(mean.as_tensor(), log_std.as_tensor()).unwrap();
    let x = d.rsample(&mut rng_from_seed(3)).unwrap();
    let grads = x.sum_all().unwrap().backward().unwrap();
    assert_eq!(grads.get(mean.as_tensor()).unwrap().to_vec2::<f32>().unwrap(), vec![vec![1.0, 1.0]]);
    // ∂x/∂ log σ = σ ε = x − μ.
    let g = grads.get(log_std.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
    let diff = (&x - mean.as_tensor()).unwrap().squeeze(0).unwrap().to_vec1::<f32>().unwrap();
    for (a, b) in g.iter().zip(&diff) {
        close(*a as f64, *b as f64, 1e-6, "d x / d log_std");
    }
    // `sample` is detached.
    assert!(
        d.sample(&mut rng_from_seed(3)).unwrap().sum_all().unwrap().backward().unwrap().get(mean.as_tensor()).is_none()
    );
}

#[test]
fn tanh_gaussian_log_det_is_stable_and_log_prob_matches_change_of_variables() {
    // Naive log(1 − tanh²u) at u = 0.5 versus the stable form.
    let ld = v1(&TanhGaussian::log_det_jacobian(&t2(&[&[0.5, -1.2]])).unwrap())[0];
    let naive = (1.0 - 0.5f64.tanh().powi(2)).ln() + (1.0 - 1.2f64.tanh().powi(2)).ln();
    close(ld, naive, 1e-6, "log det");
    // At u = 20 the naive form is log(0) in f32; the stable one is 2(log 2 − 20 − softplus(−40)).
    let far = v1(&TanhGaussian::log_det_jacobian(&t2(&[&[20.0]])).unwrap())[0];
    close(far, 2.0 * (2f64.ln() - 20.0), 1e-4, "log det at u = 20");
    // log p(tanh u) for μ = 0, σ = 1, u = 0.5.
    let d = TanhGaussian::new(&t2(&[&[0.0]]), &t1(&[0.0])).unwrap();
    let a = t2(&[&[0.5f32.tanh()]]);
    let lp = v1(&d.log_prob(&a).unwrap())[0];
    close(lp, -0.125 - 0.5 * LN_2PI - (1.0 - 0.5f64.tanh().powi(2)).ln(), 1e-5, "tanh log_prob");
    assert!(v1(&d.log_prob(&t2(&[&[1.0]])).unwrap())[0].is_finite(), "log_prob at the edge is finite");
    assert_eq!(d.mode().unwrap().to_vec2::<f32>().unwrap(), vec![vec![0.0]]);
}

#[test]
fn tanh_gaussian_samples_and_their_log_probs_are_consistent() {
    let d = TanhGaussian::new(&t2(&[&[0.3, -0.4], &[1.0, 0.0]]), &t1(&[-0.3, 0.1])).unwrap();
    let (a, lp) = d.rsample_with_log_prob(&mut rng_from_seed(9)).unwrap();
    assert!(a.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap() < 1.0);
    let recomputed = v1(&d.log_prob(&a).unwrap());
    for (x, y) in v1(&lp).iter().zip(&recomputed) {
        close(*x, *y, 1e-3, "log p from u vs from atanh(a)");
    }
    // KL is invariant under tanh: equals the base Gaussian KL.
    let q = TanhGaussian::new(&t2(&[&[0.0, 0.0], &[0.0, 0.0]]), &t1(&[0.0, 0.0])).unwrap();
    assert_eq!(v1(&d.kl(&q).unwrap()), v1(&d.base().kl(q.base()).unwrap()));
    // The MC entropy estimate is below the Gaussian's (squashing only removes entropy) and the
    // deterministic approximation is close to it for a narrow distribution.
    // σ = e⁻³: the approximation's bias is about ½ f''(μ) σ² ≈ 0.0024.
    let rows = 4000;
    let narrow = TanhGaussian::new(&repeat_rows(&[0.2], rows), &t1(&[-3.0])).unwrap();
    let mc = v1(&narrow.entropy_mc(&mut rng_from_seed(1), 5).unwrap()).iter().sum::<f64>() / rows as f64;
    close(mc, v1(&narrow.entropy().unwrap())[0], 0.02, "narrow entropy approximation");
    assert!(mc < v1(&narrow.base().entropy().unwrap())[0]);
}

#[test]
fn bernoulli_matches_closed_forms_and_monte_carlo() {
    // logits [0, ln 3] → p = [0.5, 0.75].
    let d = Bernoulli::from_logits(&t2(&[&[0.0, 3f32.ln()]])).unwrap();
    close(v1(&d.log_prob(&t2(&[&[1.0, 0.0]])).unwrap())[0], 0.5f64.ln() + 0.25f64.ln(), 1e-6, "log_prob");
    let h = 2f64.ln() - (0.75 * 0.75f64.ln() + 0.25 * 0.25f64.ln());
    close(v1(&d.entropy().unwrap())[0], h, 1e-6, "entropy");
    assert_eq!(d.mode().unwrap().to_vec2::<f32>().unwrap(), vec![vec![0.0, 1.0]]);
    // q: p = [0.25, 0.5].
    let q = Bernoulli::from_logits(&t2(&[&[-(3f32.ln()), 0.0]])).unwrap();
    let kl = 0.5 * (0.5f64 / 0.25).ln()
        + 0.5 * (0.5f64 / 0.75).ln()
        + 0.75 * (0.75f64 / 0.5).ln()
        + 0.25 * (0.25f64 / 0.5).ln();
    close(v1(&d.kl(&q).unwrap())[0], kl, 1e-6, "kl");

    let n = 20_000;
    let p = Bernoulli::from_logits(&repeat_rows(&[0.0, 3f32.ln()], n)).unwrap();
    let q = Bernoulli::from_logits(&repeat_rows(&[-(3f32.ln()), 0.0], n)).unwrap();
    let x = p.sample(&mut rng_from_seed(2)).unwrap();
    let freq: Vec<f32> = x.mean(0).unwrap().to_vec1().unwrap();
    close(freq[1] as f64, 0.75, 0.015, "frequency");
    let mc =
        (p.log_prob(&x).unwrap() - q.log_prob(&x).unwrap()).unwrap().mean_all().unwrap().to_scalar::<f32>().unwrap();
    close(mc as f64, kl, 0.02, "bernoulli KL vs MC");
}

#[test]
fn softplus_is_exact_and_does_not_overflow() {
    let s = v1(&softplus(&t1(&[0.0, 2.0, -3.0, 100.0, -100.0])).unwrap());
    close(s[0], 2f64.ln(), 1e-6, "softplus 0");
    close(s[1], (1.0 + 2f64.exp()).ln(), 1e-6, "softplus 2");
    close(s[2], (1.0 + (-3f64).exp()).ln(), 1e-6, "softplus -3");
    close(s[3], 100.0, 1e-4, "softplus 100");
    assert!(s[4] >= 0.0 && s[4] < 1e-30);
}

fn mixture(batch: usize) -> GaussianMixture {
    // w = [0.5, 0.5], components N(−1, 1) and N(2, 0.5²).
    let logits = repeat_rows(&[0.0, 0.0], batch);
    let means = Tensor::new(vec![vec![vec![-1f32], vec![2.0]]; batch], &Device::Cpu).unwrap();
    let log_stds = Tensor::new(&[[0f32], [0.5f32.ln()]], &Device::Cpu).unwrap();
    GaussianMixture::new(&logits, &means, &log_stds).unwrap()
}

fn normal_pdf(x: f64, m: f64, s: f64) -> f64 {
    (-(x - m).powi(2) / (2.0 * s * s)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
}

#[test]
fn gaussian_mixture_log_prob_mode_and_samples() {
    let d = mixture(1);
    let lp = v1(&d.log_prob(&t2(&[&[0.0]])).unwrap())[0];
    close(lp, (0.5 * normal_pdf(0.0, -1.0, 1.0) + 0.5 * normal_pdf(0.0, 2.0, 0.5)).ln(), 1e-6, "mixture log_prob");
    // Mode: the mean of the heavier component.
    let heavy = GaussianMixture::new(
        &t2(&[&[0.0, 1.0]]),
        &Tensor::new(&[[[-1f32, 3.0], [2.0, 4.0]]], &Device::Cpu).unwrap(),
        &Tensor::zeros((2, 2), DType::F32, &Device::Cpu).unwrap(),
    )
    .unwrap();
    assert_eq!(heavy.mode().unwrap().to_vec2::<f32>().unwrap(), vec![vec![2.0, 4.0]]);

    let n = 20_000;
    let d = mixture(n);
    let x = d.sample(&mut rng_from_seed(4)).unwrap();
    let xs: Vec<f32> = x.squeeze(1).unwrap().to_vec1().unwrap();
    let mean = xs.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    close(mean, 0.5, 0.03, "mixture mean");
    let second = xs.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / n as f64;
    close(second, 0.5 * (1.0 + 1.0) + 0.5 * (0.25 + 4.0), 0.1, "mixture second moment");
    // Entropy: the closed-form upper bound is above the MC estimate, by at most H(w) = ln 2.
    let mc = v1(&d.entropy_mc(&mut rng_from_seed(8), 1).unwrap()).iter().sum::<f64>() / n as f64;
    let bound = v1(&mixture(1).entropy().unwrap())[0];
    assert!(mc < bound && bound - mc < 2f64.ln(), "mc {mc} bound {bound}");
}

#[test]
fn gaussian_mixture_kl_is_exact_for_one_component_and_near_monte_carlo() {
    let single = |m: f32, ls: f32| {
        GaussianMixture::new(
            &t2(&[&[0.0]]),
            &Tensor::new(&[[[m]]], &Device::Cpu).unwrap(),
            &Tensor::new(&[[[ls]]], &Device::Cpu).unwrap(),
        )
        .unwrap()
    };
    let gauss = |m: f32, ls: f32| DiagGaussian::new(&t2(&[&[m]]), &t2(&[&[ls]])).unwrap();
    let exact = v1(&gauss(0.3, -0.2).kl(&gauss(-0.5, 0.4)).unwrap())[0];
    close(v1(&single(0.3, -0.2).kl(&single(-0.5, 0.4)).unwrap())[0], exact, 1e-6, "K = 1");

    let n = 20_000;
    let p = mixture(n);
    let q_logits = repeat_rows(&[0.5, -0.5], n);
    let q_means = Tensor::new(vec![vec![vec![-0.5f32], vec![1.5]]; n], &Device::Cpu).unwrap();
    let q = GaussianMixture::new(&q_logits, &q_means, &Tensor::new(&[[0.2f32], [0.0]], &Device::Cpu).unwrap()).unwrap();
    let x = p.sample(&mut rng_from_seed(6)).unwrap();
    let mc =
        (p.log_prob(&x).unwrap() - q.log_prob(&x).unwrap()).unwrap().mean_all().unwrap().to_scalar::<f32>().unwrap();
    let approx = v1(&p.kl(&q).unwrap())[0];
    close(approx, mc as f64, 0.1, "variational KL vs MC");
}

#[test]
fn action_distribution_dispatches_and_rejects_mixed_families() {
    let cat = ActionDistribution::Categorical(Categorical::from_logits(&t2(&[&[0.0, 0.0]])).unwrap());
    let gauss = ActionDistribution::DiagGaussian(DiagGaussian::new(&t2(&[&[0.0]]), &t1(&[0.0])).unwrap());
    close(v1(&cat.entropy().unwrap())[0], 2f64.ln(), 1e-6, "dispatch entropy");
    close(v1(&gauss.log_prob(&t2(&[&[0.0]])).unwrap())[0], -0.5 * LN_2PI, 1e-6, "dispatch log_prob");
    assert!(cat.kl(&cat).is_ok());
    let err = cat.kl(&gauss).unwrap_err().to_string();
    assert!(err.contains("Categorical") && err.contains("DiagGaussian"), "{err}");
}
