//! Checkpoints: round trip, and each failure mode's error text.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::checkpoint::{META_FILE, WEIGHTS_FILE, load_params_from_safetensors, params_to_safetensors};
use deeprl_nn::{
    CheckpointMeta, MlpConfig, ParamStore, flatten_params, load_checkpoint, read_checkpoint_meta, save_checkpoint,
};

/// A fresh, empty directory under the system temp dir, unique per test and process.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-nn-ckpt-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn net_store(seed: u64) -> ParamStore {
    let mut store = ParamStore::cpu();
    MlpConfig::new(3, &[4], 2).build(&mut store, "pi", &mut rng_from_seed(seed)).unwrap();
    store
}

fn meta() -> CheckpointMeta {
    let mut meta = CheckpointMeta::new("ppo", "CartPole-v1", 12_345, "lr = 0.0003\nn_steps = 32\n");
    meta.normalization = serde_json::json!({ "obs_mean": [0.1, -0.2], "count": 10 });
    meta
}

fn flat(s: &ParamStore) -> Vec<f32> {
    flatten_params(s).unwrap().to_vec1().unwrap()
}

#[test]
fn round_trip_restores_values_and_metadata() {
    let dir = scratch("roundtrip").join("nested");
    let saved = net_store(1);
    save_checkpoint(&dir, &saved, &meta()).unwrap();
    let loaded = net_store(2);
    assert_ne!(flat(&loaded), flat(&saved));
    let m = load_checkpoint(&dir, &loaded).unwrap();
    assert_eq!(flat(&loaded), flat(&saved));
    assert_eq!(m, meta());
    assert_eq!(m.deeprl_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(read_checkpoint_meta(&dir).unwrap().step, 12_345);
    // Overwriting in place works and leaves no temporary files behind.
    save_checkpoint(&dir, &loaded, &meta()).unwrap();
    let mut names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, [META_FILE, WEIGHTS_FILE]);
    std::fs::remove_dir_all(dir.parent().unwrap()).unwrap();
}

fn saved_checkpoint(name: &str) -> PathBuf {
    let dir = scratch(name);
    save_checkpoint(&dir, &net_store(1), &meta()).unwrap();
    dir
}

#[test]
fn missing_checkpoint_names_the_file() {
    let dir = scratch("missing");
    let err = load_checkpoint(&dir.join("nope"), &net_store(1)).unwrap_err().to_string();
    assert!(err.contains("nope/meta.json") && err.contains("cannot read"), "{err}");
    let dir = saved_checkpoint("missing-weights");
    std::fs::remove_file(dir.join(WEIGHTS_FILE)).unwrap();
    let err = load_checkpoint(&dir, &net_store(1)).unwrap_err().to_string();
    assert!(err.contains(WEIGHTS_FILE) && err.contains("cannot read"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn truncated_weights_are_rejected_and_params_left_unchanged() {
    let dir = saved_checkpoint("truncated");
    let path = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
    let target = net_store(2);
    let before = flat(&target);
    let err = load_checkpoint(&dir, &target).unwrap_err().to_string();
    assert!(err.contains(WEIGHTS_FILE) && err.contains("truncated"), "{err}");
    assert_eq!(flat(&target), before);
    // The safetensors layer rejects truncated bytes on its own, naming the source.
    let err = load_params_from_safetensors(&target, &bytes[..bytes.len() - 10], &path).unwrap_err().to_string();
    assert!(err.contains(WEIGHTS_FILE) && err.contains("corrupt or truncated"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn corrupted_bytes_are_detected() {
    let dir = saved_checkpoint("corrupt");
    let path = dir.join(WEIGHTS_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40; // a flipped bit in the tensor data: same length, different content
    std::fs::write(&path, &bytes).unwrap();
    let err = load_checkpoint(&dir, &net_store(2)).unwrap_err().to_string();
    assert!(err.contains(WEIGHTS_FILE) && err.contains("corrupt"), "{err}");
    // Garbage in the header is not valid safetensors.
    let mut bad_header = std::fs::read(&path).unwrap();
    bad_header[8] = b'x'; // the header's opening brace
    let err = load_params_from_safetensors(&net_store(2), &bad_header, &path).unwrap_err().to_string();
    assert!(err.contains("not a valid safetensors file"), "{err}");
    // A corrupt meta.json names that file.
    std::fs::write(dir.join(META_FILE), b"{\"format\": 1, ").unwrap();
    let err = load_checkpoint(&dir, &net_store(2)).unwrap_err().to_string();
    assert!(err.contains(META_FILE) && err.contains("corrupt metadata"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_extra_and_reshaped_tensors_are_named_with_both_shapes() {
    let saved = net_store(1);
    let bytes = params_to_safetensors(&saved).unwrap();
    let source = PathBuf::from("ckpt/weights.safetensors");

    // Missing: the target has a parameter the file lacks.
    let mut more = net_store(2);
    more.insert("log_std", &Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap()).unwrap();
    let err = load_params_from_safetensors(&more, &bytes, &source).unwrap_err().to_string();
    assert!(err.contains("ckpt/weights.safetensors") && err.contains("\"log_std\" missing"), "{err}");

    // Extra: the file has a tensor the target lacks.
    let fewer = saved.subset("pi.0");
    let err = load_params_from_safetensors(&fewer, &bytes, &source).unwrap_err().to_string();
    assert!(err.contains("unexpected tensor \"pi.1.weight\" with shape [2, 4]"), "{err}");

    // Different shape: a wider hidden layer.
    let mut wide = ParamStore::cpu();
    MlpConfig::new(3, &[5], 2).build(&mut wide, "pi", &mut rng_from_seed(0)).unwrap();
    let err = load_params_from_safetensors(&wide, &bytes, &source).unwrap_err().to_string();
    assert!(err.contains("\"pi.0.weight\" has shape [4, 3] in the file but [5, 3] in the parameters"), "{err}");

    // Different dtype.
    let mut f64s = ParamStore::new(DType::F64, Device::Cpu);
    MlpConfig::new(3, &[4], 2).build(&mut f64s, "pi", &mut rng_from_seed(0)).unwrap();
    let err = load_params_from_safetensors(&f64s, &bytes, &source).unwrap_err().to_string();
    assert!(err.contains("\"pi.0.bias\" has dtype F32 in the file but F64"), "{err}");
}

#[test]
fn unknown_metadata_keys_are_rejected() {
    let dir = saved_checkpoint("unknown-key");
    let path = dir.join(META_FILE);
    let text = std::fs::read_to_string(&path).unwrap().replacen("\"algorithm\"", "\"surprise\": 1, \"algorithm\"", 1);
    std::fs::write(&path, text).unwrap();
    let err = read_checkpoint_meta(&dir).unwrap_err().to_string();
    assert!(err.contains("surprise"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
