//! Weight initialisation from our seeded generator.
//!
//! candle's CPU generator cannot be seeded, so every initial value and every noise tensor is
//! drawn here from a [`DeepRng`] (in f64, then cast), which makes a run reproducible bit for bit.

use candle_core::{DType, Device, Tensor};
use deeprl_core::seeding::DeepRng;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::error::{CandleContext, NnError, Result};

/// How to initialise a weight tensor (and its bias).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Init {
    /// Orthogonal weight scaled by `gain` (torch's `orthogonal_`), zero bias: the PPO practice.
    Orthogonal {
        /// Scale of the orthogonal matrix (√2 for ReLU/tanh hidden layers, 0.01 policy head, 1 value head).
        gain: f64,
    },
    /// torch's default for `Linear`/`Conv2d`: kaiming-uniform with a = √5, i.e. weight and bias
    /// both U(−1/√fan_in, 1/√fan_in).
    TorchDefault,
}

/// Draws `n` independent standard normal values (Box–Muller, both outputs used).
pub fn standard_normal_f64(rng: &mut DeepRng, n: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        // 1 - U is in (0, 1], so the log is finite.
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        let radius = (-2.0 * u1.ln()).sqrt();
        let angle = std::f64::consts::TAU * u2;
        out.push(radius * angle.cos());
        out.push(radius * angle.sin());
    }
    out.truncate(n);
    out
}

/// A tensor of standard normal noise of the given shape, dtype and device, drawn from `rng`.
pub fn standard_normal(rng: &mut DeepRng, shape: &[usize], dtype: DType, device: &Device) -> Result<Tensor> {
    let n = shape.iter().product();
    let values = standard_normal_f64(rng, n);
    Tensor::from_vec(values, shape, device)
        .and_then(|t| t.to_dtype(dtype))
        .ctx(|| format!("standard normal noise of shape {shape:?}"))
}

/// A tensor of U(low, high) values of the given shape, dtype and device, drawn from `rng`.
pub fn uniform(
    rng: &mut DeepRng,
    shape: &[usize],
    low: f64,
    high: f64,
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    let n: usize = shape.iter().product();
    let values: Vec<f64> = (0..n).map(|_| low + (high - low) * rng.random::<f64>()).collect();
    Tensor::from_vec(values, shape, device)
        .and_then(|t| t.to_dtype(dtype))
        .ctx(|| format!("uniform values of shape {shape:?}"))
}

/// An orthogonal `rows × cols` matrix times `gain`, row-major, as torch's `orthogonal_` builds it:
/// QR of a Gaussian matrix (of the transpose when rows < cols) with the signs of diag(R) folded
/// into Q. Modified Gram–Schmidt yields R with a positive diagonal directly, so no sign fix is needed.
pub fn orthogonal_f64(rng: &mut DeepRng, rows: usize, cols: usize, gain: f64) -> Result<Vec<f64>> {
    if rows == 0 || cols == 0 {
        return Err(NnError::InvalidArgument(format!("orthogonal init of an empty {rows}x{cols} matrix")));
    }
    // Work on a tall matrix a (tall × short), orthonormalising its `short` columns.
    let (tall, short) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    let gauss = standard_normal_f64(rng, rows * cols);
    // Column-major columns of the tall matrix. When rows >= cols the tall matrix is the
    // drawn rows×cols matrix itself; otherwise it is its transpose.
    let mut columns: Vec<Vec<f64>> = vec![vec![0.0; tall]; short];
    for r in 0..rows {
        for c in 0..cols {
            let value = gauss[r * cols + c];
            if rows >= cols {
                columns[c][r] = value;
            } else {
                columns[r][c] = value;
            }
        }
    }
    for j in 0..short {
        for i in 0..j {
            let (done, rest) = columns.split_at_mut(j);
            let qi = &done[i];
            let dot: f64 = qi.iter().zip(rest[0].iter()).map(|(a, b)| a * b).sum();
            for (x, q) in rest[0].iter_mut().zip(qi.iter()) {
                *x -= dot * q;
            }
        }
        let norm = columns[j].iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm < 1e-12 {
            return Err(NnError::InvalidArgument("orthogonal init: Gaussian matrix is rank deficient".into()));
        }
        for x in columns[j].iter_mut() {
            *x /= norm;
        }
    }
    let mut out = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            out[r * cols + c] = gain * if rows >= cols { columns[c][r] } else { columns[r][c] };
        }
    }
    Ok(out)
}

/// Initial weight (shape `[out, in, ...]`, fan-in = product of all but the first dim) and bias
/// (shape `[out]`) for `init`, as f64 row-major vectors.
pub fn weight_and_bias_f64(rng: &mut DeepRng, shape: &[usize], init: Init) -> Result<(Vec<f64>, Vec<f64>)> {
    let Some((&fan_out, rest)) = shape.split_first() else {
        return Err(NnError::InvalidArgument("weight shape must have at least one dimension".into()));
    };
    let fan_in: usize = rest.iter().product();
    if fan_in == 0 || fan_out == 0 {
        return Err(NnError::InvalidArgument(format!("weight shape {shape:?} has a zero dimension")));
    }
    match init {
        Init::Orthogonal { gain } => Ok((orthogonal_f64(rng, fan_out, fan_in, gain)?, vec![0.0; fan_out])),
        Init::TorchDefault => {
            let bound = 1.0 / (fan_in as f64).sqrt();
            let mut draw =
                |n: usize| -> Vec<f64> { (0..n).map(|_| bound * (2.0 * rng.random::<f64>() - 1.0)).collect() };
            let weight = draw(fan_out * fan_in);
            let bias = draw(fan_out);
            Ok((weight, bias))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    fn gram(m: &[f64], rows: usize, cols: usize, by_rows: bool) -> Vec<f64> {
        let n = if by_rows { rows } else { cols };
        let mut g = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                g[i * n + j] = if by_rows {
                    (0..cols).map(|k| m[i * cols + k] * m[j * cols + k]).sum()
                } else {
                    (0..rows).map(|k| m[k * cols + i] * m[k * cols + j]).sum()
                };
            }
        }
        g
    }

    #[test]
    fn orthogonal_has_orthonormal_rows_or_columns_times_gain() {
        let mut rng = rng_from_seed(1);
        for &(rows, cols) in &[(5usize, 3usize), (3, 5), (4, 4)] {
            let gain = 2.0f64.sqrt();
            let m = orthogonal_f64(&mut rng, rows, cols, gain).unwrap();
            // Tall: columns orthonormal; wide: rows orthonormal.
            let g = gram(&m, rows, cols, rows < cols);
            let n = rows.min(cols);
            for i in 0..n {
                for j in 0..n {
                    let expected = if i == j { gain * gain } else { 0.0 };
                    assert!((g[i * n + j] - expected).abs() < 1e-12, "{rows}x{cols} gram[{i},{j}] = {}", g[i * n + j]);
                }
            }
        }
    }

    #[test]
    fn torch_default_stays_in_bounds_and_fills_the_range() {
        let mut rng = rng_from_seed(2);
        let (w, b) = weight_and_bias_f64(&mut rng, &[50, 16], Init::TorchDefault).unwrap();
        let bound = 0.25;
        assert!(w.iter().chain(b.iter()).all(|x| x.abs() <= bound));
        let max = w.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(max > 0.9 * bound, "max |w| {max}");
        let mean = w.iter().sum::<f64>() / w.len() as f64;
        assert!(mean.abs() < 0.02, "mean {mean}");
    }

    #[test]
    fn normals_have_unit_moments_and_are_reproducible() {
        let a = standard_normal_f64(&mut rng_from_seed(3), 20_001);
        let b = standard_normal_f64(&mut rng_from_seed(3), 20_001);
        assert_eq!(a, b);
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.03, "mean {mean} var {var}");
    }

    #[test]
    fn rejects_empty_shapes() {
        let mut rng = rng_from_seed(0);
        assert!(weight_and_bias_f64(&mut rng, &[], Init::TorchDefault).is_err());
        assert!(weight_and_bias_f64(&mut rng, &[3, 0], Init::Orthogonal { gain: 1.0 }).is_err());
    }
}
