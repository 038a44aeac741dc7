//! Information-theoretic quantities of learning without rewards (notes §19.1): entropy of a
//! state marginal `H(π(s)) = −E[log π(s)]`, mutual information
//! `I(X; Y) = H(Y) − H(Y | X)`, and empowerment `I(s_{t+1}; a_t)` maximised over the action
//! distribution, which is the capacity of the channel from actions to next states.
//!
//! - [`plugin_entropy`] / [`miller_madow_entropy`] and [`plugin_mutual_information`]: from visit
//!   counts of discrete states (or binned continuous ones);
//! - [`grid_entropy`]: the plug-in entropy of the cells of a grid over a box that continuous
//!   samples fall in;
//! - [`knn_entropy`]: the Kozachenko–Leonenko nearest-neighbour estimate for continuous
//!   samples, `Ĥ = ψ(N) − ψ(k) + log V_d + (d/N) Σ_i log ε_i` with `ε_i` the distance from
//!   sample `i` to its `k`-th neighbour and `V_d` the volume of the unit ball;
//! - [`ksg_mutual_information`]: the Kraskov–Stögbauer–Grassberger estimate (their first
//!   form, max-norm), `Î = ψ(k) + ψ(N) − ⟨ψ(n_x + 1) + ψ(n_y + 1)⟩`;
//! - [`channel_capacity`]: Blahut–Arimoto, the exact empowerment of a known channel
//!   `p(s' | a)`, and [`empowerment`] of a tabular MDP's state over `n`-step action sequences;
//! - [`variational_empowerment`]: the sample-based variational lower bound
//!   `I ≥ E_{ω(a) p(s'|a)}[log q(a | s') − log ω(a)]` (Mohamed & Rezende, 2015), with a source
//!   `ω` and an inverse model `q` learned by stochastic gradient ascent from sampled
//!   transitions only; it equals the capacity when both are optimal.
//!
//! All quantities are in nats.

use deeprl_core::seeding::DeepRng;
use deeprl_core::tabular::TabularMdp;
use rand::RngExt;

use super::special::{digamma, ln_gamma};
use super::{ExplorationError, Result};

fn invalid(name: &str, reason: impl Into<String>) -> ExplorationError {
    ExplorationError::InvalidOption { name: name.into(), reason: reason.into() }
}

/// `−Σ p log p` of the empirical distribution of `counts` (0 for no counts).
pub fn plugin_entropy(counts: &[u64]) -> f64 {
    let n: u64 = counts.iter().sum();
    if n == 0 {
        return 0.0;
    }
    let n = n as f64;
    counts.iter().filter(|&&c| c > 0).map(|&c| c as f64 / n).map(|p| -p * p.ln()).sum()
}

/// [`plugin_entropy`] plus the Miller–Madow correction `(m − 1) / 2N` (`m` cells seen), which
/// removes the plug-in estimate's first-order downward bias.
pub fn miller_madow_entropy(counts: &[u64]) -> f64 {
    let n: u64 = counts.iter().sum();
    let seen = counts.iter().filter(|&&c| c > 0).count();
    if n == 0 {
        return 0.0;
    }
    plugin_entropy(counts) + (seen.saturating_sub(1)) as f64 / (2.0 * n as f64)
}

/// [`plugin_entropy`] of the grid cells that `samples` (rows of `dim`) fall in, the box
/// `[low, high]` cut into `bins` equal cells per axis (points outside count in the edge cells):
/// the entropy of a continuous distribution at that resolution, robust to repeated points,
/// at most `dim · ln bins`.
pub fn grid_entropy(samples: &[f64], dim: usize, low: &[f64], high: &[f64], bins: usize) -> Result<f64> {
    if dim == 0 || samples.is_empty() || !samples.len().is_multiple_of(dim) {
        return Err(invalid("samples", format!("{} values do not make rows of {dim}", samples.len())));
    }
    if samples.iter().any(|v| !v.is_finite()) {
        return Err(invalid("samples", "samples must be finite"));
    }
    if low.len() != dim || high.len() != dim || low.iter().zip(high).any(|(l, h)| !(l.is_finite() && h > l)) {
        return Err(invalid("bounds", format!("need {dim} finite bounds with low < high")));
    }
    if bins == 0 {
        return Err(invalid("bins", "needs at least 1 bin per axis"));
    }
    let mut cells = std::collections::BTreeMap::<Vec<usize>, u64>::new();
    for row in samples.chunks_exact(dim) {
        let key = (0..dim)
            .map(|j| (((row[j] - low[j]) / (high[j] - low[j]) * bins as f64).floor().max(0.0) as usize).min(bins - 1))
            .collect();
        *cells.entry(key).or_default() += 1;
    }
    Ok(plugin_entropy(&cells.into_values().collect::<Vec<_>>()))
}

/// `I(X; Y) = H(X) + H(Y) − H(X, Y)` of the empirical joint distribution `joint[x][y]`.
pub fn plugin_mutual_information(joint: &[Vec<u64>]) -> Result<f64> {
    let width = joint.first().map_or(0, Vec::len);
    if joint.iter().any(|row| row.len() != width) {
        return Err(invalid("joint", "every row of the joint count table needs the same length"));
    }
    let rows: Vec<u64> = joint.iter().map(|r| r.iter().sum()).collect();
    let cols: Vec<u64> = (0..width).map(|y| joint.iter().map(|r| r[y]).sum()).collect();
    let cells: Vec<u64> = joint.iter().flatten().copied().collect();
    Ok((plugin_entropy(&rows) + plugin_entropy(&cols) - plugin_entropy(&cells)).max(0.0))
}

/// Checks `samples` holds `n ≥ k + 1` finite rows of `dim` values; returns `n`.
fn check_samples(samples: &[f64], dim: usize, k: usize, name: &str) -> Result<usize> {
    if dim == 0 || !samples.len().is_multiple_of(dim) {
        return Err(invalid(name, format!("{} values do not make rows of {dim}", samples.len())));
    }
    let n = samples.len() / dim;
    if k == 0 || n <= k {
        return Err(invalid("k", format!("needs 1 <= k < samples ({n}), got {k}")));
    }
    if samples.iter().any(|v| !v.is_finite()) {
        return Err(invalid(name, "samples must be finite"));
    }
    Ok(n)
}

/// The `k`-th smallest of `d` (after sorting a copy's prefix).
fn kth_smallest(d: &mut [f64], k: usize) -> f64 {
    let (_, kth, _) = d.select_nth_unstable_by(k - 1, f64::total_cmp);
    *kth
}

/// Kozachenko–Leonenko entropy of the density that drew `samples` (rows of `dim`), with the
/// `k`-th nearest neighbour (Euclidean). O(N²): meant for up to a few thousand samples.
pub fn knn_entropy(samples: &[f64], dim: usize, k: usize) -> Result<f64> {
    let n = check_samples(samples, dim, k, "samples")?;
    let row = |i: usize| &samples[i * dim..(i + 1) * dim];
    let d = dim as f64;
    // log V_d = (d/2) log π − log Γ(d/2 + 1).
    let log_ball = 0.5 * d * std::f64::consts::PI.ln() - ln_gamma(0.5 * d + 1.0);
    let mut dist = vec![0.0; n - 1];
    let mut sum_log = 0.0;
    for i in 0..n {
        let others = (0..n).filter(|&j| j != i);
        for (slot, j) in dist.iter_mut().zip(others) {
            *slot = row(i).iter().zip(row(j)).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        }
        // Duplicates have distance 0; a floor keeps the log finite.
        sum_log += kth_smallest(&mut dist, k).max(1e-300).ln();
    }
    Ok(digamma(n as f64) - digamma(k as f64) + log_ball + d * sum_log / n as f64)
}

/// KSG mutual information between paired samples `x` (rows of `dx`) and `y` (rows of `dy`).
pub fn ksg_mutual_information(x: &[f64], dx: usize, y: &[f64], dy: usize, k: usize) -> Result<f64> {
    let n = check_samples(x, dx, k, "x")?;
    if check_samples(y, dy, k, "y")? != n {
        return Err(invalid("y", format!("x has {n} samples, y {}", y.len() / dy)));
    }
    let cheb = |v: &[f64], d: usize, i: usize, j: usize| {
        v[i * d..(i + 1) * d].iter().zip(&v[j * d..(j + 1) * d]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
    };
    let mut joint = vec![0.0; n - 1];
    let mut sum = 0.0;
    for i in 0..n {
        for (slot, j) in joint.iter_mut().zip((0..n).filter(|&j| j != i)) {
            *slot = cheb(x, dx, i, j).max(cheb(y, dy, i, j));
        }
        let eps = kth_smallest(&mut joint, k);
        // Neighbours strictly closer than ε in each marginal.
        let count = |v: &[f64], d: usize| (0..n).filter(|&j| j != i && cheb(v, d, i, j) < eps).count();
        sum += digamma((count(x, dx) + 1) as f64) + digamma((count(y, dy) + 1) as f64);
    }
    Ok(digamma(k as f64) + digamma(n as f64) - sum / n as f64)
}

/// `KL(p(·|a) ‖ r)` for every row `a` of `channel`.
fn row_divergences(channel: &[Vec<f64>], r: &[f64]) -> Vec<f64> {
    channel
        .iter()
        .map(|row| row.iter().zip(r).filter(|(p, _)| **p > 0.0).map(|(p, q)| p * (p / q).ln()).sum())
        .collect()
}

/// Checks a channel `p[a][s']`: rows of one length summing to 1.
fn check_channel(channel: &[Vec<f64>]) -> Result<usize> {
    let width = channel.first().map_or(0, Vec::len);
    if width == 0 {
        return Err(invalid("channel", "needs at least one input and one output"));
    }
    for (a, row) in channel.iter().enumerate() {
        let sum: f64 = row.iter().sum();
        if row.len() != width || row.iter().any(|p| !(p.is_finite() && *p >= 0.0)) || (sum - 1.0).abs() > 1e-6 {
            return Err(invalid("channel", format!("row {a} is not a distribution over {width} outcomes")));
        }
    }
    Ok(width)
}

/// The capacity `max_ω I(A; S')` of the channel `p(s' | a) = channel[a][s']` and the source
/// `ω(a)` that attains it, by Blahut–Arimoto: `ω(a) ← ω(a) exp KL(p(·|a) ‖ Σ_a ω(a) p(·|a))`,
/// normalised, until the upper and lower bounds on the capacity meet within `tol`.
pub fn channel_capacity(channel: &[Vec<f64>], tol: f64) -> Result<(f64, Vec<f64>)> {
    let width = check_channel(channel)?;
    let m = channel.len();
    let mut source = vec![1.0 / m as f64; m];
    for _ in 0..100_000 {
        let marginal: Vec<f64> =
            (0..width).map(|s| source.iter().zip(channel).map(|(w, row)| w * row[s]).sum()).collect();
        let kl = row_divergences(channel, &marginal);
        let lower: f64 = source.iter().zip(&kl).map(|(w, d)| w * d).sum();
        let upper = kl.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if upper - lower < tol {
            return Ok((lower, source));
        }
        let z: f64 = source.iter().zip(&kl).map(|(w, d)| w * d.exp()).sum();
        for (w, d) in source.iter_mut().zip(&kl) {
            *w *= d.exp() / z;
        }
    }
    Err(invalid("tol", format!("Blahut–Arimoto did not reach {tol} in 100000 iterations")))
}

/// The channel from `horizon`-step action sequences (index `a_1 + |A| a_2 + …`) to the state
/// reached from `state` in `mdp`.
pub fn sequence_channel(mdp: &TabularMdp, state: usize, horizon: usize) -> Result<Vec<Vec<f64>>> {
    let (ns, na) = (mdp.n_states, mdp.n_actions);
    if state >= ns {
        return Err(invalid("state", format!("{state} is not a state of the {ns}-state MDP")));
    }
    if horizon == 0 || (na as f64).powi(horizon as i32) > 65_536.0 {
        return Err(invalid("horizon", format!("needs 1 <= |A|^horizon <= 65536, got {na}^{horizon}")));
    }
    let mut channel = vec![{
        let mut p = vec![0.0; ns];
        p[state] = 1.0;
        p
    }];
    for _ in 0..horizon {
        let mut next = Vec::with_capacity(channel.len() * na);
        for a in 0..na {
            for p in &channel {
                let mut q = vec![0.0; ns];
                for (s, &ps) in p.iter().enumerate().filter(|(_, ps)| **ps > 0.0) {
                    for t in &mdp.transitions[s][a] {
                        q[t.next_state] += ps * t.prob;
                    }
                }
                next.push(q);
            }
        }
        channel = next;
    }
    Ok(channel)
}

/// Empowerment of `state`: the capacity from `horizon`-step action sequences to the state they
/// reach (notes §19.1, `I(s_{t+n}; a_{t..t+n})` maximised over the sequence distribution).
pub fn empowerment(mdp: &TabularMdp, state: usize, horizon: usize) -> Result<f64> {
    Ok(channel_capacity(&sequence_channel(mdp, state, horizon)?, 1e-9)?.0)
}

/// What [`variational_empowerment`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct VariationalEstimate {
    /// The Monte-Carlo estimate of the bound on fresh samples.
    pub bound: f64,
    /// Its standard error.
    pub std_error: f64,
    /// The learned source `ω(a)`.
    pub source: Vec<f64>,
}

fn softmax(logits: &[f64]) -> Vec<f64> {
    let top = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = logits.iter().map(|l| (l - top).exp()).collect();
    let z: f64 = e.iter().sum();
    e.into_iter().map(|x| x / z).collect()
}

/// Draws an index from the distribution `p`.
fn draw(p: &[f64], rng: &mut DeepRng) -> usize {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (i, &pi) in p.iter().enumerate() {
        acc += pi;
        if u < acc {
            return i;
        }
    }
    p.len() - 1
}

/// The variational bound on the capacity of `channel`, learned from `steps` minibatches of
/// `batch` sampled `(a, s')` pairs (the channel is only sampled, never read): the inverse model
/// `q(a | s')` (a table of logits) ascends `log q(a|s')`, the source `ω` (logits) ascends the
/// bound through the score function `∇ log ω(a) · (log q(a|s') − log ω(a))` with a mean
/// baseline, both with step `learning_rate`; then the bound is averaged over `eval` fresh samples.
pub fn variational_empowerment(
    channel: &[Vec<f64>],
    (steps, batch, eval): (usize, usize, usize),
    learning_rate: f64,
    rng: &mut DeepRng,
) -> Result<VariationalEstimate> {
    let width = check_channel(channel)?;
    let m = channel.len();
    if steps == 0 || batch == 0 || eval < 2 || !(learning_rate.is_finite() && learning_rate > 0.0) {
        return Err(invalid("steps", "needs steps, batch >= 1, eval >= 2 and a positive learning rate"));
    }
    let mut source_logits = vec![0.0; m];
    let mut q_logits = vec![vec![0.0; m]; width];
    let sample = |omega: &[f64], rng: &mut DeepRng| {
        let a = draw(omega, rng);
        (a, draw(&channel[a], rng))
    };
    let mut q_grad = vec![vec![0.0; m]; width];
    for _ in 0..steps {
        let omega = softmax(&source_logits);
        let pairs: Vec<(usize, usize)> = (0..batch).map(|_| sample(&omega, rng)).collect();
        // Both gradients at this step's parameters: q(·|s') once per pair.
        let q: Vec<Vec<f64>> = pairs.iter().map(|&(_, s)| softmax(&q_logits[s])).collect();
        let scores: Vec<f64> = pairs.iter().zip(&q).map(|(&(a, _), q)| q[a].ln() - omega[a].ln()).collect();
        let baseline = scores.iter().sum::<f64>() / batch as f64;
        let mut source_grad = vec![0.0; m];
        for ((&(a, s), score), q) in pairs.iter().zip(&scores).zip(&q) {
            // ∇ log ω(a) = e_a − ω for softmax logits; the −log ω term's own gradient has mean 0.
            for (g, (b, w)) in source_grad.iter_mut().zip(omega.iter().enumerate()) {
                *g += (f64::from(u8::from(a == b)) - w) * (score - baseline) / batch as f64;
            }
            for (g, (b, qb)) in q_grad[s].iter_mut().zip(q.iter().enumerate()) {
                *g += (f64::from(u8::from(a == b)) - qb) / batch as f64;
            }
        }
        for (l, g) in source_logits.iter_mut().zip(&source_grad) {
            *l += learning_rate * g;
        }
        // Each row of q sees only the pairs that landed on its s', about batch/|S'| of them:
        // scaled by the |A| inputs so a row's step does not shrink with the table's size.
        for (logits, grad) in q_logits.iter_mut().zip(q_grad.iter_mut()) {
            for (l, g) in logits.iter_mut().zip(grad.iter_mut()) {
                *l += learning_rate * m as f64 * *g;
                *g = 0.0;
            }
        }
    }
    let omega = softmax(&source_logits);
    let values: Vec<f64> = (0..eval)
        .map(|_| {
            let (a, s) = sample(&omega, rng);
            softmax(&q_logits[s])[a].ln() - omega[a].ln()
        })
        .collect();
    let mean = values.iter().sum::<f64>() / eval as f64;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (eval - 1) as f64;
    Ok(VariationalEstimate { bound: mean, std_error: (var / eval as f64).sqrt(), source: omega })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn normals(n: usize, rng: &mut DeepRng) -> Vec<f64> {
        (0..n).map(|_| StandardNormal.sample(rng)).collect()
    }

    #[test]
    fn plugin_entropies_and_information_match_hand_values() {
        assert!((plugin_entropy(&[5, 5, 5, 5]) - 4f64.ln()).abs() < 1e-12);
        assert_eq!(plugin_entropy(&[0, 7, 0]), 0.0);
        assert!((miller_madow_entropy(&[1, 1]) - (2f64.ln() + 0.25)).abs() < 1e-12);
        // X = Y uniform on 2 values: I = log 2; independent: 0.
        assert!((plugin_mutual_information(&[vec![10, 0], vec![0, 10]]).unwrap() - 2f64.ln()).abs() < 1e-12);
        assert!(plugin_mutual_information(&[vec![5, 5], vec![5, 5]]).unwrap().abs() < 1e-12);
        assert!(plugin_mutual_information(&[vec![1, 2], vec![3]]).is_err());
    }

    #[test]
    fn nearest_neighbour_entropy_recovers_gaussian_and_uniform_closed_forms() {
        let mut rng = DeepRng::seed_from_u64(0);
        // N(0, σ² I_2), σ = 2: H = log(2π e σ²).
        let x: Vec<f64> = normals(4000, &mut rng).into_iter().map(|v| 2.0 * v).collect();
        let exact = (2.0 * std::f64::consts::PI * std::f64::consts::E * 4.0).ln();
        let est = knn_entropy(&x, 2, 3).unwrap();
        assert!((est - exact).abs() < 0.05, "Gaussian: {est} vs {exact}");
        // Uniform on [0, 3]^3: H = 3 log 3.
        let u: Vec<f64> = (0..3 * 3000).map(|_| 3.0 * rng.random::<f64>()).collect();
        let est = knn_entropy(&u, 3, 3).unwrap();
        assert!((est - 3.0 * 3f64.ln()).abs() < 0.1, "uniform: {est}");
        assert!(knn_entropy(&[1.0, 2.0], 1, 2).is_err(), "k must be below the sample count");
        assert!(knn_entropy(&[1.0, f64::NAN, 3.0], 1, 1).is_err());
    }

    #[test]
    fn grid_entropy_counts_cells_and_clamps_points_outside_the_box() {
        // One point at each cell centre of a 4 × 4 grid over [0, 2]²: uniform, H = ln 16.
        let grid: Vec<f64> = (0..16).flat_map(|i| [0.25 + 0.5 * (i % 4) as f64, 0.25 + 0.5 * (i / 4) as f64]).collect();
        let h = grid_entropy(&grid, 2, &[0.0, 0.0], &[2.0, 2.0], 4).unwrap();
        assert!((h - 16f64.ln()).abs() < 1e-12, "{h}");
        // Repeated points (a point pinned in a corner) give a finite value: two cells, half each.
        let pinned = [0.0, 0.0, 0.0, 0.0, -5.0, -5.0, 1.9, 1.9, 1.9, 1.9, 9.0, 9.0];
        let h = grid_entropy(&pinned, 2, &[0.0, 0.0], &[2.0, 2.0], 4).unwrap();
        assert!((h - 2f64.ln()).abs() < 1e-12, "{h}");
        assert!(grid_entropy(&grid, 2, &[0.0], &[2.0], 4).is_err());
        assert!(grid_entropy(&grid, 2, &[0.0, 0.0], &[2.0, 2.0], 0).is_err());
        assert!(grid_entropy(&[f64::NAN, 0.0], 2, &[0.0, 0.0], &[2.0, 2.0], 4).is_err());
    }

    #[test]
    fn ksg_information_recovers_the_correlated_gaussian_closed_form() {
        let mut rng = DeepRng::seed_from_u64(1);
        let rho: f64 = 0.8;
        let (a, b) = (normals(2000, &mut rng), normals(2000, &mut rng));
        let y: Vec<f64> = a.iter().zip(&b).map(|(a, b)| rho * a + (1.0 - rho * rho).sqrt() * b).collect();
        let exact = -0.5 * (1.0 - rho * rho).ln();
        let est = ksg_mutual_information(&a, 1, &y, 1, 4).unwrap();
        assert!((est - exact).abs() < 0.03, "ρ = 0.8: {est} vs {exact}");
        let independent = ksg_mutual_information(&a, 1, &b, 1, 4).unwrap();
        assert!(independent.abs() < 0.03, "independent: {independent}");
    }

    fn binary_symmetric(e: f64) -> Vec<Vec<f64>> {
        vec![vec![1.0 - e, e], vec![e, 1.0 - e]]
    }

    #[test]
    fn blahut_arimoto_finds_the_capacities_of_textbook_channels() {
        // Binary symmetric channel: C = log 2 − H_b(e), attained by the uniform source.
        let e: f64 = 0.1;
        let (c, source) = channel_capacity(&binary_symmetric(e), 1e-10).unwrap();
        let exact = 2f64.ln() + e * e.ln() + (1.0 - e) * (1.0 - e).ln();
        assert!((c - exact).abs() < 1e-8 && (source[0] - 0.5).abs() < 1e-6, "{c} vs {exact}");
        // Z channel (1 → 0 with probability ½): C = log(1 + 2^{-2}) · ... in bits log2(5/4);
        // its optimal source puts 2/5 on the noisy input.
        let (c, source) = channel_capacity(&[vec![1.0, 0.0], vec![0.5, 0.5]], 1e-12).unwrap();
        assert!((c - (5.0f64 / 4.0).ln()).abs() < 1e-8, "Z channel {c}");
        assert!((source[1] - 0.4).abs() < 1e-5, "{source:?}");
        // Three noiseless inputs onto two outputs: log 2, whatever the split of the shared one.
        let (c, _) = channel_capacity(&[vec![1.0, 0.0], vec![0.0, 1.0], vec![0.0, 1.0]], 1e-12).unwrap();
        assert!((c - 2f64.ln()).abs() < 1e-8);
        assert!(channel_capacity(&[vec![0.5, 0.6]], 1e-9).is_err(), "not a distribution");
    }

    /// A deterministic corridor of `n` cells, actions left / stay / right (clipped).
    fn corridor(n: usize) -> TabularMdp {
        use deeprl_core::tabular::Transition;
        let step = |s: usize, a: usize| match a {
            0 => s.saturating_sub(1),
            1 => s,
            _ => (s + 1).min(n - 1),
        };
        TabularMdp {
            n_states: n,
            n_actions: 3,
            transitions: (0..n)
                .map(|s| {
                    (0..3)
                        .map(|a| vec![Transition { prob: 1.0, next_state: step(s, a), reward: 0.0, terminated: false }])
                        .collect()
                })
                .collect(),
            initial: vec![1.0 / n as f64; n],
            state_features: None,
        }
    }

    #[test]
    fn empowerment_of_a_deterministic_world_is_the_log_of_its_reachable_states() {
        let mdp = corridor(7);
        // From the middle, n steps reach 2n + 1 cells; from the end only n + 1.
        for (state, horizon, reachable) in [(3, 1, 3.0), (3, 2, 5.0), (3, 3, 7.0), (0, 2, 3.0), (0, 4, 5.0)] {
            let e = empowerment(&mdp, state, horizon).unwrap();
            assert!((e - f64::ln(reachable)).abs() < 1e-6, "state {state}, {horizon} steps: {e}");
        }
        assert!(empowerment(&mdp, 9, 1).is_err());
        assert!(empowerment(&mdp, 0, 20).is_err(), "3^20 sequences");
    }

    #[test]
    fn the_variational_bound_learns_up_to_the_exact_capacity_from_samples() {
        let mut rng = DeepRng::seed_from_u64(2);
        for channel in [binary_symmetric(0.1), vec![vec![1.0, 0.0, 0.0], vec![0.0, 0.5, 0.5], vec![0.0, 0.5, 0.5]]] {
            let (exact, _) = channel_capacity(&channel, 1e-10).unwrap();
            let est = variational_empowerment(&channel, (3000, 64, 20_000), 0.5, &mut rng).unwrap();
            assert!(est.bound <= exact + 3.0 * est.std_error, "a lower bound: {} vs {exact}", est.bound);
            assert!(exact - est.bound < 0.03, "tight once learned: {} vs {exact}", est.bound);
        }
    }
}
