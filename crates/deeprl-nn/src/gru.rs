//! A GRU encoder for observation histories (recurrent policies, POMDPs).

use candle_core::{D, Tensor, Var};
use deeprl_core::seeding::DeepRng;

use crate::error::{CandleContext, NnError, Result};
use crate::init::Init;
use crate::params::ParamStore;

/// A single-layer GRU with torch's parameterisation and gate order (r, z, n):
///
/// r = σ(W_ir x + b_ir + W_hr h + b_hr), z = σ(W_iz x + b_iz + W_hz h + b_hz),
/// n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)), h' = (1 − z) ⊙ n + z ⊙ h.
///
/// Parameters `{prefix}.weight_ih [3H, D]`, `{prefix}.weight_hh [3H, H]`, `{prefix}.bias_ih [3H]`,
/// `{prefix}.bias_hh [3H]`, initialised like torch: U(−1/√H, 1/√H).
#[derive(Clone, Debug)]
pub struct GruEncoder {
    name: String,
    input_dim: usize,
    hidden_dim: usize,
    weight_ih: Var,
    weight_hh: Var,
    bias_ih: Var,
    bias_hh: Var,
}

impl GruEncoder {
    /// Registers a GRU `input_dim → hidden_dim` in `store` under `prefix`.
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        input_dim: usize,
        hidden_dim: usize,
        rng: &mut DeepRng,
    ) -> Result<Self> {
        if input_dim == 0 || hidden_dim == 0 {
            return Err(NnError::InvalidArgument(format!("GRU {prefix}: zero input ({input_dim}) or hidden width")));
        }
        let bound = 1.0 / (hidden_dim as f64).sqrt();
        let mut draw = |name: &str, shape: &[usize]| -> Result<Var> {
            let t = crate::init::uniform(rng, shape, -bound, bound, store.dtype(), store.device())?;
            store.insert(&format!("{prefix}.{name}"), &t)
        };
        let weight_ih = draw("weight_ih", &[3 * hidden_dim, input_dim])?;
        let weight_hh = draw("weight_hh", &[3 * hidden_dim, hidden_dim])?;
        let bias_ih = draw("bias_ih", &[3 * hidden_dim])?;
        let bias_hh = draw("bias_hh", &[3 * hidden_dim])?;
        Ok(Self { name: prefix.to_string(), input_dim, hidden_dim, weight_ih, weight_hh, bias_ih, bias_hh })
    }

    /// Re-initialises the weights orthogonally with `gain` and zeroes the biases (an alternative
    /// to torch's default, common in recurrent PPO).
    pub fn orthogonal_init(&self, gain: f64, rng: &mut DeepRng) -> Result<()> {
        let init = Init::Orthogonal { gain };
        for w in [&self.weight_ih, &self.weight_hh] {
            let (values, _) = crate::init::weight_and_bias_f64(rng, w.dims(), init)?;
            let t = Tensor::from_vec(values, w.dims(), w.device()).and_then(|t| t.to_dtype(w.dtype()));
            t.and_then(|t| w.set(&t)).ctx(|| format!("GRU {}: orthogonal init", self.name))?;
        }
        for b in [&self.bias_ih, &self.bias_hh] {
            b.set(&b.zeros_like()?).ctx(|| format!("GRU {}: zero bias", self.name))?;
        }
        Ok(())
    }

    /// Hidden width H.
    pub fn hidden_dim(&self) -> usize {
        self.hidden_dim
    }

    /// Input width D.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// A zero hidden state `[batch, H]`.
    pub fn zero_state(&self, batch: usize) -> Result<Tensor> {
        Tensor::zeros((batch, self.hidden_dim), self.weight_hh.dtype(), self.weight_hh.device()).map_err(Into::into)
    }

    /// One step: `x [B, D]`, `h [B, H]` → `h' [B, H]`.
    pub fn step(&self, x: &Tensor, h: &Tensor) -> Result<Tensor> {
        let gi =
            x.matmul(&self.weight_ih.t()?).and_then(|g| g.broadcast_add(&self.bias_ih)).ctx(|| self.at("input"))?;
        self.cell(&gi, h)
    }

    /// The cell given the input projection `gi = W_ih x + b_ih` ([B, 3H]).
    fn cell(&self, gi: &Tensor, h: &Tensor) -> Result<Tensor> {
        let hd = self.hidden_dim;
        let run = || -> candle_core::Result<Tensor> {
            let gh = h.matmul(&self.weight_hh.t()?)?.broadcast_add(&self.bias_hh)?;
            // Both gates in one add and one sigmoid (elementwise, so the same values as two).
            let rz = (gi.narrow(D::Minus1, 0, 2 * hd)? + gh.narrow(D::Minus1, 0, 2 * hd)?)?;
            let rz = candle_nn::ops::sigmoid(&rz)?;
            let (r, z) = (rz.narrow(D::Minus1, 0, hd)?, rz.narrow(D::Minus1, hd, hd)?);
            let i_n = gi.narrow(D::Minus1, 2 * hd, hd)?;
            let h_n = gh.narrow(D::Minus1, 2 * hd, hd)?;
            let n = (i_n + (r * h_n)?)?.tanh()?;
            // h' = n + z (h − n)  ==  (1 − z) n + z h
            &n + (z * (h - &n)?)?
        };
        run().ctx(|| self.at("cell"))
    }

    /// Runs a sequence `xs [T, B, D]` from `h0 [B, H]` (zeros if `None`) and returns every hidden
    /// state `[T, B, H]`. If `episode_starts [T, B]` (1.0 where an episode begins at that step) is
    /// given, the carried state is zeroed before those steps, so one rollout can span episodes.
    pub fn forward(&self, xs: &Tensor, h0: Option<&Tensor>, episode_starts: Option<&Tensor>) -> Result<Tensor> {
        let dims = xs.dims();
        if dims.len() != 3 || dims[2] != self.input_dim {
            return Err(NnError::Shape(format!(
                "GRU {}: input of shape {dims:?}, expected [T, B, {}]",
                self.name, self.input_dim
            )));
        }
        let (t_len, batch) = (dims[0], dims[1]);
        if t_len == 0 {
            return Err(NnError::Shape(format!("GRU {}: empty sequence", self.name)));
        }
        let mut h = match h0 {
            Some(h) if h.dims() == [batch, self.hidden_dim] => h.clone(),
            Some(h) => {
                return Err(NnError::Shape(format!(
                    "GRU {}: initial state of shape {:?}, expected [{batch}, {}]",
                    self.name,
                    h.dims(),
                    self.hidden_dim
                )));
            }
            None => self.zero_state(batch)?,
        };
        if let Some(s) = episode_starts
            && s.dims() != [t_len, batch]
        {
            return Err(NnError::Shape(format!(
                "GRU {}: episode_starts of shape {:?}, expected [{t_len}, {batch}]",
                self.name,
                s.dims()
            )));
        }
        // One matmul for all input projections.
        let gi_all = xs
            .reshape((t_len * batch, self.input_dim))
            .and_then(|x| x.matmul(&self.weight_ih.t()?))
            .and_then(|g| g.broadcast_add(&self.bias_ih))
            .and_then(|g| g.reshape((t_len, batch, 3 * self.hidden_dim)))
            .ctx(|| self.at("input projection"))?;
        let mut outputs = Vec::with_capacity(t_len);
        for t in 0..t_len {
            if let Some(s) = episode_starts {
                let keep = s
                    .get(t)
                    .and_then(|st| st.affine(-1.0, 1.0))
                    .and_then(|k| k.to_dtype(h.dtype()))
                    .and_then(|k| k.unsqueeze(1))
                    .and_then(|k| h.broadcast_mul(&k))
                    .ctx(|| self.at("episode reset"))?;
                h = keep;
            }
            let gi = gi_all.get(t).ctx(|| self.at("slice"))?;
            h = self.cell(&gi, &h)?;
            outputs.push(h.clone());
        }
        Tensor::stack(&outputs, 0).ctx(|| self.at("stack"))
    }

    fn at(&self, what: &str) -> String {
        format!("GRU {}: {what}", self.name)
    }
}
