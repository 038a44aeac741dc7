//! A named, ordered set of trainable parameters.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var};
use deeprl_core::seeding::DeepRng;

use crate::error::{CandleContext, NnError, Result};
use crate::init::{Init, weight_and_bias_f64};

/// Named trainable parameters (candle [`Var`]s), iterated in name order so that flattening,
/// optimiser state and checkpoints are deterministic.
///
/// Networks register their weights here under a prefix (`"pi.0.weight"`, ...). Cloning a
/// `ParamStore` shares the underlying variables; [`ParamStore::deep_clone`] copies them.
#[derive(Clone, Debug)]
pub struct ParamStore {
    vars: BTreeMap<String, Var>,
    dtype: DType,
    device: Device,
}

impl Default for ParamStore {
    fn default() -> Self {
        Self::cpu()
    }
}

impl ParamStore {
    /// An empty f32 store on the CPU.
    pub fn cpu() -> Self {
        Self::new(DType::F32, Device::Cpu)
    }

    /// An empty store whose parameters will have `dtype` and live on `device`.
    pub fn new(dtype: DType, device: Device) -> Self {
        Self { vars: BTreeMap::new(), dtype, device }
    }

    /// The dtype of new parameters.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// The device of the parameters.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Registers `value` (converted to the store's dtype and device) as parameter `name`.
    pub fn insert(&mut self, name: &str, value: &Tensor) -> Result<Var> {
        if self.vars.contains_key(name) {
            return Err(NnError::InvalidArgument(format!("parameter {name:?} is already registered")));
        }
        let var = value
            .to_dtype(self.dtype)
            .and_then(|t| t.to_device(&self.device))
            .and_then(|t| Var::from_tensor(&t))
            .ctx(|| format!("registering parameter {name:?}"))?;
        self.vars.insert(name.to_string(), var.clone());
        Ok(var)
    }

    /// Registers parameter `name` of `shape` from f64 values.
    pub fn insert_f64(&mut self, name: &str, shape: &[usize], values: Vec<f64>) -> Result<Var> {
        let tensor = Tensor::from_vec(values, shape, &Device::Cpu).ctx(|| format!("building parameter {name:?}"))?;
        self.insert(name, &tensor)
    }

    /// Registers `{prefix}.weight` (shape `[out, in, ...]`) and, if `with_bias`, `{prefix}.bias`
    /// (shape `[out]`), initialised by `init` from `rng`.
    pub fn weight_and_bias(
        &mut self,
        prefix: &str,
        shape: &[usize],
        init: Init,
        with_bias: bool,
        rng: &mut DeepRng,
    ) -> Result<(Var, Option<Var>)> {
        let (weight, bias) = weight_and_bias_f64(rng, shape, init)?;
        let w = self.insert_f64(&format!("{prefix}.weight"), shape, weight)?;
        let b = if with_bias { Some(self.insert_f64(&format!("{prefix}.bias"), &shape[..1], bias)?) } else { None };
        Ok((w, b))
    }

    /// The parameter called `name`.
    pub fn get(&self, name: &str) -> Option<&Var> {
        self.vars.get(name)
    }

    /// The parameter called `name`, or an error naming it.
    pub fn require(&self, name: &str) -> Result<&Var> {
        self.vars.get(name).ok_or_else(|| NnError::ParamMismatch(format!("no parameter named {name:?}")))
    }

    /// `(name, var)` pairs in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Var)> {
        self.vars.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// Parameter names in order.
    pub fn names(&self) -> Vec<String> {
        self.vars.keys().cloned().collect()
    }

    /// All variables in name order (what an optimiser takes).
    pub fn vars(&self) -> Vec<Var> {
        self.vars.values().cloned().collect()
    }

    /// Number of parameter tensors.
    pub fn len(&self) -> usize {
        self.vars.len()
    }

    /// Whether no parameter is registered.
    pub fn is_empty(&self) -> bool {
        self.vars.is_empty()
    }

    /// Total number of scalar parameters.
    pub fn num_scalars(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// The parameters whose names start with `prefix` (sharing the same variables), e.g. only the
    /// actor's for a separate optimiser.
    pub fn subset(&self, prefix: &str) -> ParamStore {
        let vars =
            self.vars.iter().filter(|(k, _)| k.starts_with(prefix)).map(|(k, v)| (k.clone(), v.clone())).collect();
        ParamStore { vars, dtype: self.dtype, device: self.device.clone() }
    }

    /// Adds every parameter of `other` (sharing its variables); names must not collide.
    pub fn extend(&mut self, other: &ParamStore) -> Result<()> {
        for (name, var) in other.iter() {
            if self.vars.contains_key(name) {
                return Err(NnError::InvalidArgument(format!("parameter {name:?} is already registered")));
            }
            self.vars.insert(name.to_string(), var.clone());
        }
        Ok(())
    }

    /// An independent copy: new variables holding the same values (for target networks).
    pub fn deep_clone(&self) -> Result<ParamStore> {
        let mut vars = BTreeMap::new();
        for (name, var) in &self.vars {
            let copy = var.as_tensor().copy().and_then(|t| Var::from_tensor(&t)).ctx(|| format!("copying {name:?}"))?;
            vars.insert(name.clone(), copy);
        }
        Ok(ParamStore { vars, dtype: self.dtype, device: self.device.clone() })
    }

    /// Detached `(name, tensor)` snapshots of the current values, in name order.
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        self.vars.iter().map(|(k, v)| (k.clone(), v.as_detached_tensor())).collect()
    }

    /// Checks that `other` has exactly the same names, shapes and dtypes; the error lists every
    /// difference.
    pub fn check_same_layout(&self, other: &ParamStore) -> Result<()> {
        let mut problems = Vec::new();
        for (name, var) in &self.vars {
            match other.vars.get(name) {
                None => problems.push(format!("{name:?} missing from the other set")),
                Some(o) if o.shape() != var.shape() || o.dtype() != var.dtype() => problems.push(format!(
                    "{name:?}: {:?} {:?} vs {:?} {:?}",
                    var.dims(),
                    var.dtype(),
                    o.dims(),
                    o.dtype()
                )),
                Some(_) => {}
            }
        }
        for name in other.vars.keys() {
            if !self.vars.contains_key(name) {
                problems.push(format!("{name:?} only in the other set"));
            }
        }
        if problems.is_empty() { Ok(()) } else { Err(NnError::ParamMismatch(problems.join("; "))) }
    }
}
