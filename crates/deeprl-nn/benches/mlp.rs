//! Update throughput of candle MLPs on one thread: forward + backward + Adam, as in
//! shared/reference/ANCHORS.md (candle 0.11 there: 2,687 updates/s for 8-64-64-4 tanh at batch 64,
//! 203 updates/s for 17-256-256-6 relu at batch 256). Run with `cargo bench -p deeprl-nn --bench mlp`.

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::{Activation, Adam, Mlp, MlpConfig, Optimizer, ParamStore, Result, init::standard_normal};

const REPEATS: usize = 7;
const REPEAT_TIME: Duration = Duration::from_millis(500);

/// Median rate (calls per second) of `f` over `REPEATS` windows of about `REPEAT_TIME`.
fn median_rate(mut f: impl FnMut() -> Result<()>) -> Result<f64> {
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
    Ok(rates[REPEATS / 2])
}

fn bench_update(widths: &[usize], activation: Activation, batch: usize, anchor: f64) -> Result<()> {
    let mut rng = rng_from_seed(0);
    let mut store = ParamStore::cpu();
    let (input, output) = (widths[0], widths[widths.len() - 1]);
    let config = MlpConfig::new(input, &widths[1..widths.len() - 1], output).activation(activation);
    let net = Mlp::new(&mut store, "net", &config, &mut rng)?;
    let mut adam = Adam::with_lr(&store, 1e-4)?;
    let x = standard_normal(&mut rng, &[batch, input], candle_core::DType::F32, &Device::Cpu)?;
    let y = standard_normal(&mut rng, &[batch, output], candle_core::DType::F32, &Device::Cpu)?;
    let rate = median_rate(|| {
        let loss = (net.forward(&x)? - &y)?.sqr()?.mean_all()?;
        adam.backward_step(&loss)
    })?;
    // Forward 2·B·Σ in·out, backward twice that (input and weight gradients).
    let macs: usize = widths.windows(2).map(|w| w[0] * w[1]).sum();
    let gflops = 6.0 * (batch * macs) as f64 * rate / 1e9;
    let name = widths.iter().map(ToString::to_string).collect::<Vec<_>>().join("-");
    println!(
        "{name} {activation:?} batch {batch}: {rate:>9.0} updates/s  {gflops:>6.2} GFLOP/s  ({:.2}x the candle anchor {anchor:.0}/s)",
        rate / anchor
    );

    // Same network and data through candle-nn's own Linear and AdamW (weight decay 0), measured
    // now on this machine, so the comparison does not depend on the machine's load.
    let layers: Vec<candle_nn::Linear> = net
        .layers()
        .iter()
        .map(|l| candle_nn::Linear::new(l.weight().as_tensor().clone(), l.bias().map(|b| b.as_tensor().clone())))
        .collect();
    let params = candle_nn::ParamsAdamW { lr: 1e-4, weight_decay: 0.0, ..Default::default() };
    let mut adamw = <candle_nn::AdamW as candle_nn::Optimizer>::new(store.vars(), params)?;
    let act = |x: &Tensor| -> candle_core::Result<Tensor> {
        match activation {
            Activation::Relu => x.relu(),
            _ => x.tanh(),
        }
    };
    let baseline = median_rate(|| {
        let mut h = x.clone();
        for (i, layer) in layers.iter().enumerate() {
            h = candle_core::Module::forward(layer, &h)?;
            if i + 1 < layers.len() {
                h = act(&h)?;
            }
        }
        let loss = (h - &y)?.sqr()?.mean_all()?;
        candle_nn::Optimizer::backward_step(&mut adamw, &loss)?;
        Ok(())
    })?;
    println!(
        "{:>width$}  {baseline:>9.0} updates/s with candle-nn Linear + AdamW (ours: {:.2}x)",
        "",
        rate / baseline,
        width = name.len() + 20
    );
    Ok(())
}

fn bench_forward_batch1() -> Result<()> {
    let mut rng = rng_from_seed(0);
    let mut store = ParamStore::cpu();
    let net = MlpConfig::new(8, &[64, 64], 4).build(&mut store, "net", &mut rng)?;
    let x = Tensor::zeros((1, 8), candle_core::DType::F32, &Device::Cpu)?;
    let rate = median_rate(|| net.forward(&x).map(|_| ()))?;
    println!("8-64-64-4 Tanh forward batch 1: {rate:>9.0} /s  (candle anchor 168k/s)");
    Ok(())
}

fn main() -> Result<()> {
    // SAFETY: first statement of main, before any other thread exists.
    unsafe { deeprl_nn::set_num_threads(1)? };
    println!("threads: {}", deeprl_nn::num_threads());
    bench_update(&[8, 64, 64, 4], Activation::Tanh, 64, 2687.0)?;
    bench_update(&[17, 256, 256, 6], Activation::Relu, 256, 203.0)?;
    bench_forward_batch1()
}
