//! RL² (Duan et al. 2016; notes §15 item 3a, §19.6.1: RNN-based meta-learning): the fast learner
//! is a recurrent policy's hidden state, carried across a whole trial of one task; the slow
//! learner is PPO on the trial's return. Here the tasks are K-armed Bernoulli bandits with arm
//! means drawn from U(0, 1), a trial is `pulls` pulls of one bandit, and the GRU reads
//! `(one-hot previous arm, previous reward, fraction of the trial elapsed)`, so what it has
//! learnt about this bandit can live only in `h`. Per iteration, on a batch of fresh bandits:
//!
//! ```text
//! h_t = GRU(x_t, h_{t−1}),  a_t ~ softmax(W_π h_t),  V(h_t) = W_v h_t
//! Â_t = Σ_l (γλ)^l δ_{t+l},  δ_t = r_t + γ V(h_{t+1}) − V(h_t)          (GAE, notes eq. 51–52)
//! L   = −E[min(ρ_t Â_t, clip(ρ_t, 1 ± ε) Â_t)] + c_v E[(V − R̂)²] − c_H E[H π]   (eq. 58–60)
//! ```
//!
//! with backpropagation through the whole trial. The evaluation plays fresh bandits and compares
//! the mean pseudo-regret `Σ_t (max_a μ_a − μ_{a_t})` with Thompson sampling, UCB1 and uniform
//! pulls (notes §17.1) on the same bandits.

use std::time::Instant;

use deeprl_control::exploration::{BanditAgent, BanditStrategy, RewardModel};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_nn::candle_core::{D, Device, Tensor};
use deeprl_nn::{Adam, AdamConfig, GruEncoder, Init, Linear, Optimizer, ParamStore};
use rand::RngExt;
use serde::Serialize;

pub use super::rl2_config::Rl2Config;
use crate::harness::{AlgoConfig, HarnessError, Result, check_finite};

/// The recurrent policy: a GRU over the trial with a categorical head and a value head.
pub struct Rl2Policy {
    store: ParamStore,
    gru: GruEncoder,
    pi: Linear,
    value: Linear,
    arms: usize,
}

impl Rl2Policy {
    /// A fresh policy for `arms` arms with a GRU of width `hidden`, drawn from `rng`.
    pub fn new(arms: usize, hidden: usize, rng: &mut DeepRng) -> Result<Self> {
        let mut store = ParamStore::cpu();
        let gru = GruEncoder::new(&mut store, "gru", arms + 2, hidden, rng)?;
        gru.orthogonal_init(1.0, rng)?;
        // A near-uniform first policy (small output gain), as in PPO's heads.
        let pi = Linear::new(&mut store, "pi", hidden, arms, Init::Orthogonal { gain: 0.01 }, rng)?;
        let value = Linear::new(&mut store, "vf", hidden, 1, Init::Orthogonal { gain: 1.0 }, rng)?;
        Ok(Self { store, gru, pi, value, arms })
    }

    /// The parameters (`gru.*`, `pi.*`, `vf.*`).
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// Width of one input: the previous arm one-hot, the previous reward, the elapsed fraction.
    fn input_dim(&self) -> usize {
        self.arms + 2
    }

    /// Logits `[N, K]` and values `[N]` of hidden states `[N, H]`.
    fn heads(&self, h: &Tensor) -> Result<(Tensor, Tensor)> {
        let logits = self.pi.forward(h)?;
        let values = self.value.forward(h)?.squeeze(1).map_err(deeprl_nn::NnError::from)?;
        Ok((logits, values))
    }
}

/// Writes the input of pull `t` of `pulls` (after arm `prev` paid `reward`; none before the first).
fn write_input(x: &mut [f32], prev: Option<(usize, f32)>, t: usize, pulls: usize) {
    x.fill(0.0);
    let k = x.len() - 2;
    if let Some((arm, reward)) = prev {
        x[arm] = 1.0;
        x[k] = reward;
    }
    x[k + 1] = t as f32 / pulls as f32;
}

/// Trials played side by side; every array is time-major (`[t * trials + b]`).
struct Trials {
    n: usize,
    inputs: Vec<f32>,
    actions: Vec<u32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    /// Mean cumulative pseudo-regret after each pull.
    regret_curve: Vec<f64>,
}

/// Plays one trial on each bandit of `tasks` (each a vector of arm means) with `policy`.
fn play(policy: &Rl2Policy, tasks: &[Vec<f64>], pulls: usize, rng: &mut DeepRng) -> Result<Trials> {
    let (n, dim, k) = (tasks.len(), policy.input_dim(), policy.arms);
    let mut trials = Trials {
        n,
        inputs: vec![0.0; pulls * n * dim],
        actions: vec![0; pulls * n],
        log_probs: vec![0.0; pulls * n],
        values: vec![0.0; pulls * n],
        rewards: vec![0.0; pulls * n],
        regret_curve: vec![0.0; pulls],
    };
    let best: Vec<f64> = tasks.iter().map(|m| m.iter().copied().fold(f64::NEG_INFINITY, f64::max)).collect();
    let mut h = policy.gru.zero_state(n)?;
    let mut regret = 0.0;
    for t in 0..pulls {
        let at = t * n;
        for b in 0..n {
            let prev = (t > 0).then(|| (trials.actions[at - n + b] as usize, trials.rewards[at - n + b]));
            write_input(&mut trials.inputs[(at + b) * dim..(at + b + 1) * dim], prev, t, pulls);
        }
        let x = Tensor::from_slice(&trials.inputs[at * dim..(at + n) * dim], (n, dim), &Device::Cpu)
            .map_err(deeprl_nn::NnError::from)?;
        h = policy.gru.step(&x, &h)?;
        let (logits, values) = policy.heads(&h)?;
        let rows: Vec<Vec<f32>> = logits.to_vec2().map_err(deeprl_nn::NnError::from)?;
        let values: Vec<f32> = values.to_vec1().map_err(deeprl_nn::NnError::from)?;
        for (b, row) in rows.iter().enumerate() {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let total: f32 = row.iter().map(|l| (l - max).exp()).sum();
            let (u, mut arm, mut cumulative) = (rng.random::<f32>() * total, k - 1, 0.0);
            for (a, l) in row.iter().enumerate() {
                cumulative += (l - max).exp();
                if u < cumulative {
                    arm = a;
                    break;
                }
            }
            let mean = tasks[b][arm];
            trials.actions[at + b] = arm as u32;
            trials.log_probs[at + b] = row[arm] - max - total.ln();
            trials.values[at + b] = values[b];
            trials.rewards[at + b] = f32::from(rng.random::<f64>() < mean);
            regret += best[b] - mean;
        }
        trials.regret_curve[t] = regret / n as f64;
    }
    Ok(trials)
}

/// GAE(γ, λ) advantages of each trial (eq. 51–52; a trial ends after its last pull).
fn advantages(trials: &Trials, gamma: f32, lambda: f32) -> Vec<f32> {
    let (n, pulls) = (trials.n, trials.rewards.len() / trials.n);
    let mut adv = vec![0.0f32; pulls * n];
    for b in 0..n {
        let mut running = 0.0;
        for t in (0..pulls).rev() {
            let i = t * n + b;
            let next_value = if t + 1 < pulls { trials.values[i + n] } else { 0.0 };
            let delta = trials.rewards[i] + gamma * next_value - trials.values[i];
            running = delta + gamma * lambda * running;
            adv[i] = running;
        }
    }
    adv
}

/// Random U(0, 1) arm means for `n` bandits.
fn draw_tasks(n: usize, arms: usize, rng: &mut DeepRng) -> Vec<Vec<f64>> {
    (0..n).map(|_| (0..arms).map(|_| rng.random::<f64>()).collect()).collect()
}

/// PPO's epochs over one batch of trials (minibatches of whole trials, backpropagated through
/// the trial); returns the mean loss.
fn ppo_update(
    policy: &Rl2Policy,
    adam: &mut Adam,
    config: &Rl2Config,
    trials: &Trials,
    rng: &mut DeepRng,
) -> Result<f64> {
    let (n, dim, pulls) = (trials.n, policy.input_dim(), config.pulls);
    let adv = advantages(trials, config.gamma as f32, config.gae_lambda as f32);
    let mb = n / config.n_minibatches;
    let (mut loss_sum, mut count) = (0.0, 0);
    let mut order: Vec<usize> = (0..n).collect();
    for _ in 0..config.n_epochs {
        for i in (1..n).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        for chunk in order.chunks_exact(mb) {
            let mut batch = Minibatch::default();
            for t in 0..pulls {
                for &b in chunk {
                    let i = t * n + b;
                    batch.inputs.extend_from_slice(&trials.inputs[i * dim..(i + 1) * dim]);
                    batch.actions.push(trials.actions[i]);
                    batch.old_log_probs.push(trials.log_probs[i]);
                    batch.advantages.push(adv[i]);
                    batch.returns.push(adv[i] + trials.values[i]);
                }
            }
            // Advantages normalised per minibatch, as SB3's PPO does.
            let a = &mut batch.advantages;
            let m = a.len() as f32;
            let mean = a.iter().sum::<f32>() / m;
            let sd = (a.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / m).sqrt();
            a.iter_mut().for_each(|v| *v = (*v - mean) / (sd + 1e-8));
            let loss = minibatch_loss(policy, config, &batch, (pulls, chunk.len(), dim))?;
            let value = loss.to_scalar::<f32>().map_err(deeprl_nn::NnError::from)? as f64;
            check_finite("RL² loss", value, count as u64)?;
            let mut grads = loss.backward().map_err(deeprl_nn::NnError::from)?;
            deeprl_nn::clip_grad_norm(&mut grads, &policy.store, config.max_grad_norm)?;
            adam.step(&grads)?;
            loss_sum += value;
            count += 1;
        }
    }
    Ok(loss_sum / count.max(1) as f64)
}

/// Whole trials of one minibatch, time-major like [`Trials`].
#[derive(Default)]
struct Minibatch {
    inputs: Vec<f32>,
    actions: Vec<u32>,
    old_log_probs: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

/// The clipped surrogate, value and entropy terms (eq. 58–60) of one minibatch of trials.
fn minibatch_loss(
    policy: &Rl2Policy,
    config: &Rl2Config,
    batch: &Minibatch,
    (pulls, mb, dim): (usize, usize, usize),
) -> Result<Tensor> {
    let (xs, acts, old) = (&batch.inputs, &batch.actions, &batch.old_log_probs);
    let (adv, ret) = (&batch.advantages, &batch.returns);
    let cpu = &Device::Cpu;
    let nn = deeprl_nn::NnError::from;
    let xs = Tensor::from_slice(xs.as_slice(), (pulls, mb, dim), cpu).map_err(nn)?;
    let hs = policy.gru.forward(&xs, None, None)?;
    let hs = hs.reshape((pulls * mb, policy.gru.hidden_dim())).map_err(nn)?;
    let (logits, values) = policy.heads(&hs)?;
    let loss = || -> deeprl_nn::candle_core::Result<Tensor> {
        let shifted = logits.broadcast_sub(&logits.max_keepdim(D::Minus1)?)?;
        let log_probs = shifted.broadcast_sub(&shifted.exp()?.sum_keepdim(D::Minus1)?.log()?)?;
        let index = Tensor::from_slice(acts.as_slice(), (acts.len(), 1), cpu)?;
        let new = log_probs.gather(&index, 1)?.squeeze(1)?;
        let ratio = (new - Tensor::from_slice(old.as_slice(), old.len(), cpu)?)?.exp()?;
        let adv = Tensor::from_slice(adv.as_slice(), adv.len(), cpu)?;
        let clipped = ratio.clamp(1.0 - config.clip_range, 1.0 + config.clip_range)?;
        let surrogate = (&ratio * &adv)?.minimum(&(clipped * &adv)?)?.mean_all()?;
        let value_loss = (values - Tensor::from_slice(ret.as_slice(), ret.len(), cpu)?)?.sqr()?.mean_all()?;
        let entropy = (log_probs.exp()? * &log_probs)?.sum(D::Minus1)?.neg()?.mean_all()?;
        let total = (surrogate.neg()? + (value_loss * config.vf_coef)?)?;
        total - (entropy * config.ent_coef)?
    };
    Ok(loss().map_err(nn)?)
}

/// Mean cumulative pseudo-regret after each pull of a §17.1 strategy on `tasks`.
fn strategy_regret(strategy: BanditStrategy, tasks: &[Vec<f64>], pulls: usize, seed: u64) -> Result<Vec<f64>> {
    let mut curve = vec![0.0; pulls];
    let mut rng = SeedSequence::new(seed).rng("rl2.baseline-rewards");
    for (i, means) in tasks.iter().enumerate() {
        let best = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut agent = BanditAgent::new(means.len(), strategy, RewardModel::Bernoulli, seed ^ i as u64)
            .map_err(|e| HarnessError::algorithm("a baseline bandit agent", e))?;
        let mut regret = 0.0;
        for slot in curve.iter_mut() {
            let arm = agent.select();
            let reward = f64::from(u8::from(rng.random::<f64>() < means[arm]));
            agent.update(arm, reward).map_err(|e| HarnessError::algorithm("a baseline bandit agent", e))?;
            regret += best - means[arm];
            *slot += regret / tasks.len() as f64;
        }
    }
    Ok(curve)
}

/// One strategy's mean cumulative pseudo-regret after each pull of the evaluation trials.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RegretCurve {
    /// `rl2`, `thompson`, `ucb` or `uniform`.
    pub strategy: String,
    /// `regret[t]`: the mean of `Σ_{s ≤ t} (max_a μ_a − μ_{a_s})` over the trials.
    pub regret: Vec<f64>,
}

impl RegretCurve {
    /// The mean regret of a whole trial.
    pub fn final_regret(&self) -> f64 {
        self.regret.last().copied().unwrap_or(0.0)
    }
}

/// What [`meta_train_bandits`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct Rl2Outcome {
    /// RL² and the §17.1 strategies on the same fresh bandits (RL² first).
    pub curves: Vec<RegretCurve>,
    /// `(iteration, mean trial regret)` of the training batches, every 1% of the iterations.
    pub training_regret: Vec<(usize, f64)>,
    /// Seconds of meta-training.
    pub seconds: f64,
}

impl Rl2Outcome {
    /// The mean trial regret of `strategy` (`rl2`, `thompson`, `ucb`, `uniform`), if it was run.
    pub fn final_regret(&self, strategy: &str) -> Option<f64> {
        self.curves.iter().find(|c| c.strategy == strategy).map(RegretCurve::final_regret)
    }
}

/// Meta-trains an RL² policy on random bandits and evaluates it against Thompson sampling, UCB1
/// and uniform pulls on fresh ones; `progress(iteration, mean trial regret)` every 1%.
pub fn meta_train_bandits(
    config: &Rl2Config,
    seed: u64,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<(Rl2Policy, Rl2Outcome)> {
    config.validate().map_err(HarnessError::InvalidConfig)?;
    let seeds = SeedSequence::new(seed);
    let policy = Rl2Policy::new(config.arms, config.hidden_size, &mut seeds.rng("rl2.init"))?;
    let mut adam =
        Adam::new(&policy.store, AdamConfig { lr: config.learning_rate, eps: 1e-5, ..AdamConfig::default() })?;
    let (mut task_rng, mut act_rng, mut update_rng) =
        (seeds.rng("rl2.tasks"), seeds.rng("rl2.actions"), seeds.rng("rl2.minibatches"));
    let report_every = (config.iterations / 100).max(1);
    let (mut regret_sum, mut since, mut training_regret) = (0.0, 0, Vec::new());
    let start = Instant::now();
    for iteration in 1..=config.iterations {
        let tasks = draw_tasks(config.trials_per_batch, config.arms, &mut task_rng);
        let trials = play(&policy, &tasks, config.pulls, &mut act_rng)?;
        regret_sum += trials.regret_curve.last().copied().unwrap_or(0.0);
        since += 1;
        ppo_update(&policy, &mut adam, config, &trials, &mut update_rng)?;
        if iteration % report_every == 0 || iteration == config.iterations {
            let mean = regret_sum / f64::from(since);
            training_regret.push((iteration, mean));
            progress(iteration, mean);
            (regret_sum, since) = (0.0, 0);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let outcome = Rl2Outcome { curves: evaluate(&policy, config, seed)?, training_regret, seconds };
    Ok((policy, outcome))
}

/// RL², Thompson sampling, UCB1 and uniform pulls on `config.eval_trials` fresh bandits (their
/// own seed stream, so every method meets the same bandits).
pub fn evaluate(policy: &Rl2Policy, config: &Rl2Config, seed: u64) -> Result<Vec<RegretCurve>> {
    let seeds = SeedSequence::new(seed);
    let tasks = draw_tasks(config.eval_trials, config.arms, &mut seeds.rng("rl2.eval-tasks"));
    let rl2 = play(policy, &tasks, config.pulls, &mut seeds.rng("rl2.eval-actions"))?.regret_curve;
    // Uniform pulls: each pull costs max μ − mean μ in expectation.
    let gap = tasks.iter().map(|m| m.iter().copied().fold(0.0, f64::max) - m.iter().sum::<f64>() / m.len() as f64);
    let gap = gap.sum::<f64>() / tasks.len() as f64;
    let mut curves = vec![RegretCurve { strategy: "rl2".into(), regret: rl2 }];
    for strategy in [BanditStrategy::Thompson, BanditStrategy::Ucb { c: 1.0 }] {
        let regret = strategy_regret(strategy, &tasks, config.pulls, seed)?;
        curves.push(RegretCurve { strategy: strategy.name().into(), regret });
    }
    let uniform = (1..=config.pulls).map(|t| t as f64 * gap).collect();
    curves.push(RegretCurve { strategy: "uniform".into(), regret: uniform });
    Ok(curves)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_of_a_hand_worked_trial() {
        // One trial of 2 pulls: r = (1, 0), V = (0.5, 0.25), γ = 1, λ = 0.5.
        // δ_1 = 0 − 0.25 = −0.25; δ_0 = 1 + 0.25 − 0.5 = 0.75; Â_0 = 0.75 + 0.5·(−0.25) = 0.625.
        let trials = Trials {
            n: 1,
            inputs: vec![],
            actions: vec![0, 0],
            log_probs: vec![0.0; 2],
            values: vec![0.5, 0.25],
            rewards: vec![1.0, 0.0],
            regret_curve: vec![],
        };
        let adv = advantages(&trials, 1.0, 0.5);
        assert!((adv[0] - 0.625).abs() < 1e-6 && (adv[1] + 0.25).abs() < 1e-6, "{adv:?}");
    }

    #[test]
    fn inputs_carry_the_previous_pull() {
        let mut x = vec![9.0; 5];
        write_input(&mut x, Some((1, 1.0)), 2, 4);
        assert_eq!(x, vec![0.0, 1.0, 0.0, 1.0, 0.5]);
        write_input(&mut x, None, 0, 4);
        assert_eq!(x, vec![0.0; 5]);
    }
}
