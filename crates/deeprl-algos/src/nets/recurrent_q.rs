//! A recurrent Q-network `Q(h_t, ·)` for partially observed tasks (R2D2): a GRU reads the
//! observations, an MLP head maps its state to one value per action. On candle, so that
//! whole stored sequences backpropagate through time; actors step it one observation at a
//! time and carry the state themselves.

use std::collections::BTreeMap;

use deeprl_core::seeding::DeepRng;
use deeprl_nn::candle_core::{Device, Tensor};
use deeprl_nn::{Activation, GruEncoder, Mlp, MlpConfig, NnError, ParamStore, Result, flatten_params, unflatten_into};

/// The shape of a [`RecurrentQNet`].
#[derive(Clone, Debug, PartialEq)]
pub struct RecurrentQSpec {
    /// Observation values.
    pub obs_dim: usize,
    /// Discrete actions.
    pub n_actions: usize,
    /// Width of the GRU state.
    pub hidden_dim: usize,
    /// Hidden widths of the head.
    pub head_hidden: Vec<usize>,
    /// Hidden activation of the head.
    pub activation: Activation,
}

/// GRU → MLP head → `Q(h, a)` for every action.
#[derive(Clone, Debug)]
pub struct RecurrentQNet {
    store: ParamStore,
    gru: GruEncoder,
    head: Mlp,
    spec: RecurrentQSpec,
}

impl RecurrentQNet {
    /// A freshly initialised network (torch's GRU init, orthogonal head).
    pub fn new(spec: &RecurrentQSpec, rng: &mut DeepRng) -> Result<Self> {
        if spec.n_actions == 0 {
            return Err(NnError::InvalidArgument("recurrent Q-network: no actions".into()));
        }
        let mut store = ParamStore::cpu();
        let gru = GruEncoder::new(&mut store, "gru", spec.obs_dim, spec.hidden_dim, rng)?;
        let head = MlpConfig::new(spec.hidden_dim, &spec.head_hidden, spec.n_actions)
            .activation(spec.activation)
            .orthogonal(std::f64::consts::SQRT_2, 1.0)
            .build(&mut store, "head", rng)?;
        Ok(Self { store, gru, head, spec: spec.clone() })
    }

    /// Its shape.
    pub fn spec(&self) -> &RecurrentQSpec {
        &self.spec
    }

    /// Width of the recurrent state.
    pub fn hidden_dim(&self) -> usize {
        self.spec.hidden_dim
    }

    /// The trainable parameters.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// Number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.store.num_scalars()
    }

    /// Every parameter, concatenated in name order (what [`Self::set_flat_params`] takes).
    pub fn flat_params(&self, out: &mut Vec<f32>) -> Result<()> {
        out.clear();
        out.extend(flatten_params(&self.store)?.to_vec1::<f32>()?);
        Ok(())
    }

    /// Overwrites every parameter from [`Self::flat_params`]'s layout.
    pub fn set_flat_params(&mut self, values: &[f32]) -> Result<()> {
        let flat = Tensor::from_slice(values, values.len(), &Device::Cpu)?;
        unflatten_into(&self.store, &flat)
    }

    /// Copies `other`'s parameters (a target-network update).
    pub fn copy_from(&self, other: &RecurrentQNet) -> Result<()> {
        deeprl_nn::hard_update(&self.store, &other.store)
    }

    /// One step for `n` observations `obs [n][d]` from states `h [n][H]`, which become the
    /// next states; returns `Q [n][A]`.
    pub fn step(&self, obs: &[f32], n: usize, h: &mut [f32]) -> Result<Vec<f32>> {
        let (d, hd) = (self.spec.obs_dim, self.spec.hidden_dim);
        if obs.len() != n * d || h.len() != n * hd {
            return Err(NnError::Shape(format!(
                "recurrent Q step: {} observation and {} state values for {n} rows of {d} and {hd}",
                obs.len(),
                h.len()
            )));
        }
        let x = Tensor::from_slice(obs, (n, d), &Device::Cpu)?;
        let h0 = Tensor::from_slice(h, (n, hd), &Device::Cpu)?;
        let h1 = self.gru.step(&x, &h0)?;
        let q = self.head.forward(&h1)?.flatten_all()?.to_vec1::<f32>()?;
        h.copy_from_slice(&h1.flatten_all()?.to_vec1::<f32>()?);
        Ok(q)
    }

    /// The GRU states of a time-major sequence `obs [T, B, d]` from `h0 [B, H]`, zeroed before
    /// steps where `starts [T, B]` is 1 (a new episode): `[T, B, H]`.
    pub fn states(&self, obs: &Tensor, h0: &Tensor, starts: &Tensor) -> Result<Tensor> {
        self.gru.forward(obs, Some(h0), Some(starts))
    }

    /// The head on states `[T, B, H]`: `Q [T, B, A]`.
    pub fn q_of_states(&self, states: &Tensor) -> Result<Tensor> {
        let (t, b, hd) = states.dims3()?;
        let q = self.head.forward(&states.reshape((t * b, hd))?)?;
        Ok(q.reshape((t, b, self.spec.n_actions))?)
    }

    /// The parameters under `{prefix}.{name}`, for checkpoints.
    pub fn tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.store.tensors().into_iter().map(|(name, t)| (format!("{prefix}.{name}"), t)).collect()
    }

    /// Loads the parameters [`Self::tensors`] wrote under `prefix`.
    pub fn load_tensors(&self, prefix: &str, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        for (name, var) in self.store.iter() {
            let key = format!("{prefix}.{name}");
            let t = tensors
                .get(&key)
                .ok_or_else(|| NnError::InvalidArgument(format!("recurrent Q-network: `{key}` missing")))?;
            if t.dims() != var.dims() {
                return Err(NnError::Shape(format!(
                    "recurrent Q-network: `{key}` of shape {:?}, expected {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(t)?;
        }
        Ok(())
    }
}
