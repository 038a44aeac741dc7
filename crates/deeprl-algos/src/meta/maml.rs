//! Gradient-based meta-learning on a family of regression tasks (notes §15 item 3b, §18; Finn,
//! Abbeel & Levine 2017): learn an initialisation θ from which a few gradient steps on K points
//! of a new task fit that task.
//!
//! Per task `T`, with training points `D_tr` (K of them) and test points `D_te` of the same task:
//!
//! ```text
//! θ_0 = θ,   θ_{j+1} = θ_j − α ∇L_tr(θ_j)                        (the inner steps, j < k)
//! MAML:        g_T = ∏_{j=k−1..0} (I − α ∇²L_tr(θ_j)) ∇L_te(θ_k)  (the exact meta-gradient)
//! first-order: g_T = ∇L_te(θ_k)                                    (the Hessian terms dropped)
//! Reptile:     g_T = θ − θ_k                                       (Nichol et al. 2018)
//! pretrained:  g_T = ∇L_te(θ)                                      (joint training, the baseline)
//! ```
//!
//! and θ takes an Adam step along the mean `g_T` over a meta-batch of tasks. MAML's product is
//! applied right to left with [`HvpMlp`]'s exact Hessian-vector products, so nothing of size
//! `|θ|²` is formed. Evaluation draws fresh tasks, adapts from θ on K points with the same α and
//! reports the mean squared error on 100 test points after 0, 1, …, `eval_steps` steps.

use std::time::Instant;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_nn::fast::Adam;
use deeprl_nn::{AdamConfig, HvpActivation, HvpMlp};
use serde::{Deserialize, Serialize};

use super::sinusoid::{RegressionTask, RegressionTasks};
use crate::harness::{AlgoConfig, HarnessError, Result};

/// Which meta-gradient [`meta_train`] follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MetaMethod {
    /// MAML with the exact second-order meta-gradient.
    #[default]
    Maml,
    /// First-order MAML (FOMAML).
    FirstOrder,
    /// Reptile.
    Reptile,
    /// Joint training on all tasks, then fine-tuning (the paper's "pretrained" baseline).
    Pretrained,
}

/// Settings of [`meta_train`]; the defaults are the MAML paper's sinusoid setup (§5.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MamlConfig {
    /// The meta-gradient.
    pub method: MetaMethod,
    /// Hidden layer widths.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation: `relu` or `tanh`.
    pub activation: String,
    /// K: training points per task.
    pub shots: usize,
    /// Test points per task in meta-training (the paper uses another K).
    pub query_points: usize,
    /// α: the inner (adaptation) step size.
    pub inner_lr: f64,
    /// k: inner gradient steps in meta-training.
    pub inner_steps: usize,
    /// Tasks per meta-update.
    pub meta_batch: usize,
    /// β: Adam's step size for θ.
    pub meta_lr: f64,
    /// Meta-updates.
    pub iterations: usize,
    /// Tasks of the final evaluation.
    pub eval_tasks: usize,
    /// Test points per evaluation task.
    pub eval_points: usize,
    /// Adaptation steps the evaluation reports (0 through this).
    pub eval_steps: usize,
}

impl Default for MamlConfig {
    fn default() -> Self {
        Self {
            method: MetaMethod::Maml,
            hidden_sizes: vec![40, 40],
            activation: "relu".into(),
            shots: 10,
            query_points: 10,
            inner_lr: 0.01,
            inner_steps: 1,
            meta_batch: 25,
            meta_lr: 1e-3,
            iterations: 70_000,
            eval_tasks: 600,
            eval_points: 100,
            eval_steps: 10,
        }
    }
}

impl AlgoConfig for MamlConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("shots", self.shots),
            ("query_points", self.query_points),
            ("inner_steps", self.inner_steps),
            ("meta_batch", self.meta_batch),
            ("eval_tasks", self.eval_tasks),
            ("eval_points", self.eval_points),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.hidden_sizes.contains(&0) {
            return Err("hidden_sizes must all be positive".into());
        }
        for (name, v) in [("inner_lr", self.inner_lr), ("meta_lr", self.meta_lr)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        self.hvp_activation().map(|_| ())
    }
}

impl MamlConfig {
    fn hvp_activation(&self) -> std::result::Result<HvpActivation, String> {
        match self.activation.as_str() {
            "relu" => Ok(HvpActivation::Relu),
            "tanh" => Ok(HvpActivation::Tanh),
            other => Err(format!("activation `{other}`: relu or tanh")),
        }
    }

    /// The network on `family`'s input and output sizes.
    pub fn network(&self, input: usize, output: usize) -> Result<HvpMlp> {
        let mut sizes = vec![input];
        sizes.extend(&self.hidden_sizes);
        sizes.push(output);
        let activation = self.hvp_activation().map_err(HarnessError::Config)?;
        HvpMlp::new(&sizes, activation).map_err(|e| HarnessError::algorithm("building the meta-learner's network", e))
    }
}

/// Mean squared error after each number of adaptation steps, over the evaluation tasks.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AdaptationCurve {
    /// `mse[s]`: the mean over tasks after `s` steps.
    pub mse: Vec<f64>,
    /// Half-width of the 95% confidence interval of each mean (1.96 standard errors).
    pub ci95: Vec<f64>,
}

/// What [`meta_train`] produced.
#[derive(Clone, Debug, Serialize)]
pub struct MetaOutcome {
    /// The learned initialisation θ.
    pub params: Vec<f32>,
    /// The evaluation from θ.
    pub curve: AdaptationCurve,
    /// Meta-training loss (mean post-adaptation test loss) every 1% of the iterations.
    pub training_loss: Vec<(usize, f64)>,
    /// Wall time of meta-training in seconds.
    pub seconds: f64,
}

/// One task's training and test points: `((x, y), (x_query, y_query))`.
type TaskData = ((Vec<f32>, Vec<f32>), (Vec<f32>, Vec<f32>));

/// `f` over `items` in order, the first half on this thread and the second on the other core
/// when `deeprl_nn::fast` runs two threads.
pub(crate) fn split_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> Result<R> + Sync) -> Result<Vec<R>> {
    let (first, second) = items.split_at(items.len() / 2);
    let run = |part: &[T]| part.iter().map(&f).collect::<Result<Vec<R>>>();
    let (mut a, b) = deeprl_nn::fast::parallel::join(|| run(first), || run(second));
    let mut out = std::mem::take(a.as_mut().map_err(|e| HarnessError::InvalidArgument(e.to_string()))?);
    out.extend(b?);
    Ok(out)
}

fn nn<T>(r: deeprl_nn::Result<T>) -> Result<T> {
    r.map_err(|e| HarnessError::algorithm("a meta-learning step", e))
}

/// `k` SGD steps of size `lr` on `(x, y)` from `params`; returns every iterate `θ_0 … θ_k`.
fn adapt(net: &HvpMlp, params: &[f32], x: &[f32], y: &[f32], lr: f64, k: usize) -> Result<Vec<Vec<f32>>> {
    let rows = x.len() / net.input_dim();
    let mut iterates = vec![params.to_vec()];
    let mut grad = vec![0.0; params.len()];
    for _ in 0..k {
        let mut next = iterates[iterates.len() - 1].clone();
        nn(net.mse_grad(&next, x, y, rows, &mut grad))?;
        next.iter_mut().zip(&grad).for_each(|(p, g)| *p -= (lr * f64::from(*g)) as f32);
        iterates.push(next);
    }
    Ok(iterates)
}

/// One task's meta-gradient `g_T` (see the module docs) into `out`; returns its test loss after
/// adaptation.
fn task_meta_gradient(
    net: &HvpMlp,
    config: &MamlConfig,
    params: &[f32],
    train: (&[f32], &[f32]),
    test: (&[f32], &[f32]),
    out: &mut [f32],
) -> Result<f64> {
    let (n_tr, n_te) = (train.0.len() / net.input_dim(), test.0.len() / net.input_dim());
    let steps = if config.method == MetaMethod::Pretrained { 0 } else { config.inner_steps };
    let iterates = adapt(net, params, train.0, train.1, config.inner_lr, steps)?;
    let adapted = &iterates[iterates.len() - 1];
    if config.method == MetaMethod::Reptile {
        out.iter_mut().zip(params.iter().zip(adapted)).for_each(|(o, (p, a))| *o = p - a);
        let mut scratch = vec![0.0; params.len()];
        return nn(net.mse_grad(adapted, test.0, test.1, n_te, &mut scratch));
    }
    let loss = nn(net.mse_grad(adapted, test.0, test.1, n_te, out))?;
    if config.method == MetaMethod::Maml {
        // v ← (I − α ∇²L_tr(θ_j)) v for j = k−1 … 0: the chain rule back through each SGD step.
        let (mut grad, mut hv) = (vec![0.0; params.len()], vec![0.0; params.len()]);
        for theta in iterates[..iterates.len() - 1].iter().rev() {
            nn(net.mse_grad_hvp(theta, train.0, train.1, n_tr, out, &mut grad, &mut hv))?;
            out.iter_mut().zip(&hv).for_each(|(v, h)| *v -= (config.inner_lr * f64::from(*h)) as f32);
        }
    }
    Ok(loss)
}

/// The adaptation curve of `params` on `config.eval_tasks` tasks drawn from `rng`.
pub fn evaluate<F: RegressionTasks>(
    net: &HvpMlp,
    config: &MamlConfig,
    family: &F,
    params: &[f32],
    rng: &mut DeepRng,
) -> Result<AdaptationCurve> {
    let mut per_step = vec![Vec::with_capacity(config.eval_tasks); config.eval_steps + 1];
    let mut grad = vec![0.0; params.len()];
    for _ in 0..config.eval_tasks {
        let task = family.sample_task(rng);
        let (x, y) = task.sample(rng, config.shots);
        let (xt, yt) = task.sample(rng, config.eval_points);
        for (s, theta) in adapt(net, params, &x, &y, config.inner_lr, config.eval_steps)?.iter().enumerate() {
            per_step[s].push(nn(net.mse_grad(theta, &xt, &yt, config.eval_points, &mut grad))?);
        }
    }
    let stats = |v: &Vec<f64>| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0).max(1.0);
        (mean, 1.96 * (var / n).sqrt())
    };
    let (mse, ci95) = per_step.iter().map(stats).unzip();
    Ok(AdaptationCurve { mse, ci95 })
}

/// Meta-trains an initialisation on `family` with `config` and seed `seed`, then evaluates it on
/// fresh tasks; `progress(iteration, loss)` is called every 1% of the iterations.
pub fn meta_train<F: RegressionTasks>(
    config: &MamlConfig,
    family: &F,
    seed: u64,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<MetaOutcome> {
    config.validate().map_err(HarnessError::Config)?;
    let net = config.network(family.input_dim(), family.output_dim())?;
    let seeds = SeedSequence::new(seed);
    let mut params = net.init(&mut seeds.rng("meta.init"));
    let mut task_rng = seeds.rng("meta.tasks");
    let adam_config = AdamConfig { lr: config.meta_lr, ..AdamConfig::default() };
    let mut adam =
        Adam::new(params.len(), adam_config).map_err(|e| HarnessError::algorithm("the meta-optimiser", e))?;
    let mut meta_grad = vec![0.0f32; params.len()];
    let report_every = (config.iterations / 100).max(1);
    let (mut loss_sum, mut training_loss) = (0.0, Vec::new());
    let start = Instant::now();
    for iteration in 1..=config.iterations {
        meta_grad.iter_mut().for_each(|g| *g = 0.0);
        let data: Vec<TaskData> = (0..config.meta_batch)
            .map(|_| {
                let task = family.sample_task(&mut task_rng);
                (task.sample(&mut task_rng, config.shots), task.sample(&mut task_rng, config.query_points))
            })
            .collect();
        // The tasks' gradients on both cores (with --threads 2), summed in task order: the same bits either way.
        let one = |d: &TaskData| {
            let mut g = vec![0.0f32; params.len()];
            task_meta_gradient(&net, config, &params, (&d.0.0, &d.0.1), (&d.1.0, &d.1.1), &mut g).map(|loss| (g, loss))
        };
        for (g, loss) in split_map(&data, one)? {
            loss_sum += loss;
            meta_grad.iter_mut().zip(&g).for_each(|(m, g)| *m += g / config.meta_batch as f32);
        }
        adam.step(&mut params, &meta_grad).map_err(|e| HarnessError::algorithm("the meta-optimiser step", e))?;
        if iteration % report_every == 0 {
            let mean = loss_sum / (report_every * config.meta_batch) as f64;
            if !mean.is_finite() {
                return Err(HarnessError::InvalidArgument(format!(
                    "meta-training diverged at iteration {iteration} (loss {mean}); lower meta_lr or inner_lr"
                )));
            }
            training_loss.push((iteration, mean));
            progress(iteration, mean);
            loss_sum = 0.0;
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let curve = evaluate(&net, config, family, &params, &mut seeds.rng("meta.eval"))?;
    Ok(MetaOutcome { params, curve, training_loss, seconds })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::meta::sinusoid::SinusoidTasks;

    #[test]
    fn the_maml_meta_gradient_is_the_derivative_of_the_post_adaptation_loss() {
        // d/dθ L_te(θ − α∇L_tr(θ)) by central differences, against the HVP-based product.
        let config = MamlConfig {
            hidden_sizes: vec![6],
            activation: "tanh".into(),
            inner_steps: 2,
            inner_lr: 0.05,
            ..MamlConfig::default()
        };
        let net = config.network(1, 1).unwrap();
        let mut rng = deeprl_core::seeding::rng_from_seed(2);
        let params = net.init(&mut rng);
        let task = SinusoidTasks.sample_task(&mut rng);
        let ((x, y), (xq, yq)) = (task.sample(&mut rng, 5), task.sample(&mut rng, 5));
        let mut g = vec![0.0; params.len()];
        task_meta_gradient(&net, &config, &params, (&x, &y), (&xq, &yq), &mut g).unwrap();
        let post = |p: &[f32]| {
            let adapted = adapt(&net, p, &x, &y, config.inner_lr, 2).unwrap().pop().unwrap();
            net.mse_grad(&adapted, &xq, &yq, 5, &mut vec![0.0; p.len()]).unwrap()
        };
        let eps = 1e-2f32;
        for k in 0..params.len() {
            let (mut up, mut down) = (params.clone(), params.clone());
            up[k] += eps;
            down[k] -= eps;
            let fd = (post(&up) - post(&down)) / f64::from(up[k] - down[k]);
            assert!((fd - f64::from(g[k])).abs() < 2e-3 * (1.0 + fd.abs()), "parameter {k}: {fd} vs {}", g[k]);
        }
        // The first-order gradient misses the curvature term: it differs.
        let mut fo = vec![0.0; params.len()];
        let first = MamlConfig { method: MetaMethod::FirstOrder, ..config.clone() };
        task_meta_gradient(&net, &first, &params, (&x, &y), (&xq, &yq), &mut fo).unwrap();
        assert!(fo.iter().zip(&g).any(|(a, b)| (a - b).abs() > 1e-3));
    }

    #[test]
    fn bad_settings_are_refused_naming_the_key() {
        let err = MamlConfig { shots: 0, ..MamlConfig::default() }.validate().unwrap_err();
        assert!(err.contains("shots"));
        let err = MamlConfig { activation: "gelu".into(), ..MamlConfig::default() }.validate().unwrap_err();
        assert!(err.contains("relu or tanh"));
        assert!(MamlConfig { inner_lr: f64::NAN, ..MamlConfig::default() }.validate().is_err());
    }
}
