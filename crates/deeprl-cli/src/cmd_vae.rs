//! `deeprl vae`: a variational autoencoder (notes §12) of an environment's observations or
//! rendered frames, or a conditional VAE of its dynamics (see
//! `deeprl_algos::model_based::generative`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use deeprl_algos::model_based::generative::{VaeRunSettings, VaeTarget, train_vae};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `deeprl vae`.
#[derive(Args)]
pub struct VaeArgs {
    /// Environment id whose data the model learns, e.g. Pendulum-v1.
    #[arg(long)]
    env: String,
    /// observations (a VAE of p(s)), frames (of p(image), grey --frame-size² renders, Bernoulli
    /// decoder) or dynamics (a conditional VAE of p(s' | s, a)).
    #[arg(long, default_value = "observations")]
    model: String,
    /// Side of the square grey frames (with --model frames).
    #[arg(long, default_value_t = 32)]
    frame_size: usize,
    /// Transitions collected under uniform random actions (a tenth held out).
    #[arg(long, default_value_t = 20_000)]
    samples: usize,
    /// Gradient steps.
    #[arg(long, default_value_t = 5_000)]
    steps: usize,
    /// Mini-batch rows.
    #[arg(long, default_value_t = 256)]
    batch_size: usize,
    /// Latent dimensions.
    #[arg(long, default_value_t = 2)]
    latent: usize,
    /// Hidden widths of the encoder and the decoder, e.g. 128,128.
    #[arg(long, default_value = "128,128", value_delimiter = ',')]
    hidden: Vec<usize>,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    learning_rate: f64,
    /// Seed of the data, the initialisation and the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder in which the run directory is created.
    #[arg(long, default_value = "runs", value_name = "DIR")]
    runs_dir: PathBuf,
    /// Print the final report as JSON only.
    #[arg(long)]
    quiet: bool,
}

/// `deeprl vae`.
pub fn vae(args: &VaeArgs) -> Result<ExitCode> {
    let target = match args.model.as_str() {
        "observations" => VaeTarget::Observations,
        "frames" if args.frame_size >= 4 && args.frame_size <= 128 => VaeTarget::Frames(args.frame_size),
        "frames" => bail!("--frame-size must lie in 4..=128, got {}", args.frame_size),
        "dynamics" => VaeTarget::Dynamics,
        other => bail!("--model {other}: observations, frames or dynamics"),
    };
    let settings = VaeRunSettings {
        env_id: args.env.clone(),
        target,
        samples: args.samples,
        steps: args.steps,
        batch_size: args.batch_size,
        latent_dim: args.latent,
        hidden: args.hidden.clone(),
        learning_rate: args.learning_rate,
        seed: args.seed,
    };
    let mut env = deeprl_envs::make(&args.env).with_context(|| format!("--env {}", args.env))?;
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(args.steps as u64) };
    bar.set_style(
        ProgressStyle::with_template("{msg:>24} [{bar:30}] {pos}/{len} steps, {elapsed} ({eta} left)")?
            .progress_chars("=> "),
    );
    let report = train_vae(env.as_mut(), &settings, &args.runs_dir, &mut |step, terms| {
        bar.set_position(step as u64);
        bar.set_message(format!("ELBO {:.3}", terms.elbo));
    })?;
    bar.finish_and_clear();
    if args.quiet {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{}: held-out ELBO {:.4} nats per point (reconstruction {:.4}, KL {:.4}) on {} values per point; \
             independent per-value baseline {:.4}",
            report.run_dir.display(),
            report.heldout_elbo,
            report.heldout_reconstruction,
            report.heldout_kl,
            report.data_dim,
            report.baseline_log_likelihood
        );
        println!("wrote {}", report.run_dir.join("samples.png").display());
    }
    Ok(ExitCode::SUCCESS)
}
