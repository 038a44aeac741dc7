//! Dense layers and the multi-layer perceptron.

use candle_core::{Tensor, Var};
use deeprl_core::seeding::DeepRng;
use serde::{Deserialize, Serialize};

use crate::error::{CandleContext, NnError, Result};
use crate::init::Init;
use crate::params::ParamStore;

/// A pointwise non-linearity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// tanh.
    #[default]
    Tanh,
    /// max(x, 0).
    Relu,
    /// x for x > 0, eˣ − 1 otherwise (α = 1).
    Elu,
    /// No non-linearity.
    Identity,
}

impl Activation {
    /// Applies the activation.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        let out = match self {
            Activation::Tanh => x.tanh(),
            Activation::Relu => x.relu(),
            Activation::Elu => x.elu(1.0),
            Activation::Identity => return Ok(x.clone()),
        };
        out.ctx(|| format!("{self:?} activation"))
    }
}

/// A dense layer `y = x Wᵀ + b` with torch's layout (`weight: [out, in]`, `bias: [out]`).
#[derive(Clone, Debug)]
pub struct Linear {
    name: String,
    weight: Var,
    bias: Option<Var>,
}

impl Linear {
    /// Registers `{name}.weight` and `{name}.bias` in `store`, initialised by `init` from `rng`.
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        in_dim: usize,
        out_dim: usize,
        init: Init,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        let (weight, bias) = store.weight_and_bias(name, &[out_dim, in_dim], init, true, rng)?;
        Ok(Self { name: name.to_string(), weight, bias })
    }

    /// The weight, `[out, in]`.
    pub fn weight(&self) -> &Var {
        &self.weight
    }

    /// The bias, `[out]`.
    pub fn bias(&self) -> Option<&Var> {
        self.bias.as_ref()
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.weight.dims()[1]
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }

    /// `x [B, in] → [B, out]` (any number of leading dims).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let in_dim = self.in_dim();
        let dims = x.dims();
        if dims.last() != Some(&in_dim) {
            return Err(NnError::Shape(format!("{}: input of shape {dims:?}, expected last dim {in_dim}", self.name)));
        }
        let w_t = self.weight.t().ctx(|| format!("{}: transpose", self.name))?;
        let y = if dims.len() == 2 { x.matmul(&w_t) } else { x.broadcast_matmul(&w_t) }
            .ctx(|| format!("{}: matmul with input {dims:?}", self.name))?;
        match &self.bias {
            Some(b) => y.broadcast_add(b).ctx(|| format!("{}: bias", self.name)),
            None => Ok(y),
        }
    }
}

/// How the layers of an [`Mlp`] are initialised.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum MlpInit {
    /// Orthogonal weights, zero biases: `hidden_gain` for hidden layers, `output_gain` for the last.
    Orthogonal {
        /// Gain of hidden layers (√2 in PPO practice).
        hidden_gain: f64,
        /// Gain of the output layer (0.01 for a policy head, 1.0 for a value head).
        output_gain: f64,
    },
    /// torch's default uniform init everywhere.
    TorchDefault,
}

/// The shape and init of an [`Mlp`] (serde-serialisable, so it can live in an algorithm's config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Input width.
    pub input_dim: usize,
    /// Widths of the hidden layers (may be empty: a linear model).
    pub hidden: Vec<usize>,
    /// Output width.
    pub output_dim: usize,
    /// Activation after each hidden layer.
    pub activation: Activation,
    /// Activation after the output layer (usually `Identity`).
    pub output_activation: Activation,
    /// Weight init.
    pub init: MlpInit,
}

impl MlpConfig {
    /// `input_dim → hidden… → output_dim`, tanh, identity output, torch-default init.
    pub fn new(input_dim: usize, hidden: &[usize], output_dim: usize) -> Self {
        Self {
            input_dim,
            hidden: hidden.to_vec(),
            output_dim,
            activation: Activation::Tanh,
            output_activation: Activation::Identity,
            init: MlpInit::TorchDefault,
        }
    }

    /// Sets the hidden activation.
    pub fn activation(mut self, activation: Activation) -> Self {
        self.activation = activation;
        self
    }

    /// Sets the output activation.
    pub fn output_activation(mut self, activation: Activation) -> Self {
        self.output_activation = activation;
        self
    }

    /// Orthogonal init with the given hidden and output gains.
    pub fn orthogonal(mut self, hidden_gain: f64, output_gain: f64) -> Self {
        self.init = MlpInit::Orthogonal { hidden_gain, output_gain };
        self
    }

    /// torch's default init.
    pub fn torch_default_init(mut self) -> Self {
        self.init = MlpInit::TorchDefault;
        self
    }

    /// Builds the network, registering `{prefix}.{i}.weight`/`.bias` for layer `i` in `store`.
    pub fn build(&self, store: &mut ParamStore, prefix: &str, rng: &mut DeepRng) -> Result<Mlp> {
        Mlp::new(store, prefix, self, rng)
    }
}

/// A multi-layer perceptron.
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    activation: Activation,
    output_activation: Activation,
}

impl Mlp {
    /// Builds the network described by `config` (see [`MlpConfig::build`]).
    pub fn new(store: &mut ParamStore, prefix: &str, config: &MlpConfig, rng: &mut DeepRng) -> Result<Self> {
        let mut widths = Vec::with_capacity(config.hidden.len() + 2);
        widths.push(config.input_dim);
        widths.extend_from_slice(&config.hidden);
        widths.push(config.output_dim);
        if let Some(i) = widths.iter().position(|&w| w == 0) {
            return Err(NnError::InvalidArgument(format!("Mlp {prefix}: layer width {i} is zero ({widths:?})")));
        }
        let n_layers = widths.len() - 1;
        let mut layers = Vec::with_capacity(n_layers);
        for i in 0..n_layers {
            let init = match config.init {
                MlpInit::Orthogonal { hidden_gain, output_gain } => {
                    Init::Orthogonal { gain: if i + 1 == n_layers { output_gain } else { hidden_gain } }
                }
                MlpInit::TorchDefault => Init::TorchDefault,
            };
            layers.push(Linear::new(store, &format!("{prefix}.{i}"), widths[i], widths[i + 1], init, rng)?);
        }
        Ok(Self { layers, activation: config.activation, output_activation: config.output_activation })
    }

    /// The dense layers, input first.
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.layers[0].in_dim()
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out_dim()
    }

    /// `x [B, input_dim] → [B, output_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let last = self.layers.len() - 1;
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            h = if i == last { self.output_activation.apply(&h)? } else { self.activation.apply(&h)? };
        }
        Ok(h)
    }
}
