//! Throughput of the hand-written MLP path (`deeprl_nn::fast`) on one thread against candle on
//! the same shapes and weights, and against the figures in shared/reference/ANCHORS.md
//! (hand-written GEMM 4,871 updates/s at 8-64-64-4 tanh batch 64, 440/s at 17-256-256-6 relu
//! batch 256; one-thread fp32 GEMM ceiling ≈ 207 GFLOP/s). An update is forward + backward +
//! Adam on a mean-squared-error loss. Run with `cargo bench -p deeprl-nn --bench fast_mlp`.
//! The `phases` rows time forward, backward and Adam on the `gemm` crate alone and on the
//! default kernels at 1 and 2 threads; `-- products` times every product of a step per kernel.

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::fast::gemm::{Mat, matmul};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::init::standard_normal_f64;
use deeprl_nn::{Activation, MlpConfig, Result};

const REPEATS: usize = 7;
const REPEAT_TIME: Duration = Duration::from_millis(300);
const CEILING_GFLOPS: f64 = 207.0;

/// Best rate (calls per second) of `f` over `REPEATS` windows of about `REPEAT_TIME`: on a
/// shared machine the fastest window is the one least disturbed by other work.
fn best_rate(mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..20 {
        f()?;
    }
    let mut rates = Vec::with_capacity(REPEATS);
    for _ in 0..REPEATS {
        let start = Instant::now();
        let mut n = 0u64;
        while start.elapsed() < REPEAT_TIME {
            f()?;
            n += 1;
        }
        rates.push(n as f64 / start.elapsed().as_secs_f64());
    }
    rates.sort_by(f64::total_cmp);
    Ok(rates[REPEATS - 1])
}

fn normal_f32(seed: u64, n: usize) -> Vec<f32> {
    standard_normal_f64(&mut rng_from_seed(seed), n).into_iter().map(|v| v as f32).collect()
}

/// One network trained on a fixed regression batch, on the fast path.
struct FastLearner {
    net: FastMlp,
    ws: Workspace,
    grads: Vec<f32>,
    adam: fast::Adam,
    x: Vec<f32>,
    y: Vec<f32>,
    grad_out: Vec<f32>,
    batch: usize,
}

impl FastLearner {
    fn new(config: &MlpConfig, batch: usize, seed: u64) -> Result<Self> {
        let net = FastMlp::new(config, &mut rng_from_seed(seed))?;
        Ok(Self {
            ws: net.workspace(batch)?,
            grads: net.zero_grads(),
            adam: fast::Adam::with_lr(net.num_params(), 1e-4)?,
            x: normal_f32(seed + 1, batch * config.input_dim),
            y: normal_f32(seed + 2, batch * config.output_dim),
            grad_out: vec![0.0; batch * config.output_dim],
            batch,
            net,
        })
    }

    /// Forward, ∂MSE/∂output, backward, Adam.
    fn update(&mut self) -> Result<()> {
        let out = self.net.forward_ws(&self.x, self.batch, &mut self.ws)?;
        let scale = 2.0 / out.len() as f32;
        for ((g, o), y) in self.grad_out.iter_mut().zip(out).zip(&self.y) {
            *g = scale * (o - y);
        }
        self.net.backward(&mut self.ws, &self.grad_out, &mut self.grads, None)?;
        self.adam.step(self.net.params_mut(), &self.grads)
    }
}

/// The same networks and data through candle-nn's Linear and AdamW (weight decay 0).
struct CandleLearner {
    nets: Vec<(Vec<candle_nn::Linear>, Activation, Tensor, Tensor)>,
    adamw: candle_nn::AdamW,
}

impl CandleLearner {
    fn new(fast: &[&FastLearner]) -> Result<Self> {
        let mut vars = Vec::new();
        let mut nets = Vec::new();
        for (k, learner) in fast.iter().enumerate() {
            let store = learner.net.to_param_store(&format!("net{k}"))?;
            let layers = (0..learner.net.layers().len())
                .map(|i| -> Result<candle_nn::Linear> {
                    let w = store.require(&format!("net{k}.{i}.weight"))?.as_tensor().clone();
                    let b = store.require(&format!("net{k}.{i}.bias"))?.as_tensor().clone();
                    Ok(candle_nn::Linear::new(w, Some(b)))
                })
                .collect::<Result<Vec<_>>>()?;
            vars.extend(store.vars());
            let dims = |n: usize, d: usize| (n / d, d);
            let x = Tensor::from_slice(&learner.x, dims(learner.x.len(), learner.net.input_dim()), &Device::Cpu)?;
            let y = Tensor::from_slice(&learner.y, dims(learner.y.len(), learner.net.output_dim()), &Device::Cpu)?;
            nets.push((layers, learner.net.activation(), x, y));
        }
        let params = candle_nn::ParamsAdamW { lr: 1e-4, weight_decay: 0.0, ..Default::default() };
        let adamw = <candle_nn::AdamW as candle_nn::Optimizer>::new(vars, params)?;
        Ok(Self { nets, adamw })
    }

    fn update(&mut self) -> Result<()> {
        let mut total: Option<Tensor> = None;
        for (layers, activation, x, y) in &self.nets {
            let mut h = x.clone();
            for (i, layer) in layers.iter().enumerate() {
                h = candle_core::Module::forward(layer, &h)?;
                if i + 1 < layers.len() {
                    h = match activation {
                        Activation::Relu => h.relu()?,
                        _ => h.tanh()?,
                    };
                }
            }
            let loss = (h - y)?.sqr()?.mean_all()?;
            total = Some(match total {
                Some(t) => (t + loss)?,
                None => loss,
            });
        }
        if let Some(loss) = total {
            candle_nn::Optimizer::backward_step(&mut self.adamw, &loss)?;
        }
        Ok(())
    }
}

/// Multiply–accumulates of one forward pass per row.
fn macs(widths: &[usize]) -> usize {
    widths.windows(2).map(|w| w[0] * w[1]).sum()
}

fn bench_update(
    label: &str,
    configs: &[MlpConfig],
    batch: usize,
    anchor: Option<(f64, f64)>,
    ppo_steps: Option<f64>,
) -> Result<()> {
    let mut learners = configs
        .iter()
        .enumerate()
        .map(|(k, c)| FastLearner::new(c, batch, 10 * k as u64))
        .collect::<Result<Vec<_>>>()?;
    let mut candle = CandleLearner::new(&learners.iter().collect::<Vec<_>>())?;
    let rate = best_rate(|| learners.iter_mut().try_for_each(FastLearner::update))?;
    let baseline = best_rate(|| candle.update())?;
    // Forward 2·B·Σ in·out, backward twice that (input and weight gradients).
    let flops_per_update: f64 = learners.iter().map(|l| 6.0 * (batch * macs(l.net.widths())) as f64).sum();
    let gflops = flops_per_update * rate / 1e9;
    println!(
        "{label}: {rate:>8.0} updates/s  {gflops:>6.1} GFLOP/s ({:>4.1}% of the {CEILING_GFLOPS:.0} ceiling) | candle {baseline:>7.0}/s: {:.2}x",
        100.0 * gflops / CEILING_GFLOPS,
        rate / baseline
    );
    if let Some((hand, candle_anchor)) = anchor {
        println!(
            "{:>w$}anchors: hand-written {hand:.0}/s ({:.2}x), candle {candle_anchor:.0}/s ({:.2}x)",
            "",
            rate / hand,
            rate / candle_anchor,
            w = label.len() + 2
        );
    }
    if let Some(steps) = ppo_steps {
        println!(
            "{:>w$}{steps:.0} such steps (PPO CartPole 100k): {:.2} s of network updates (candle {:.2} s)",
            "",
            steps / rate,
            steps / baseline,
            w = label.len() + 2
        );
    }
    Ok(())
}

/// Forward, backward and Adam of one network timed apart (updates/s of each phase and the
/// GFLOP/s of the two GEMM phases: forward 2·B·Σ in·out, backward twice that).
/// Run on the `gemm` crate alone, then on the default kernels (bit-identical results) at 1 and
/// 2 threads (`fast::gemm::set_threads`).
fn bench_phases(label: &str, config: &MlpConfig, batch: usize) -> Result<()> {
    use fast::gemm::Kernel;
    for (kernel, threads) in [(Kernel::GemmCrateOnly, 1), (Kernel::GemmCrate, 1), (Kernel::GemmCrate, 2)] {
        fast::gemm::set_kernel(kernel);
        fast::gemm::set_threads(threads)?;
        bench_phases_with(&format!("{label} [{kernel:?}, {threads} thread(s)]"), config, batch)?;
    }
    fast::gemm::set_kernel(Kernel::default());
    fast::gemm::set_threads(1)?;
    Ok(())
}

fn bench_phases_with(label: &str, config: &MlpConfig, batch: usize) -> Result<()> {
    let mut l = FastLearner::new(config, batch, 3)?;
    let flops_fwd = 2.0 * (batch * macs(l.net.widths())) as f64;
    let fwd = best_rate(|| l.net.forward_ws(&l.x, l.batch, &mut l.ws).map(|_| ()))?;
    l.update()?;
    let bwd = best_rate(|| l.net.backward(&mut l.ws, &l.grad_out, &mut l.grads, None))?;
    let adam = best_rate(|| l.adam.step(l.net.params_mut(), &l.grads))?;
    let total = 1.0 / (1.0 / fwd + 1.0 / bwd + 1.0 / adam);
    println!(
        "{label}: forward {:>7.1} us ({:>5.1} GFLOP/s), backward {:>7.1} us ({:>5.1} GFLOP/s), Adam {:>6.1} us; update {:>6.0}/s = {:>5.1} GFLOP/s ({:>4.1}% of {CEILING_GFLOPS:.0})",
        1e6 / fwd,
        flops_fwd * fwd / 1e9,
        1e6 / bwd,
        2.0 * flops_fwd * bwd / 1e9,
        1e6 / adam,
        total,
        3.0 * flops_fwd * total / 1e9,
        100.0 * 3.0 * flops_fwd * total / 1e9 / CEILING_GFLOPS,
    );
    Ok(())
}

fn bench_forward_batch1() -> Result<()> {
    let config = MlpConfig::new(8, &[64, 64], 4);
    let net = FastMlp::new(&config, &mut rng_from_seed(0))?;
    let mut ws = net.workspace(1)?;
    let x = normal_f32(1, 8);
    let mut out = [0.0f32; 4];
    let rate = best_rate(|| net.forward(&x, 1, &mut ws, &mut out))?;
    let store = net.to_param_store("net")?;
    let layers = (0..3)
        .map(|i| -> Result<candle_nn::Linear> {
            let w = store.require(&format!("net.{i}.weight"))?.as_tensor().clone();
            let b = store.require(&format!("net.{i}.bias"))?.as_tensor().clone();
            Ok(candle_nn::Linear::new(w, Some(b)))
        })
        .collect::<Result<Vec<_>>>()?;
    let xt = Tensor::from_slice(&x, (1, 8), &Device::Cpu)?;
    let baseline = best_rate(|| {
        let mut h = xt.clone();
        for (i, layer) in layers.iter().enumerate() {
            h = candle_core::Module::forward(layer, &h)?;
            if i + 1 < layers.len() {
                h = h.tanh()?;
            }
        }
        Ok(())
    })?;
    let gflops = 2.0 * macs(net.widths()) as f64 * rate / 1e9;
    println!(
        "8-64-64-4 tanh forward, batch 1: {rate:>9.0} /s  {gflops:>5.2} GFLOP/s | candle {baseline:>7.0}/s: {:.2}x | anchors: hand-written 230k/s ({:.2}x), candle 168k/s",
        rate / baseline,
        rate / 230e3
    );
    Ok(())
}

/// `C [m×n] = op(A)·op(B)` with op(A) `m×k`, op(B) `k×n`, stored transposed where asked (the
/// three patterns of an MLP step: forward `H·Wᵀ` is (false, true), `dW = dZᵀ·H` is (true, false),
/// `dH = dZ·W` is (false, false)).
fn bench_gemm(m: usize, n: usize, k: usize, a_t: bool, b_t: bool) -> Result<()> {
    use fast::gemm::Kernel;
    for kernel in [Kernel::GemmCrateOnly, Kernel::GemmCrate, Kernel::Blocked] {
        fast::gemm::set_kernel(kernel);
        bench_gemm_with(m, n, k, a_t, b_t, &format!(" [{kernel:?}]"))?;
    }
    fast::gemm::set_kernel(fast::gemm::Kernel::default());
    Ok(())
}

fn bench_gemm_with(m: usize, n: usize, k: usize, a_t: bool, b_t: bool, tag_kernel: &str) -> Result<()> {
    let a = normal_f32(1, m * k);
    let b = normal_f32(2, k * n);
    let mut c = vec![0.0f32; m * n];
    let a_mat = if a_t { Mat::new(&a, k, m)?.t() } else { Mat::new(&a, m, k)? };
    let b_mat = if b_t { Mat::new(&b, n, k)?.t() } else { Mat::new(&b, k, n)? };
    let rate = best_rate(|| matmul(1.0, a_mat, b_mat, 0.0, &mut c))?;
    let gflops = 2.0 * (m * n * k) as f64 * rate / 1e9;
    let tag = |t: bool| if t { "T" } else { "N" };
    println!(
        "gemm {m}x{n}x{k} {}{}{tag_kernel}: {gflops:>6.1} GFLOP/s ({:>4.1}% of {CEILING_GFLOPS:.0})",
        tag(a_t),
        tag(b_t),
        100.0 * gflops / CEILING_GFLOPS
    );
    Ok(())
}

/// Rate of `f` in its fastest batch of calls (batches of about 200 µs, for about 100 ms): on a
/// machine shared with other work, the least disturbed batch (for the many per-product figures).
fn quick_rate(mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let start = Instant::now();
    let mut calls = 0u32;
    while start.elapsed() < Duration::from_millis(5) || calls < 3 {
        f()?;
        calls += 1;
    }
    let per_batch = ((200e-6 / (start.elapsed().as_secs_f64() / f64::from(calls))) as u32).max(1);
    let mut best = f64::INFINITY;
    let window = Instant::now();
    while window.elapsed() < Duration::from_millis(100) {
        let t = Instant::now();
        for _ in 0..per_batch {
            f()?;
        }
        best = best.min(t.elapsed().as_secs_f64() / f64::from(per_batch));
    }
    Ok(1.0 / best)
}

/// Every product of one training step of an MLP of these widths at this batch (forward `H·Wᵀ`,
/// weight gradient `dZᵀ·H`, input gradient `dZ·W` below the first layer), timed on the `gemm`
/// crate alone, on the default kernels (bit-identical to it) and on `Kernel::Blocked`, at 1 and
/// 2 threads: µs per product.
fn bench_products(label: &str, widths: &[usize], batch: usize) -> Result<()> {
    println!("products of {label} (us; gemm crate | default | blocked; threads 1 / 2):");
    for (l, w) in widths.windows(2).enumerate() {
        let (fan_in, fan_out) = (w[0], w[1]);
        let mut products =
            vec![("fwd", batch, fan_out, fan_in, false, true), ("dW", fan_out, fan_in, batch, true, false)];
        if l > 0 {
            products.push(("dH", batch, fan_in, fan_out, false, false));
        }
        for (name, m, n, k, a_t, b_t) in products {
            let a = normal_f32(1, m * k);
            let b = normal_f32(2, k * n);
            let mut c = vec![0.0f32; m * n];
            let a_mat = if a_t { Mat::new(&a, k, m)?.t() } else { Mat::new(&a, m, k)? };
            let b_mat = if b_t { Mat::new(&b, n, k)?.t() } else { Mat::new(&b, k, n)? };
            let mut line = format!("  layer {l} {name:>3} {m:>4}x{n:>3}x{k:>3}:");
            for threads in [1, 2] {
                fast::gemm::set_threads(threads)?;
                for kernel in
                    [fast::gemm::Kernel::GemmCrateOnly, fast::gemm::Kernel::GemmCrate, fast::gemm::Kernel::Blocked]
                {
                    fast::gemm::set_kernel(kernel);
                    let rate = quick_rate(|| matmul(1.0, a_mat, b_mat, 0.0, &mut c))?;
                    line.push_str(&format!(" {:>7.2}", 1e6 / rate));
                }
                if threads == 1 {
                    line.push_str(" /");
                }
            }
            println!("{line}");
        }
    }
    fast::gemm::set_threads(1)?;
    fast::gemm::set_kernel(fast::gemm::Kernel::default());
    Ok(())
}

/// One benchmark row: label, the networks updated together, batch size, the anchors'
/// (hand-written, candle) updates/s where ANCHORS.md has them, and an optional note figure.
type BenchCase = (&'static str, Vec<MlpConfig>, usize, Option<(f64, f64)>, Option<f64>);

fn main() -> Result<()> {
    // SAFETY: first statement of main, before any other thread exists.
    unsafe { deeprl_nn::set_num_threads(1)? };
    // `cargo bench -p deeprl-nn --bench fast_mlp -- WORD` runs only the cases whose label contains WORD.
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let wanted = |label: &str| filter.as_deref().is_none_or(|f| label.contains(f));
    println!("fast::gemm threads: {}, candle threads: {}", fast::gemm::threads(), deeprl_nn::num_threads());
    for (m, n, k) in [(256, 64, 64), (64, 256, 256), (256, 256, 256), (256, 400, 300)] {
        if wanted("gemm") {
            bench_gemm(m, n, k, false, false)?;
        }
    }
    // The products of a 256-wide layer at batch 256 and of TD3's 400→300 layer at batch 100, in
    // the three transpose patterns an MLP step uses.
    for (m, n, k) in [(256, 256, 256), (100, 300, 400), (300, 400, 100), (100, 400, 300)] {
        if wanted("gemm-patterns") {
            for (a_t, b_t) in [(false, true), (true, false), (false, false)] {
                bench_gemm(m, n, k, a_t, b_t)?;
            }
        }
    }
    let ppo = [MlpConfig::new(4, &[64, 64], 2), MlpConfig::new(4, &[64, 64], 1)];
    let cases: [BenchCase; 4] = [
        ("8-64-64-4 tanh, batch 64", vec![MlpConfig::new(8, &[64, 64], 4)], 64, Some((4871.0, 2687.0)), None),
        (
            "17-256-256-6 relu, batch 256",
            vec![MlpConfig::new(17, &[256, 256], 6).activation(Activation::Relu)],
            256,
            Some((440.0, 203.0)),
            None,
        ),
        ("PPO-like 4-64-64-{2,1} tanh x2, batch 256", ppo.to_vec(), 256, None, Some(7800.0)),
        (
            "4-400-300-1 relu, batch 256",
            vec![MlpConfig::new(4, &[400, 300], 1).activation(Activation::Relu)],
            256,
            None,
            None,
        ),
    ];
    for (label, configs, batch, anchor, ppo_steps) in &cases {
        if wanted(label) {
            bench_update(label, configs, *batch, *anchor, *ppo_steps)?;
        }
    }
    let phases: [(&str, MlpConfig, usize); 7] = [
        ("phases 8-64-64-4 tanh, batch 64", MlpConfig::new(8, &[64, 64], 4), 64),
        ("phases 4-64-64-2 tanh, batch 256 (PPO)", MlpConfig::new(4, &[64, 64], 2), 256),
        ("phases 4-256-256-2 relu, batch 64 (DQN)", MlpConfig::new(4, &[256, 256], 2).activation(Activation::Relu), 64),
        (
            "phases 17-256-256-1 relu, batch 256 (SAC)",
            MlpConfig::new(17, &[256, 256], 1).activation(Activation::Relu),
            256,
        ),
        (
            "phases 4-256-256-1 relu, batch 256 (SAC Pendulum critic)",
            MlpConfig::new(4, &[256, 256], 1).activation(Activation::Relu),
            256,
        ),
        (
            "phases 3-400-300-1 relu, batch 100 (TD3 Pendulum)",
            MlpConfig::new(3, &[400, 300], 1).activation(Activation::Relu),
            100,
        ),
        (
            "phases 4-400-300-1 relu, batch 256 (TD3 critic)",
            MlpConfig::new(4, &[400, 300], 1).activation(Activation::Relu),
            256,
        ),
    ];
    for (label, config, batch) in &phases {
        if wanted(label) {
            bench_phases(label, config, *batch)?;
        }
    }
    let product_cases: [(&str, &[usize], usize); 5] = [
        ("4-64-64-2 batch 256 (PPO)", &[4, 64, 64, 2], 256),
        ("4-256-256-2 batch 64 (DQN)", &[4, 256, 256, 2], 64),
        ("17-256-256-1 batch 256 (SAC)", &[17, 256, 256, 1], 256),
        ("3-400-300-1 batch 100 (TD3 Pendulum)", &[3, 400, 300, 1], 100),
        ("4-400-300-1 batch 256 (TD3 critic)", &[4, 400, 300, 1], 256),
    ];
    for (label, widths, batch) in product_cases {
        if wanted(&format!("products {label}")) {
            bench_products(label, widths, batch)?;
        }
    }
    if wanted("forward, batch 1") {
        bench_forward_batch1()?;
    }
    Ok(())
}
