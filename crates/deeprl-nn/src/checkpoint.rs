//! Checkpoints: a directory with `weights.safetensors` (the named parameters) and `meta.json`
//! (what produced them, plus the size and hash of the weights file).
//!
//! Each file is written atomically (temporary file in the same directory, fsync, rename, fsync
//! of the directory), weights first and metadata last, so a crash leaves either the old or the
//! new checkpoint readable, and a weights file that does not match its metadata is detected.
//! Loading validates everything before touching the parameters: on error they are unchanged.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use candle_core::{DType, Tensor};
use safetensors::tensor::{Dtype as StDtype, SafeTensors, View};
use serde::{Deserialize, Serialize};

use crate::error::{CandleContext, NnError, Result};
use crate::params::ParamStore;

/// File name of the weights inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "weights.safetensors";
/// File name of the metadata inside a checkpoint directory.
pub const META_FILE: &str = "meta.json";
const FORMAT_VERSION: u32 = 1;

/// What a checkpoint records besides the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// Algorithm name (`"ppo"`, `"dqn"`, ...).
    pub algorithm: String,
    /// Environment id (`"CartPole-v1"`).
    pub env_id: String,
    /// Environment steps done when the checkpoint was written.
    pub step: u64,
    /// The resolved configuration, as TOML text.
    pub config: String,
    /// Observation/reward normalisation statistics, or `null`.
    pub normalization: serde_json::Value,
    /// Anything else the algorithm wants to keep (`null` if nothing).
    #[serde(default)]
    pub extra: serde_json::Value,
    /// The deeprl version that wrote the checkpoint.
    pub deeprl_version: String,
}

impl CheckpointMeta {
    /// Metadata for `algorithm` on `env_id` at `step` with the resolved `config` (TOML text);
    /// no normalisation statistics, the current deeprl version.
    pub fn new(algorithm: &str, env_id: &str, step: u64, config: &str) -> Self {
        Self {
            algorithm: algorithm.to_string(),
            env_id: env_id.to_string(),
            step,
            config: config.to_string(),
            normalization: serde_json::Value::Null,
            extra: serde_json::Value::Null,
            deeprl_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct WeightsInfo {
    file: String,
    bytes: u64,
    fnv1a64: String,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MetaFile {
    format: u32,
    meta: CheckpointMeta,
    weights: WeightsInfo,
}

/// FNV-1a, 64 bits: cheap and stable, enough to catch corruption and mismatched files.
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3))
}

fn io_err(path: &Path, source: std::io::Error) -> NnError {
    NnError::Io { path: path.display().to_string(), source }
}

fn checkpoint_err(path: &Path, reason: impl Into<String>) -> NnError {
    NnError::Checkpoint { path: path.display().to_string(), reason: reason.into() }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, fsync, rename,
/// then fsync of the directory so the rename itself is durable.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let file_name = path.file_name().ok_or_else(|| checkpoint_err(path, "not a file path"))?;
    let tmp: PathBuf = dir.join(format!(".{}.tmp-{}", file_name.to_string_lossy(), std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut file = fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()
    };
    if let Err(e) = write() {
        let _ = fs::remove_file(&tmp);
        return Err(io_err(&tmp, e));
    }
    fs::rename(&tmp, path).map_err(|e| io_err(path, e))?;
    // Directory fsync is what makes the rename durable on Linux; not all platforms allow it.
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

struct RawTensor {
    dtype: StDtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &RawTensor {
    fn dtype(&self) -> StDtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn to_raw(name: &str, t: &Tensor) -> Result<RawTensor> {
    let flat = t.flatten_all().ctx(|| format!("serialising {name:?}"))?;
    let (dtype, data) = match t.dtype() {
        DType::F32 => (StDtype::F32, flat.to_vec1::<f32>()?.iter().flat_map(|x| x.to_le_bytes()).collect()),
        DType::F64 => (StDtype::F64, flat.to_vec1::<f64>()?.iter().flat_map(|x| x.to_le_bytes()).collect()),
        DType::U32 => (StDtype::U32, flat.to_vec1::<u32>()?.iter().flat_map(|x| x.to_le_bytes()).collect()),
        DType::I64 => (StDtype::I64, flat.to_vec1::<i64>()?.iter().flat_map(|x| x.to_le_bytes()).collect()),
        other => return Err(NnError::InvalidArgument(format!("{name:?}: dtype {other:?} cannot be saved"))),
    };
    Ok(RawTensor { dtype, shape: t.dims().to_vec(), data })
}

fn st_dtype_of(d: DType) -> Option<StDtype> {
    match d {
        DType::F32 => Some(StDtype::F32),
        DType::F64 => Some(StDtype::F64),
        DType::U32 => Some(StDtype::U32),
        DType::I64 => Some(StDtype::I64),
        _ => None,
    }
}

fn from_raw(dtype: StDtype, shape: &[usize], data: &[u8], device: &candle_core::Device) -> Result<Tensor> {
    let t = match dtype {
        StDtype::F32 => {
            let v: Vec<f32> = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            Tensor::from_vec(v, shape, device)
        }
        StDtype::F64 => {
            let v: Vec<f64> = data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect();
            Tensor::from_vec(v, shape, device)
        }
        StDtype::U32 => {
            let v: Vec<u32> = data.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            Tensor::from_vec(v, shape, device)
        }
        StDtype::I64 => {
            let v: Vec<i64> = data
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect();
            Tensor::from_vec(v, shape, device)
        }
        other => return Err(NnError::InvalidArgument(format!("unsupported safetensors dtype {other:?}"))),
    };
    t.map_err(Into::into)
}

/// Serialises named tensors to safetensors bytes, with optional string metadata in the header
/// (a parameter set or a batch crossing a process boundary).
pub fn tensors_to_safetensors(
    tensors: &[(String, Tensor)],
    metadata: Option<HashMap<String, String>>,
) -> Result<Vec<u8>> {
    let raws: Vec<(String, RawTensor)> =
        tensors.iter().map(|(n, t)| Ok((n.clone(), to_raw(n, t)?))).collect::<Result<_>>()?;
    safetensors::tensor::serialize(raws.iter().map(|(n, r)| (n.as_str(), r)), metadata)
        .map_err(|e| NnError::InvalidArgument(format!("safetensors serialisation: {e}")))
}

/// Parses safetensors bytes into named tensors on `device`; `source` names the bytes in errors.
pub fn tensors_from_safetensors(
    bytes: &[u8],
    source: &Path,
    device: &candle_core::Device,
) -> Result<BTreeMap<String, Tensor>> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| checkpoint_err(source, format!("not a valid safetensors file (corrupt or truncated): {e}")))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        let t = from_raw(view.dtype(), view.shape(), view.data(), device)
            .map_err(|e| checkpoint_err(source, format!("tensor {name:?}: {e}")))?;
        out.insert(name, t);
    }
    Ok(out)
}

/// The safetensors bytes of a parameter set.
pub fn params_to_safetensors(params: &ParamStore) -> Result<Vec<u8>> {
    tensors_to_safetensors(&params.tensors(), None)
}

/// Validates safetensors `bytes` against `params` (same names, shapes and dtypes; the error lists
/// every missing, extra or mismatched tensor with both shapes) and then copies the values in.
pub fn load_params_from_safetensors(params: &ParamStore, bytes: &[u8], source: &Path) -> Result<()> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| checkpoint_err(source, format!("not a valid safetensors file (corrupt or truncated): {e}")))?;
    let mut problems = Vec::new();
    let mut names_in_file: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    names_in_file.sort();
    for (name, var) in params.iter() {
        let expected_dtype = st_dtype_of(var.dtype());
        match st.tensor(name) {
            Err(_) => problems.push(format!("tensor {name:?} missing (parameters expect shape {:?})", var.dims())),
            Ok(view) => {
                if view.shape() != var.dims() {
                    problems.push(format!(
                        "tensor {name:?} has shape {:?} in the file but {:?} in the parameters",
                        view.shape(),
                        var.dims()
                    ));
                } else if Some(view.dtype()) != expected_dtype {
                    problems.push(format!(
                        "tensor {name:?} has dtype {:?} in the file but {:?} in the parameters",
                        view.dtype(),
                        var.dtype()
                    ));
                }
            }
        }
    }
    for name in &names_in_file {
        if params.get(name).is_none() {
            let shape = st.tensor(name).map(|v| v.shape().to_vec()).unwrap_or_default();
            problems.push(format!("unexpected tensor {name:?} with shape {shape:?} (not a parameter)"));
        }
    }
    if !problems.is_empty() {
        return Err(checkpoint_err(source, problems.join("; ")));
    }
    // Everything matches: convert all first, then assign, so a failure leaves params unchanged.
    let mut values = Vec::with_capacity(params.len());
    for (name, var) in params.iter() {
        let view = st.tensor(name).map_err(|e| checkpoint_err(source, format!("tensor {name:?}: {e}")))?;
        let t = from_raw(view.dtype(), view.shape(), view.data(), var.device())
            .map_err(|e| checkpoint_err(source, format!("tensor {name:?}: {e}")))?;
        values.push((name.to_string(), var.clone(), t));
    }
    for (name, var, t) in values {
        var.set(&t).ctx(|| format!("{}: setting {name:?}", source.display()))?;
    }
    Ok(())
}

/// Saves `params` and `meta` into checkpoint directory `dir` (created if needed).
pub fn save_checkpoint(dir: &Path, params: &ParamStore, meta: &CheckpointMeta) -> Result<()> {
    save_checkpoint_bytes(dir, &params_to_safetensors(params)?, meta)
}

/// Saves named tensors (any supported dtype, kept as they are) and `meta` into checkpoint
/// directory `dir`: what [`read_checkpoint_tensors`] read, edited (weight transfer).
pub fn save_checkpoint_tensors(dir: &Path, tensors: &[(String, Tensor)], meta: &CheckpointMeta) -> Result<()> {
    save_checkpoint_bytes(dir, &tensors_to_safetensors(tensors, None)?, meta)
}

fn save_checkpoint_bytes(dir: &Path, bytes: &[u8], meta: &CheckpointMeta) -> Result<()> {
    fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let weights_path = dir.join(WEIGHTS_FILE);
    write_atomic(&weights_path, bytes)?;
    let file = MetaFile {
        format: FORMAT_VERSION,
        meta: meta.clone(),
        weights: WeightsInfo {
            file: WEIGHTS_FILE.to_string(),
            bytes: bytes.len() as u64,
            fnv1a64: format!("{:016x}", fnv1a64(bytes)),
        },
    };
    let json = serde_json::to_vec_pretty(&file)
        .map_err(|e| checkpoint_err(&dir.join(META_FILE), format!("cannot serialise metadata: {e}")))?;
    write_atomic(&dir.join(META_FILE), &json)
}

fn read_meta_file(dir: &Path) -> Result<MetaFile> {
    let path = dir.join(META_FILE);
    let text = fs::read(&path).map_err(|e| checkpoint_err(&path, format!("cannot read: {e}")))?;
    let file: MetaFile =
        serde_json::from_slice(&text).map_err(|e| checkpoint_err(&path, format!("corrupt metadata: {e}")))?;
    if file.format != FORMAT_VERSION {
        return Err(checkpoint_err(&path, format!("format {} is not the supported {FORMAT_VERSION}", file.format)));
    }
    Ok(file)
}

/// Reads only the metadata of the checkpoint in `dir` (to build the right algorithm first).
pub fn read_checkpoint_meta(dir: &Path) -> Result<CheckpointMeta> {
    Ok(read_meta_file(dir)?.meta)
}

/// Loads the checkpoint in `dir` into `params` (which must have exactly the saved names, shapes
/// and dtypes) and returns its metadata. Errors name the file and, for tensor mismatches, the
/// tensor and both shapes; on error `params` is unchanged.
pub fn load_checkpoint(dir: &Path, params: &ParamStore) -> Result<CheckpointMeta> {
    let (meta, bytes, weights_path) = read_checked_weights(dir)?;
    load_params_from_safetensors(params, &bytes, &weights_path)?;
    Ok(meta)
}

/// Every tensor of the checkpoint in `dir` by name, with its metadata, after the same size and
/// hash checks as [`load_checkpoint`] (for tools that edit checkpoints: weight transfer).
pub fn read_checkpoint_tensors(dir: &Path) -> Result<(CheckpointMeta, BTreeMap<String, Tensor>)> {
    let (meta, bytes, weights_path) = read_checked_weights(dir)?;
    let tensors = tensors_from_safetensors(&bytes, &weights_path, &candle_core::Device::Cpu)?;
    Ok((meta, tensors))
}

/// The metadata, the weights file's bytes (size and hash checked against the metadata) and its path.
fn read_checked_weights(dir: &Path) -> Result<(CheckpointMeta, Vec<u8>, PathBuf)> {
    let meta = read_meta_file(dir)?;
    let weights_path = dir.join(&meta.weights.file);
    let bytes = fs::read(&weights_path).map_err(|e| checkpoint_err(&weights_path, format!("cannot read: {e}")))?;
    if bytes.len() as u64 != meta.weights.bytes {
        return Err(checkpoint_err(
            &weights_path,
            format!("{} bytes, but {META_FILE} records {} (truncated or replaced)", bytes.len(), meta.weights.bytes),
        ));
    }
    let hash = format!("{:016x}", fnv1a64(&bytes));
    if hash != meta.weights.fnv1a64 {
        return Err(checkpoint_err(
            &weights_path,
            format!("content hash {hash} differs from {} recorded in {META_FILE} (corrupt)", meta.weights.fnv1a64),
        ));
    }
    Ok((meta.meta, bytes, weights_path))
}
