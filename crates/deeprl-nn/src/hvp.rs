//! [`HvpMlp`]: a small MLP over a flat parameter vector with exact gradients and exact
//! Hessian-vector products of its squared-error loss, for second-order meta-learning (MAML's
//! meta-gradient `(I − α ∇²L_train(θ)) ∇L_test(θ')`, notes §18).
//!
//! candle's autograd does not differentiate a gradient (its `backprop.rs` leaves second-order
//! derivatives out of scope, huggingface/candle#2462), so the product is computed here by
//! Pearlmutter's R-operator: one forward pass carrying the directional derivative `R{·}` of every
//! activation along `v`, and one backward pass carrying `R{δ}`, which gives `H v` at about twice
//! the cost of a gradient, without forming `H`. Arithmetic is in f64 (parameters and results are
//! f32), so finite differences check it to many digits.
//!
//! Parameters are laid out layer by layer: the weight `W_l` (`out × in`, row-major), then the bias
//! `b_l`. Hidden layers use `activation`; the output layer is linear.

/// A hidden-layer nonlinearity of [`HvpMlp`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HvpActivation {
    /// `max(0, z)` (second derivative 0 almost everywhere).
    Relu,
    /// `tanh z`.
    Tanh,
}

impl HvpActivation {
    /// `(σ(z), σ'(z), σ''(z))`.
    fn eval(self, z: f64) -> (f64, f64, f64) {
        match self {
            HvpActivation::Relu if z > 0.0 => (z, 1.0, 0.0),
            HvpActivation::Relu => (0.0, 0.0, 0.0),
            HvpActivation::Tanh => {
                let t = z.tanh();
                let d = 1.0 - t * t;
                (t, d, -2.0 * t * d)
            }
        }
    }
}

/// The layer sizes and activation of an MLP whose parameters live in a caller's flat vector.
#[derive(Clone, Debug, PartialEq)]
pub struct HvpMlp {
    sizes: Vec<usize>,
    activation: HvpActivation,
}

/// One batched pass: per layer, pre-activations `z` and activations `a` (`a[0]` the input),
/// `rows × width` row-major, and for the R-pass their directional derivatives `rz`, `ra`.
struct Tape {
    z: Vec<Vec<f64>>,
    a: Vec<Vec<f64>>,
    rz: Vec<Vec<f64>>,
    ra: Vec<Vec<f64>>,
}

/// `y += alpha · x`.
#[inline]
fn axpy(y: &mut [f64], x: &[f64], alpha: f64) {
    y.iter_mut().zip(x).for_each(|(y, x)| *y += alpha * x);
}

/// `y += alpha · x` for an f32 `x`.
#[inline]
fn axpy_f32(y: &mut [f64], x: &[f32], alpha: f64) {
    y.iter_mut().zip(x).for_each(|(y, &x)| *y += alpha * f64::from(x));
}

impl HvpMlp {
    /// An MLP with layer widths `sizes` (input first, output last; at least two).
    pub fn new(sizes: &[usize], activation: HvpActivation) -> crate::Result<Self> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return Err(crate::NnError::InvalidArgument(format!(
                "an MLP needs an input and an output size, all positive; got {sizes:?}"
            )));
        }
        Ok(Self { sizes: sizes.to_vec(), activation })
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Fresh parameters: each weight and bias uniform in `±1/√fan_in` (torch's `Linear` default).
    pub fn init(&self, rng: &mut impl rand::Rng) -> Vec<f32> {
        use rand::RngExt;
        let mut params = Vec::with_capacity(self.num_params());
        for w in self.sizes.windows(2) {
            let bound = 1.0 / (w[0] as f32).sqrt();
            params.extend((0..w[0] * w[1] + w[1]).map(|_| rng.random_range(-bound..bound)));
        }
        params
    }

    /// `(weight offset, bias offset)` of layer `l` in the flat vector.
    fn offsets(&self, l: usize) -> (usize, usize) {
        let start: usize = self.sizes.windows(2).take(l).map(|w| w[0] * w[1] + w[1]).sum();
        (start, start + self.sizes[l] * self.sizes[l + 1])
    }

    fn check(&self, params: &[f32], x: &[f32], rows: usize, what: &str) -> crate::Result<()> {
        let bad = |m: String| Err(crate::NnError::InvalidArgument(format!("{what}: {m}")));
        if params.len() != self.num_params() {
            return bad(format!("{} parameters, the MLP has {}", params.len(), self.num_params()));
        }
        if x.len() != rows * self.input_dim() {
            return bad(format!("{} inputs for {rows} rows of {}", x.len(), self.input_dim()));
        }
        Ok(())
    }

    /// Layer `l`'s weights of `params` transposed (`in × out`, so a forward product runs as
    /// axpys along contiguous output rows) and its bias, in f64.
    fn transposed(&self, params: &[f32], l: usize) -> (Vec<f64>, Vec<f64>) {
        let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
        let (w, b) = self.offsets(l);
        let mut wt = vec![0.0; n_in * n_out];
        for o in 0..n_out {
            for i in 0..n_in {
                wt[i * n_out + o] = f64::from(params[w + o * n_in + i]);
            }
        }
        (wt, params[b..b + n_out].iter().map(|&v| f64::from(v)).collect())
    }

    /// The forward pass over `rows` rows of `x`; with `v`, also the R-pass (directional
    /// derivatives along `v`).
    fn forward_tape(&self, params: &[f32], v: Option<&[f32]>, x: &[f32], rows: usize) -> Tape {
        let layers = self.sizes.len() - 1;
        let mut tape = Tape {
            z: Vec::with_capacity(layers),
            a: vec![x.iter().map(|&v| f64::from(v)).collect()],
            rz: Vec::with_capacity(layers),
            ra: vec![vec![0.0; x.len()]],
        };
        for l in 0..layers {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (wt, b) = self.transposed(params, l);
            let vt = v.map(|v| self.transposed(v, l));
            let (mut z, mut rz) = (vec![0.0; rows * n_out], vec![0.0; if v.is_some() { rows * n_out } else { 0 }]);
            for r in 0..rows {
                let a = &tape.a[l][r * n_in..(r + 1) * n_in];
                let zr = &mut z[r * n_out..(r + 1) * n_out];
                zr.copy_from_slice(&b);
                for (i, &ai) in a.iter().enumerate() {
                    axpy(zr, &wt[i * n_out..(i + 1) * n_out], ai);
                }
                if let Some((vwt, vb)) = &vt {
                    // R{z} = V a + W R{a} + c.
                    let ra = &tape.ra[l][r * n_in..(r + 1) * n_in];
                    let rzr = &mut rz[r * n_out..(r + 1) * n_out];
                    rzr.copy_from_slice(vb);
                    for i in 0..n_in {
                        axpy(rzr, &vwt[i * n_out..(i + 1) * n_out], a[i]);
                        axpy(rzr, &wt[i * n_out..(i + 1) * n_out], ra[i]);
                    }
                }
            }
            let (a, ra) = if l + 1 == layers {
                (z.clone(), rz.clone())
            } else {
                let mut a = z.clone();
                let mut ra = rz.clone();
                for (k, zk) in z.iter().enumerate() {
                    let (s, d, _) = self.activation.eval(*zk);
                    a[k] = s;
                    if let Some(r) = ra.get_mut(k) {
                        *r *= d;
                    }
                }
                (a, ra)
            };
            tape.z.push(z);
            tape.rz.push(rz);
            tape.a.push(a);
            tape.ra.push(ra);
        }
        tape
    }

    /// Outputs for `rows` rows of `x` (row-major) into `out` (`rows × output_dim`).
    pub fn forward(&self, params: &[f32], x: &[f32], rows: usize, out: &mut [f32]) -> crate::Result<()> {
        self.check(params, x, rows, "HvpMlp::forward")?;
        if out.len() != rows * self.output_dim() {
            return Err(crate::NnError::InvalidArgument(format!(
                "HvpMlp::forward: output of {} for {rows} rows of {}",
                out.len(),
                self.output_dim()
            )));
        }
        let tape = self.forward_tape(params, None, x, rows);
        out.iter_mut().zip(&tape.a[tape.a.len() - 1]).for_each(|(o, &y)| *o = y as f32);
        Ok(())
    }

    /// The mean squared error `L = (1/N) Σ ‖f(x_i) − y_i‖²` over the `rows` rows, its gradient
    /// added into `grad`, and with `v` the Hessian-vector product `∇²L v` added into `hv`.
    #[allow(clippy::too_many_arguments)]
    fn mse_pass(
        &self,
        params: &[f32],
        x: &[f32],
        y: &[f32],
        weights: Option<&[f32]>,
        rows: usize,
        v: Option<&[f32]>,
        grad: &mut [f64],
        hv: &mut [f64],
    ) -> f64 {
        let layers = self.sizes.len() - 1;
        let tape = self.forward_tape(params, v, x, rows);
        // δ_L = ∂L/∂z_L = 2(f − y)/N and R{δ_L} = 2 R{f}/N (the output layer is linear).
        let scale = 2.0 / rows as f64;
        let n_out = self.output_dim();
        // Row r's weight w_r (1 without weights): L = (1/N) Σ w_r ‖f_r − y_r‖².
        let weight = |k: usize| weights.map_or(1.0, |w| f64::from(w[k / n_out]));
        let residual: Vec<f64> = tape.a[layers].iter().zip(y).map(|(&f, &t)| f - f64::from(t)).collect();
        let loss = residual.iter().enumerate().map(|(k, d)| weight(k) * d * d).sum::<f64>() / rows as f64;
        let mut delta: Vec<f64> = residual.iter().enumerate().map(|(k, d)| weight(k) * d * scale).collect();
        let mut rdelta: Vec<f64> =
            tape.rz[layers - 1].iter().enumerate().map(|(k, &r)| weight(k) * r * scale).collect();
        for l in (0..layers).rev() {
            let (li, lo) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.offsets(l);
            let first = l == 0;
            let (mut prev, mut rprev) = (
                vec![0.0; if first { 0 } else { rows * li }],
                vec![0.0; if first || v.is_none() { 0 } else { rows * li }],
            );
            for r in 0..rows {
                let a = &tape.a[l][r * li..(r + 1) * li];
                let (d, rd) = (&delta[r * lo..(r + 1) * lo], rdelta.get(r * lo..(r + 1) * lo));
                for o in 0..lo {
                    // ∂L/∂W = δ aᵀ, ∂L/∂b = δ; R{∂L/∂W} = R{δ} aᵀ + δ R{a}ᵀ, R{∂L/∂b} = R{δ}.
                    grad[b + o] += d[o];
                    axpy(&mut grad[w + o * li..w + (o + 1) * li], a, d[o]);
                    if let Some(rd) = rd {
                        let row = &mut hv[w + o * li..w + (o + 1) * li];
                        axpy(row, a, rd[o]);
                        axpy(row, &tape.ra[l][r * li..(r + 1) * li], d[o]);
                        hv[b + o] += rd[o];
                    }
                }
                if first {
                    continue;
                }
                // δ_{l−1} = σ'(z) ⊙ Wᵀδ; R{δ_{l−1}} = σ''(z) R{z} ⊙ Wᵀδ + σ'(z) ⊙ (Vᵀδ + Wᵀ R{δ}).
                let (mut back, mut rback) = (vec![0.0; li], vec![0.0; li]);
                for o in 0..lo {
                    let w_row = &params[w + o * li..w + (o + 1) * li];
                    axpy_f32(&mut back, w_row, d[o]);
                    if let (Some(v), Some(rd)) = (v, rd) {
                        axpy_f32(&mut rback, &v[w + o * li..w + (o + 1) * li], d[o]);
                        axpy_f32(&mut rback, w_row, rd[o]);
                    }
                }
                for i in 0..li {
                    let k = r * li + i;
                    let (_, d1, d2) = self.activation.eval(tape.z[l - 1][k]);
                    prev[k] = d1 * back[i];
                    if v.is_some() {
                        rprev[k] = d2 * tape.rz[l - 1][k] * back[i] + d1 * rback[i];
                    }
                }
            }
            delta = prev;
            rdelta = rprev;
        }
        loss
    }

    /// The mean squared error over `rows` rows of `(x, y)`, with its gradient written into `grad`.
    pub fn mse_grad(&self, params: &[f32], x: &[f32], y: &[f32], rows: usize, grad: &mut [f32]) -> crate::Result<f64> {
        self.check(params, x, rows, "HvpMlp::mse_grad")?;
        self.check_targets(y, rows, grad.len(), "HvpMlp::mse_grad")?;
        let mut g = vec![0.0; params.len()];
        let loss = self.mse_pass(params, x, y, None, rows, None, &mut g, &mut []);
        grad.iter_mut().zip(&g).for_each(|(o, &v)| *o = v as f32);
        Ok(loss)
    }

    /// The mean squared error, its gradient into `grad` and the Hessian-vector product
    /// `∇²L(params) v` into `hv` (exact: the R-operator, see the module docs).
    #[allow(clippy::too_many_arguments)]
    pub fn mse_grad_hvp(
        &self,
        params: &[f32],
        x: &[f32],
        y: &[f32],
        rows: usize,
        v: &[f32],
        grad: &mut [f32],
        hv: &mut [f32],
    ) -> crate::Result<f64> {
        self.check(params, x, rows, "HvpMlp::mse_grad_hvp")?;
        self.check_targets(y, rows, grad.len(), "HvpMlp::mse_grad_hvp")?;
        if v.len() != params.len() || hv.len() != params.len() {
            return Err(crate::NnError::InvalidArgument(format!(
                "HvpMlp::mse_grad_hvp: direction of {} and product of {} for {} parameters",
                v.len(),
                hv.len(),
                params.len()
            )));
        }
        let (mut g, mut h) = (vec![0.0; params.len()], vec![0.0; params.len()]);
        let loss = self.mse_pass(params, x, y, None, rows, Some(v), &mut g, &mut h);
        grad.iter_mut().zip(&g).for_each(|(o, &v)| *o = v as f32);
        hv.iter_mut().zip(&h).for_each(|(o, &v)| *o = v as f32);
        Ok(loss)
    }

    /// The weighted squared error `L = (1/N) Σ w_r ‖f(x_r) − y_r‖²` (weights may be negative: a
    /// Gaussian policy's policy-gradient surrogate `−mean(A log π)` is this with `w = A/(2σ²)`
    /// and `y` the actions taken), its gradient into `grad` and, with `v`, `∇²L v` into `hv`.
    #[allow(clippy::too_many_arguments)]
    pub fn weighted_grad_hvp(
        &self,
        params: &[f32],
        x: &[f32],
        y: &[f32],
        weights: &[f32],
        rows: usize,
        v: Option<&[f32]>,
        grad: &mut [f32],
        hv: &mut [f32],
    ) -> crate::Result<f64> {
        self.check(params, x, rows, "HvpMlp::weighted_grad_hvp")?;
        self.check_targets(y, rows, grad.len(), "HvpMlp::weighted_grad_hvp")?;
        let bad_v = v.is_some_and(|v| v.len() != params.len() || hv.len() != params.len());
        if weights.len() != rows || bad_v {
            return Err(crate::NnError::InvalidArgument(format!(
                "HvpMlp::weighted_grad_hvp: {} weights for {rows} rows, or a direction or product not of {} values",
                weights.len(),
                params.len()
            )));
        }
        let (mut g, mut h) = (vec![0.0; params.len()], vec![0.0; if v.is_some() { params.len() } else { 0 }]);
        let loss = self.mse_pass(params, x, y, Some(weights), rows, v, &mut g, &mut h);
        grad.iter_mut().zip(&g).for_each(|(o, &v)| *o = v as f32);
        hv.iter_mut().zip(&h).for_each(|(o, &v)| *o = v as f32);
        Ok(loss)
    }

    fn check_targets(&self, y: &[f32], rows: usize, grad_len: usize, what: &str) -> crate::Result<()> {
        if y.len() != rows * self.output_dim() || grad_len != self.num_params() {
            return Err(crate::NnError::InvalidArgument(format!(
                "{what}: {} targets for {rows} rows of {}, gradient of {grad_len} for {} parameters",
                y.len(),
                self.output_dim(),
                self.num_params()
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;
    use rand::RngExt;

    fn data(rng: &mut impl rand::Rng, rows: usize, n_in: usize, n_out: usize) -> (Vec<f32>, Vec<f32>) {
        let x = (0..rows * n_in).map(|_| rng.random_range(-2.0f32..2.0)).collect();
        let y = (0..rows * n_out).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        (x, y)
    }

    #[test]
    fn gradients_and_hessian_vector_products_match_central_differences() {
        for activation in [HvpActivation::Tanh, HvpActivation::Relu] {
            let net = HvpMlp::new(&[3, 8, 5, 2], activation).unwrap();
            let mut rng = rng_from_seed(4);
            let params = net.init(&mut rng);
            let (x, y) = data(&mut rng, 7, 3, 2);
            let v: Vec<f32> = (0..params.len()).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let n = params.len();
            let (mut g, mut hv) = (vec![0.0; n], vec![0.0; n]);
            let loss = net.mse_grad_hvp(&params, &x, &y, 7, &v, &mut g, &mut hv).unwrap();
            let mut g_only = vec![0.0; n];
            assert_eq!(net.mse_grad(&params, &x, &y, 7, &mut g_only).unwrap(), loss);
            assert_eq!(g_only, g);
            // dL/dθ_k ≈ (L(θ + ε e_k) − L(θ − ε e_k)) / 2ε, in f64 through the private pass.
            let loss_at = |p: &[f32]| net.mse_pass(p, &x, &y, None, 7, None, &mut vec![0.0; n], &mut []);
            let eps = 1e-3f32;
            for k in (0..n).step_by(7) {
                let (mut up, mut down) = (params.clone(), params.clone());
                up[k] += eps;
                down[k] -= eps;
                let fd = (loss_at(&up) - loss_at(&down)) / f64::from(up[k] - down[k]);
                assert!(
                    (fd - f64::from(g[k])).abs() < 1e-4 * (1.0 + fd.abs()),
                    "{activation:?} grad {k}: {fd} vs {}",
                    g[k]
                );
            }
            // H v ≈ (∇L(θ + ε v) − ∇L(θ − ε v)) / 2ε (ReLU's kinks are away from these points).
            let grad_at = |p: &[f32]| {
                let mut out = vec![0.0; n];
                net.mse_pass(p, &x, &y, None, 7, None, &mut out, &mut []);
                out
            };
            let up: Vec<f32> = params.iter().zip(&v).map(|(p, d)| p + eps * d).collect();
            let down: Vec<f32> = params.iter().zip(&v).map(|(p, d)| p - eps * d).collect();
            let (gu, gd) = (grad_at(&up), grad_at(&down));
            let worst = (0..n)
                .map(|k| {
                    ((gu[k] - gd[k]) / (2.0 * f64::from(eps)) - f64::from(hv[k])).abs() / (1.0 + f64::from(hv[k]).abs())
                })
                .fold(0.0, f64::max);
            assert!(worst < 2e-3, "{activation:?}: Hv off by {worst}");
            assert!(hv.iter().any(|h| h.abs() > 1e-3), "a non-trivial curvature");
        }
    }

    #[test]
    fn a_linear_model_has_the_closed_form_gradient_and_hessian() {
        // One linear layer f = w x + b: L = (1/N) Σ (w x + b − y)², H = (2/N) Σ [x², x; x, 1].
        let net = HvpMlp::new(&[1, 1], HvpActivation::Relu).unwrap();
        let (params, x, y) = (vec![0.5f32, -1.0], vec![1.0f32, 2.0, 3.0], vec![0.0f32, 1.0, 1.0]);
        let (mut g, mut hv) = (vec![0.0; 2], vec![0.0; 2]);
        let loss = net.mse_grad_hvp(&params, &x, &y, 3, &[1.0, 0.0], &mut g, &mut hv).unwrap();
        // Residuals −0.5, −1, −0.5: loss (0.25 + 1 + 0.25)/3 = 0.5.
        assert!((loss - 0.5).abs() < 1e-12);
        let (gw, gb) = (2.0 / 3.0 * (-0.5 - 2.0 - 1.5), 2.0 / 3.0 * (-0.5 - 1.0 - 0.5));
        assert!((f64::from(g[0]) - gw).abs() < 1e-6 && (f64::from(g[1]) - gb).abs() < 1e-6, "{g:?}");
        // H e_w = (2/3) (Σx², Σx) = (2/3)(14, 6).
        assert!((f64::from(hv[0]) - 28.0 / 3.0).abs() < 1e-5 && (f64::from(hv[1]) - 4.0).abs() < 1e-6, "{hv:?}");
        let mut out = vec![0.0; 3];
        net.forward(&params, &x, 3, &mut out).unwrap();
        assert_eq!(out, vec![-0.5, 0.0, 0.5]);
        // Weights (2, 0, −1): L = (2·0.25 + 0 − 0.25)/3, H e_w = (2/3)(2·1 − 9, 2·1 − 3).
        let (mut g, mut hv) = (vec![0.0; 2], vec![0.0; 2]);
        let loss =
            net.weighted_grad_hvp(&params, &x, &y, &[2.0, 0.0, -1.0], 3, Some(&[1.0, 0.0]), &mut g, &mut hv).unwrap();
        assert!((loss - 0.25 / 3.0).abs() < 1e-12, "{loss}");
        assert!((f64::from(hv[0]) + 14.0 / 3.0).abs() < 1e-5 && (f64::from(hv[1]) + 2.0 / 3.0).abs() < 1e-6, "{hv:?}");
        let gw = 2.0 / 3.0 * (-1.0 + 1.5); // Σ w r x = 2·(−0.5)·1 + (−1)·(−0.5)·3
        assert!((f64::from(g[0]) - gw).abs() < 1e-6, "{g:?}");
    }

    #[test]
    fn wrong_sizes_are_errors() {
        assert!(HvpMlp::new(&[3], HvpActivation::Tanh).is_err());
        let net = HvpMlp::new(&[2, 4, 1], HvpActivation::Tanh).unwrap();
        assert_eq!(net.num_params(), 2 * 4 + 4 + 4 + 1);
        let params = vec![0.0; net.num_params()];
        let mut g = vec![0.0; net.num_params()];
        assert!(net.mse_grad(&params, &[0.0; 3], &[0.0], 1, &mut g).unwrap_err().to_string().contains("3 inputs"));
        assert!(net.mse_grad(&params[1..], &[0.0; 2], &[0.0], 1, &mut g).is_err());
        let mut hv = vec![0.0; 2];
        assert!(net.mse_grad_hvp(&params, &[0.0; 2], &[0.0], 1, &params, &mut g, &mut hv).is_err());
    }
}
