//! Tabular Q-learning: off-policy TD control with the target
//! `y = r + γ max_{a'} Q(s', a')` (notes §6.3.2, the tabular case of fitted Q-iteration),
//! no bootstrap after a terminal transition.

use deeprl_core::{Action, Env};

use super::td::{TdOptions, TdResult, current_state, run_seeds, tabular_shape};
use super::{QTable, Result};

/// Trains tabular Q-learning on `env` (any environment whose `tabular_state()` is `Some`
/// and whose action space is `Discrete`). Deterministic for a given `options.seed`.
pub fn q_learning<E: Env + ?Sized>(env: &mut E, options: &TdOptions) -> Result<TdResult> {
    options.validate()?;
    let shape = tabular_shape(env)?;
    let n_a = shape.n_actions;
    let (first_seed, mut rng) = run_seeds(options.seed);
    let mut q = QTable::new(shape.n_states, n_a, options.initial_q);
    let mut visits = vec![0u64; shape.n_states * n_a];
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut episode_returns = Vec::with_capacity(options.episodes);
    let mut episode_lengths = Vec::with_capacity(options.episodes);
    let mut total_steps = 0;
    for episode in 0..options.episodes {
        env.reset_into(if episode == 0 { Some(first_seed) } else { None }, &mut obs)?;
        let mut s = current_state(env, &shape)?;
        let (mut ret, mut len) = (0.0, 0);
        loop {
            let a = options.exploration.select(q.row(s), episode, &mut rng);
            let outcome = env.step_into(&Action::Discrete(a), &mut obs)?;
            let s_next = current_state(env, &shape)?;
            len += 1;
            ret += outcome.reward;
            // Off-policy target: bootstrap from the greedy value unless the MDP terminated.
            let target =
                if outcome.terminated { outcome.reward } else { outcome.reward + options.gamma * q.max_value(s_next) };
            visits[s * n_a + a] += 1;
            let lr = options.learning_rate.value(episode, visits[s * n_a + a]);
            let old = q.get(s, a);
            q.set(s, a, old + lr * (target - old));
            if outcome.done() || len >= options.max_steps_per_episode {
                break;
            }
            s = s_next;
        }
        total_steps += len;
        episode_returns.push(ret);
        episode_lengths.push(len);
    }
    let policy = q.greedy_policy();
    Ok(TdResult { q, policy, episode_returns, episode_lengths, total_steps })
}
