//! The intrinsic return of an on-policy learner (notes §17.2; see [`crate::nets::bonus`] for
//! the bonuses): as in the RND paper the intrinsic reward is non-episodic and gets its own value
//! function `V_I` and discount; its GAE advantages join the extrinsic ones, `A = c_E A_E + c_I
//! A_I`, before the policy step. Rollouts come laid out `[T][N]` (PPO, A2C, TRPO) or as
//! environment-major segments of any length (REINFORCE's batches of whole episodes).

use deeprl_core::Space;
use deeprl_core::returns::{Rollout, gae_into};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig, ParamStore};

use crate::harness::{HarnessError, Result};
use crate::nets::actor_critic::shuffle;
use crate::nets::bonus::{BonusSettings, Novelty, Rnd};
use crate::nets::critic;

/// A checkpointed part and its name.
type Named<'a, T> = (&'static str, &'a T);

/// The intrinsic return of an on-policy learner: RND or count bonuses, their value function
/// `V_I` and GAE advantages (see the module docs).
pub struct IntrinsicCritic {
    novelty: Novelty,
    value: FastMlp,
    adam: fast::Adam,
    ws: Workspace,
    grads: Vec<f32>,
    gamma: f32,
    coefs: (f32, f32),
    next_obs: Vec<f32>,
    rewards: Vec<f32>,
    values: Vec<f32>,
    last_values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    never: Vec<bool>,
    indices: Vec<usize>,
    mb_obs: Vec<f32>,
    mb_grad: Vec<f32>,
    /// Rollouts of varying length ([`IntrinsicCritic::add_advantages_segments`]): no minibatch
    /// permutation carries over between them.
    ragged: bool,
}

/// What [`IntrinsicCritic`] logs for one rollout.
#[derive(Clone, Copy, Debug, Default)]
pub struct IntrinsicStats {
    /// Mean normalised bonus.
    pub reward: f64,
    /// Mean loss of the bonus model over the fit: RND's distillation or EX2's discriminator
    /// cross-entropy (0 for counts).
    pub rnd_loss: f64,
    /// Mean squared error of `V_I` over the fit.
    pub value_loss: f64,
}

impl IntrinsicCritic {
    /// For rollouts of `n_steps` × `n_envs` states of `obs_space`, fitted in minibatches of
    /// `batch_size`; `None` when `s.kind` names no bonus.
    pub fn new(
        obs_space: &Space,
        s: &BonusSettings<'_>,
        (n_steps, n_envs, batch_size): (usize, usize, usize),
        rng: &mut DeepRng,
    ) -> Result<Option<Self>> {
        let (len, obs_dim) = (n_steps * n_envs, obs_space.flat_dim());
        let Some(novelty) = Novelty::new(obs_space, s, batch_size.max(n_envs), rng)? else { return Ok(None) };
        let value = critic::build_net(&MlpConfig::new(obs_dim, s.hidden, 1).activation(Activation::Relu), "V_I", rng)?;
        let adam = fast::Adam::new(value.num_params(), AdamConfig { lr: s.learning_rate, ..AdamConfig::default() })
            .map_err(|e| HarnessError::algorithm("creating the intrinsic value optimiser", e))?;
        Ok(Some(Self {
            ws: critic::workspace(&value, len.max(batch_size), "V_I")?,
            grads: value.zero_grads(),
            gamma: s.gamma as f32,
            coefs: (s.extrinsic_coef as f32, s.intrinsic_coef as f32),
            next_obs: vec![0.0; len * obs_dim],
            rewards: vec![0.0; len],
            values: vec![0.0; len],
            last_values: vec![0.0; n_envs],
            advantages: vec![0.0; len],
            returns: vec![0.0; len],
            never: vec![false; len],
            indices: (0..len).collect(),
            mb_obs: vec![0.0; batch_size * obs_dim],
            mb_grad: vec![0.0; batch_size],
            ragged: false,
            novelty,
            value,
            adam,
        }))
    }

    /// The critic for batches of whole episodes, whose length varies from one to the next
    /// ([`add_advantages_segments`](Self::add_advantages_segments)).
    pub fn with_varying_rollouts(mut self) -> Self {
        self.ragged = true;
        self
    }

    /// Turns a rollout's extrinsic advantages `[T][N]` into `c_E A_E + c_I A_I`: bonuses of each
    /// step's successor state (`obs` rows 1.. then `last_obs`), normalised, and their
    /// non-episodic GAE(λ) under `V_I`. Returns the mean normalised bonus.
    pub fn add_advantages(
        &mut self,
        obs: &[f32],
        last_obs: &[f32],
        lambda: f32,
        advantages: &mut [f32],
    ) -> Result<f64> {
        let n = self.last_values.len();
        let d = last_obs.len() / n;
        let len = self.rewards.len();
        self.next_obs[..(len - n) * d].copy_from_slice(&obs[n * d..]);
        self.next_obs[(len - n) * d..].copy_from_slice(last_obs);
        self.score_successors(d)?;
        self.values.copy_from_slice(critic::forward(&self.value, obs, len, &mut self.ws, "V_I")?);
        self.last_values.copy_from_slice(critic::forward(&self.value, last_obs, n, &mut self.ws, "V_I")?);
        let rollout = Rollout {
            num_envs: n,
            rewards: &self.rewards,
            values: &self.values,
            terminated: &self.never,
            truncated: &self.never,
            final_values: &[],
            last_values: &self.last_values,
        };
        // Notes eq. 51–52 on the intrinsic rewards, never cut at episode ends.
        gae_into(&rollout, self.gamma, lambda, &mut self.advantages, &mut self.returns)?;
        Ok(self.combine(advantages))
    }

    /// [`add_advantages`](Self::add_advantages) for a batch of whole episodes laid out
    /// environment by environment (REINFORCE's): `segments[k]` rows (at least one) of the k-th
    /// environment's steps in order, and `successors[k]` the state it held after the last of them.
    /// Any total length; each segment is a column of its own, its intrinsic GAE bootstrapped from
    /// `V_I` of its successor. Returns the mean normalised bonus.
    pub fn add_advantages_segments(
        &mut self,
        obs: &[f32],
        segments: &[usize],
        successors: &[f32],
        lambda: f32,
        advantages: &mut [f32],
    ) -> Result<f64> {
        let len: usize = segments.iter().sum();
        let d = obs.len() / len.max(1);
        if len == 0 || segments.contains(&0) || advantages.len() != len || obs.len() != len * d {
            return Err(HarnessError::InvalidArgument(format!(
                "intrinsic advantages: segments {segments:?} do not fit {} advantages and {} observation values",
                advantages.len(),
                obs.len()
            )));
        }
        if successors.len() != segments.len() * d {
            return Err(HarnessError::InvalidArgument(format!(
                "intrinsic advantages: {} successor values for {} segments of {d}-value states",
                successors.len(),
                segments.len()
            )));
        }
        self.resize_rollout(len, segments.len(), d)?;
        let mut start = 0;
        for (k, &rows) in segments.iter().enumerate() {
            let (a, b) = (start * d, (start + rows) * d);
            self.next_obs[a..b - d].copy_from_slice(&obs[a + d..b]);
            self.next_obs[b - d..b].copy_from_slice(&successors[k * d..(k + 1) * d]);
            start += rows;
        }
        self.score_successors(d)?;
        self.values.copy_from_slice(critic::forward(&self.value, obs, len, &mut self.ws, "V_I")?);
        self.last_values.copy_from_slice(critic::forward(
            &self.value,
            successors,
            segments.len(),
            &mut self.ws,
            "V_I",
        )?);
        let mut start = 0;
        for (k, &rows) in segments.iter().enumerate() {
            let span = start..start + rows;
            let rollout = Rollout {
                num_envs: 1,
                rewards: &self.rewards[span.clone()],
                values: &self.values[span.clone()],
                terminated: &self.never[span.clone()],
                truncated: &self.never[span.clone()],
                final_values: &[],
                last_values: &self.last_values[k..k + 1],
            };
            // Notes eq. 51–52 down one environment's steps, never cut at its episode ends.
            gae_into(&rollout, self.gamma, lambda, &mut self.advantages[span.clone()], &mut self.returns[span])?;
            start += rows;
        }
        Ok(self.combine(advantages))
    }

    /// `Â ← c_E Â + c_I Â_I` with the intrinsic advantages just computed; returns the mean
    /// normalised bonus.
    fn combine(&self, advantages: &mut [f32]) -> f64 {
        let (c_e, c_i) = self.coefs;
        for (a, ai) in advantages.iter_mut().zip(&self.advantages) {
            *a = c_e * *a + c_i * ai;
        }
        self.rewards.iter().map(|&r| f64::from(r)).sum::<f64>() / self.rewards.len() as f64
    }

    /// The bonuses of the successor states in `next_obs` (`d` values each) into `rewards`,
    /// divided by their standard deviation.
    fn score_successors(&mut self, d: usize) -> Result<()> {
        match &mut self.novelty {
            Novelty::Rnd(rnd) => {
                rnd.observe(&self.next_obs);
                rnd.bonus(&self.next_obs, &mut self.rewards)?;
            }
            Novelty::Ex2(ex2) => {
                ex2.observe(&self.next_obs);
                ex2.bonus(&self.next_obs, &mut self.rewards)?;
            }
            Novelty::Density(density) => {
                density.observe(&self.next_obs);
                density.bonus(&self.next_obs, &mut self.rewards)?;
            }
            // Counted on arrival, in the rollout's order (notes §17.2.3).
            Novelty::Counts(counts) => {
                for (r, s) in self.rewards.iter_mut().zip(self.next_obs.chunks_exact(d)) {
                    *r = counts.visit(counts.key(s)?) as f32;
                }
            }
        }
        Rnd::normalize_rewards(&mut self.rewards);
        Ok(())
    }

    /// Buffers for a rollout of `len` states of `d` values in `columns` segments (batches of
    /// whole episodes vary in length). The minibatch order starts afresh: there is no previous
    /// permutation of a rollout of another length to carry over.
    fn resize_rollout(&mut self, len: usize, columns: usize, d: usize) -> Result<()> {
        for buffer in [&mut self.rewards, &mut self.values, &mut self.advantages, &mut self.returns] {
            buffer.resize(len, 0.0);
        }
        self.never.resize(len, false);
        self.next_obs.resize(len * d, 0.0);
        self.last_values.resize(columns, 0.0);
        self.indices.clear();
        self.indices.extend(0..len);
        if self.ws.max_batch() < len {
            self.ws = critic::workspace(&self.value, len, "V_I")?;
        }
        Ok(())
    }

    /// `epochs` passes of minibatches over the rollout's states `obs`: `V_I` regressed on the
    /// intrinsic returns and the RND predictor distilled on the successor states.
    pub fn fit(&mut self, obs: &[f32], epochs: usize, rng: &mut DeepRng, stats: &mut IntrinsicStats) -> Result<()> {
        let d = obs.len() / self.rewards.len();
        let b = self.mb_grad.len();
        let (mut rnd_sum, mut v_sum, mut batches) = (0.0, 0.0, 0usize);
        for _ in 0..epochs {
            shuffle(&mut self.indices, rng);
            for chunk in self.indices.chunks(b) {
                let m = chunk.len();
                for (j, &i) in chunk.iter().enumerate() {
                    self.mb_obs[j * d..(j + 1) * d].copy_from_slice(&obs[i * d..(i + 1) * d]);
                }
                let v = critic::forward(&self.value, &self.mb_obs[..m * d], m, &mut self.ws, "V_I")?;
                let mut loss = 0.0f64;
                for ((g, &v), &i) in self.mb_grad.iter_mut().zip(v).zip(chunk) {
                    let err = v - self.returns[i];
                    loss += f64::from(err * err) / m as f64;
                    *g = 2.0 * err / m as f32;
                }
                critic::backward(&self.value, &mut self.ws, &self.mb_grad[..m], &mut self.grads, "V_I")?;
                critic::adam_step(&mut self.adam, &mut self.value, &self.grads, "V_I")?;
                for (j, &i) in chunk.iter().enumerate() {
                    self.mb_obs[j * d..(j + 1) * d].copy_from_slice(&self.next_obs[i * d..(i + 1) * d]);
                }
                match &mut self.novelty {
                    Novelty::Rnd(rnd) => rnd_sum += rnd.train(&self.mb_obs[..m * d])?,
                    Novelty::Ex2(ex2) => rnd_sum += ex2.train(&self.mb_obs[..m * d])?,
                    Novelty::Density(density) => rnd_sum += density.train(&self.mb_obs[..m * d])?,
                    Novelty::Counts(_) => {}
                }
                v_sum += loss;
                batches += 1;
            }
        }
        stats.rnd_loss = rnd_sum / batches.max(1) as f64;
        stats.value_loss = v_sum / batches.max(1) as f64;
        Ok(())
    }

    /// The networks and Adam optimisers to checkpoint, by name.
    fn parts(&self) -> (Vec<Named<'_, FastMlp>>, Vec<Named<'_, fast::Adam>>) {
        let (mut nets, mut adams) = (vec![("rnd.value", &self.value)], vec![("rnd.value_adam", &self.adam)]);
        match &self.novelty {
            Novelty::Rnd(rnd) => {
                let (target, predictor, adam) = rnd.parts();
                nets.extend([("rnd.target", target), ("rnd.predictor", predictor)]);
                adams.push(("rnd.predictor_adam", adam));
            }
            Novelty::Ex2(ex2) => {
                let (discriminator, adam) = ex2.parts();
                nets.push(("ex2.discriminator", discriminator));
                adams.push(("ex2.discriminator_adam", adam));
            }
            Novelty::Counts(_) | Novelty::Density(_) => {}
        }
        (nets, adams)
    }

    /// Adds the networks and Adam moments to a checkpoint's store under `rnd.*` (the counts
    /// travel in the resume state).
    pub fn insert_into(&self, store: &mut ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("saving the exploration-bonus networks", e);
        let (nets, adams) = self.parts();
        for (name, net) in nets {
            for (key, t) in net.to_tensors(name).map_err(nn)? {
                store.insert(&key, &t).map_err(nn)?;
            }
        }
        for (name, adam) in adams {
            let (m, v) = adam.moments();
            for (suffix, x) in [("m", m), ("v", v)] {
                store
                    .insert_f64(&format!("{name}.{suffix}"), &[x.len()], x.iter().map(|&x| f64::from(x)).collect())
                    .map_err(nn)?;
            }
        }
        Ok(())
    }

    /// Restores what [`insert_into`](Self::insert_into) saved, with `adam_steps` steps taken.
    pub fn restore_from(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        let nn = |e| HarnessError::algorithm("restoring the exploration-bonus networks", e);
        let read = |key: String| store.require(&key).and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn);
        self.value.load_from_store(store, "rnd.value").map_err(nn)?;
        let (m, v) = (read("rnd.value_adam.m".into())?, read("rnd.value_adam.v".into())?);
        self.adam.restore(&m, &v, adam_steps).map_err(nn)?;
        match &mut self.novelty {
            Novelty::Rnd(rnd) => {
                let (target, predictor, adam) = rnd.parts_mut();
                target.load_from_store(store, "rnd.target").map_err(nn)?;
                predictor.load_from_store(store, "rnd.predictor").map_err(nn)?;
                let (m, v) = (read("rnd.predictor_adam.m".into())?, read("rnd.predictor_adam.v".into())?);
                adam.restore(&m, &v, adam_steps).map_err(nn)?;
            }
            Novelty::Ex2(ex2) => {
                let (discriminator, adam) = ex2.parts_mut();
                discriminator.load_from_store(store, "ex2.discriminator").map_err(nn)?;
                let (m, v) = (read("ex2.discriminator_adam.m".into())?, read("ex2.discriminator_adam.v".into())?);
                adam.restore(&m, &v, adam_steps).map_err(nn)?;
            }
            Novelty::Counts(_) | Novelty::Density(_) => {}
        }
        Ok(())
    }

    /// States per rollout (`n_steps × n_envs`).
    pub fn rollout_len(&self) -> usize {
        self.rewards.len()
    }

    /// Adam steps of the intrinsic networks (one per minibatch, both optimisers alike).
    pub fn adam_steps(&self) -> u64 {
        self.adam.steps()
    }

    /// Writes the running statistics or the counts (exact resume).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("IntrinsicCritic");
        self.novelty.save_snapshot(out)?;
        // Each epoch shuffles the previous permutation, so it carries over between rollouts.
        out.usizes(&self.indices);
        Ok(())
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("IntrinsicCritic")?;
        self.novelty.load_snapshot(input)?;
        let indices = input.usizes()?;
        if !self.ragged {
            input.check_len(indices.len(), self.indices.len(), "intrinsic minibatch permutation")?;
            self.indices = indices;
        }
        Ok(())
    }
}
