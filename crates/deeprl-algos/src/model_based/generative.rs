//! Training the generative models of notes §12 ([`deeprl_nn::vae`]) on what an environment
//! shows, as `deeprl vae` does:
//!
//! - a VAE of its observations, `p(s)`, or of its rendered frames (grey `size × size` images in
//!   `[0, 1]` with a Bernoulli decoder: the latent-state models of §10.4 start here);
//! - a conditional VAE of its dynamics, `p(s' | s, a)` (§12.7 with `c = [s, a]`): sampling
//!   `z ~ N(0, I)` and decoding with a state and an action draws a next state.
//!
//! The data come from uniformly random actions; a tenth is held out and its ELBO logged. The
//! run directory holds `config.json`, `metrics.csv`, the weights (`vae.safetensors` with its
//! `meta.json`) and `samples.png` (frames: data, reconstructions and samples side by side;
//! vectors: coordinates 0 and 1 of each as a scatter plot).

use std::path::{Path, PathBuf};

use deeprl_core::Env;
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_nn::vae::normals;
use deeprl_nn::{Decoder, ElboTerms, Vae, VaeConfig};
use rand::RngExt;
use serde::Serialize;

use crate::harness::metrics::MetricsLogger;
use crate::harness::run_dir::{RunDir, write_json_atomic};
use crate::harness::{HarnessError, Result};

/// What a VAE run models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VaeTarget {
    /// `p(s)`: observations.
    Observations,
    /// `p(image)`: rendered frames, grey, `size × size`.
    Frames(usize),
    /// `p(s' | s, a)`: next observations given the state and action (a conditional VAE).
    Dynamics,
}

/// Settings of a `deeprl vae` run.
#[derive(Clone, Debug, Serialize)]
pub struct VaeRunSettings {
    /// Environment id.
    pub env_id: String,
    /// What to model.
    pub target: VaeTarget,
    /// Transitions collected (under uniform random actions).
    pub samples: usize,
    /// Gradient steps.
    pub steps: usize,
    /// Mini-batch rows.
    pub batch_size: usize,
    /// Latent dimensions.
    pub latent_dim: usize,
    /// Hidden widths of the encoder and the decoder.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed of the data, the initialisation and the noise.
    pub seed: u64,
}

/// What a run reached.
#[derive(Clone, Debug, Serialize)]
pub struct VaeRunReport {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Values per data point.
    pub data_dim: usize,
    /// Training rows (the rest were held out).
    pub train_rows: usize,
    /// Held-out ELBO per data point at the end (nats; 10 samples of `z` per row).
    pub heldout_elbo: f64,
    /// Its reconstruction term.
    pub heldout_reconstruction: f64,
    /// Its KL term.
    pub heldout_kl: f64,
    /// The held-out log-likelihood of the baseline without latents, fitted to the training
    /// rows: independent Gaussians per value (Bernoulli per pixel for frames), the same units.
    pub baseline_log_likelihood: f64,
}

/// Data points and their conditions, row-major.
struct Dataset {
    data: Vec<f32>,
    cond: Vec<f32>,
    dim: usize,
    cond_dim: usize,
}

impl Dataset {
    fn rows(&self) -> usize {
        self.data.len() / self.dim
    }
}

/// A frame as `size × size` grey values in `[0, 1]` (box-averaged).
fn grey_frame(env: &dyn Env, size: usize) -> Result<Vec<f32>> {
    let frame = env
        .render()
        .ok_or_else(|| HarnessError::InvalidArgument(format!("{} does not render frames", env.spec().id)))?;
    let mut out = vec![0.0f32; size * size];
    deeprl_core::wrappers::grey_downsample(&frame, size, &mut out);
    Ok(out)
}

/// Collects the dataset of `settings` from `env` under uniform random actions.
fn collect(env: &mut dyn Env, settings: &VaeRunSettings, rng: &mut DeepRng) -> Result<Dataset> {
    if env.observation_space().as_box().is_none() {
        return Err(HarnessError::InvalidArgument(format!(
            "deeprl vae models Box observations; {} has {}",
            env.spec().id,
            env.observation_space()
        )));
    }
    let obs_dim = env.observation_space().flat_dim();
    let act_dim = env.action_space().flat_dim();
    let (dim, cond_dim) = match settings.target {
        VaeTarget::Observations => (obs_dim, 0),
        VaeTarget::Frames(size) => (size * size, 0),
        VaeTarget::Dynamics => (obs_dim, obs_dim + act_dim),
    };
    let mut set = Dataset { data: Vec::new(), cond: Vec::new(), dim, cond_dim };
    let (mut obs, mut next) = (vec![0.0f32; obs_dim], vec![0.0f32; obs_dim]);
    env.reset_into(Some(settings.seed), &mut obs)?;
    while set.rows() < settings.samples {
        let action = env.action_space().sample(rng);
        let outcome = env.step_into(&action, &mut next)?;
        match settings.target {
            VaeTarget::Observations => set.data.extend_from_slice(&next),
            VaeTarget::Frames(size) => set.data.extend(grey_frame(env, size)?),
            VaeTarget::Dynamics => {
                set.data.extend_from_slice(&next);
                set.cond.extend_from_slice(&obs);
                let mut flat = vec![0.0f32; action.flat_len()];
                action.write_flat(&mut flat);
                set.cond.extend_from_slice(&flat);
            }
        }
        std::mem::swap(&mut obs, &mut next);
        if outcome.done() {
            env.reset_into(None, &mut obs)?;
        }
    }
    Ok(set)
}

/// Trains the VAE of `settings` on data from `env` in a new run directory under `runs_dir`,
/// calling `progress(step, terms)` every 100 steps.
pub fn train_vae(
    env: &mut dyn Env,
    settings: &VaeRunSettings,
    runs_dir: &Path,
    progress: &mut dyn FnMut(usize, &ElboTerms),
) -> Result<VaeRunReport> {
    if settings.samples < 20 || settings.steps == 0 || settings.batch_size == 0 {
        return Err(HarnessError::InvalidArgument(format!(
            "deeprl vae needs at least 20 samples, 1 step and a batch of 1 (got {}, {}, {})",
            settings.samples, settings.steps, settings.batch_size
        )));
    }
    let seeds = SeedSequence::new(settings.seed);
    let set = collect(env, settings, &mut seeds.rng("data"))?;
    let decoder =
        if matches!(settings.target, VaeTarget::Frames(_)) { Decoder::Bernoulli } else { Decoder::GaussianPerDim };
    let config = VaeConfig {
        cond_dim: set.cond_dim,
        decoder,
        learning_rate: settings.learning_rate,
        // σ = 0.14 data standard deviations at first: a decoder that starts as broad as the
        // data explains it without z and the posterior collapses onto the prior.
        init_log_std: -2.0,
        ..VaeConfig::new(set.dim, settings.latent_dim, &settings.hidden)
    };
    let mut vae =
        Vae::new(config, &mut seeds.rng("init")).map_err(|e| HarnessError::algorithm("building the VAE", e))?;
    let name = match settings.target {
        VaeTarget::Dynamics => "cvae",
        _ => "vae",
    };
    let run = RunDir::create(runs_dir, name, &settings.env_id, settings.seed)?;
    write_json_atomic(&run.path().join("config.json"), settings)?;
    let mut metrics = MetricsLogger::create(run.path())?;
    let rows = set.rows();
    let held = (rows / 10).max(1);
    let train_rows = rows - held;
    let (d, c) = (set.dim, set.cond_dim);
    let mut rng = seeds.rng("training");
    // Held-out rows drawn at random (consecutive rows share an episode); vectors standardised
    // with the training rows' statistics (frames stay in [0, 1] for the Bernoulli decoder).
    let mut order: Vec<usize> = (0..rows).collect();
    for i in (1..rows).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let gather = |v: &[f32], w: usize| -> Vec<f32> {
        order.iter().flat_map(|&i| v[i * w..(i + 1) * w].iter().copied()).collect()
    };
    let (mut data, mut conds) = (gather(&set.data, d), gather(&set.cond, c));
    let frames = matches!(settings.target, VaeTarget::Frames(_));
    let data_scale = if frames { Standardiser::identity(d) } else { Standardiser::fit(&data[..train_rows * d], d) };
    let cond_scale = Standardiser::fit(&conds[..train_rows * c], c);
    data_scale.apply(&mut data);
    cond_scale.apply(&mut conds);
    let (train_x, held_x) = data.split_at(train_rows * d);
    let (train_c, held_c) = conds.split_at(train_rows * c);
    let b = settings.batch_size.min(train_rows);
    let (mut bx, mut bc) = (vec![0.0f32; b * d], vec![0.0f32; b * c]);
    let nn = |e| HarnessError::algorithm("VAE", e);
    for step in 1..=settings.steps {
        for r in 0..b {
            let i = rng.random_range(0..train_rows);
            bx[r * d..(r + 1) * d].copy_from_slice(&train_x[i * d..(i + 1) * d]);
            bc[r * c..(r + 1) * c].copy_from_slice(&train_c[i * c..(i + 1) * c]);
        }
        // max ELBO = E_q[log p(x|z)] − KL(q ‖ p) (§12.3), one reparameterised z per row (§12.5).
        let terms = vae.train_step(&bx, &bc, b, &mut rng).map_err(nn)?;
        if step % 100 == 0 || step == settings.steps {
            let s = step as u64;
            metrics.log_all(
                s,
                &[("train/elbo", terms.elbo), ("train/reconstruction", terms.reconstruction), ("train/kl", terms.kl)],
            )?;
            progress(step, &terms);
        }
        if step % 1000 == 0 || step == settings.steps {
            let t = vae.elbo(held_x, held_c, held, 1, &mut rng).map_err(nn)?;
            metrics.log(step as u64, "heldout/elbo", t.elbo)?;
        }
    }
    let heldout = vae.elbo(held_x, held_c, held, 10, &mut rng).map_err(nn)?;
    metrics.flush()?;
    save_weights(&vae, run.path(), settings, &data_scale)?;
    let plot = run.path().join("samples.png");
    write_samples(&mut vae, held_x, held_c, held, settings, &data_scale, &plot, &mut rng)?;
    // The density of the raw data: log p(x) = log p(x̃) − Σ log s_j for x̃ = (x − m) / s.
    let jacobian = data_scale.log_det();
    let baseline = independent_baseline(train_x, held_x, d, frames) - jacobian;
    let report = VaeRunReport {
        run_dir: run.path().to_path_buf(),
        data_dim: d,
        train_rows,
        heldout_elbo: heldout.elbo - jacobian,
        heldout_reconstruction: heldout.reconstruction - jacobian,
        heldout_kl: heldout.kl,
        baseline_log_likelihood: baseline,
    };
    write_json_atomic(&run.path().join("report.json"), &report)?;
    Ok(report)
}

/// Mean held-out log-likelihood of independent per-value Gaussians (Bernoullis for frames)
/// fitted by maximum likelihood to `train`.
fn independent_baseline(train: &[f32], held: &[f32], dim: usize, frames: bool) -> f64 {
    let fit = Standardiser::fit(train, dim);
    let rows = (held.len() / dim).max(1) as f64;
    let mut total = 0.0;
    for row in held.chunks_exact(dim) {
        for (j, &x) in row.iter().enumerate() {
            let (m, sd, x) = (f64::from(fit.mean[j]), f64::from(fit.std[j]), f64::from(x));
            total += if frames {
                let p = m.clamp(1e-4, 1.0 - 1e-4);
                x * p.ln() + (1.0 - x) * (1.0 - p).ln()
            } else {
                let u = (x - m) / sd;
                -0.5 * u * u - sd.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
            };
        }
    }
    total / rows
}

/// Per-column standardisation `x̃ = (x − mean) / std` (a constant column keeps unit scale).
struct Standardiser {
    mean: Vec<f32>,
    std: Vec<f32>,
}

impl Standardiser {
    fn identity(dim: usize) -> Self {
        Self { mean: vec![0.0; dim], std: vec![1.0; dim] }
    }

    fn fit(rows: &[f32], dim: usize) -> Self {
        let mut s = Self::identity(dim);
        let n = (rows.len() / dim.max(1)).max(1) as f64;
        for j in 0..dim {
            let col = rows.iter().skip(j).step_by(dim).map(|&v| f64::from(v));
            let (sum, sq) = col.fold((0.0, 0.0), |(a, b), v| (a + v, b + v * v));
            let mean = sum / n;
            let std = (sq / n - mean * mean).max(0.0).sqrt();
            s.mean[j] = mean as f32;
            s.std[j] = if std > 1e-6 { std as f32 } else { 1.0 };
        }
        s
    }

    fn apply(&self, rows: &mut [f32]) {
        let dim = self.mean.len().max(1);
        for (i, v) in rows.iter_mut().enumerate() {
            *v = (*v - self.mean[i % dim]) / self.std[i % dim];
        }
    }

    fn invert(&self, rows: &mut [f32]) {
        let dim = self.mean.len().max(1);
        for (i, v) in rows.iter_mut().enumerate() {
            *v = *v * self.std[i % dim] + self.mean[i % dim];
        }
    }

    /// `Σ log std_j`.
    fn log_det(&self) -> f64 {
        self.std.iter().map(|&s| f64::from(s).ln()).sum()
    }
}

/// The encoder, decoder, decoder log σ and the data's standardisation as `weights/` (a
/// safetensors file and its `meta.json`) in `dir`.
fn save_weights(vae: &Vae, dir: &Path, settings: &VaeRunSettings, scale: &Standardiser) -> Result<()> {
    let tensors = [
        ("encoder", vae.encoder().params().to_vec()),
        ("decoder", vae.decoder().params().to_vec()),
        ("decoder_log_std", vae.decoder_log_std().to_vec()),
        ("data_mean", scale.mean.clone()),
        ("data_std", scale.std.clone()),
    ];
    let config = serde_json::to_string(settings).map_err(|e| HarnessError::Config(e.to_string()))?;
    let mut meta = deeprl_nn::CheckpointMeta::new("vae", &settings.env_id, settings.steps as u64, &config);
    meta.extra = serde_json::json!({ "widths": [vae.encoder().widths(), vae.decoder().widths()] });
    let nn = |e| HarnessError::algorithm("saving the VAE", e);
    let device = deeprl_nn::candle_core::Device::Cpu;
    let named = tensors
        .into_iter()
        .map(|(name, v)| {
            let len = v.len();
            let t = deeprl_nn::candle_core::Tensor::from_vec(v, len, &device).map_err(deeprl_nn::NnError::from)?;
            Ok((name.to_string(), t))
        })
        .collect::<std::result::Result<Vec<_>, deeprl_nn::NnError>>()
        .map_err(nn)?;
    deeprl_nn::save_checkpoint_tensors(&dir.join("weights"), &named, &meta).map_err(nn)
}

/// `samples.png`: held-out data, their reconstructions (decoded posterior means) and samples
/// of the prior (with the held-out conditions).
#[allow(clippy::too_many_arguments)]
fn write_samples(
    vae: &mut Vae,
    x: &[f32],
    cond: &[f32],
    rows: usize,
    settings: &VaeRunSettings,
    scale: &Standardiser,
    out: &Path,
    rng: &mut DeepRng,
) -> Result<()> {
    let (d, q) = (vae.config().data_dim, vae.config().latent_dim);
    let c = vae.config().cond_dim;
    let n = match settings.target {
        VaeTarget::Frames(_) => rows.min(8),
        _ => rows.min(500),
    };
    let nn = |e| HarnessError::algorithm("VAE", e);
    let (mut mu, mut log_std) = (vec![0.0f32; n * q], vec![0.0f32; n * q]);
    vae.encode(&x[..n * d], &cond[..n * c], n, &mut mu, &mut log_std).map_err(nn)?;
    let mut recon = vec![0.0f32; n * d];
    vae.decode(&mu, &cond[..n * c], n, &mut recon).map_err(nn)?;
    let z = normals(rng, n * q);
    let mut samples = vec![0.0f32; n * d];
    vae.decode(&z, &cond[..n * c], n, &mut samples).map_err(nn)?;
    let mut data = x[..n * d].to_vec();
    for v in [&mut data, &mut recon, &mut samples] {
        scale.invert(v);
    }
    let x = &data[..];
    match settings.target {
        VaeTarget::Frames(size) => crate::harness::plot::plot_grey_frames(&[&x[..n * d], &recon, &samples], size, out),
        _ => {
            let points = |v: &[f32]| -> Vec<(f64, f64)> {
                v.chunks_exact(d).map(|r| (f64::from(r[0]), f64::from(*r.get(1).unwrap_or(&0.0)))).collect()
            };
            let series = [
                ("held-out data".to_string(), points(&x[..n * d])),
                ("reconstructions".to_string(), points(&recon)),
                ("samples".to_string(), points(&samples)),
            ];
            let title = format!("{} {}: coordinates 0 and 1", if c > 0 { "CVAE" } else { "VAE" }, settings.env_id);
            crate::harness::plot::plot_scatter(&series, &title, ("x[0]", "x[1]"), out)
        }
    }
}
