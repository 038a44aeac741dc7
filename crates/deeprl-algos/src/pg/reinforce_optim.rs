//! REINFORCE's optimisers: the candle policy's parameters mirrored in a flat vector for a flat
//! Adam (moments a checkpoint saves and restores exactly; frozen layers' gradients zeroed),
//! and the value baseline's regression on the host; their checkpoint folder.

use std::path::Path;

use deeprl_nn::candle_core::{Tensor, backprop::GradStore};
use deeprl_nn::checkpoint::{CheckpointMeta, load_checkpoint, save_checkpoint};
use deeprl_nn::fast::{self, Adam};
use deeprl_nn::{ParamStore, flatten_grads, flatten_params, unflatten_into};

use crate::harness::error::with_context as nn;
use crate::harness::{HarnessError, Result};
use crate::nets::policy::ValueNet;

/// Sub-folder of a checkpoint holding the Adam moments.
pub const OPTIMIZER_DIR: &str = "optimizer";

/// A 1-D tensor from the network layer, copied to the host.
pub(crate) fn to_host(what: &str, t: deeprl_nn::Result<Tensor>) -> Result<Vec<f32>> {
    nn(what, nn(what, t)?.to_vec1())
}

/// Mirrors the parameters of `store` in a flat vector updated by a flat Adam (whose moments a
/// checkpoint can save and restore exactly).
pub(crate) struct FlatOptimizer {
    pub(crate) params: ParamStore,
    pub(crate) adam: Adam,
    flat: Vec<f32>,
    /// Ranges of the flat vector whose gradients are zeroed (`frozen_layers`).
    frozen: Vec<(usize, usize)>,
}

impl FlatOptimizer {
    pub(crate) fn new(params: ParamStore, lr: f64) -> Result<Self> {
        let n = params.num_scalars();
        let adam = nn("building Adam", Adam::with_lr(n, lr))?;
        Ok(Self { params, adam, flat: vec![0.0; n], frozen: Vec::new() })
    }

    /// Freezes the parameters of the layers `names` (`pi.K` or the whole `pi`) that belong to
    /// this store; returns the names it did not hold.
    pub(crate) fn freeze<'n>(&mut self, names: &'n [String]) -> Vec<&'n String> {
        let mut left = Vec::new();
        for name in names {
            let mut offset = 0;
            let mut found = false;
            for (var_name, var) in self.params.iter() {
                let len = var.elem_count();
                let layer = var_name.rsplit_once('.').map_or(var_name, |(layer, _)| layer);
                if var_name == name.as_str() || layer == name.as_str() || var_name.starts_with(&format!("{name}.")) {
                    self.frozen.push((offset, offset + len));
                    found = true;
                }
                offset += len;
            }
            if !found {
                left.push(name);
            }
        }
        left
    }

    /// Clips (if `max_norm > 0`) and applies the gradients in `grads`; returns the norm before clipping.
    pub(crate) fn step(&mut self, grads: &GradStore, max_norm: f64) -> Result<f64> {
        let mut g: Vec<f32> = to_host("flattening gradients", flatten_grads(grads, &self.params))?;
        for &(start, end) in &self.frozen {
            g[start..end].fill(0.0);
        }
        let norm = if max_norm > 0.0 {
            nn("clipping gradients", fast::clip_grad_norm(&mut g, max_norm))?
        } else {
            fast::grad_norm(&g)
        };
        let current: Vec<f32> = to_host("flattening parameters", flatten_params(&self.params))?;
        self.flat.copy_from_slice(&current);
        nn("Adam step", self.adam.step(&mut self.flat, &g))?;
        let t = nn("writing parameters", Tensor::from_slice(&self.flat, self.flat.len(), self.params.device()))?;
        nn("writing parameters", unflatten_into(&self.params, &t))?;
        Ok(norm)
    }
}

/// The value regression on the host: a [`fast::FastMlp`] copy of V(s) trained with a flat Adam
/// (no autograd graph; the full-batch steps dominate REINFORCE's time otherwise), written back
/// into the parameter store after each fit.
pub(crate) struct ValueFit {
    pub(crate) net: fast::FastMlp,
    pub(crate) frozen: crate::nets::critic::FrozenLayers,
    pub(crate) adam: Adam,
    grads: Vec<f32>,
    grad_out: Vec<f32>,
    workspace: Option<fast::Workspace>,
}

impl ValueFit {
    pub(crate) fn new(value: &ValueNet, lr: f64) -> Result<Self> {
        let net = value.to_fast()?;
        let n = net.num_params();
        let adam = nn("building Adam", Adam::with_lr(n, lr))?;
        let frozen = crate::nets::critic::FrozenLayers::default();
        Ok(Self { net, frozen, adam, grads: vec![0.0; n], grad_out: Vec::new(), workspace: None })
    }

    /// `steps` full-batch Adam steps on mean((V(s) − target)²); returns the loss before the last step.
    pub(crate) fn fit(
        &mut self,
        obs: &[f32],
        targets: &[f32],
        steps: usize,
        max_norm: f64,
        at_step: u64,
    ) -> Result<f64> {
        let b = targets.len();
        if self.workspace.as_ref().is_none_or(|w| w.max_batch() < b) {
            self.workspace = Some(nn("value workspace", self.net.workspace(b))?);
        }
        let Some(ws) = self.workspace.as_mut() else { return Ok(0.0) };
        self.grad_out.resize(b, 0.0);
        let mut loss = 0.0f64;
        for _ in 0..steps {
            let pred = nn("value forward pass", self.net.forward_ws(obs, b, ws))?;
            loss = 0.0;
            for t in 0..b {
                let d = pred[t] - targets[t];
                loss += f64::from(d) * f64::from(d);
                self.grad_out[t] = 2.0 * d / b as f32;
            }
            loss /= b as f64;
            crate::harness::check_finite("value loss", loss, at_step)?;
            nn("value backward pass", self.net.backward(ws, &self.grad_out, &mut self.grads, None))?;
            self.frozen.zero(0, &mut self.grads);
            if max_norm > 0.0 {
                nn("clipping gradients", fast::clip_grad_norm(&mut self.grads, max_norm))?;
            }
            nn("Adam step", self.adam.step(self.net.params_mut(), &self.grads))?;
        }
        Ok(loss)
    }
}

/// Writes the Adam moments of `policy` and `value` into the checkpoint `dir`'s [`OPTIMIZER_DIR`]
/// (its metadata names the algorithm, env and step).
pub(crate) fn save_optimizers(
    dir: &Path,
    (algo, env_id, step): (&str, &str, u64),
    policy: &FlatOptimizer,
    value: Option<&ValueFit>,
) -> Result<()> {
    let mut store = ParamStore::cpu();
    let mut put = |name: &str, values: &[f32]| -> Result<()> {
        let t = nn("optimiser state", Tensor::from_slice(values, values.len(), &deeprl_nn::candle_core::Device::Cpu))?;
        nn("optimiser state", store.insert(name, &t)).map(|_| ())
    };
    let (m, v) = policy.adam.moments();
    put("pi.m", m)?;
    put("pi.v", v)?;
    if let Some(opt) = value {
        let (m, v) = opt.adam.moments();
        put("vf.m", m)?;
        put("vf.v", v)?;
    }
    let meta = CheckpointMeta::new(algo, env_id, step, "");
    nn("saving the optimiser state", save_checkpoint(&dir.join(OPTIMIZER_DIR), &store, &meta))
}

/// Restores what [`save_optimizers`] wrote, with the Adam steps the checkpoint records.
pub(crate) fn load_optimizers(
    dir: &Path,
    policy: &mut FlatOptimizer,
    value: Option<&mut ValueFit>,
    policy_steps: u64,
    value_steps: u64,
) -> Result<()> {
    let mut store = ParamStore::cpu();
    let zeros = |n: usize| Tensor::zeros(n, deeprl_nn::candle_core::DType::F32, &deeprl_nn::candle_core::Device::Cpu);
    let np = policy.params.num_scalars();
    for name in ["pi.m", "pi.v"] {
        nn("optimiser state", store.insert(name, &nn("optimiser state", zeros(np))?))?;
    }
    if let Some(opt) = &value {
        let nv = opt.net.num_params();
        for name in ["vf.m", "vf.v"] {
            nn("optimiser state", store.insert(name, &nn("optimiser state", zeros(nv))?))?;
        }
    }
    nn("loading the optimiser state", load_checkpoint(&dir.join(OPTIMIZER_DIR), &store))?;
    let read = |name: &str| -> Result<Vec<f32>> {
        nn("optimiser state", store.require(name))?
            .as_tensor()
            .to_vec1()
            .map_err(|e| HarnessError::algorithm("optimiser state", e))
    };
    let (m, v) = (read("pi.m")?, read("pi.v")?);
    nn("restoring Adam", policy.adam.restore(&m, &v, policy_steps))?;
    if let Some(opt) = value {
        let (m, v) = (read("vf.m")?, read("vf.v")?);
        nn("restoring Adam", opt.adam.restore(&m, &v, value_steps))?;
    }
    Ok(())
}
