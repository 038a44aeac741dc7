//! RL² (Duan et al. 2016; notes §15 item 3a, §19.6.1: RNN-based meta-learning): the fast learner
//! is a recurrent policy's hidden state, carried across a whole trial of one task; the slow
//! learner is PPO on the trial's return. A task is a random finite MDP (a Bernoulli bandit in the
//! one-state, one-step case, `meta::rl2_tasks`); a trial is several episodes of it, and the GRU
//! reads `(one-hot state, one-hot previous action, previous reward, episode-start flag, fraction
//! of the trial elapsed)` without being reset between episodes, so what it has learnt about this
//! task can live only in `h`. Per iteration, on a batch of fresh tasks:
//!
//! ```text
//! h_t = GRU(x_t, h_{t−1}),  a_t ~ softmax(W_π h_t),  V(h_t) = W_v h_t
//! Â_t = Σ_l (γλ)^l δ_{t+l},  δ_t = r_t + γ V(h_{t+1}) − V(h_t)          (GAE, notes eq. 51–52)
//! L   = −E[min(ρ_t Â_t, clip(ρ_t, 1 ± ε) Â_t)] + c_v E[(V − R̂)²] − c_H E[H π]   (eq. 58–60)
//! ```
//!
//! with backpropagation through the whole trial. The evaluation plays fresh tasks and compares the
//! mean regret `Σ_episodes (V*(s_0) − Σ_t r̄(s_t, a_t))` (expected rewards; on a bandit the
//! pseudo-regret) with strategies that learn within the trial from scratch: Thompson sampling and
//! UCB1 on bandits (§17.1), posterior sampling (PSRL, §17.2.5) on MDPs, and uniform actions.

use std::time::Instant;

use deeprl_control::exploration::FiniteMdp;
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_nn::candle_core::{D, Device, Tensor};
use deeprl_nn::{Adam, AdamConfig, GruEncoder, Init, Linear, Optimizer, ParamStore};
use rand::RngExt;
use serde::Serialize;

pub use super::rl2_config::Rl2Config;
use super::rl2_tasks::{Baseline, TrialWalker, baseline_regret, draw_tasks};
use crate::harness::{AlgoConfig, HarnessError, Result, check_finite};

/// The recurrent policy: a GRU over the trial with a categorical head and a value head.
pub struct Rl2Policy {
    store: ParamStore,
    gru: GruEncoder,
    pi: Linear,
    value: Linear,
    states: usize,
    actions: usize,
}

impl Rl2Policy {
    /// A fresh policy for tasks of `states` states and `actions` actions with a GRU of width
    /// `hidden`, drawn from `rng`.
    pub fn new(states: usize, actions: usize, hidden: usize, rng: &mut DeepRng) -> Result<Self> {
        let mut store = ParamStore::cpu();
        let gru = GruEncoder::new(&mut store, "gru", states + actions + 3, hidden, rng)?;
        gru.orthogonal_init(1.0, rng)?;
        // A near-uniform first policy (small output gain), as in PPO's heads.
        let pi = Linear::new(&mut store, "pi", hidden, actions, Init::Orthogonal { gain: 0.01 }, rng)?;
        let value = Linear::new(&mut store, "vf", hidden, 1, Init::Orthogonal { gain: 1.0 }, rng)?;
        Ok(Self { store, gru, pi, value, states, actions })
    }

    /// The parameters (`gru.*`, `pi.*`, `vf.*`).
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// Width of one input (see the module docs).
    fn input_dim(&self) -> usize {
        self.states + self.actions + 3
    }

    /// Logits `[N, K]` and values `[N]` of hidden states `[N, H]`.
    fn heads(&self, h: &Tensor) -> Result<(Tensor, Tensor)> {
        let logits = self.pi.forward(h)?;
        let values = self.value.forward(h)?.squeeze(1).map_err(deeprl_nn::NnError::from)?;
        Ok((logits, values))
    }
}

/// What the policy saw before a step: the previous action and reward, and whether the previous
/// step ended an episode (none before the trial's first step).
#[derive(Clone, Copy)]
struct Previous {
    action: usize,
    reward: f32,
    episode_ended: bool,
}

/// Writes the input of step `t` of a trial of `trial_steps` in `state` (layout: state one-hot,
/// previous-action one-hot, previous reward, episode-start flag, elapsed fraction).
fn write_input(
    x: &mut [f32],
    (states, actions): (usize, usize),
    state: usize,
    prev: Option<Previous>,
    t: usize,
    trial_steps: usize,
) {
    x.fill(0.0);
    x[state] = 1.0;
    if let Some(p) = prev {
        x[states + p.action] = 1.0;
        x[states + actions] = p.reward;
        x[states + actions + 1] = f32::from(u8::from(p.episode_ended));
    }
    x[states + actions + 2] = t as f32 / trial_steps as f32;
}

/// Trials played side by side; every array is time-major (`[t * trials + b]`).
struct Trials {
    n: usize,
    inputs: Vec<f32>,
    actions: Vec<u32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    /// Mean cumulative regret after each episode.
    regret_curve: Vec<f64>,
}

/// Plays one trial of each task of `tasks` with `policy`.
fn play(policy: &Rl2Policy, tasks: &[FiniteMdp], config: &Rl2Config, rng: &mut DeepRng) -> Result<Trials> {
    let (n, dim, k, horizon) = (tasks.len(), policy.input_dim(), policy.actions, config.episode_steps);
    let steps = config.trial_steps();
    let mut trials = Trials {
        n,
        inputs: vec![0.0; steps * n * dim],
        actions: vec![0; steps * n],
        log_probs: vec![0.0; steps * n],
        values: vec![0.0; steps * n],
        rewards: vec![0.0; steps * n],
        regret_curve: vec![0.0; config.episodes],
    };
    let mut walkers: Vec<TrialWalker> = tasks.iter().map(|m| TrialWalker::new(m.clone(), horizon)).collect();
    let mut h = policy.gru.zero_state(n)?;
    for t in 0..steps {
        let at = t * n;
        for (b, walker) in walkers.iter_mut().enumerate() {
            if t % horizon == 0 {
                walker.begin_episode(rng);
            }
            let prev = (t > 0).then(|| Previous {
                action: trials.actions[at - n + b] as usize,
                reward: trials.rewards[at - n + b],
                episode_ended: t % horizon == 0,
            });
            let x = &mut trials.inputs[(at + b) * dim..(at + b + 1) * dim];
            write_input(x, (policy.states, k), walker.state, prev, t, steps);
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
            let (u, mut action, mut cumulative) = (rng.random::<f32>() * total, k - 1, 0.0);
            for (a, l) in row.iter().enumerate() {
                cumulative += (l - max).exp();
                if u < cumulative {
                    action = a;
                    break;
                }
            }
            trials.actions[at + b] = action as u32;
            trials.log_probs[at + b] = row[action] - max - total.ln();
            trials.values[at + b] = values[b];
            trials.rewards[at + b] = walkers[b].step(action, rng) as f32;
        }
        if (t + 1) % horizon == 0 {
            trials.regret_curve[t / horizon] = walkers.iter().map(TrialWalker::regret).sum::<f64>() / n as f64;
        }
    }
    Ok(trials)
}

/// GAE(γ, λ) advantages and returns of each trial (eq. 51–52; a trial ends after its last step,
/// and episodes within it do not cut the return: what exploring early earns comes later).
fn advantages(trials: &Trials, gamma: f32, lambda: f32) -> Result<deeprl_core::returns::AdvantageEstimate> {
    let (n, len) = (trials.n, trials.rewards.len());
    let terminated: Vec<bool> = (0..len).map(|i| i >= len - n).collect();
    let rollout = deeprl_core::returns::Rollout {
        num_envs: n,
        rewards: &trials.rewards,
        values: &trials.values,
        terminated: &terminated,
        truncated: &vec![false; len],
        final_values: &[],
        last_values: &vec![0.0; n],
    };
    Ok(deeprl_core::returns::gae(&rollout, gamma, lambda)?)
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
    let (n, dim, pulls) = (trials.n, policy.input_dim(), config.trial_steps());
    let estimate = advantages(trials, config.gamma as f32, config.gae_lambda as f32)?;
    let (adv, returns) = (&estimate.advantages, &estimate.returns);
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
                    batch.returns.push(returns[i]);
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

/// One strategy's mean cumulative regret after each episode of the evaluation trials.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RegretCurve {
    /// `rl2`, `thompson`, `ucb`, `psrl` or `uniform`.
    pub strategy: String,
    /// `regret[e]`: the mean over the trials of the regret of episodes 0 ..= e.
    pub regret: Vec<f64>,
}

impl RegretCurve {
    /// The mean regret of a whole trial.
    pub fn final_regret(&self) -> f64 {
        self.regret.last().copied().unwrap_or(0.0)
    }
}

/// What [`meta_train`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct Rl2Outcome {
    /// RL² and the baselines on the same fresh tasks (RL² first).
    pub curves: Vec<RegretCurve>,
    /// `(iteration, mean trial regret)` of the training batches, every 1% of the iterations.
    pub training_regret: Vec<(usize, f64)>,
    /// Seconds of meta-training.
    pub seconds: f64,
}

impl Rl2Outcome {
    /// The mean trial regret of `strategy`, if it was run.
    pub fn final_regret(&self, strategy: &str) -> Option<f64> {
        self.curves.iter().find(|c| c.strategy == strategy).map(RegretCurve::final_regret)
    }
}

/// Meta-trains an RL² policy on random tasks and evaluates it against the baselines on fresh
/// ones; `progress(iteration, mean trial regret)` every 1% of the iterations.
pub fn meta_train(
    config: &Rl2Config,
    seed: u64,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<(Rl2Policy, Rl2Outcome)> {
    config.validate().map_err(HarnessError::InvalidConfig)?;
    let seeds = SeedSequence::new(seed);
    let policy = Rl2Policy::new(config.states, config.actions, config.hidden_size, &mut seeds.rng("rl2.init"))?;
    let mut adam =
        Adam::new(&policy.store, AdamConfig { lr: config.learning_rate, eps: 1e-5, ..AdamConfig::default() })?;
    let (mut task_rng, mut act_rng, mut update_rng) =
        (seeds.rng("rl2.tasks"), seeds.rng("rl2.actions"), seeds.rng("rl2.minibatches"));
    let report_every = (config.iterations / 100).max(1);
    let (mut regret_sum, mut since, mut training_regret) = (0.0, 0, Vec::new());
    let start = Instant::now();
    for iteration in 1..=config.iterations {
        let tasks = draw_tasks(config.trials_per_batch, config, &mut task_rng)?;
        let trials = play(&policy, &tasks, config, &mut act_rng)?;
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

/// RL² and the baselines that apply (Thompson sampling and UCB1 on bandits, PSRL on MDPs,
/// uniform actions on both) on `config.eval_trials` fresh tasks of their own seed stream, so
/// every method meets the same tasks.
pub fn evaluate(policy: &Rl2Policy, config: &Rl2Config, seed: u64) -> Result<Vec<RegretCurve>> {
    let seeds = SeedSequence::new(seed);
    let tasks = draw_tasks(config.eval_trials, config, &mut seeds.rng("rl2.eval-tasks"))?;
    let rl2 = play(policy, &tasks, config, &mut seeds.rng("rl2.eval-actions"))?.regret_curve;
    let mut curves = vec![RegretCurve { strategy: "rl2".into(), regret: rl2 }];
    for baseline in Baseline::for_config(config) {
        let regret = baseline_regret(baseline, &tasks, config, seed)?;
        curves.push(RegretCurve { strategy: baseline.name().into(), regret });
    }
    Ok(curves)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_is_one_return_across_its_episodes() {
        // Two trials of 2 steps, time-major: r = (1, 0 | 0, 1), V = 0.5 everywhere, γ = 1,
        // λ = 0.5. Trial 0: δ_1 = 0 − 0.5, δ_0 = 1 + 0.5 − 0.5 = 1, Â_0 = 1 + 0.5·(−0.5) = 0.75.
        let trials = Trials {
            n: 2,
            inputs: vec![],
            actions: vec![0; 4],
            log_probs: vec![0.0; 4],
            values: vec![0.5; 4],
            rewards: vec![1.0, 0.0, 0.0, 1.0],
            regret_curve: vec![],
        };
        let e = advantages(&trials, 1.0, 0.5).unwrap();
        assert!((e.advantages[0] - 0.75).abs() < 1e-6 && (e.advantages[2] + 0.5).abs() < 1e-6, "{e:?}");
        assert!((e.returns[0] - 1.25).abs() < 1e-6);
    }

    #[test]
    fn inputs_carry_the_state_and_the_previous_step() {
        // 2 states, 2 actions: [s0, s1, a0, a1, reward, episode start, elapsed].
        let mut x = vec![9.0; 7];
        let prev = Previous { action: 1, reward: 1.0, episode_ended: true };
        write_input(&mut x, (2, 2), 1, Some(prev), 2, 4);
        assert_eq!(x, vec![0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.5]);
        write_input(&mut x, (2, 2), 0, None, 0, 4);
        assert_eq!(x, vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }
}
