//! A recurrent state-space model of observation sequences (notes §10.4.1; the RSSM of Hafner et
//! al., 2019, "Learning latent dynamics for planning from pixels"), the latent model PlaNet
//! plans in.
//!
//! The latent state at step t has a deterministic part `h_t` and a stochastic part `z_t`:
//!
//! - deterministic path: `h_t = GRU(h_{t−1}, MLP([z_{t−1}, a_{t−1}]))`;
//! - prior (the latent dynamics `p(s_{t+1} | s_t, a_t)`): `p(z_t | h_t) = N(μ_p(h_t), σ_p(h_t))`;
//! - posterior (the encoder `q_ψ(s_t | o_t)`, filtered): `q(z_t | h_t, e(o_t))` with `e` an MLP
//!   embedding of the observation;
//! - decoder `p(o_t | h_t, z_t)` (unit-variance Gaussian) and reward `p(r_{t−1} | h_t, z_t)`.
//!
//! Training maximises the sequence ELBO (§12.3 applied step by step, eqs. 68–70 with the
//! encoder stochastic): `Σ_t E_q[log p(o_t | s_t) + log p(r_{t−1} | s_t)] − KL(q(z_t | ·) ‖ p(z_t | h_t))`,
//! each step's KL balanced (the prior always learns to predict the posterior; the posterior is
//! pulled to the prior only above `free_nats`, so it is not collapsed onto an uninformative
//! prior early). Planning imagines forward with the prior alone.

use deeprl_core::seeding::DeepRng;
use deeprl_nn::candle_core::{D, DType, Device, Tensor};
use deeprl_nn::distributions::softplus;
use deeprl_nn::{Activation, GruEncoder, Mlp, MlpConfig, NnError, ParamStore, Result};

/// The shape of an [`Rssm`].
#[derive(Clone, Debug, PartialEq)]
pub struct RssmSpec {
    /// Values per observation (pixels).
    pub obs_dim: usize,
    /// Values per action.
    pub act_dim: usize,
    /// Width of the deterministic state `h`.
    pub deter: usize,
    /// Width of the stochastic state `z`.
    pub stoch: usize,
    /// Hidden width of every MLP.
    pub hidden: usize,
    /// Width of the observation embedding.
    pub embed: usize,
    /// Lower bound on every latent standard deviation.
    pub min_std: f32,
}

/// The ELBO's terms on one batch of sequences (means per valid step).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RssmLosses {
    /// The loss minimised: reconstruction + weighted reward + balanced, clamped KL.
    pub total: f64,
    /// `½‖o − ô‖²` summed over the observation values.
    pub reconstruction: f64,
    /// `½(r − r̂)²`.
    pub reward: f64,
    /// `KL(q ‖ p)` before the free-nats clamp.
    pub kl: f64,
}

/// A batch of sequences laid out time-major: `obs [T, B, obs_dim]`, `actions [T, B, act_dim]`
/// (action `t` taken after observation `t`), `rewards [T, B]` (the reward of action `t`) and
/// `mask [T, B]` (1 where step t exists; sequences cut by the episode's end are padded).
pub struct SequenceBatch<'a> {
    /// Steps per sequence.
    pub steps: usize,
    /// Sequences.
    pub batch: usize,
    /// Observations.
    pub obs: &'a [f32],
    /// Actions.
    pub actions: &'a [f32],
    /// Rewards.
    pub rewards: &'a [f32],
    /// Valid steps.
    pub mask: &'a [f32],
}

/// The latent model; see the module documentation.
#[derive(Clone, Debug)]
pub struct Rssm {
    spec: RssmSpec,
    store: ParamStore,
    encoder: Mlp,
    pre_gru: Mlp,
    gru: GruEncoder,
    prior: Mlp,
    posterior: Mlp,
    decoder: Mlp,
    reward: Mlp,
}

/// A diagonal Gaussian's mean and standard deviation, `[B, stoch]` each.
struct Gaussian {
    mean: Tensor,
    std: Tensor,
}

/// The share of the KL term that trains the prior (KL balancing, Hafner et al. 2021, "Mastering
/// Atari with discrete world models": 0.8).
pub const PRIOR_KL_WEIGHT: f64 = 0.8;

impl Gaussian {
    /// The same distribution with no gradient flowing into it.
    fn detached(&self) -> Self {
        Self { mean: self.mean.detach(), std: self.std.detach() }
    }
}

/// `KL(q ‖ p)` of diagonal Gaussians summed over the last axis:
/// `Σ log(σ_p/σ_q) + (σ_q² + (μ_q − μ_p)²)/(2σ_p²) − ½` (§12.3's analytic KL).
fn gaussian_kl(q: &Gaussian, p: &Gaussian) -> Result<Tensor> {
    let ratio = (q.std.sqr()? + (&q.mean - &p.mean)?.sqr()?)?.div(&(p.std.sqr()? * 2.0)?)?;
    let log_ratio = (p.std.log()? - q.std.log()?)?;
    Ok(((log_ratio + ratio)? - 0.5)?.sum(D::Minus1)?)
}

impl Rssm {
    /// A freshly initialised model.
    pub fn new(spec: &RssmSpec, rng: &mut DeepRng) -> Result<Self> {
        let dims = [spec.obs_dim, spec.act_dim, spec.deter, spec.stoch, spec.hidden, spec.embed];
        if dims.contains(&0) {
            return Err(NnError::InvalidArgument(format!("RSSM: every width must be positive, got {spec:?}")));
        }
        if !(spec.min_std.is_finite() && spec.min_std > 0.0) {
            return Err(NnError::InvalidArgument(format!("RSSM: min_std must be > 0, got {}", spec.min_std)));
        }
        let (h, s) = (spec.deter, spec.stoch);
        let mut store = ParamStore::cpu();
        let mlp = |i: usize, hidden: &[usize], o: usize| MlpConfig::new(i, hidden, o).activation(Activation::Relu);
        let encoder = mlp(spec.obs_dim, &[spec.hidden], spec.embed).build(&mut store, "encoder", rng)?;
        let pre_gru = mlp(s + spec.act_dim, &[], spec.hidden)
            .output_activation(Activation::Relu)
            .build(&mut store, "pre_gru", rng)?;
        let gru = GruEncoder::new(&mut store, "gru", spec.hidden, h, rng)?;
        let prior = mlp(h, &[spec.hidden], 2 * s).build(&mut store, "prior", rng)?;
        let posterior = mlp(h + spec.embed, &[spec.hidden], 2 * s).build(&mut store, "posterior", rng)?;
        let decoder = mlp(h + s, &[spec.hidden, spec.hidden], spec.obs_dim).build(&mut store, "decoder", rng)?;
        let reward = mlp(h + s, &[spec.hidden], 1).build(&mut store, "reward", rng)?;
        Ok(Self { spec: spec.clone(), store, encoder, pre_gru, gru, prior, posterior, decoder, reward })
    }

    /// Its shape.
    pub fn spec(&self) -> &RssmSpec {
        &self.spec
    }

    /// The trainable parameters.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// Values of a latent state `[h, z]`.
    pub fn state_dim(&self) -> usize {
        self.spec.deter + self.spec.stoch
    }

    fn gaussian(&self, stats: &Tensor) -> Result<Gaussian> {
        let s = self.spec.stoch;
        let mean = stats.narrow(D::Minus1, 0, s)?;
        let std = (softplus(&stats.narrow(D::Minus1, s, s)?)? + f64::from(self.spec.min_std))?;
        Ok(Gaussian { mean, std })
    }

    /// `μ + σ ε` with `ε` drawn from `rng` (the reparameterisation trick, §12.5).
    fn sample(&self, g: &Gaussian, rng: &mut DeepRng) -> Result<Tensor> {
        let eps = deeprl_nn::vae::normals(rng, g.mean.elem_count());
        let eps = Tensor::from_vec(eps, g.mean.dims(), &Device::Cpu)?;
        Ok((&g.mean + (&g.std * eps)?)?)
    }

    /// The deterministic step `h' = GRU(h, MLP([z, a]))`.
    fn deterministic(&self, h: &Tensor, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        let x = self.pre_gru.forward(&Tensor::cat(&[z, a], D::Minus1)?)?;
        self.gru.step(&x, h)
    }

    /// The prior's one-step imagination from `states [B, deter + stoch]` under `actions [B, act]`:
    /// the next states (z sampled from the prior) and their predicted rewards `[B]`.
    pub fn imagine(&self, states: &[f32], actions: &[f32], rng: &mut DeepRng) -> Result<(Vec<f32>, Vec<f32>)> {
        let (hd, sd, ad) = (self.spec.deter, self.spec.stoch, self.spec.act_dim);
        let b = states.len() / (hd + sd).max(1);
        if states.len() != b * (hd + sd) || actions.len() != b * ad {
            return Err(NnError::Shape(format!(
                "RSSM imagine: {} state values and {} action values for rows of {} and {ad}",
                states.len(),
                actions.len(),
                hd + sd
            )));
        }
        let s = Tensor::from_slice(states, (b, hd + sd), &Device::Cpu)?;
        let a = Tensor::from_slice(actions, (b, ad), &Device::Cpu)?;
        let h = self.deterministic(&s.narrow(1, 0, hd)?, &s.narrow(1, hd, sd)?, &a)?;
        let z = self.sample(&self.gaussian(&self.prior.forward(&h)?)?, rng)?;
        let next = Tensor::cat(&[&h, &z], 1)?;
        let r = self.reward.forward(&next)?.squeeze(1)?;
        Ok((next.flatten_all()?.to_vec1()?, r.to_vec1()?))
    }

    /// The filtering step: from the belief `state [deter + stoch]` (None: the start of an
    /// episode) after `action`, the posterior belief given the new observation, z sampled.
    pub fn observe(&self, state: Option<&[f32]>, action: &[f32], obs: &[f32], rng: &mut DeepRng) -> Result<Vec<f32>> {
        let (hd, sd) = (self.spec.deter, self.spec.stoch);
        if obs.len() != self.spec.obs_dim || action.len() != self.spec.act_dim {
            return Err(NnError::Shape(format!(
                "RSSM observe: {} observation and {} action values, the model takes {} and {}",
                obs.len(),
                action.len(),
                self.spec.obs_dim,
                self.spec.act_dim
            )));
        }
        let (h, z) = match state {
            Some(s) if s.len() == hd + sd => {
                let t = Tensor::from_slice(s, (1, hd + sd), &Device::Cpu)?;
                (t.narrow(1, 0, hd)?, t.narrow(1, hd, sd)?)
            }
            Some(s) => {
                return Err(NnError::Shape(format!("RSSM observe: a state of {} values, not {}", s.len(), hd + sd)));
            }
            None => {
                (Tensor::zeros((1, hd), DType::F32, &Device::Cpu)?, Tensor::zeros((1, sd), DType::F32, &Device::Cpu)?)
            }
        };
        let a = Tensor::from_slice(action, (1, self.spec.act_dim), &Device::Cpu)?;
        let h = self.deterministic(&h, &z, &a)?;
        let e = self.encoder.forward(&(Tensor::from_slice(obs, (1, obs.len()), &Device::Cpu)? - 0.5)?)?;
        let z = self.sample(&self.gaussian(&self.posterior.forward(&Tensor::cat(&[&h, &e], 1)?)?)?, rng)?;
        Ok(Tensor::cat(&[&h, &z], 1)?.flatten_all()?.to_vec1()?)
    }

    /// The negative ELBO of `batch` (module docs) and its terms, the reward's log-likelihood
    /// weighted by `reward_weight` (a reward of unit variance in units of `1/√weight`); `rng`
    /// draws the posterior samples.
    /// Each sequence starts from zero state and a zero previous action (as [`observe`](Self::observe)
    /// does at an episode's start); the reward of step t is predicted from the state after it.
    pub fn loss(
        &self,
        batch: &SequenceBatch<'_>,
        free_nats: f64,
        reward_weight: f64,
        rng: &mut DeepRng,
    ) -> Result<(Tensor, RssmLosses)> {
        let RssmSpec { obs_dim, act_dim, deter, stoch, .. } = self.spec;
        let (t_len, b) = (batch.steps, batch.batch);
        let n = t_len * b;
        if t_len == 0 || b == 0 {
            return Err(NnError::Shape("RSSM loss: an empty batch".into()));
        }
        for (what, len, want) in [
            ("observations", batch.obs.len(), n * obs_dim),
            ("actions", batch.actions.len(), n * act_dim),
            ("rewards", batch.rewards.len(), n),
            ("mask", batch.mask.len(), n),
        ] {
            if len != want {
                return Err(NnError::Shape(format!(
                    "RSSM loss: {len} {what} values for {t_len} steps × {b}, want {want}"
                )));
            }
        }
        let dev = Device::Cpu;
        let obs = Tensor::from_slice(batch.obs, (t_len, b, obs_dim), &dev)?;
        // Frames centred once: the encoder's input and the decoder's target.
        let centred = (obs.reshape((n, obs_dim))? - 0.5)?;
        let embed = self.encoder.forward(&centred)?.reshape((t_len, b, self.spec.embed))?;
        let actions = Tensor::from_slice(batch.actions, (t_len, b, act_dim), &dev)?;
        let mut h = Tensor::zeros((b, deter), DType::F32, &dev)?;
        let mut z = Tensor::zeros((b, stoch), DType::F32, &dev)?;
        let mut prev_a = Tensor::zeros((b, act_dim), DType::F32, &dev)?;
        let mut states = Vec::with_capacity(t_len);
        let (mut prior_kls, mut post_kls) = (Vec::with_capacity(t_len), Vec::with_capacity(t_len));
        for t in 0..t_len {
            h = self.deterministic(&h, &z, &prev_a)?;
            let prior = self.gaussian(&self.prior.forward(&h)?)?;
            let post = self.gaussian(&self.posterior.forward(&Tensor::cat(&[&h, &embed.get(t)?], 1)?)?)?;
            z = self.sample(&post, rng)?;
            let (post_sg, prior_sg) = (post.detached(), prior.detached());
            prior_kls.push(gaussian_kl(&post_sg, &prior)?);
            post_kls.push(gaussian_kl(&post, &prior_sg)?);
            states.push(Tensor::cat(&[&h, &z], 1)?);
            prev_a = actions.get(t)?;
        }
        let states = Tensor::stack(&states, 0)?.reshape((n, deter + stoch))?;
        let mask = Tensor::from_slice(batch.mask, n, &dev)?;
        let valid = batch.mask.iter().map(|&m| f64::from(m)).sum::<f64>().max(1.0);
        let recon = (self.decoder.forward(&states)? - &centred)?.sqr()?.sum(1)?;
        let recon = ((recon * &mask)?.sum_all()? * (0.5 / valid))?;
        // The reward of action t is read from the state after it (step t + 1), so the last step's
        // reward has no state in this window and the first state predicts nothing.
        let mut reward_loss = Tensor::zeros((), DType::F32, &dev)?;
        if t_len > 1 {
            let m = (t_len - 1) * b;
            let pred = self.reward.forward(&states.narrow(0, b, m)?)?.squeeze(1)?;
            let target = Tensor::from_slice(&batch.rewards[..m], m, &dev)?;
            // A reward counts where both its step and the step after it exist.
            let both: Vec<f32> = (0..m).map(|i| batch.mask[i] * batch.mask[i + b]).collect();
            let reward_valid = both.iter().map(|&v| f64::from(v)).sum::<f64>().max(1.0);
            let both = Tensor::from_vec(both, m, &dev)?;
            reward_loss = (((pred - target)?.sqr()? * both)?.sum_all()? * (0.5 / reward_valid))?;
        }
        let masked_mean = |kls: &[Tensor]| -> Result<Tensor> {
            Ok(((Tensor::stack(kls, 0)?.reshape(n)? * &mask)?.sum_all()? / valid)?)
        };
        // KL balancing: the same KL trains the prior towards the posterior (weight
        // `PRIOR_KL_WEIGHT`, always: a better prior never costs reconstruction) and the posterior
        // towards the prior (the rest, clamped at free nats as in PlaNet). With PlaNet's single
        // clamped term a task whose state fits in the free nats never trains the prior at all,
        // and planning imagines with the prior alone.
        let (prior_kl, post_kl) = (masked_mean(&prior_kls)?, masked_mean(&post_kls)?);
        let kl_mean = post_kl.clone();
        let kl_term = ((prior_kl * PRIOR_KL_WEIGHT)? + (post_kl.maximum(free_nats)? * (1.0 - PRIOR_KL_WEIGHT))?)?;
        let total = ((&recon + (&reward_loss * reward_weight)?)? + kl_term)?;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        let losses = RssmLosses {
            total: scalar(&total)?,
            reconstruction: scalar(&recon)?,
            reward: scalar(&reward_loss)?,
            kl: scalar(&kl_mean)?,
        };
        Ok((total, losses))
    }

    /// The reward head's predictions for `states [B, deter + stoch]` (the reward of the action
    /// that led to each state).
    pub fn predicted_rewards(&self, states: &[f32]) -> Result<Vec<f32>> {
        let d = self.state_dim();
        let s = Tensor::from_slice(states, (states.len() / d, d), &Device::Cpu)?;
        Ok(self.reward.forward(&s)?.flatten_all()?.to_vec1()?)
    }

    /// Decoded means of `states [B, deter + stoch]` in observation units (for pictures).
    pub fn decode(&self, states: &[f32]) -> Result<Vec<f32>> {
        let d = self.state_dim();
        let s = Tensor::from_slice(states, (states.len() / d, d), &Device::Cpu)?;
        Ok((self.decoder.forward(&s)? + 0.5)?.flatten_all()?.to_vec1()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::SeedSequence;
    use deeprl_nn::{Adam, Optimizer};

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v, (1, v.len()), &Device::Cpu).unwrap()
    }

    #[test]
    fn kl_of_diagonal_gaussians_matches_the_closed_form_by_hand() {
        // KL(N(1, 0.5²) ‖ N(0, 1)) = ln 2 + (0.25 + 1)/2 − 0.5 = 0.318147…; two dims add.
        let q = Gaussian { mean: t(&[1.0, 0.0]), std: t(&[0.5, 2.0]) };
        let p = Gaussian { mean: t(&[0.0, 0.0]), std: t(&[1.0, 1.0]) };
        let kl = gaussian_kl(&q, &p).unwrap().to_vec1::<f32>().unwrap()[0];
        // Second dim: ln(1/2) + 4/2 − 0.5 = 0.806853…
        let want = (2f64.ln() + 1.25 / 2.0 - 0.5) + (0.5f64.ln() + 2.0 - 0.5);
        assert!((f64::from(kl) - want).abs() < 1e-5, "{kl} vs {want}");
    }

    /// A dot moving one cell right per step on a ring of 8 cells, observed as a one-hot image;
    /// the reward is 1 when the action is positive. A trained model must reconstruct the frames
    /// and predict the reward far better than the untrained one, and its prior must carry the
    /// dot forward in imagination (with PlaNet's 3 free nats the
    /// posterior can afford the dot's position; without them a unit-variance decoder on 8
    /// values prefers the mean frame).
    #[test]
    fn training_lowers_the_sequence_elbo_on_a_moving_dot() {
        let spec = RssmSpec { obs_dim: 8, act_dim: 1, deter: 16, stoch: 4, hidden: 32, embed: 16, min_std: 0.1 };
        let seeds = SeedSequence::new(3);
        let model = Rssm::new(&spec, &mut seeds.rng("init")).unwrap();
        let (steps, batch) = (10, 8);
        let mut obs = vec![0.0f32; steps * batch * 8];
        let mut actions = vec![0.0f32; steps * batch];
        let mut rewards = vec![0.0f32; steps * batch];
        for b in 0..batch {
            for s in 0..steps {
                obs[(s * batch + b) * 8 + (b + s) % 8] = 1.0;
                let a = if (b + s) % 3 == 0 { 1.0 } else { -1.0 };
                actions[s * batch + b] = a;
                rewards[s * batch + b] = if a > 0.0 { 1.0 } else { 0.0 };
            }
        }
        let mask = vec![1.0f32; steps * batch];
        let data = SequenceBatch { steps, batch, obs: &obs, actions: &actions, rewards: &rewards, mask: &mask };
        let mut rng = seeds.rng("samples");
        let (_, before) = model.loss(&data, 3.0, 1.0, &mut rng).unwrap();
        let mut adam = Adam::with_lr(model.store(), 3e-3).unwrap();
        for _ in 0..1000 {
            let (loss, _) = model.loss(&data, 3.0, 1.0, &mut rng).unwrap();
            adam.step(&loss.backward().unwrap()).unwrap();
        }
        let (_, after) = model.loss(&data, 3.0, 1.0, &mut rng).unwrap();
        assert!(after.reconstruction < 0.2 * before.reconstruction, "{before:?} → {after:?}");
        assert!(after.reward < 0.5 * before.reward, "{before:?} → {after:?}");
        // The prior alone carries the dot on: filter the first frame of each sequence, then
        // imagine three steps open loop and decode; the brightest cell is where the dot went.
        let mut hits = 0;
        for b in 0..batch {
            let frame = &obs[b * 8..(b + 1) * 8];
            let mut state = model.observe(None, &[0.0], frame, &mut rng).unwrap();
            for s in 1..4 {
                let (next, _) = model.imagine(&state, &actions[((s - 1) * batch + b)..][..1], &mut rng).unwrap();
                let decoded = model.decode(&next).unwrap();
                let brightest = (0..8).max_by(|&i, &j| decoded[i].total_cmp(&decoded[j])).unwrap();
                hits += usize::from(brightest == (b + s) % 8);
                state = next;
            }
        }
        assert!(hits >= 20, "{hits} of 24 imagined frames put the dot in the right cell");
    }
}
