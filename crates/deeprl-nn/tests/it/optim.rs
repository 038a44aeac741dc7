//! Optimisers, schedules, clipping, target updates and flattening against hand-computed values.

use candle_core::{DType, Device, Tensor};
use deeprl_nn::optim::VaryingSchedule;
use deeprl_nn::{
    Adam, AdamConfig, Optimizer, ParamStore, RmsProp, Schedule, Sgd, clip_grad_norm, flatten_grads, flatten_params,
    grad_norm, hard_update, polyak_update, unflatten_into,
};

/// An f64 store with one parameter θ = [1, −2].
fn theta_store() -> ParamStore {
    let mut store = ParamStore::new(DType::F64, Device::Cpu);
    store.insert_f64("theta", &[2], vec![1.0, -2.0]).unwrap();
    store
}

fn theta(store: &ParamStore) -> Vec<f64> {
    store.get("theta").unwrap().as_tensor().to_vec1::<f64>().unwrap()
}

/// Two steps on L = ½‖θ‖² (so g = θ), returning θ after each step.
fn two_steps(store: &ParamStore, opt: &mut dyn Optimizer) -> [Vec<f64>; 2] {
    let mut out = [Vec::new(), Vec::new()];
    for slot in &mut out {
        let var = store.get("theta").unwrap();
        let loss = (var.as_tensor().sqr().unwrap().sum_all().unwrap() * 0.5).unwrap();
        opt.backward_step(&loss).unwrap();
        *slot = theta(store);
    }
    out
}

fn assert_close(actual: &[f64], expected: &[f64], tol: f64, what: &str) {
    assert_eq!(actual.len(), expected.len(), "{what}");
    for (a, e) in actual.iter().zip(expected) {
        assert!((a - e).abs() < tol, "{what}: {actual:?} vs {expected:?}");
    }
}

#[test]
fn adam_two_steps_match_hand_computation() {
    let store = theta_store();
    let mut adam = Adam::new(&store, AdamConfig { lr: 0.1, ..AdamConfig::default() }).unwrap();
    let [s1, s2] = two_steps(&store, &mut adam);
    // Step 1: m̂ = g, v̂ = g², θ −= 0.1·g/(|g| + 1e-8).
    assert_close(&s1, &[1.0 - 0.1 / (1.0 + 1e-8), -2.0 + 0.1 * 2.0 / (2.0 + 1e-8)], 1e-12, "adam step 1");
    // Step 2 (g = θ₁): m = [0.18, −0.37]/0.19, v = [0.001809, 0.007606]/0.001999 before the sqrt.
    let m_hat = [0.18 / 0.19, -0.37 / 0.19];
    let v_hat: [f64; 2] = [0.001809 / 0.001999, 0.007606 / 0.001999];
    let expected: Vec<f64> = (0..2).map(|i| s1[i] - 0.1 * m_hat[i] / (v_hat[i].sqrt() + 1e-8)).collect();
    assert_close(&s2, &expected, 1e-6, "adam step 2 formula");
    assert_close(&s2, &[0.800_412_229_712_338_2, -1.800_166_486_621_092_7], 1e-6, "adam step 2");
}

#[test]
fn adam_weight_decay_is_an_l2_gradient_term() {
    let store = theta_store();
    let config = AdamConfig { lr: 0.1, weight_decay: 0.5, ..AdamConfig::default() };
    let mut adam = Adam::new(&store, config).unwrap();
    let [s1, _] = two_steps(&store, &mut adam);
    // g' = g + 0.5θ = 1.5θ; the first Adam step is still lr·sign(g').
    assert_close(&s1, &[1.0 - 0.1 * 1.5 / (1.5 + 1e-8), -2.0 + 0.1 * 3.0 / (3.0 + 1e-8)], 1e-12, "adam wd");
}

#[test]
fn sgd_with_and_without_momentum_match_hand_computation() {
    let store = theta_store();
    let mut sgd = Sgd::new(&store, 0.1, 0.0, false).unwrap();
    let [s1, s2] = two_steps(&store, &mut sgd);
    assert_close(&s1, &[0.9, -1.8], 1e-12, "sgd 1");
    assert_close(&s2, &[0.81, -1.62], 1e-12, "sgd 2");

    let store = theta_store();
    let mut sgd = Sgd::new(&store, 0.1, 0.9, false).unwrap();
    let [s1, s2] = two_steps(&store, &mut sgd);
    // b₁ = g₁ = [1, −2]; b₂ = 0.9 b₁ + g₂ = [1.8, −3.6].
    assert_close(&s1, &[0.9, -1.8], 1e-12, "momentum 1");
    assert_close(&s2, &[0.72, -1.44], 1e-12, "momentum 2");
}

#[test]
fn rmsprop_two_steps_match_hand_computation() {
    let store = theta_store();
    let mut rms = RmsProp::new(&store, 0.01, 0.99, 1e-8, 0.0).unwrap();
    let [s1, s2] = two_steps(&store, &mut rms);
    // v₁ = 0.01 g² → √v₁ = [0.1, 0.2]: θ −= 0.01·g/(√v + ε) = 0.1 sign(g).
    assert_close(&s1, &[1.0 - 0.01 / (0.1 + 1e-8), -2.0 + 0.02 / (0.2 + 1e-8)], 1e-12, "rms 1");
    // v₂ = 0.99 v₁ + 0.01 θ₁² = [0.0180, 0.0757].
    let expected = [s1[0] - 0.01 * s1[0] / (0.0180f64.sqrt() + 1e-8), s1[1] - 0.01 * s1[1] / (0.0757f64.sqrt() + 1e-8)];
    assert_close(&s2, &expected, 1e-9, "rms 2 formula");
    assert_close(&s2, &[0.832_917_975_265_059_2, -1.830_943_332_817_284_6], 1e-9, "rms 2");
}

#[test]
fn learning_rate_can_be_set_and_read() {
    let store = theta_store();
    let mut adam = Adam::with_lr(&store, 3e-4).unwrap();
    assert_eq!(adam.learning_rate(), 3e-4);
    adam.set_learning_rate(0.0);
    let [s1, _] = two_steps(&store, &mut adam);
    assert_eq!(s1, vec![1.0, -2.0], "lr 0 must not move the parameters");
    assert!(Adam::with_lr(&store, f64::NAN).is_err());
    assert!(Sgd::new(&store, 0.1, 1.5, false).is_err());
}

#[test]
fn optimisers_skip_parameters_without_gradient() {
    let mut store = theta_store();
    store.insert_f64("unused", &[1], vec![5.0]).unwrap();
    let mut adam = Adam::with_lr(&store, 0.1).unwrap();
    two_steps(&store, &mut adam);
    assert_eq!(store.get("unused").unwrap().as_tensor().to_vec1::<f64>().unwrap(), vec![5.0]);
}

#[test]
fn schedules_give_their_closed_form_values() {
    let lin = Schedule::linear(1e-3, 0.0);
    assert_eq!(lin.value(0.0), 1e-3);
    assert!((lin.value(0.25) - 7.5e-4).abs() < 1e-15);
    assert_eq!(lin.value(1.0), 0.0);
    assert_eq!(lin.value(2.0), 0.0, "fraction is clamped");
    let cos = Schedule::cosine(1.0, 0.0);
    assert!((cos.value(0.5) - 0.5).abs() < 1e-15);
    assert!((cos.value(0.25) - 0.5 * (1.0 + std::f64::consts::FRAC_1_SQRT_2)).abs() < 1e-15);
    assert!(cos.value(1.0).abs() < 1e-15);
    assert_eq!(Schedule::constant(0.2).value(0.7), 0.2);
}

#[test]
fn schedules_deserialise_from_numbers_and_tables_and_reject_unknown_keys() {
    #[derive(Debug, serde::Deserialize, serde::Serialize)]
    struct Cfg {
        lr: Schedule,
        clip: Schedule,
    }
    let cfg: Cfg = toml::from_str("lr = 3e-4\nclip = { kind = \"linear\", start = 0.2, end = 0.0 }").unwrap();
    assert_eq!(cfg.lr, Schedule::Constant(3e-4));
    assert_eq!(cfg.clip, Schedule::Varying(VaryingSchedule::Linear { start: 0.2, end: 0.0 }));
    let int: Cfg = toml::from_str("lr = 1\nclip = { kind = \"cosine\", start = 1, end = 0 }").unwrap();
    assert_eq!(int.lr.value(0.3), 1.0);
    let text = toml::to_string(&cfg).unwrap();
    let back: Cfg = toml::from_str(&text).unwrap();
    assert_eq!(back.clip, cfg.clip);
    let err = toml::from_str::<Cfg>("lr = 1\nclip = { kind = \"linear\", start = 1, end = 0, stop = 2 }").unwrap_err();
    assert!(err.to_string().contains("stop"), "{err}");
    let err = toml::from_str::<Cfg>("lr = 1\nclip = { kind = \"step\", start = 1 }").unwrap_err();
    assert!(err.to_string().contains("step"), "{err}");
}

fn two_param_store_and_grads() -> (ParamStore, candle_core::backprop::GradStore) {
    let mut store = ParamStore::cpu();
    store.insert_f64("a", &[2], vec![0.0, 0.0]).unwrap();
    store.insert_f64("b", &[1], vec![0.0]).unwrap();
    // L = 3a₀ + 4a₁ + 12b → ∇ = [3, 4], [12], norm 13.
    let c_a = Tensor::new(&[3f32, 4.0], &Device::Cpu).unwrap();
    let c_b = Tensor::new(&[12f32], &Device::Cpu).unwrap();
    let a = store.get("a").unwrap().as_tensor();
    let b = store.get("b").unwrap().as_tensor();
    let loss = ((a * &c_a).unwrap().sum_all().unwrap() + (b * &c_b).unwrap().sum_all().unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    (store, grads)
}

#[test]
fn clipping_scales_the_global_norm_to_the_max_and_returns_the_old_norm() {
    let (store, mut grads) = two_param_store_and_grads();
    let before = clip_grad_norm(&mut grads, &store, 6.5).unwrap();
    assert!((before - 13.0).abs() < 1e-6);
    assert!((grad_norm(&grads, &store).unwrap() - 6.5).abs() < 1e-6);
    let flat = flatten_grads(&grads, &store).unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(flat, vec![1.5, 2.0, 6.0]);
    // Below the max nothing changes.
    let again = clip_grad_norm(&mut grads, &store, 100.0).unwrap();
    assert!((again - 6.5).abs() < 1e-6);
    assert_eq!(flatten_grads(&grads, &store).unwrap().to_vec1::<f32>().unwrap(), vec![1.5, 2.0, 6.0]);
    assert!(clip_grad_norm(&mut grads, &store, 0.0).is_err());
}

fn store_with(values: [f32; 3]) -> ParamStore {
    let mut s = ParamStore::cpu();
    s.insert("x.weight", &Tensor::new(&values[..2], &Device::Cpu).unwrap()).unwrap();
    s.insert("x.bias", &Tensor::new(&values[2..], &Device::Cpu).unwrap()).unwrap();
    s
}

#[test]
fn polyak_with_tau_one_is_a_hard_copy_and_tau_mixes_linearly() {
    let source = store_with([0.1, -0.3, 7.7]);
    let hard = store_with([5.0, 6.0, 7.0]);
    let soft = store_with([5.0, 6.0, 7.0]);
    hard_update(&hard, &source).unwrap();
    polyak_update(&soft, &source, 1.0).unwrap();
    let flat = |s: &ParamStore| flatten_params(s).unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(flat(&hard), flat(&source));
    assert_eq!(flat(&soft), flat(&source));

    let mixed = store_with([1.0, 2.0, 3.0]);
    let source = store_with([3.0, 6.0, -1.0]);
    polyak_update(&mixed, &source, 0.25).unwrap();
    // flatten order is by name: x.bias, then x.weight.
    assert_eq!(flat(&mixed), vec![2.0, 1.5, 3.0]);
    assert!(polyak_update(&mixed, &source, 1.5).is_err());
}

#[test]
fn target_updates_reject_mismatched_sets() {
    let a = store_with([1.0, 2.0, 3.0]);
    let mut b = ParamStore::cpu();
    b.insert("x.weight", &Tensor::new(&[1f32, 2.0, 3.0], &Device::Cpu).unwrap()).unwrap();
    b.insert("y.bias", &Tensor::new(&[1f32], &Device::Cpu).unwrap()).unwrap();
    let err = hard_update(&a, &b).unwrap_err().to_string();
    assert!(err.contains("\"x.bias\" missing"), "{err}");
    assert!(err.contains("\"x.weight\": [2]"), "{err}");
    assert!(err.contains("\"y.bias\" only in the other set"), "{err}");
}

#[test]
fn flatten_unflatten_round_trip() {
    let store = store_with([1.0, 2.0, 3.0]);
    let flat = flatten_params(&store).unwrap();
    assert_eq!(flat.to_vec1::<f32>().unwrap(), vec![3.0, 1.0, 2.0]);
    let other = store.deep_clone().unwrap();
    let shifted = (&flat + 10.0).unwrap();
    unflatten_into(&other, &shifted).unwrap();
    assert_eq!(flatten_params(&other).unwrap().to_vec1::<f32>().unwrap(), vec![13.0, 11.0, 12.0]);
    assert_eq!(
        flatten_params(&store).unwrap().to_vec1::<f32>().unwrap(),
        vec![3.0, 1.0, 2.0],
        "deep clone is independent"
    );
    unflatten_into(&other, &flat).unwrap();
    assert_eq!(flatten_params(&other).unwrap().to_vec1::<f32>().unwrap(), flat.to_vec1::<f32>().unwrap());
    let err = unflatten_into(&other, &Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap()).unwrap_err();
    assert!(err.to_string().contains("need [3]"), "{err}");
}

#[test]
fn adam_f32_fast_path_agrees_with_the_f64_tensor_path() {
    // f32 CPU parameters take the fused host loop; f64 ones the tensor ops. Same steps, with L2.
    let config = AdamConfig { lr: 0.05, weight_decay: 0.1, ..AdamConfig::default() };
    let run = |dtype: DType| {
        let mut store = ParamStore::new(dtype, Device::Cpu);
        store.insert_f64("theta", &[3], vec![0.7, -1.3, 2.2]).unwrap();
        let mut adam = Adam::new(&store, config).unwrap();
        let c = Tensor::new(&[0.5f64, -2.0, 1.0], &Device::Cpu).unwrap().to_dtype(dtype).unwrap();
        for _ in 0..3 {
            let t = store.get("theta").unwrap().as_tensor();
            // L = Σ c θ³ / 3 → g = c θ²: gradients change every step.
            let loss = ((t.powf(3.0).unwrap() * &c).unwrap().sum_all().unwrap() / 3.0).unwrap();
            adam.backward_step(&loss).unwrap();
        }
        store.get("theta").unwrap().as_tensor().to_dtype(DType::F64).unwrap().to_vec1::<f64>().unwrap()
    };
    let (a, b) = (run(DType::F32), run(DType::F64));
    assert_close(&a, &b, 1e-5, "f32 host Adam vs f64 tensor Adam");
    assert!((a[0] - 0.7).abs() > 0.1, "the parameters moved: {a:?}");
}
