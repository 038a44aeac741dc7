//! Forward transfer of weights between checkpoints (notes §15.1): a freshly initialised agent's
//! checkpoint takes every learned tensor of a source checkpoint that fits it.
//!
//! The rule is by name and shape, so it works for every algorithm without knowing its networks:
//! a tensor is copied when the target has one of the same name and shape; a layer whose shape
//! differs (the first layer when the observation size changed, the head when the action space
//! did) keeps its fresh initialisation, and so does any layer the caller names. Optimiser state
//! (any name part holding `adam` or `rmsprop`) is never copied: fine-tuning is a new
//! optimisation problem, and stale second moments would scale its first steps wrongly. Datasets
//! stored in a checkpoint (`data.*`, PETS) are the target's own. Normalisation statistics in the
//! metadata come along when their layout matches, since the copied layers expect inputs scaled
//! the same way.

use std::path::Path;

use serde::Serialize;
use serde_json::Value;

use crate::harness::{HarnessError, Result};

/// What [`transfer_weights`] did, tensor by tensor.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct WeightTransfer {
    /// Tensors copied from the source.
    pub copied: Vec<String>,
    /// Learned tensors left as initialised, each with the reason.
    pub fresh: Vec<(String, String)>,
    /// Whether the source's normalisation statistics were taken.
    pub normalization: bool,
}

/// Whether the checkpoint tensor `name` is optimiser state or stored data (never transferred).
fn is_optimizer_or_data(name: &str) -> bool {
    name.starts_with("data.") || name.split('.').any(|part| part.contains("adam") || part.contains("rmsprop"))
}

/// Whether `name` is `prefix` itself or lies under it (`pi.2` covers `pi.2.weight`).
fn under_prefix(name: &str, prefix: &str) -> bool {
    name == prefix || name.strip_prefix(prefix).is_some_and(|rest| rest.starts_with('.'))
}

/// Whether two JSON values have the same layout: the same keys, array lengths and kinds of
/// scalar (the numbers may differ).
fn same_layout(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Array(x), Value::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same_layout(p, q)),
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same_layout(v, w)))
        }
        (Value::Number(_), Value::Number(_)) | (Value::Bool(_), Value::Bool(_)) | (Value::Null, Value::Null) => true,
        (Value::String(_), Value::String(_)) => true,
        _ => false,
    }
}

/// Rewrites the checkpoint `target` (a fresh agent's, same algorithm) with every learned tensor
/// of the checkpoint `source` that fits it (see the module docs); names equal to or under a
/// prefix in `reinit` stay fresh. Errors, leaving `target` as it was, when nothing fits or a
/// `reinit` prefix matches no tensor of the target.
pub fn transfer_weights(source: &Path, target: &Path, reinit: &[String]) -> Result<WeightTransfer> {
    let read = |dir: &Path| {
        deeprl_nn::read_checkpoint_tensors(dir).map_err(|e| HarnessError::algorithm("reading a checkpoint", e))
    };
    let (source_meta, source_tensors) = read(source)?;
    let (mut target_meta, target_tensors) = read(target)?;
    if source_meta.algorithm != target_meta.algorithm {
        return Err(HarnessError::InvalidArgument(format!(
            "{} holds a {} checkpoint; weights transfer only between runs of one algorithm (here {})",
            source.display(),
            source_meta.algorithm,
            target_meta.algorithm
        )));
    }
    if let Some(unknown) = reinit.iter().find(|p| !target_tensors.keys().any(|name| under_prefix(name, p))) {
        let layers: Vec<&str> = target_tensors
            .keys()
            .filter(|n| !is_optimizer_or_data(n))
            .filter_map(|n| n.rsplit_once('.').map(|(layer, _)| layer))
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        return Err(HarnessError::InvalidArgument(format!(
            "--reinit {unknown}: no such tensor or layer in the {} agent (its layers: {})",
            target_meta.algorithm,
            layers.join(", ")
        )));
    }
    let mut report = WeightTransfer::default();
    let mut merged = Vec::with_capacity(target_tensors.len());
    for (name, fresh) in target_tensors {
        let mut tensor = fresh;
        if !is_optimizer_or_data(&name) {
            match source_tensors.get(&name) {
                _ if reinit.iter().any(|p| under_prefix(&name, p)) => {
                    report.fresh.push((name.clone(), "asked for (--reinit)".into()));
                }
                None => report.fresh.push((name.clone(), "not in the source".into())),
                Some(s) if s.dims() != tensor.dims() || s.dtype() != tensor.dtype() => {
                    let why = format!("shape {:?} in the source, {:?} here", s.dims(), tensor.dims());
                    report.fresh.push((name.clone(), why));
                }
                Some(s) => {
                    tensor = s.clone();
                    report.copied.push(name.clone());
                }
            }
        }
        merged.push((name, tensor));
    }
    if report.copied.is_empty() {
        let shown: Vec<String> = report.fresh.iter().take(4).map(|(n, why)| format!("{n}: {why}")).collect();
        return Err(HarnessError::InvalidArgument(format!(
            "no layer of {} fits the new agent, so there is nothing to transfer ({}); the networks must share \
             hidden sizes (the run's config.toml is the default config for this reason)",
            source.display(),
            shown.join("; ")
        )));
    }
    if !source_meta.normalization.is_null() && same_layout(&source_meta.normalization, &target_meta.normalization) {
        target_meta.normalization = source_meta.normalization;
        report.normalization = true;
    }
    deeprl_nn::save_checkpoint_tensors(target, &merged, &target_meta)
        .map_err(|e| HarnessError::algorithm("writing the transferred checkpoint", e))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_nn::CheckpointMeta;
    use deeprl_nn::candle_core::{Device, Tensor};

    fn write(dir: &Path, algo: &str, tensors: &[(&str, &[usize], f32)], normalization: Value) {
        let tensors: Vec<(String, Tensor)> = tensors
            .iter()
            .map(|(n, shape, v)| {
                let len = shape.iter().product();
                (n.to_string(), Tensor::from_vec(vec![*v; len], *shape, &Device::Cpu).unwrap())
            })
            .collect();
        let mut meta = CheckpointMeta::new(algo, "Env-v0", 0, "");
        meta.normalization = normalization;
        deeprl_nn::save_checkpoint_tensors(dir, &tensors, &meta).unwrap();
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("deeprl-transfer-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn value(dir: &Path, name: &str) -> f32 {
        let (_, t) = deeprl_nn::read_checkpoint_tensors(dir).unwrap();
        t[name].flatten_all().unwrap().to_vec1::<f32>().unwrap()[0]
    }

    #[test]
    fn fitting_layers_are_copied_and_heads_optimisers_and_reinit_layers_stay_fresh() {
        let tmp = scratch("fits");
        let (src, dst) = (tmp.join("src"), tmp.join("dst"));
        let norm = |m: f64| serde_json::json!({"obs": {"mean": [m, m], "count": 3}});
        write(
            &src,
            "ppo",
            &[
                ("pi.0.weight", &[4, 2], 1.0),
                ("pi.1.weight", &[3, 4], 1.0),
                ("vf.0.weight", &[4, 2], 1.0),
                ("adam.0.m", &[8], 1.0),
            ],
            norm(5.0),
        );
        // The target's action space is larger (head 5 x 4) and it has a layer the source lacks.
        write(
            &dst,
            "ppo",
            &[
                ("pi.0.weight", &[4, 2], 0.0),
                ("pi.1.weight", &[5, 4], 0.0),
                ("vf.0.weight", &[4, 2], 0.0),
                ("vf.1.weight", &[1, 4], 0.0),
                ("adam.0.m", &[8], 0.0),
            ],
            norm(0.0),
        );
        let report = transfer_weights(&src, &dst, &["vf.0".to_string()]).unwrap();
        assert_eq!(report.copied, vec!["pi.0.weight".to_string()]);
        let fresh: Vec<&str> = report.fresh.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(fresh, ["pi.1.weight", "vf.0.weight", "vf.1.weight"]);
        assert!(report.fresh[0].1.contains("[3, 4]"), "{:?}", report.fresh[0]);
        assert!(report.normalization);
        assert_eq!(value(&dst, "pi.0.weight"), 1.0);
        assert_eq!(value(&dst, "pi.1.weight"), 0.0);
        assert_eq!(value(&dst, "vf.0.weight"), 0.0);
        assert_eq!(value(&dst, "adam.0.m"), 0.0, "optimiser state is never transferred");
        let (meta, _) = deeprl_nn::read_checkpoint_tensors(&dst).unwrap();
        assert_eq!(meta.normalization, norm(5.0));
    }

    #[test]
    fn nothing_fitting_another_algorithm_and_unknown_layers_are_errors_that_change_nothing() {
        let tmp = scratch("refused");
        let (src, dst, dqn) = (tmp.join("src"), tmp.join("dst"), tmp.join("dqn"));
        write(&src, "ppo", &[("pi.0.weight", &[4, 2], 1.0)], Value::Null);
        write(&dst, "ppo", &[("pi.0.weight", &[4, 3], 0.0)], Value::Null);
        write(&dqn, "dqn", &[("pi.0.weight", &[4, 3], 0.0)], Value::Null);
        let before = std::fs::read(dst.join(deeprl_nn::checkpoint::WEIGHTS_FILE)).unwrap();
        let err = transfer_weights(&src, &dst, &[]).unwrap_err().to_string();
        assert!(err.contains("nothing to transfer") && err.contains("[4, 2]"), "{err}");
        let err = transfer_weights(&src, &dst, &["pi.7".to_string()]).unwrap_err().to_string();
        assert!(err.contains("--reinit pi.7") && err.contains("pi.0"), "{err}");
        let err = transfer_weights(&src, &dqn, &[]).unwrap_err().to_string();
        assert!(err.contains("one algorithm"), "{err}");
        assert_eq!(std::fs::read(dst.join(deeprl_nn::checkpoint::WEIGHTS_FILE)).unwrap(), before);
    }
}
