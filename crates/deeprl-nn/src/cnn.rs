//! Convolutional encoders for image observations (`[B, C, H, W]`).

use candle_core::{Tensor, Var};
use deeprl_core::seeding::DeepRng;
use serde::{Deserialize, Serialize};

use crate::error::{CandleContext, NnError, Result};
use crate::init::Init;
use crate::mlp::{Activation, Linear};
use crate::params::ParamStore;

/// One convolution layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvSpec {
    /// Output channels.
    pub out_channels: usize,
    /// Square kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub padding: usize,
}

/// The layout of a [`CnnEncoder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CnnConfig {
    /// Input channels (stacked frames, object planes, ...).
    pub in_channels: usize,
    /// Input height.
    pub height: usize,
    /// Input width.
    pub width: usize,
    /// Inputs are multiplied by this first (1/255 for raw pixels).
    pub input_scale: f64,
    /// The convolutions, each followed by the activation.
    pub convs: Vec<ConvSpec>,
    /// Width of the dense layer after flattening (followed by the activation).
    pub fc_dim: usize,
    /// Activation after every layer.
    pub activation: Activation,
    /// Init of every layer (orthogonal √2 in PPO practice).
    pub init: Init,
}

impl CnnConfig {
    /// The Nature-DQN encoder (Mnih et al. 2015): 32 8×8 s4, 64 4×4 s2, 64 3×3 s1, fc 512, ReLU,
    /// inputs scaled by 1/255, orthogonal √2 init.
    pub fn nature(in_channels: usize, height: usize, width: usize) -> Self {
        let conv = |out_channels, kernel, stride| ConvSpec { out_channels, kernel, stride, padding: 0 };
        Self {
            in_channels,
            height,
            width,
            input_scale: 1.0 / 255.0,
            convs: vec![conv(32, 8, 4), conv(64, 4, 2), conv(64, 3, 1)],
            fc_dim: 512,
            activation: Activation::Relu,
            init: Init::Orthogonal { gain: 2f64.sqrt() },
        }
    }

    /// A small encoder for 10×10 grid observations (MinAtar-sized): 16 3×3 s1, 32 3×3 s1 (no
    /// padding, so 10×10 → 6×6), fc 256, ReLU, orthogonal √2 init, inputs unscaled.
    pub fn small_grid(in_channels: usize, height: usize, width: usize) -> Self {
        let conv = |out_channels| ConvSpec { out_channels, kernel: 3, stride: 1, padding: 0 };
        Self {
            in_channels,
            height,
            width,
            input_scale: 1.0,
            convs: vec![conv(16), conv(32)],
            fc_dim: 256,
            activation: Activation::Relu,
            init: Init::Orthogonal { gain: 2f64.sqrt() },
        }
    }

    /// Spatial size `(h, w)` after every convolution, or an error if a layer does not fit.
    pub fn spatial_sizes(&self) -> Result<Vec<(usize, usize)>> {
        let mut sizes = Vec::with_capacity(self.convs.len());
        let (mut h, mut w) = (self.height, self.width);
        for (i, c) in self.convs.iter().enumerate() {
            if c.kernel == 0 || c.stride == 0 || c.out_channels == 0 {
                return Err(NnError::InvalidArgument(format!("conv {i}: zero kernel, stride or channels in {c:?}")));
            }
            let (ph, pw) = (h + 2 * c.padding, w + 2 * c.padding);
            if ph < c.kernel || pw < c.kernel {
                return Err(NnError::InvalidArgument(format!(
                    "conv {i}: kernel {} does not fit a padded {ph}x{pw} input",
                    c.kernel
                )));
            }
            h = (ph - c.kernel) / c.stride + 1;
            w = (pw - c.kernel) / c.stride + 1;
            sizes.push((h, w));
        }
        Ok(sizes)
    }

    /// Builds the encoder, registering `{prefix}.conv{i}.*` and `{prefix}.fc.*` in `store`.
    pub fn build(&self, store: &mut ParamStore, prefix: &str, rng: &mut DeepRng) -> Result<CnnEncoder> {
        CnnEncoder::new(store, prefix, self, rng)
    }
}

#[derive(Clone, Debug)]
struct Conv {
    weight: Var,
    bias: Var,
    spec: ConvSpec,
}

/// A stack of convolutions, flattening and one dense layer: `[B, C, H, W] → [B, fc_dim]`.
#[derive(Clone, Debug)]
pub struct CnnEncoder {
    name: String,
    convs: Vec<Conv>,
    fc: Linear,
    config: CnnConfig,
}

impl CnnEncoder {
    /// Builds the encoder described by `config` (see [`CnnConfig::build`]).
    pub fn new(store: &mut ParamStore, prefix: &str, config: &CnnConfig, rng: &mut DeepRng) -> Result<Self> {
        if config.in_channels == 0 || config.fc_dim == 0 {
            return Err(NnError::InvalidArgument(format!("CNN {prefix}: zero input channels or fc width")));
        }
        let sizes = config.spatial_sizes()?;
        let mut convs = Vec::with_capacity(config.convs.len());
        let mut channels = config.in_channels;
        for (i, spec) in config.convs.iter().enumerate() {
            let shape = [spec.out_channels, channels, spec.kernel, spec.kernel];
            let (weight, bias) = store.weight_and_bias(&format!("{prefix}.conv{i}"), &shape, config.init, true, rng)?;
            let bias = bias.ok_or_else(|| NnError::InvalidArgument("conv bias was not created".into()))?;
            convs.push(Conv { weight, bias, spec: *spec });
            channels = spec.out_channels;
        }
        let (h, w) = sizes.last().copied().unwrap_or((config.height, config.width));
        let flat = channels * h * w;
        let fc = Linear::new(store, &format!("{prefix}.fc"), flat, config.fc_dim, config.init, rng)?;
        Ok(Self { name: prefix.to_string(), convs, fc, config: config.clone() })
    }

    /// Width of the output features.
    pub fn output_dim(&self) -> usize {
        self.config.fc_dim
    }

    /// `x [B, C, H, W] → [B, fc_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let c = &self.config;
        let dims = x.dims();
        if dims.len() != 4 || dims[1..] != [c.in_channels, c.height, c.width] {
            return Err(NnError::Shape(format!(
                "CNN {}: input of shape {dims:?}, expected [B, {}, {}, {}]",
                self.name, c.in_channels, c.height, c.width
            )));
        }
        let batch = dims[0];
        let mut h =
            if c.input_scale == 1.0 { x.clone() } else { (x * c.input_scale).ctx(|| "input scaling".into())? };
        for (i, conv) in self.convs.iter().enumerate() {
            let s = conv.spec;
            h = crate::conv::conv2d(&h, &conv.weight, s.stride, s.padding)?
                .broadcast_add(&conv.bias.reshape((1, s.out_channels, 1, 1)).ctx(|| "conv bias".into())?)
                .ctx(|| format!("CNN {}: conv {i}", self.name))?;
            h = c.activation.apply(&h)?;
        }
        let h = h.reshape((batch, ())).ctx(|| format!("CNN {}: flatten", self.name))?;
        c.activation.apply(&self.fc.forward(&h)?)
    }
}
