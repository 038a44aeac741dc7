//! 2-D convolution as im2col and one matrix product per image, forward and backward, for the
//! CNN encoders: candle's CPU `conv2d` runs the Nature-DQN layers at a few GFLOP/s (its tiled
//! kernel, and a transposed convolution for the input gradient), while these products go
//! through [`crate::fast::gemm`] (measured in BENCHMARKS.md, "Gymnasium environments from the
//! CLI": DQN on Atari Pong).
//!
//! With `x [B, C, H, W]`, `w [O, C, K, K]`, stride `s` and zero padding `p`, image `b`'s
//! columns are `cols_b [C·K·K, Ho·Wo]` (`cols[(c, i, j), (y, x)] = x[b, c, s·y + i − p, s·x + j − p]`,
//! 0 outside), and
//! - forward: `y_b = W [O, C·K·K] · cols_b`, already `[O, Ho, Wo]` in memory;
//! - weight gradient: `∂W = Σ_b ∂y_b · cols_bᵀ`;
//! - input gradient: `∂cols_b = Wᵀ · ∂y_b`, scattered back onto `x`'s positions (col2im).

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};

use crate::error::{CandleContext, NnError, Result};
use crate::fast::gemm::{Mat, matmul};

/// The geometry of one convolution over `[C, H, W]` images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Geometry {
    channels: usize,
    height: usize,
    width: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    out_h: usize,
    out_w: usize,
}

impl Geometry {
    fn new(channels: usize, height: usize, width: usize, kernel: usize, stride: usize, padding: usize) -> Result<Self> {
        let (ph, pw) = (height + 2 * padding, width + 2 * padding);
        if kernel == 0 || stride == 0 || ph < kernel || pw < kernel {
            return Err(NnError::Shape(format!(
                "conv2d: kernel {kernel}, stride {stride} do not fit a {height}x{width} input padded by {padding}"
            )));
        }
        let (out_h, out_w) = ((ph - kernel) / stride + 1, (pw - kernel) / stride + 1);
        Ok(Self { channels, height, width, kernel, stride, padding, out_h, out_w })
    }

    /// Rows of the column matrix (`C·K·K`).
    fn patch(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }

    /// Columns of the column matrix (`Ho·Wo`).
    fn positions(&self) -> usize {
        self.out_h * self.out_w
    }

    fn image(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// The input row (or column) that output row `out` reads at patch offset `offset`, if
    /// inside the image.
    fn source(&self, out: usize, offset: usize, size: usize) -> Option<usize> {
        (out * self.stride + offset).checked_sub(self.padding).filter(|&v| v < size)
    }

    /// The output columns `lo..hi` whose patch offset `j` lands inside the image, and the input
    /// column the first of them reads (the rest follow `stride` apart).
    fn columns(&self, j: usize) -> (usize, usize, usize) {
        let s = self.stride;
        let lo = self.padding.saturating_sub(j).div_ceil(s);
        let hi = if self.width + self.padding > j {
            ((self.width + self.padding - j - 1) / s + 1).min(self.out_w)
        } else {
            0
        };
        let lo = lo.min(hi);
        (lo, hi, (lo * s + j).saturating_sub(self.padding))
    }

    /// Fills `cols [C·K·K, Ho·Wo]` from one image.
    fn im2col(&self, image: &[f32], cols: &mut [f32]) {
        let (k, positions) = (self.kernel, self.positions());
        for c in 0..self.channels {
            let plane = &image[c * self.height * self.width..(c + 1) * self.height * self.width];
            for i in 0..k {
                for j in 0..k {
                    let row = &mut cols[((c * k + i) * k + j) * positions..][..positions];
                    let (lo, hi, first) = self.columns(j);
                    for y in 0..self.out_h {
                        let dst = &mut row[y * self.out_w..(y + 1) * self.out_w];
                        match self.source(y, i, self.height) {
                            Some(sy) if lo < hi => {
                                let src = &plane[sy * self.width + first..];
                                dst[..lo].fill(0.0);
                                for (d, v) in dst[lo..hi].iter_mut().zip(src.iter().step_by(self.stride)) {
                                    *d = *v;
                                }
                                dst[hi..].fill(0.0);
                            }
                            _ => dst.fill(0.0),
                        }
                    }
                }
            }
        }
    }

    /// Adds `cols [C·K·K, Ho·Wo]` back onto the image positions they were read from.
    fn col2im(&self, cols: &[f32], image: &mut [f32]) {
        let (k, positions) = (self.kernel, self.positions());
        for c in 0..self.channels {
            let plane = &mut image[c * self.height * self.width..(c + 1) * self.height * self.width];
            for i in 0..k {
                for j in 0..k {
                    let row = &cols[((c * k + i) * k + j) * positions..][..positions];
                    let (lo, hi, first) = self.columns(j);
                    for y in 0..self.out_h {
                        let Some(sy) = self.source(y, i, self.height).filter(|_| lo < hi) else { continue };
                        let dst = &mut plane[sy * self.width + first..];
                        for (d, v) in
                            dst.iter_mut().step_by(self.stride).zip(&row[y * self.out_w + lo..y * self.out_w + hi])
                        {
                            *d += v;
                        }
                    }
                }
            }
        }
    }
}

/// A contiguous f32 slice of a CPU storage, or an error naming `what`.
fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("conv2d: {what} must be f32")));
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => Err(candle_core::Error::Msg(format!("conv2d: {what} must be contiguous"))),
    }
}

fn gemm_err(e: NnError) -> candle_core::Error {
    candle_core::Error::Msg(format!("conv2d: {e}"))
}

/// `y = conv(x, w)`: the op candle's graph records (its backward is two [`Backward`] ops).
#[derive(Clone, Copy)]
struct Forward {
    geometry: Geometry,
    batch: usize,
    out_channels: usize,
}

impl CustomOp2 for Forward {
    fn name(&self) -> &'static str {
        "deeprl-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (g, o) = (self.geometry, self.out_channels);
        let (x, w) = (f32_slice(s1, l1, "the input")?, f32_slice(s2, l2, "the weight")?);
        let mut cols = vec![0.0f32; g.patch() * g.positions()];
        let mut y = vec![0.0f32; self.batch * o * g.positions()];
        let weight = Mat::new(w, o, g.patch()).map_err(gemm_err)?;
        for (image, out) in x.chunks_exact(g.image()).zip(y.chunks_exact_mut(o * g.positions())) {
            g.im2col(image, &mut cols);
            let cols_m = Mat::new(&cols, g.patch(), g.positions()).map_err(gemm_err)?;
            matmul(1.0, weight, cols_m, 0.0, out).map_err(gemm_err)?;
        }
        Ok((CpuStorage::F32(y), Shape::from((self.batch, o, g.out_h, g.out_w))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let op = |output| Backward { forward: *self, output };
        let gw = x.apply_op2_no_bwd(&grad, &op(Output::Weight))?;
        // The first layer's input is the observation batch: no gradient is wanted for it.
        let gx = if x.track_op() { Some(grad.apply_op2_no_bwd(w, &op(Output::Input))?) } else { None };
        Ok((gx, Some(gw)))
    }
}

#[derive(Clone, Copy)]
enum Output {
    /// `(x, ∂y) → ∂W`.
    Weight,
    /// `(∂y, W) → ∂x`.
    Input,
}

/// The two gradients of [`Forward`].
struct Backward {
    forward: Forward,
    output: Output,
}

impl CustomOp2 for Backward {
    fn name(&self) -> &'static str {
        match self.output {
            Output::Weight => "deeprl-conv2d-weight-grad",
            Output::Input => "deeprl-conv2d-input-grad",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let Forward { geometry: g, batch, out_channels: o } = self.forward;
        let out_len = o * g.positions();
        let mut cols = vec![0.0f32; g.patch() * g.positions()];
        match self.output {
            Output::Weight => {
                let (x, grad) = (f32_slice(s1, l1, "the input")?, f32_slice(s2, l2, "the output gradient")?);
                let mut gw = vec![0.0f32; o * g.patch()];
                for (b, (image, gy)) in x.chunks_exact(g.image()).zip(grad.chunks_exact(out_len)).enumerate() {
                    g.im2col(image, &mut cols);
                    let gy = Mat::new(gy, o, g.positions()).map_err(gemm_err)?;
                    let cols_t = Mat::new(&cols, g.patch(), g.positions()).map_err(gemm_err)?.t();
                    matmul(1.0, gy, cols_t, if b == 0 { 0.0 } else { 1.0 }, &mut gw).map_err(gemm_err)?;
                }
                Ok((CpuStorage::F32(gw), Shape::from((o, g.channels, g.kernel, g.kernel))))
            }
            Output::Input => {
                let (grad, w) = (f32_slice(s1, l1, "the output gradient")?, f32_slice(s2, l2, "the weight")?);
                let mut gx = vec![0.0f32; batch * g.image()];
                let weight_t = Mat::new(w, o, g.patch()).map_err(gemm_err)?.t();
                for (gy, image) in grad.chunks_exact(out_len).zip(gx.chunks_exact_mut(g.image())) {
                    let gy = Mat::new(gy, o, g.positions()).map_err(gemm_err)?;
                    matmul(1.0, weight_t, gy, 0.0, &mut cols).map_err(gemm_err)?;
                    g.col2im(&cols, image);
                }
                Ok((CpuStorage::F32(gx), Shape::from((batch, g.channels, g.height, g.width))))
            }
        }
    }
}

/// `conv2d(x [B, C, H, W], w [O, C, K, K])` with square kernels, `stride` and zero `padding`:
/// the same values as candle's `Tensor::conv2d` (up to summation order), differentiable in both.
/// Other dtypes than f32 go to candle's kernel.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, padding: usize) -> Result<Tensor> {
    let (&[batch, channels, height, width], &[out_channels, w_channels, kh, kw]) = (x.dims(), w.dims()) else {
        return Err(NnError::Shape(format!("conv2d: input {:?} and weight {:?} must both be 4-D", x.dims(), w.dims())));
    };
    if w_channels != channels || kh != kw {
        return Err(NnError::Shape(format!(
            "conv2d: weight {:?} does not fit input {:?} (channels must match, kernels be square)",
            w.dims(),
            x.dims()
        )));
    }
    let geometry = Geometry::new(channels, height, width, kh, stride, padding)?;
    if x.dtype() != candle_core::DType::F32 || w.dtype() != candle_core::DType::F32 {
        // f64 (finite-difference checks): candle's own kernel; the fast path is f32's.
        return x.conv2d(w, padding, stride, 1, 1).ctx(|| "conv2d".into());
    }
    let op = Forward { geometry, batch, out_channels };
    let (x, w) = (x.contiguous().ctx(|| "conv2d input".into())?, w.contiguous().ctx(|| "conv2d weight".into())?);
    x.apply_op2(&w, op).ctx(|| "conv2d".into())
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    fn ramp(shape: &[usize], scale: f32) -> Tensor {
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|i| ((i * 7919 % 97) as f32 / 97.0 - 0.5) * scale).collect();
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn values_and_both_gradients_match_candles_conv2d() {
        // Nature-DQN's first layer, a padded stride-2 layer, and a 1-pixel-wide output.
        for (x_shape, w_shape, stride, padding) in [
            ([2, 4, 20, 20], [8, 4, 8, 8], 4, 0),
            ([3, 2, 9, 7], [5, 2, 3, 3], 2, 1),
            ([1, 3, 5, 5], [2, 3, 5, 5], 1, 0),
        ] {
            let x = Var::from_tensor(&ramp(&x_shape, 2.0)).unwrap();
            let w = Var::from_tensor(&ramp(&w_shape, 0.3)).unwrap();
            let ours = conv2d(&x, &w, stride, padding).unwrap();
            let theirs = x.conv2d(&w, padding, stride, 1, 1).unwrap();
            assert_eq!(ours.dims(), theirs.dims());
            assert!(max_diff(&ours, &theirs) < 1e-4, "{x_shape:?} {w_shape:?}: forward");
            // A loss that weighs every output differently, so each gradient element is tested.
            let weights = ramp(theirs.dims(), 1.0);
            let g_ours = (ours * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            let g_theirs = (theirs * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("input", &x), ("weight", &w)] {
                let (a, b) = (g_ours.get(v).unwrap(), g_theirs.get(v).unwrap());
                assert!(max_diff(a, b) < 1e-4, "{x_shape:?} {w_shape:?}: {name} gradient");
            }
        }
    }

    #[test]
    fn a_hand_computed_convolution() {
        // One 3×3 image, a 2×2 kernel of ones, stride 1: each output sums a 2×2 window.
        let x = Tensor::from_vec((1..=9).map(|v| v as f32).collect(), (1, 1, 3, 3), &Device::Cpu).unwrap();
        let w = Tensor::ones((1, 1, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        let y = conv2d(&x, &w, 1, 0).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(y, vec![12.0, 16.0, 24.0, 28.0]);
    }

    #[test]
    fn shapes_that_do_not_fit_are_errors() {
        let x = ramp(&[1, 2, 4, 4], 1.0);
        assert!(conv2d(&x, &ramp(&[3, 1, 2, 2], 1.0), 1, 0).is_err(), "channel mismatch");
        assert!(conv2d(&x, &ramp(&[3, 2, 5, 5], 1.0), 1, 0).is_err(), "kernel larger than the input");
        assert!(conv2d(&x, &ramp(&[3, 2, 2, 2], 1.0), 0, 0).is_err(), "zero stride");
        assert!(conv2d(&ramp(&[2, 4, 4], 1.0), &ramp(&[3, 2, 2, 2], 1.0), 1, 0).is_err(), "3-D input");
    }
}
