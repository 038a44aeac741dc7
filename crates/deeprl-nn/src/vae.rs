//! Variational autoencoders (notes §12): latent-variable models `p_θ(x) = ∫ p_θ(x|z) p(z) dz`
//! with `p(z) = N(0, I)`, trained by maximising the evidence lower bound
//!
//! `ELBO(x) = E_{z ~ q_φ(z|x)}[log p_θ(x|z)] − KL(q_φ(z|x) ‖ p(z)) ≤ log p_θ(x)`   (§12.3)
//!
//! - the encoder `q_φ(z|x) = N(μ_φ(x), diag σ²_φ(x))` is one MLP with outputs `[μ, log σ]`;
//! - the expectation is estimated with the reparameterisation trick, `z = μ + σ ⊙ ε`,
//!   `ε ~ N(0, I)` (§12.5), so its gradient flows into φ through `z`;
//! - the KL between the diagonal Gaussian and the standard normal is analytic,
//!   `½ Σ_k (μ_k² + σ_k² − 1) − log σ_k` (§12.3), and so is its gradient;
//! - the decoder `p_θ(x|z)` is a Gaussian (mean from the MLP; one learned standard deviation
//!   shared by every coordinate, as probabilistic PCA's noise, or one per coordinate) or a
//!   Bernoulli (logits from the MLP) for data in `[0, 1]` ([`Decoder`]);
//! - a conditional VAE (§12.7) appends a condition `c` to both the encoder's and the decoder's
//!   inputs: `q_φ(z|x, c)` and `p_θ(x|z, c)` with the same prior, so sampling `z ~ N(0, I)` and
//!   decoding with `c` draws from `p_θ(x|c)`.
//!
//! The networks are [`FastMlp`]s with their hand-written backward passes; [`Vae::loss_and_grads`]
//! is the exact gradient of the Monte-Carlo ELBO for the given noise (tested against finite
//! differences).

use deeprl_core::seeding::DeepRng;

use crate::error::{NnError, Result};
use crate::fast::{Adam, FastMlp, Workspace};
use crate::init::standard_normal_f64;
use crate::mlp::{Activation, MlpConfig, MlpInit};
use crate::optim::AdamConfig;

/// ½ log 2π.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// The likelihood `p_θ(x|z)` of a [`Vae`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decoder {
    /// `N(μ_θ(z), σ² I)`: one learned log σ for every coordinate (probabilistic PCA's noise).
    GaussianShared,
    /// `N(μ_θ(z), diag σ²)`: one learned log σ per coordinate (factor analysis's noise).
    GaussianPerDim,
    /// `Bernoulli(sigmoid(ℓ_θ(z)))` per coordinate, for data in `[0, 1]`.
    Bernoulli,
}

/// The shape and training settings of a [`Vae`].
#[derive(Clone, Debug, PartialEq)]
pub struct VaeConfig {
    /// Values per data point `x`.
    pub data_dim: usize,
    /// Latent dimensions of `z`.
    pub latent_dim: usize,
    /// Values of the condition `c` (0: an unconditional VAE).
    pub cond_dim: usize,
    /// Hidden widths of the encoder (empty: linear).
    pub encoder_hidden: Vec<usize>,
    /// Hidden widths of the decoder (empty: linear, as probabilistic PCA).
    pub decoder_hidden: Vec<usize>,
    /// Hidden activation of both networks.
    pub activation: Activation,
    /// The likelihood.
    pub decoder: Decoder,
    /// Adam learning rate of every parameter.
    pub learning_rate: f64,
    /// Initial log σ of a Gaussian decoder.
    pub init_log_std: f32,
}

impl VaeConfig {
    /// A VAE of `data_dim` values and `latent_dim` latents, `[hidden]` ReLU networks, Gaussian
    /// decoder with a shared σ, Adam at 1e-3.
    pub fn new(data_dim: usize, latent_dim: usize, hidden: &[usize]) -> Self {
        Self {
            data_dim,
            latent_dim,
            cond_dim: 0,
            encoder_hidden: hidden.to_vec(),
            decoder_hidden: hidden.to_vec(),
            activation: Activation::Relu,
            decoder: Decoder::GaussianShared,
            learning_rate: 1e-3,
            init_log_std: 0.0,
        }
    }
}

/// The terms of the ELBO, means over a batch's rows (nats).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ElboTerms {
    /// `E_q[log p(x|z)] − KL`, the bound itself.
    pub elbo: f64,
    /// The reconstruction term `E_q[log p(x|z)]` (one sample of `z` per row).
    pub reconstruction: f64,
    /// `KL(q(z|x) ‖ N(0, I))`.
    pub kl: f64,
}

/// `KL(N(μ, diag σ²) ‖ N(0, I)) = ½ Σ (μ² + σ² − 1) − log σ` for one row (§12.3).
pub fn kl_to_standard_normal(mu: &[f32], log_std: &[f32]) -> f64 {
    mu.iter()
        .zip(log_std)
        .map(|(&m, &s)| {
            let (m, s) = (f64::from(m), f64::from(s));
            0.5 * (m * m + (2.0 * s).exp() - 1.0) - s
        })
        .sum()
}

/// `log N(x; mean, diag σ²)` with `σ_j = exp(log_std[j % log_std.len()])` (one shared value
/// or one per coordinate).
pub fn gaussian_log_density(x: &[f32], mean: &[f32], log_std: &[f32]) -> f64 {
    x.iter()
        .zip(mean)
        .enumerate()
        .map(|(j, (&x, &m))| {
            let s = f64::from(log_std[j % log_std.len()]);
            let u = (f64::from(x) - f64::from(m)) / s.exp();
            -0.5 * u * u - s - HALF_LN_2PI
        })
        .sum()
}

/// `Σ_j x_j log sigmoid(ℓ_j) + (1 − x_j) log(1 − sigmoid(ℓ_j))`, computed stably.
pub fn bernoulli_log_density(x: &[f32], logits: &[f32]) -> f64 {
    x.iter()
        .zip(logits)
        .map(|(&x, &l)| {
            let (x, l) = (f64::from(x), f64::from(l));
            // log sigmoid(l) = −softplus(−l), log(1 − sigmoid(l)) = −softplus(l).
            let softplus = |v: f64| v.max(0.0) + (-v.abs()).exp().ln_1p();
            -x * softplus(-l) - (1.0 - x) * softplus(l)
        })
        .sum()
}

/// A (conditional) variational autoencoder with its optimisers (see the module docs).
pub struct Vae {
    config: VaeConfig,
    encoder: FastMlp,
    decoder: FastMlp,
    /// The Gaussian decoder's log σ (1 or `data_dim` values; empty for Bernoulli).
    log_std: Vec<f32>,
    encoder_adam: Adam,
    decoder_adam: Adam,
    log_std_adam: Adam,
    encoder_ws: Workspace,
    decoder_ws: Workspace,
    scratch: Scratch,
}

/// Per-batch buffers, grown on demand.
#[derive(Default)]
struct Scratch {
    encoder_in: Vec<f32>,
    decoder_in: Vec<f32>,
    grad_decoder_out: Vec<f32>,
    grad_decoder_in: Vec<f32>,
    grad_encoder_out: Vec<f32>,
    encoder_grads: Vec<f32>,
    decoder_grads: Vec<f32>,
    log_std_grads: Vec<f32>,
}

/// `n` standard-normal draws.
pub fn normals(rng: &mut DeepRng, n: usize) -> Vec<f32> {
    standard_normal_f64(rng, n).into_iter().map(|v| v as f32).collect()
}

/// `[a_i, b_i]` row by row (`b` may be empty).
fn concat_rows(a: &[f32], a_dim: usize, b: &[f32], b_dim: usize, rows: usize, out: &mut Vec<f32>) {
    out.clear();
    for r in 0..rows {
        out.extend_from_slice(&a[r * a_dim..(r + 1) * a_dim]);
        if b_dim > 0 {
            out.extend_from_slice(&b[r * b_dim..(r + 1) * b_dim]);
        }
    }
}

impl Vae {
    /// A VAE described by `config`, its networks initialised from `rng`.
    pub fn new(config: VaeConfig, rng: &mut DeepRng) -> Result<Self> {
        let (d, q, c) = (config.data_dim, config.latent_dim, config.cond_dim);
        if d == 0 || q == 0 {
            return Err(NnError::InvalidArgument(format!(
                "a VAE needs data_dim and latent_dim of at least 1, got {d} and {q}"
            )));
        }
        if !(config.learning_rate.is_finite() && config.learning_rate > 0.0) {
            return Err(NnError::InvalidArgument(format!(
                "VAE learning_rate must be positive, got {}",
                config.learning_rate
            )));
        }
        let net = |input_dim, hidden: &[usize], output_dim| MlpConfig {
            input_dim,
            hidden: hidden.to_vec(),
            output_dim,
            activation: config.activation,
            output_activation: Activation::Identity,
            init: MlpInit::TorchDefault,
        };
        let encoder = FastMlp::new(&net(d + c, &config.encoder_hidden, 2 * q), rng)?;
        let decoder = FastMlp::new(&net(q + c, &config.decoder_hidden, d), rng)?;
        let log_std = match config.decoder {
            Decoder::GaussianShared => vec![config.init_log_std; 1],
            Decoder::GaussianPerDim => vec![config.init_log_std; d],
            Decoder::Bernoulli => Vec::new(),
        };
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        Ok(Self {
            encoder_adam: Adam::new(encoder.num_params(), adam)?,
            decoder_adam: Adam::new(decoder.num_params(), adam)?,
            log_std_adam: Adam::new(log_std.len().max(1), adam)?,
            encoder_ws: encoder.workspace(1)?,
            decoder_ws: decoder.workspace(1)?,
            encoder,
            decoder,
            log_std,
            config,
            scratch: Scratch::default(),
        })
    }

    /// The config.
    pub fn config(&self) -> &VaeConfig {
        &self.config
    }

    /// The encoder `x, c → [μ, log σ]`.
    pub fn encoder(&self) -> &FastMlp {
        &self.encoder
    }

    /// The decoder `z, c → mean` (Gaussian) or logits (Bernoulli).
    pub fn decoder(&self) -> &FastMlp {
        &self.decoder
    }

    /// The Gaussian decoder's log σ (empty for Bernoulli).
    pub fn decoder_log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// Mutable access to the parameters (encoder, decoder, decoder log σ), for checkpoints and
    /// finite-difference checks.
    pub fn params_mut(&mut self) -> (&mut FastMlp, &mut FastMlp, &mut Vec<f32>) {
        (&mut self.encoder, &mut self.decoder, &mut self.log_std)
    }

    fn check(&self, x: &[f32], cond: &[f32], rows: usize) -> Result<()> {
        let (d, c) = (self.config.data_dim, self.config.cond_dim);
        if rows == 0 || x.len() != rows * d || cond.len() != rows * c {
            return Err(NnError::Shape(format!(
                "VAE batch of {rows} rows: {} data values (want {}) and {} condition values (want {})",
                x.len(),
                rows * d,
                cond.len(),
                rows * c
            )));
        }
        if x.iter().chain(cond).any(|v| !v.is_finite()) {
            return Err(NnError::InvalidArgument("VAE batch holds a non-finite value".into()));
        }
        if self.config.decoder == Decoder::Bernoulli && x.iter().any(|&v| !(0.0..=1.0).contains(&v)) {
            return Err(NnError::InvalidArgument("a Bernoulli decoder needs data in [0, 1]".into()));
        }
        Ok(())
    }

    fn ensure_workspaces(&mut self, rows: usize) -> Result<()> {
        if self.encoder_ws.max_batch() < rows {
            self.encoder_ws = self.encoder.workspace(rows)?;
            self.decoder_ws = self.decoder.workspace(rows)?;
        }
        Ok(())
    }

    /// `q(z|x, c)` of each row: writes μ and log σ (`rows × latent_dim` each).
    pub fn encode(&mut self, x: &[f32], cond: &[f32], rows: usize, mu: &mut [f32], log_std: &mut [f32]) -> Result<()> {
        self.check(x, cond, rows)?;
        let q = self.config.latent_dim;
        if mu.len() != rows * q || log_std.len() != rows * q {
            return Err(NnError::Shape(format!(
                "VAE encode: outputs of {} and {} for {rows} × {q}",
                mu.len(),
                log_std.len()
            )));
        }
        self.ensure_workspaces(rows)?;
        concat_rows(x, self.config.data_dim, cond, self.config.cond_dim, rows, &mut self.scratch.encoder_in);
        let out = self.encoder.forward_ws(&self.scratch.encoder_in, rows, &mut self.encoder_ws)?;
        for r in 0..rows {
            mu[r * q..(r + 1) * q].copy_from_slice(&out[r * 2 * q..r * 2 * q + q]);
            log_std[r * q..(r + 1) * q].copy_from_slice(&out[r * 2 * q + q..(r + 1) * 2 * q]);
        }
        Ok(())
    }

    /// The decoder's mean of `x` given `z` (and `c`): the Gaussian's mean, or the Bernoulli's
    /// probabilities; `out` is `rows × data_dim`.
    pub fn decode(&mut self, z: &[f32], cond: &[f32], rows: usize, out: &mut [f32]) -> Result<()> {
        let (d, q, c) = (self.config.data_dim, self.config.latent_dim, self.config.cond_dim);
        if rows == 0 || z.len() != rows * q || cond.len() != rows * c || out.len() != rows * d {
            return Err(NnError::Shape(format!(
                "VAE decode of {rows} rows: {} latents, {} condition values, {} outputs",
                z.len(),
                cond.len(),
                out.len()
            )));
        }
        self.ensure_workspaces(rows)?;
        concat_rows(z, q, cond, c, rows, &mut self.scratch.decoder_in);
        let y = self.decoder.forward_ws(&self.scratch.decoder_in, rows, &mut self.decoder_ws)?;
        out.copy_from_slice(y);
        if self.config.decoder == Decoder::Bernoulli {
            out.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp()));
        }
        Ok(())
    }

    /// Samples of `p(x|c)` by ancestral sampling: `z ~ N(0, I)`, then the decoder's mean
    /// (`cond` holds one condition per output row, `out` is `rows × data_dim`).
    pub fn sample(&mut self, cond: &[f32], rows: usize, rng: &mut DeepRng, out: &mut [f32]) -> Result<()> {
        let z = normals(rng, rows * self.config.latent_dim);
        self.decode(&z, cond, rows, out)
    }

    /// The negative ELBO, mean over the rows, and its gradient with respect to every parameter
    /// (kept for [`apply_grads`](Self::apply_grads)) for the reparameterisation noise `eps`
    /// (`rows × latent_dim` standard-normal draws).
    pub fn loss_and_grads(&mut self, x: &[f32], cond: &[f32], rows: usize, eps: &[f32]) -> Result<ElboTerms> {
        self.check(x, cond, rows)?;
        let (d, q, c) = (self.config.data_dim, self.config.latent_dim, self.config.cond_dim);
        if eps.len() != rows * q {
            return Err(NnError::Shape(format!("VAE noise of {} values for {rows} × {q}", eps.len())));
        }
        self.ensure_workspaces(rows)?;
        let s = &mut self.scratch;
        let inv_b = 1.0 / rows as f32;
        concat_rows(x, d, cond, c, rows, &mut s.encoder_in);
        let enc = self.encoder.forward_ws(&s.encoder_in, rows, &mut self.encoder_ws)?;
        // z = μ + σ ⊙ ε (§12.5), followed by the condition.
        s.decoder_in.clear();
        let mut kl = 0.0;
        for r in 0..rows {
            let (mu, ls) = (&enc[r * 2 * q..r * 2 * q + q], &enc[r * 2 * q + q..(r + 1) * 2 * q]);
            kl += kl_to_standard_normal(mu, ls);
            for k in 0..q {
                s.decoder_in.push(mu[k] + ls[k].exp() * eps[r * q + k]);
            }
            s.decoder_in.extend_from_slice(&cond[r * c..(r + 1) * c]);
        }
        let dec = self.decoder.forward_ws(&s.decoder_in, rows, &mut self.decoder_ws)?;
        // ∂(−log p(x|z))/∂(decoder output), and the decoder's log σ gradient.
        s.grad_decoder_out.resize(rows * d, 0.0);
        s.log_std_grads.clear();
        s.log_std_grads.resize(self.log_std.len().max(1), 0.0);
        let mut reconstruction = 0.0;
        for r in 0..rows {
            let (xr, out) = (&x[r * d..(r + 1) * d], &dec[r * d..(r + 1) * d]);
            let g = &mut s.grad_decoder_out[r * d..(r + 1) * d];
            match self.config.decoder {
                Decoder::Bernoulli => {
                    reconstruction += bernoulli_log_density(xr, out);
                    for ((g, &o), &xv) in g.iter_mut().zip(out).zip(xr) {
                        *g = (1.0 / (1.0 + (-o).exp()) - xv) * inv_b;
                    }
                }
                Decoder::GaussianShared | Decoder::GaussianPerDim => {
                    reconstruction += gaussian_log_density(xr, out, &self.log_std);
                    let n = self.log_std.len();
                    for j in 0..d {
                        let ls = self.log_std[j % n];
                        let inv_var = (-2.0 * ls).exp();
                        let diff = xr[j] - out[j];
                        g[j] = -diff * inv_var * inv_b;
                        // ∂(−log N)/∂log σ = 1 − (x − μ)²/σ².
                        s.log_std_grads[j % n] += (1.0 - diff * diff * inv_var) * inv_b;
                    }
                }
            }
        }
        s.decoder_grads.resize(self.decoder.num_params(), 0.0);
        s.grad_decoder_in.resize(rows * (q + c), 0.0);
        self.decoder.backward(
            &mut self.decoder_ws,
            &s.grad_decoder_out,
            &mut s.decoder_grads,
            Some(&mut s.grad_decoder_in),
        )?;
        // Through z into μ and log σ, plus the analytic KL's gradient (μ and σ² − 1).
        let enc = self.encoder_ws.output();
        s.grad_encoder_out.resize(rows * 2 * q, 0.0);
        for r in 0..rows {
            for k in 0..q {
                let (mu, ls) = (enc[r * 2 * q + k], enc[r * 2 * q + q + k]);
                let gz = s.grad_decoder_in[r * (q + c) + k];
                s.grad_encoder_out[r * 2 * q + k] = gz + mu * inv_b;
                s.grad_encoder_out[r * 2 * q + q + k] =
                    gz * ls.exp() * eps[r * q + k] + ((2.0 * ls).exp() - 1.0) * inv_b;
            }
        }
        s.encoder_grads.resize(self.encoder.num_params(), 0.0);
        self.encoder.backward(&mut self.encoder_ws, &s.grad_encoder_out, &mut s.encoder_grads, None)?;
        let (reconstruction, kl) = (reconstruction / rows as f64, kl / rows as f64);
        if !(reconstruction.is_finite() && kl.is_finite()) {
            return Err(NnError::InvalidArgument(format!(
                "VAE loss is not finite (reconstruction {reconstruction}, KL {kl}): lower the learning rate"
            )));
        }
        Ok(ElboTerms { elbo: reconstruction - kl, reconstruction, kl })
    }

    /// The gradients of the last [`loss_and_grads`](Self::loss_and_grads): encoder, decoder and
    /// decoder log σ.
    pub fn grads(&self) -> (&[f32], &[f32], &[f32]) {
        let s = &self.scratch;
        (&s.encoder_grads, &s.decoder_grads, &s.log_std_grads[..self.log_std.len()])
    }

    /// One Adam step on the gradients of the last [`loss_and_grads`](Self::loss_and_grads).
    pub fn apply_grads(&mut self) -> Result<()> {
        let s = &self.scratch;
        self.encoder_adam.step(self.encoder.params_mut(), &s.encoder_grads)?;
        self.decoder_adam.step(self.decoder.params_mut(), &s.decoder_grads)?;
        if !self.log_std.is_empty() {
            let n = self.log_std.len();
            self.log_std_adam.step(&mut self.log_std, &s.log_std_grads[..n])?;
        }
        Ok(())
    }

    /// The optimisers of the encoder, the decoder and the decoder's log σ (for checkpoints).
    pub fn adams(&self) -> (&Adam, &Adam, &Adam) {
        (&self.encoder_adam, &self.decoder_adam, &self.log_std_adam)
    }

    /// Mutable access to the optimisers (restoring a checkpoint's moments).
    pub fn adams_mut(&mut self) -> (&mut Adam, &mut Adam, &mut Adam) {
        (&mut self.encoder_adam, &mut self.decoder_adam, &mut self.log_std_adam)
    }

    /// An importance-sampled estimate of `log p_θ(x|c)` for each row, with `q_φ(z|x, c)` as the
    /// proposal (Burda et al.'s bound, tight as `samples` grows, the ELBO at one sample):
    ///
    /// `log p(x) ≈ log (1/K) Σ_k p(x|z_k) p(z_k) / q(z_k|x)`, `z_k ~ q(z|x)`.
    ///
    /// Writes `rows` values into `out`; changes no parameter.
    pub fn log_likelihood(
        &mut self,
        x: &[f32],
        cond: &[f32],
        rows: usize,
        samples: usize,
        rng: &mut DeepRng,
        out: &mut [f64],
    ) -> Result<()> {
        self.check(x, cond, rows)?;
        let (d, q, c) = (self.config.data_dim, self.config.latent_dim, self.config.cond_dim);
        let k = samples.max(1);
        if out.len() != rows {
            return Err(NnError::Shape(format!("VAE log-likelihood: {} outputs for {rows} rows", out.len())));
        }
        let (mut mu, mut log_std) = (vec![0.0; rows * q], vec![0.0; rows * q]);
        self.encode(x, cond, rows, &mut mu, &mut log_std)?;
        // Row r's K draws are decoder rows r·K … r·K + K − 1.
        let eps = normals(rng, rows * k * q);
        let mut z = vec![0.0; rows * k * q];
        let mut log_weights = vec![0.0f64; rows * k];
        for r in 0..rows {
            for j in 0..k {
                let (zi, e) =
                    (&mut z[(r * k + j) * q..(r * k + j + 1) * q], &eps[(r * k + j) * q..(r * k + j + 1) * q]);
                let mut log_ratio = 0.0;
                for i in 0..q {
                    let (m, ls) = (mu[r * q + i], log_std[r * q + i]);
                    zi[i] = m + ls.exp() * e[i];
                    // log p(z) − log q(z|x): the ε² terms of q and the z² of the prior.
                    let (zf, ef) = (f64::from(zi[i]), f64::from(e[i]));
                    log_ratio += -0.5 * zf * zf + 0.5 * ef * ef + f64::from(ls);
                }
                log_weights[r * k + j] = log_ratio;
            }
        }
        let cond_rep: Vec<f32> =
            (0..rows * k).flat_map(|i| cond[(i / k) * c..(i / k + 1) * c].iter().copied()).collect();
        let mut dec = vec![0.0; rows * k * d];
        self.ensure_workspaces(rows * k)?;
        concat_rows(&z, q, &cond_rep, c, rows * k, &mut self.scratch.decoder_in);
        let raw = self.decoder.forward_ws(&self.scratch.decoder_in, rows * k, &mut self.decoder_ws)?;
        dec.copy_from_slice(raw);
        for (r, value) in out.iter_mut().enumerate() {
            let xr = &x[r * d..(r + 1) * d];
            let lw = &mut log_weights[r * k..(r + 1) * k];
            for (j, w) in lw.iter_mut().enumerate() {
                let mean = &dec[(r * k + j) * d..(r * k + j + 1) * d];
                *w += match self.config.decoder {
                    Decoder::Bernoulli => bernoulli_log_density(xr, mean),
                    _ => gaussian_log_density(xr, mean, &self.log_std),
                };
            }
            let max = lw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            *value = max + (lw.iter().map(|w| (w - max).exp()).sum::<f64>() / k as f64).ln();
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(NnError::InvalidArgument("VAE log-likelihood is not finite".into()));
        }
        Ok(())
    }

    /// One training step: fresh noise from `rng`, the ELBO's gradient, an Adam step.
    pub fn train_step(&mut self, x: &[f32], cond: &[f32], rows: usize, rng: &mut DeepRng) -> Result<ElboTerms> {
        let eps = normals(rng, rows * self.config.latent_dim);
        let terms = self.loss_and_grads(x, cond, rows, &eps)?;
        self.apply_grads()?;
        Ok(terms)
    }

    /// The ELBO of the rows, averaged over `samples` draws of `z` per row (no parameter change).
    pub fn elbo(
        &mut self,
        x: &[f32],
        cond: &[f32],
        rows: usize,
        samples: usize,
        rng: &mut DeepRng,
    ) -> Result<ElboTerms> {
        let mut total = ElboTerms { elbo: 0.0, reconstruction: 0.0, kl: 0.0 };
        for _ in 0..samples.max(1) {
            let eps = normals(rng, rows * self.config.latent_dim);
            let t = self.loss_and_grads(x, cond, rows, &eps)?;
            total.elbo += t.elbo;
            total.reconstruction += t.reconstruction;
            total.kl += t.kl;
        }
        let n = samples.max(1) as f64;
        Ok(ElboTerms { elbo: total.elbo / n, reconstruction: total.reconstruction / n, kl: total.kl / n })
    }
}
