//! [`FastMlp`]: an MLP over one flat f32 parameter vector, with a hand-written backward pass.
//!
//! Layer `l` computes `Z = H·Wᵀ + b`, `H' = act(Z)` on a row-major batch `H [B×in]`. Backward,
//! given `dH' [B×out]`: `dZ = dH' ⊙ act'(H')` (act' is read off the output, so no `Z` is kept),
//! `dW = dZᵀ·H`, `db = Σ_rows dZ`, `dH = dZ·W`.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor};
use deeprl_core::seeding::DeepRng;

use super::gemm::{Mat, matmul, matvec};
use crate::error::{CandleContext, NnError, Result};
use crate::init::{Init, weight_and_bias_f64};
use crate::mlp::{Activation, MlpConfig, MlpInit};
use crate::params::ParamStore;

/// Where one layer lives in the flat parameter (and gradient) vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerLayout {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// Offset of `W [out_dim × in_dim]` (row-major).
    pub weight_offset: usize,
    /// Offset of `b [out_dim]` (right after `W`).
    pub bias_offset: usize,
}

impl LayerLayout {
    /// One past the layer's last value.
    pub fn end(&self) -> usize {
        self.bias_offset + self.out_dim
    }
}

/// A multi-layer perceptron whose parameters are one contiguous `Vec<f32>`.
///
/// Flat layout, layer by layer from the input: `W₀ [out₀×in₀]` row-major, `b₀ [out₀]`, `W₁`, `b₁`, …
/// (see [`FastMlp::layers`]); gradients use the same layout. Hidden layers apply `activation`,
/// the last layer `output_activation` (usually [`Activation::Identity`]).
#[derive(Clone, Debug, PartialEq)]
pub struct FastMlp {
    widths: Vec<usize>,
    layers: Vec<LayerLayout>,
    activation: Activation,
    output_activation: Activation,
    params: Vec<f32>,
}

/// Preallocated buffers for [`FastMlp::forward`] and [`FastMlp::backward`], for batches of up to
/// `max_batch` rows. It holds the last forward pass's activations, which backward needs: one
/// workspace per forward pass whose gradient you want (e.g. one for `Q(s, a)`, one for `Q(s', a')`).
#[derive(Clone, Debug)]
pub struct Workspace {
    widths: Vec<usize>,
    max_batch: usize,
    batch: usize,
    input: Vec<f32>,
    outputs: Vec<Vec<f32>>,
    grad: [Vec<f32>; 2],
}

impl Workspace {
    /// The largest batch it can hold.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Rows of the last forward pass (0 before the first).
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The last forward pass's output, `[batch × output_dim]`.
    pub fn output(&self) -> &[f32] {
        let out = self.widths[self.widths.len() - 1];
        &self.outputs[self.outputs.len() - 1][..self.batch * out]
    }

    /// The output of layer `layer` (after its activation) in the last forward pass,
    /// `[batch × width]`, or `None` past the last layer.
    pub fn layer_output(&self, layer: usize) -> Option<&[f32]> {
        let width = *self.widths.get(layer + 1)?;
        Some(&self.outputs[layer][..self.batch * width])
    }
}

fn check_widths(widths: &[usize]) -> Result<()> {
    if widths.len() < 2 {
        return Err(NnError::InvalidArgument(format!(
            "FastMlp needs an input and an output width, got widths {widths:?}"
        )));
    }
    if let Some(i) = widths.iter().position(|&w| w == 0) {
        return Err(NnError::InvalidArgument(format!("FastMlp: width {i} is zero ({widths:?})")));
    }
    Ok(())
}

impl FastMlp {
    /// All-zero parameters for `widths = [input, hidden…, output]`.
    pub fn zeros(widths: &[usize], activation: Activation, output_activation: Activation) -> Result<Self> {
        check_widths(widths)?;
        let mut layers = Vec::with_capacity(widths.len() - 1);
        let mut offset = 0;
        for pair in widths.windows(2) {
            let (in_dim, out_dim) = (pair[0], pair[1]);
            let bias_offset = offset + in_dim * out_dim;
            layers.push(LayerLayout { in_dim, out_dim, weight_offset: offset, bias_offset });
            offset = bias_offset + out_dim;
        }
        Ok(Self { widths: widths.to_vec(), layers, activation, output_activation, params: vec![0.0; offset] })
    }

    /// The network described by `config`, initialised from `rng`. The draws are made in the
    /// same order as [`crate::Mlp::new`], so the same config and generator state give the same
    /// weights as the candle network.
    pub fn new(config: &MlpConfig, rng: &mut DeepRng) -> Result<Self> {
        let mut widths = Vec::with_capacity(config.hidden.len() + 2);
        widths.push(config.input_dim);
        widths.extend_from_slice(&config.hidden);
        widths.push(config.output_dim);
        let mut net = Self::zeros(&widths, config.activation, config.output_activation)?;
        let n_layers = net.layers.len();
        for i in 0..n_layers {
            let layout = net.layers[i];
            let init = match config.init {
                MlpInit::Orthogonal { hidden_gain, output_gain } => {
                    Init::Orthogonal { gain: if i + 1 == n_layers { output_gain } else { hidden_gain } }
                }
                MlpInit::TorchDefault => Init::TorchDefault,
            };
            let (weight, bias) = weight_and_bias_f64(rng, &[layout.out_dim, layout.in_dim], init)?;
            let dst = &mut net.params[layout.weight_offset..layout.end()];
            for (d, s) in dst.iter_mut().zip(weight.iter().chain(bias.iter())) {
                *d = *s as f32;
            }
        }
        Ok(net)
    }

    /// `[input, hidden…, output]`.
    pub fn widths(&self) -> &[usize] {
        &self.widths
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.widths[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.widths[self.widths.len() - 1]
    }

    /// Where each layer lives in the flat vector, input layer first.
    pub fn layers(&self) -> &[LayerLayout] {
        &self.layers
    }

    /// The hidden-layer activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The output-layer activation.
    pub fn output_activation(&self) -> Activation {
        self.output_activation
    }

    /// Number of scalar parameters (the length of [`FastMlp::params`] and of a gradient).
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// The flat parameters.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The flat parameters, writable (e.g. for an optimiser step).
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Overwrites all parameters from a flat vector of the same layout.
    pub fn set_params(&mut self, values: &[f32]) -> Result<()> {
        if values.len() != self.params.len() {
            return Err(NnError::Shape(format!(
                "FastMlp::set_params: {} values for {} parameters",
                values.len(),
                self.params.len()
            )));
        }
        self.params.copy_from_slice(values);
        Ok(())
    }

    /// Layer `i`'s `(W [out×in] row-major, b [out])`, or `None` past the last layer.
    pub fn layer(&self, i: usize) -> Option<(&[f32], &[f32])> {
        let l = self.layers.get(i)?;
        Some(self.params[l.weight_offset..l.end()].split_at(l.out_dim * l.in_dim))
    }

    /// Layer `i`'s `(W, b)`, writable.
    pub fn layer_mut(&mut self, i: usize) -> Option<(&mut [f32], &mut [f32])> {
        let l = *self.layers.get(i)?;
        Some(self.params[l.weight_offset..l.end()].split_at_mut(l.out_dim * l.in_dim))
    }

    /// A zeroed gradient vector of the flat layout (allocate once, reuse every step).
    pub fn zero_grads(&self) -> Vec<f32> {
        vec![0.0; self.params.len()]
    }

    /// A workspace for batches of up to `max_batch` rows (≥ 1).
    pub fn workspace(&self, max_batch: usize) -> Result<Workspace> {
        if max_batch == 0 {
            return Err(NnError::InvalidArgument("FastMlp::workspace: max_batch must be at least 1".into()));
        }
        let hidden_max = self.widths[1..].iter().copied().max().unwrap_or(0);
        Ok(Workspace {
            widths: self.widths.clone(),
            max_batch,
            batch: 0,
            input: vec![0.0; max_batch * self.input_dim()],
            outputs: self.widths[1..].iter().map(|&w| vec![0.0; max_batch * w]).collect(),
            grad: [vec![0.0; max_batch * hidden_max], vec![0.0; max_batch * hidden_max]],
        })
    }

    fn check_workspace(&self, ws: &Workspace, who: &str) -> Result<()> {
        if ws.widths != self.widths {
            return Err(NnError::Shape(format!(
                "FastMlp::{who}: workspace built for widths {:?}, network has {:?}",
                ws.widths, self.widths
            )));
        }
        Ok(())
    }

    /// Runs `x [batch × input_dim]` (row-major) through the network, keeping the activations in
    /// `ws` for [`FastMlp::backward`], and returns the output `[batch × output_dim]` (a view into `ws`).
    pub fn forward_ws<'w>(&self, x: &[f32], batch: usize, ws: &'w mut Workspace) -> Result<&'w [f32]> {
        self.check_workspace(ws, "forward")?;
        if batch == 0 || batch > ws.max_batch {
            return Err(NnError::InvalidArgument(format!(
                "FastMlp::forward: batch {batch} outside 1..={} (the workspace's max_batch)",
                ws.max_batch
            )));
        }
        let in_dim = self.input_dim();
        if x.len() != batch * in_dim {
            return Err(NnError::Shape(format!(
                "FastMlp::forward: input has {} values, batch {batch} x input_dim {in_dim} needs {}",
                x.len(),
                batch * in_dim
            )));
        }
        let _flush = super::FlushSubnormals::new();
        let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Forward);
        ws.batch = 0;
        ws.input[..x.len()].copy_from_slice(x);
        let n_layers = self.layers.len();
        for (l, layout) in self.layers.iter().enumerate() {
            let (weight, bias) =
                self.params[layout.weight_offset..layout.end()].split_at(layout.out_dim * layout.in_dim);
            let (before, rest) = ws.outputs.split_at_mut(l);
            let h_prev: &[f32] = if l == 0 { &ws.input[..x.len()] } else { &before[l - 1][..batch * layout.in_dim] };
            let z = &mut rest[0][..batch * layout.out_dim];
            let w = Mat::new(weight, layout.out_dim, layout.in_dim)?;
            if batch == 1 {
                matvec(1.0, w, h_prev, 0.0, z)?;
            } else {
                matmul(1.0, Mat::new(h_prev, batch, layout.in_dim)?, w.t(), 0.0, z)?;
            }
            let act = if l + 1 == n_layers { self.output_activation } else { self.activation };
            kernels::bias_activation(z, bias, act);
        }
        ws.batch = batch;
        Ok(ws.output())
    }

    /// Runs `x [batch × input_dim]` through the network into `out [batch × output_dim]`, keeping
    /// the activations in `ws` for [`FastMlp::backward`]. Allocates nothing.
    pub fn forward(&self, x: &[f32], batch: usize, ws: &mut Workspace, out: &mut [f32]) -> Result<()> {
        let y = self.forward_ws(x, batch, ws)?;
        if out.len() != y.len() {
            return Err(NnError::Shape(format!(
                "FastMlp::forward: output buffer has {} values, batch {batch} x output_dim {} needs {}",
                out.len(),
                self.output_dim(),
                y.len()
            )));
        }
        out.copy_from_slice(y);
        Ok(())
    }

    /// Backpropagates `grad_out = ∂L/∂output [batch × output_dim]` through the last forward pass
    /// held in `ws`, *overwriting* `grads` (flat layout, [`FastMlp::num_params`] values) with
    /// ∂L/∂θ and, if given, `grad_input [batch × input_dim]` with ∂L/∂x (for an actor trained
    /// through a critic). `ws` keeps the forward activations, so backward may run again.
    pub fn backward(
        &self,
        ws: &mut Workspace,
        grad_out: &[f32],
        grads: &mut [f32],
        grad_input: Option<&mut [f32]>,
    ) -> Result<()> {
        self.backward_impl(ws, grad_out, grads, grad_input, false)
    }

    /// As [`FastMlp::backward`], but *adds* to `grads` (and to `grad_input`), for a loss made of
    /// several forward passes through the same network.
    pub fn backward_accumulate(
        &self,
        ws: &mut Workspace,
        grad_out: &[f32],
        grads: &mut [f32],
        grad_input: Option<&mut [f32]>,
    ) -> Result<()> {
        self.backward_impl(ws, grad_out, grads, grad_input, true)
    }

    fn backward_impl(
        &self,
        ws: &mut Workspace,
        grad_out: &[f32],
        grads: &mut [f32],
        mut grad_input: Option<&mut [f32]>,
        accumulate: bool,
    ) -> Result<()> {
        let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Backward);
        self.check_workspace(ws, "backward")?;
        let batch = ws.batch;
        if batch == 0 {
            return Err(NnError::InvalidArgument("FastMlp::backward: no forward pass in this workspace yet".into()));
        }
        if grad_out.len() != batch * self.output_dim() {
            return Err(NnError::Shape(format!(
                "FastMlp::backward: grad_out has {} values, batch {batch} x output_dim {} needs {}",
                grad_out.len(),
                self.output_dim(),
                batch * self.output_dim()
            )));
        }
        if grads.len() != self.params.len() {
            return Err(NnError::Shape(format!(
                "FastMlp::backward: grads has {} values, the network {} parameters",
                grads.len(),
                self.params.len()
            )));
        }
        if let Some(gi) = grad_input.as_deref()
            && gi.len() != batch * self.input_dim()
        {
            return Err(NnError::Shape(format!(
                "FastMlp::backward: grad_input has {} values, batch {batch} x input_dim {} needs {}",
                gi.len(),
                self.input_dim(),
                batch * self.input_dim()
            )));
        }
        let _flush = super::FlushSubnormals::new();
        let beta = if accumulate { 1.0 } else { 0.0 };
        let Workspace { input, outputs, grad, .. } = ws;
        let [buf_a, buf_b] = grad;
        let (mut cur, mut next) = (buf_a, buf_b);
        let n_layers = self.layers.len();
        let last = self.layers[n_layers - 1];

        // dZ of the output layer: grad_out itself when the output is linear.
        let output_linear = self.output_activation == Activation::Identity;
        {
            let db = &mut grads[last.bias_offset..last.end()];
            if !accumulate {
                db.fill(0.0);
            }
            if output_linear {
                kernels::add_column_sums(grad_out, db);
            } else {
                let dz = &mut cur[..grad_out.len()];
                dz.copy_from_slice(grad_out);
                kernels::activation_backward(dz, &outputs[n_layers - 1][..grad_out.len()], db, self.output_activation);
            }
        }
        for l in (0..n_layers).rev() {
            let layout = self.layers[l];
            let n_out = batch * layout.out_dim;
            let n_in = batch * layout.in_dim;
            let dz: &[f32] = if l + 1 == n_layers && output_linear { grad_out } else { &cur[..n_out] };
            let h_prev: &[f32] = if l == 0 { &input[..n_in] } else { &outputs[l - 1][..n_in] };
            let dz_mat = Mat::new(dz, batch, layout.out_dim)?;
            // dW = dZᵀ·H.
            let dw = &mut grads[layout.weight_offset..layout.bias_offset];
            matmul(1.0, dz_mat.t(), Mat::new(h_prev, batch, layout.in_dim)?, beta, dw)?;
            let weight =
                Mat::new(&self.params[layout.weight_offset..layout.bias_offset], layout.out_dim, layout.in_dim)?;
            if l > 0 {
                // dH = dZ·W, then dZ of the layer below in place, with its bias gradient fused.
                let dh = &mut next[..n_in];
                matmul(1.0, dz_mat, weight, 0.0, dh)?;
                let below = self.layers[l - 1];
                let db = &mut grads[below.bias_offset..below.end()];
                if !accumulate {
                    db.fill(0.0);
                }
                kernels::activation_backward(dh, h_prev, db, self.activation);
                std::mem::swap(&mut cur, &mut next);
            } else if let Some(gi) = grad_input.as_deref_mut() {
                matmul(1.0, dz_mat, weight, beta, gi)?;
            }
        }
        Ok(())
    }

    // -----------------------------------------------------------------------------------------
    // Conversion to and from candle.

    fn tensor_names(prefix: &str, layer: usize) -> (String, String) {
        (format!("{prefix}.{layer}.weight"), format!("{prefix}.{layer}.bias"))
    }

    /// The weights as candle tensors named like [`crate::Mlp`]'s: `{prefix}.{i}.weight [out, in]`
    /// and `{prefix}.{i}.bias [out]`, f32 on the CPU (e.g. for `checkpoint::tensors_to_safetensors`).
    pub fn to_tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::with_capacity(2 * self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let (w_name, b_name) = Self::tensor_names(prefix, i);
            let weight =
                Tensor::from_slice(&self.params[l.weight_offset..l.bias_offset], (l.out_dim, l.in_dim), &Device::Cpu)
                    .ctx(|| format!("FastMlp: tensor {w_name}"))?;
            let bias = Tensor::from_slice(&self.params[l.bias_offset..l.end()], l.out_dim, &Device::Cpu)
                .ctx(|| format!("FastMlp: tensor {b_name}"))?;
            out.push((w_name, weight));
            out.push((b_name, bias));
        }
        Ok(out)
    }

    /// A new [`ParamStore`] holding the weights under [`FastMlp::to_tensors`]'s names, so
    /// `save_checkpoint` can write them and a candle [`crate::Mlp`] can be checked against them.
    pub fn to_param_store(&self, prefix: &str) -> Result<ParamStore> {
        let mut store = ParamStore::new(DType::F32, Device::Cpu);
        for (name, tensor) in self.to_tensors(prefix)? {
            store.insert(&name, &tensor)?;
        }
        Ok(store)
    }

    fn load_with(&mut self, prefix: &str, mut lookup: impl FnMut(&str) -> Option<Tensor>) -> Result<()> {
        let mut values = self.params.clone();
        for (i, l) in self.layers.iter().enumerate() {
            let (w_name, b_name) = Self::tensor_names(prefix, i);
            for (name, dims, range) in [
                (&w_name, vec![l.out_dim, l.in_dim], l.weight_offset..l.bias_offset),
                (&b_name, vec![l.out_dim], l.bias_offset..l.end()),
            ] {
                let tensor =
                    lookup(name).ok_or_else(|| NnError::ParamMismatch(format!("FastMlp: no tensor {name:?}")))?;
                if tensor.dims() != dims.as_slice() {
                    return Err(NnError::ParamMismatch(format!(
                        "FastMlp: tensor {name:?} has shape {:?}, expected {dims:?}",
                        tensor.dims()
                    )));
                }
                let flat = tensor
                    .to_dtype(DType::F32)
                    .and_then(|t| t.flatten_all())
                    .and_then(|t| t.to_vec1::<f32>())
                    .ctx(|| format!("FastMlp: reading tensor {name:?}"))?;
                values[range].copy_from_slice(&flat);
            }
        }
        self.params = values;
        Ok(())
    }

    /// Loads the weights from tensors named as by [`FastMlp::to_tensors`] (e.g. the map
    /// `checkpoint::tensors_from_safetensors` returns; other names are ignored). Shapes must match;
    /// on error nothing is changed.
    pub fn load_tensors(&mut self, prefix: &str, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        self.load_with(prefix, |name| tensors.get(name).cloned())
    }

    /// Loads the weights from the parameters `{prefix}.{i}.weight`/`.bias` of `store` (e.g. those
    /// of a candle [`crate::Mlp`] built with the same prefix). On error nothing is changed.
    pub fn load_from_store(&mut self, store: &ParamStore, prefix: &str) -> Result<()> {
        self.load_with(prefix, |name| store.get(name).map(|v| v.as_tensor().clone()))
    }

    /// Writes the weights into the existing parameters `{prefix}.{i}.weight`/`.bias` of `store`.
    pub fn write_to_store(&self, store: &ParamStore, prefix: &str) -> Result<()> {
        for (name, tensor) in self.to_tensors(prefix)? {
            let var = store.require(&name)?;
            if var.dims() != tensor.dims() {
                return Err(NnError::ParamMismatch(format!(
                    "FastMlp: parameter {name:?} has shape {:?}, the network {:?}",
                    var.dims(),
                    tensor.dims()
                )));
            }
            let value = tensor.to_dtype(var.dtype()).ctx(|| format!("FastMlp: converting {name:?}"))?;
            var.set(&value).ctx(|| format!("FastMlp: writing {name:?}"))?;
        }
        Ok(())
    }

    /// Errors unless `other` has the same widths (and so the same flat layout).
    pub fn check_same_layout(&self, other: &FastMlp) -> Result<()> {
        if self.widths != other.widths {
            return Err(NnError::ParamMismatch(format!(
                "FastMlp layouts differ: widths {:?} and {:?}",
                self.widths, other.widths
            )));
        }
        Ok(())
    }
}

/// The element-wise passes, compiled three times (baseline, AVX2, AVX-512) and picked at run time. Only
/// correctly rounded IEEE operations are used (`+ − × ÷ √` and fused multiply-add, which the baseline
/// build computes in software), in the same order in every version, so the results are bit-identical
/// whichever runs.
pub(crate) mod kernels {
    use crate::mlp::Activation;

    use crate::fast::multiversion::multiversion;

    /// tanh as a rational function of x: x·P(x²)/Q(x²) with P of degree 4 and Q of degree 3 in x²
    /// (odd degree 9 over even degree 6), a relative-error minimax fit on [0, 7.9] made for this
    /// crate; past ±7.9, where 1 − tanh is 2.7e-7, it is exactly ±1. Within 4.5e-7 (absolute and
    /// relative) of the exact value, measured on a 2⁻¹² grid of [−12, 12] and on magnitudes down
    /// to 1e-30 (`tests::tanh_is_accurate`). Seven fused multiply-adds, two products, one
    /// division and a select, branch-free, so loops of it vectorise.
    ///
    /// Saturating to exactly ±1 matters: the backward pass uses `1 − tanh²`, and a value frozen a
    /// hair below 1 left a tiny gradient of constant sign on saturated units, which Adam (whose
    /// steps do not shrink with the gradient) turned into weights growing without bound: a TD3
    /// actor on Hopper-v5 reached pre-activations of 1e11 and never moved again. With exactly ±1
    /// the gradient there is 0, as in torch (whose f32 tanh rounds to 1 past about 9).
    #[inline(always)]
    pub(crate) fn tanh(x: f32) -> f32 {
        const CLAMP: f32 = 7.9;
        const P0: f32 = 0.999_999_8;
        const P1: f32 = 0.127_209_68;
        const P2: f32 = 2.705_247_8e-3;
        const P3: f32 = 7.229_355_6e-6;
        const P4: f32 = -6.263_64e-9;
        const Q1: f32 = 0.460_541_46;
        const Q2: f32 = 2.288_784_5e-2;
        const Q3: f32 = 1.978_841_5e-4;
        let clamped = x.clamp(-CLAMP, CLAMP);
        let t = clamped * clamped;
        let p = P4.mul_add(t, P3).mul_add(t, P2).mul_add(t, P1).mul_add(t, P0) * clamped;
        let q = Q3.mul_add(t, Q2).mul_add(t, Q1).mul_add(t, 1.0);
        if x.abs() < CLAMP { p / q } else { 1.0f32.copysign(x) }
    }

    multiversion! {
        /// `z[r, j] = tanh(z[r, j] + bias[j])` for each row `r` of `z`.
        fn bias_tanh(z: &mut [f32], bias: &[f32]) {
            for row in z.chunks_exact_mut(bias.len()) {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v = tanh(*v + b);
                }
            }
        }
    }

    multiversion! {
        /// `z[r, j] = max(z[r, j] + bias[j], 0)`.
        fn bias_relu(z: &mut [f32], bias: &[f32]) {
            for row in z.chunks_exact_mut(bias.len()) {
                for (v, b) in row.iter_mut().zip(bias) {
                    let s = *v + b;
                    *v = if s > 0.0 { s } else { 0.0 };
                }
            }
        }
    }

    multiversion! {
        /// `z[r, j] += bias[j]`.
        fn bias_add(z: &mut [f32], bias: &[f32]) {
            for row in z.chunks_exact_mut(bias.len()) {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v += b;
                }
            }
        }
    }

    /// `z = act(z + bias)` row by row: the epilogue of a layer's GEMM.
    pub(crate) fn bias_activation(z: &mut [f32], bias: &[f32], act: Activation) {
        match act {
            Activation::Tanh => bias_tanh(z, bias),
            Activation::Relu => bias_relu(z, bias),
            Activation::Identity => bias_add(z, bias),
            Activation::Elu => {
                for row in z.chunks_exact_mut(bias.len()) {
                    for (v, b) in row.iter_mut().zip(bias) {
                        let s = *v + b;
                        *v = if s > 0.0 { s } else { s.exp_m1() };
                    }
                }
            }
        }
    }

    multiversion! {
        /// `dz = dh ⊙ (1 − h²)` in place (h = tanh output), and `db += Σ_rows dz`.
        fn tanh_backward(dh: &mut [f32], h: &[f32], db: &mut [f32]) {
            let width = db.len();
            for (g_row, h_row) in dh.chunks_exact_mut(width).zip(h.chunks_exact(width)) {
                for ((g, &y), acc) in g_row.iter_mut().zip(h_row).zip(db.iter_mut()) {
                    *g *= 1.0 - y * y;
                    *acc += *g;
                }
            }
        }
    }

    multiversion! {
        /// `dz = dh ⊙ [h > 0]` in place (h = relu or elu output, elu adding `h + 1` below 0), and
        /// `db += Σ_rows dz`.
        fn relu_backward(dh: &mut [f32], h: &[f32], db: &mut [f32]) {
            let width = db.len();
            for (g_row, h_row) in dh.chunks_exact_mut(width).zip(h.chunks_exact(width)) {
                for ((g, &y), acc) in g_row.iter_mut().zip(h_row).zip(db.iter_mut()) {
                    *g = if y > 0.0 { *g } else { 0.0 };
                    *acc += *g;
                }
            }
        }
    }

    multiversion! {
        /// `db[j] += Σ_r dz[r, j]`.
        fn add_column_sums(dz: &[f32], db: &mut [f32]) {
            for row in dz.chunks_exact(db.len()) {
                for (acc, g) in db.iter_mut().zip(row) {
                    *acc += g;
                }
            }
        }
    }

    /// `dh ← dh ⊙ act'` in place, act' read off the activation's output `h`, and `db += Σ_rows dh`.
    pub(crate) fn activation_backward(dh: &mut [f32], h: &[f32], db: &mut [f32], act: Activation) {
        match act {
            Activation::Tanh => tanh_backward(dh, h, db),
            Activation::Relu => relu_backward(dh, h, db),
            Activation::Identity => add_column_sums(dh, db),
            Activation::Elu => {
                let width = db.len();
                for (g_row, h_row) in dh.chunks_exact_mut(width).zip(h.chunks_exact(width)) {
                    for ((g, &y), acc) in g_row.iter_mut().zip(h_row).zip(db.iter_mut()) {
                        // elu'(x) = 1 above 0, eˣ = y + 1 below.
                        *g *= if y > 0.0 { 1.0 } else { y + 1.0 };
                        *acc += *g;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::kernels;

    /// The largest absolute and relative errors of `kernels::tanh` against f64 tanh on every
    /// 2⁻¹²-th point of [−12, 12], on small magnitudes down to 1e-30, and at the clamp boundary.
    fn tanh_errors() -> (f64, f64) {
        let grid = (-12 * 4096..=12 * 4096).map(|i| i as f32 / 4096.0);
        let tiny = (0..=60).flat_map(|e| [10f32.powi(-e / 2) * 1.37, -(10f32.powi(-e / 2) * 0.73)]);
        let edge = (-64..=64).map(|i| 7.9f32 + i as f32 * 1e-4);
        let (mut abs, mut rel) = (0.0f64, 0.0f64);
        for x in grid.chain(tiny).chain(edge) {
            let exact = f64::from(x).tanh();
            let err = (f64::from(kernels::tanh(x)) - exact).abs();
            abs = abs.max(err);
            if exact != 0.0 {
                rel = rel.max(err / exact.abs());
            }
        }
        (abs, rel)
    }

    #[test]
    fn tanh_is_accurate() {
        let (abs, rel) = tanh_errors();
        eprintln!("kernels::tanh: max absolute error {abs:e}, max relative error {rel:e}");
        // Measured 4.47e-7 for both; 8 ulp of an f32 near 1 is 4.8e-7.
        assert!(abs <= 5.0e-7, "max absolute error {abs:e}");
        assert!(rel <= 5.0e-7, "max relative error {rel:e}");
    }

    #[test]
    fn a_saturated_tanh_output_gets_no_gradient() {
        // 2 → 2 with a tanh output; unit 0 is driven far past saturation by its bias, unit 1
        // stays in range. Only unit 1's weights and bias may receive gradient.
        use crate::mlp::Activation;
        let mut net = super::FastMlp::zeros(&[2, 2], Activation::Relu, Activation::Tanh).unwrap();
        net.set_params(&[0.5, -0.25, 0.3, 0.2, 1e6, 0.1]).unwrap();
        let mut ws = net.workspace(1).unwrap();
        let out = net.forward_ws(&[1.0, 2.0], 1, &mut ws).unwrap().to_vec();
        assert_eq!(out[0], 1.0);
        let mut grads = net.zero_grads();
        net.backward(&mut ws, &[1.0, 1.0], &mut grads, None).unwrap();
        // Layout: weights row-major [out][in], then biases.
        assert_eq!([grads[0], grads[1], grads[4]], [0.0, 0.0, 0.0], "saturated unit: {grads:?}");
        assert!(grads[2] != 0.0 && grads[3] != 0.0 && grads[5] != 0.0, "live unit: {grads:?}");
    }

    #[test]
    fn tanh_saturates_and_keeps_sign_and_zero() {
        assert_eq!(kernels::tanh(0.0), 0.0);
        // Past the clamp the value is exactly ±1, so the backward pass's 1 − tanh² is exactly 0
        // there (a saturated unit gets no gradient, as with torch's tanh).
        for x in [7.9f32, 8.0, 50.0, 1e11, 1e30, f32::INFINITY] {
            let (up, down) = (kernels::tanh(x), kernels::tanh(-x));
            assert_eq!((up, down), (1.0, -1.0), "tanh(±{x})");
            assert_eq!(1.0 - up * up, 0.0);
        }
        // Just inside it, within 3e-7 of 1 and never beyond.
        let below = kernels::tanh(7.899);
        assert!(below < 1.0 && 1.0 - below <= 5.0e-7, "tanh(7.899) = {below}");
        for x in [1e-3f32, 0.3, 1.0, 2.5, 6.0] {
            assert_eq!(kernels::tanh(-x), -kernels::tanh(x), "odd symmetry at {x}");
        }
    }
}
