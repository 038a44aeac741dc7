//! Networks: shapes, parameter names, init, determinism, and gradients checked against
//! central finite differences through candle autograd.

use candle_core::{DType, Device, Tensor};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::init::standard_normal;
use deeprl_nn::{
    Activation, CnnConfig, GruEncoder, Init, Mlp, MlpConfig, ParamStore, flatten_grads, flatten_params, unflatten_into,
};

fn f64_store() -> ParamStore {
    ParamStore::new(DType::F64, Device::Cpu)
}

fn mat(t: &Tensor) -> Vec<Vec<f64>> {
    t.to_dtype(DType::F64).unwrap().to_vec2().unwrap()
}

#[test]
fn mlp_registers_named_layers_and_maps_shapes() {
    let mut store = ParamStore::cpu();
    let net = MlpConfig::new(8, &[64, 64], 4).build(&mut store, "pi", &mut rng_from_seed(0)).unwrap();
    assert_eq!(
        store.names(),
        ["pi.0.bias", "pi.0.weight", "pi.1.bias", "pi.1.weight", "pi.2.bias", "pi.2.weight"].map(String::from)
    );
    assert_eq!(store.get("pi.1.weight").unwrap().dims(), [64, 64]);
    assert_eq!(store.num_scalars(), 8 * 64 + 64 + 64 * 64 + 64 + 64 * 4 + 4);
    let y = net.forward(&Tensor::zeros((5, 8), DType::F32, &Device::Cpu).unwrap()).unwrap();
    assert_eq!(y.dims(), [5, 4]);
    let err = net.forward(&Tensor::zeros((5, 7), DType::F32, &Device::Cpu).unwrap()).unwrap_err().to_string();
    assert!(err.contains("pi.0") && err.contains("[5, 7]"), "{err}");
    assert!(MlpConfig::new(8, &[0], 4).build(&mut store, "bad", &mut rng_from_seed(0)).is_err());
    assert!(MlpConfig::new(8, &[], 4).build(&mut store, "pi", &mut rng_from_seed(0)).is_err(), "duplicate names");
}

#[test]
fn mlp_orthogonal_init_uses_the_gain_per_layer_and_zero_bias() {
    let mut store = f64_store();
    MlpConfig::new(6, &[16], 3).orthogonal(2f64.sqrt(), 0.01).build(&mut store, "pi", &mut rng_from_seed(1)).unwrap();
    // Hidden weight [16, 6] (tall): WᵀW = 2 I. Head [3, 16] (wide): W Wᵀ = 1e-4 I.
    let w0 = store.get("pi.0.weight").unwrap().as_tensor().clone();
    let g0 = mat(&w0.t().unwrap().matmul(&w0).unwrap());
    let w1 = store.get("pi.1.weight").unwrap().as_tensor().clone();
    let g1 = mat(&w1.matmul(&w1.t().unwrap()).unwrap());
    for (g, gain2) in [(g0, 2.0), (g1, 1e-4)] {
        for (i, row) in g.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                let expected = if i == j { gain2 } else { 0.0 };
                assert!((x - expected).abs() < 1e-12 * gain2.max(1.0), "gram[{i},{j}] = {x}");
            }
        }
    }
    let b = store.get("pi.0.bias").unwrap().as_tensor().to_vec1::<f64>().unwrap();
    assert!(b.iter().all(|&x| x == 0.0));
}

#[test]
fn same_seed_gives_identical_parameters_and_different_seeds_do_not() {
    let build = |seed| {
        let mut store = ParamStore::cpu();
        MlpConfig::new(4, &[8], 2).build(&mut store, "q", &mut rng_from_seed(seed)).unwrap();
        flatten_params(&store).unwrap().to_vec1::<f32>().unwrap()
    };
    assert_eq!(build(3), build(3));
    assert_ne!(build(3), build(4));
    // torch default: everything in ±1/√fan_in.
    let first = build(3);
    assert!(first[..8].iter().all(|x| x.abs() <= 0.5), "layer-0 bias within 1/√4");
}

/// Central finite differences of `loss` w.r.t. every scalar of `store`, against autograd.
fn check_gradients(store: &ParamStore, loss: impl Fn() -> Tensor, tol: f64) {
    let grads = loss().backward().unwrap();
    let analytic = flatten_grads(&grads, store).unwrap().to_vec1::<f64>().unwrap();
    let theta = flatten_params(store).unwrap().to_vec1::<f64>().unwrap();
    let eps = 1e-6;
    let mut worst = 0.0f64;
    for i in 0..theta.len() {
        let mut shifted = theta.clone();
        shifted[i] += eps;
        unflatten_into(store, &Tensor::new(shifted.as_slice(), &Device::Cpu).unwrap()).unwrap();
        let up = loss().to_scalar::<f64>().unwrap();
        shifted[i] -= 2.0 * eps;
        unflatten_into(store, &Tensor::new(shifted.as_slice(), &Device::Cpu).unwrap()).unwrap();
        let down = loss().to_scalar::<f64>().unwrap();
        let numeric = (up - down) / (2.0 * eps);
        let err = (numeric - analytic[i]).abs() / (1.0 + numeric.abs());
        worst = worst.max(err);
        assert!(err < tol, "parameter {i}: numeric {numeric} vs autograd {}", analytic[i]);
    }
    unflatten_into(store, &Tensor::new(theta.as_slice(), &Device::Cpu).unwrap()).unwrap();
    assert!(worst.is_finite());
}

#[test]
fn mlp_gradients_match_finite_differences() {
    for activation in [Activation::Tanh, Activation::Elu, Activation::Relu] {
        let mut store = f64_store();
        let mut rng = rng_from_seed(5);
        let net = MlpConfig::new(3, &[5, 4], 2).activation(activation).output_activation(Activation::Tanh);
        let net = net.build(&mut store, "f", &mut rng).unwrap();
        let x = standard_normal(&mut rng, &[4, 3], DType::F64, &Device::Cpu).unwrap();
        let c = standard_normal(&mut rng, &[4, 2], DType::F64, &Device::Cpu).unwrap();
        check_gradients(&store, || (net.forward(&x).unwrap() * &c).unwrap().sum_all().unwrap(), 1e-6);
    }
}

#[test]
fn nature_cnn_maps_84x84_frames_to_512_features() {
    let config = CnnConfig::nature(4, 84, 84);
    assert_eq!(config.spatial_sizes().unwrap(), vec![(20, 20), (9, 9), (7, 7)]);
    let mut store = ParamStore::cpu();
    let cnn = config.build(&mut store, "enc", &mut rng_from_seed(0)).unwrap();
    assert_eq!(store.get("enc.conv0.weight").unwrap().dims(), [32, 4, 8, 8]);
    assert_eq!(store.get("enc.fc.weight").unwrap().dims(), [512, 64 * 7 * 7]);
    let x = (Tensor::ones((2, 4, 84, 84), DType::F32, &Device::Cpu).unwrap() * 128.0).unwrap();
    let y = cnn.forward(&x).unwrap();
    assert_eq!(y.dims(), [2, 512]);
    assert!(y.min_all().unwrap().to_scalar::<f32>().unwrap() >= 0.0, "ReLU output");
    let err = cnn.forward(&Tensor::zeros((2, 3, 84, 84), DType::F32, &Device::Cpu).unwrap()).unwrap_err();
    assert!(err.to_string().contains("[2, 3, 84, 84]"), "{err}");
    assert!(CnnConfig::nature(4, 20, 20).build(&mut ParamStore::cpu(), "e", &mut rng_from_seed(0)).is_err());
}

/// Convolution by definition (valid padding), for checking candle's conv2d layout.
fn conv_reference(x: &[f64], (c, h, w): (usize, usize, usize), k: &[f64], o: usize, ks: usize) -> Vec<f64> {
    let (oh, ow) = (h - ks + 1, w - ks + 1);
    let mut out = vec![0.0; o * oh * ow];
    for oc in 0..o {
        for i in 0..oh {
            for j in 0..ow {
                let mut s = 0.0;
                for ic in 0..c {
                    for a in 0..ks {
                        for b in 0..ks {
                            s += x[ic * h * w + (i + a) * w + (j + b)] * k[((oc * c + ic) * ks + a) * ks + b];
                        }
                    }
                }
                out[(oc * oh + i) * ow + j] = s;
            }
        }
    }
    out
}

#[test]
fn small_grid_cnn_computes_convolutions_by_definition_and_has_correct_gradients() {
    let config = CnnConfig::small_grid(2, 10, 10);
    assert_eq!(config.spatial_sizes().unwrap(), vec![(8, 8), (6, 6)]);
    let mut store = f64_store();
    let mut rng = rng_from_seed(2);
    let cnn = config.build(&mut store, "enc", &mut rng).unwrap();
    assert_eq!(store.get("enc.fc.weight").unwrap().dims(), [256, 32 * 6 * 6]);
    let x = standard_normal(&mut rng, &[1, 2, 10, 10], DType::F64, &Device::Cpu).unwrap();
    let y = cnn.forward(&x).unwrap();
    assert_eq!(y.dims(), [1, 256]);
    // First layer against the definition: conv0(x) with zero bias (orthogonal init), then ReLU.
    let k0 = store.get("enc.conv0.weight").unwrap().as_tensor().flatten_all().unwrap().to_vec1::<f64>().unwrap();
    let xv = x.flatten_all().unwrap().to_vec1::<f64>().unwrap();
    let expected = conv_reference(&xv, (2, 10, 10), &k0, 16, 3);
    let w = store.get("enc.conv0.weight").unwrap().as_tensor().clone();
    let got = x.conv2d(&w, 0, 1, 1, 1).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
    for (a, b) in got.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-10, "{a} vs {b}");
    }
    // Gradient check on a tiny encoder (all parameters).
    let tiny = CnnConfig {
        in_channels: 1,
        height: 4,
        width: 4,
        input_scale: 0.5,
        convs: vec![deeprl_nn::ConvSpec { out_channels: 2, kernel: 2, stride: 1, padding: 1 }],
        fc_dim: 3,
        activation: Activation::Tanh,
        init: Init::TorchDefault,
    };
    let mut store = f64_store();
    let enc = tiny.build(&mut store, "t", &mut rng).unwrap();
    let x = standard_normal(&mut rng, &[2, 1, 4, 4], DType::F64, &Device::Cpu).unwrap();
    check_gradients(&store, || enc.forward(&x).unwrap().sum_all().unwrap(), 1e-6);
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[test]
fn gru_matches_the_torch_equations_and_resets_at_episode_starts() {
    let (d, h, t_len, b) = (2usize, 3usize, 3usize, 2usize);
    let mut store = f64_store();
    let mut rng = rng_from_seed(3);
    let gru = GruEncoder::new(&mut store, "gru", d, h, &mut rng).unwrap();
    let xs = standard_normal(&mut rng, &[t_len, b, d], DType::F64, &Device::Cpu).unwrap();
    let out = gru.forward(&xs, None, None).unwrap();
    assert_eq!(out.dims(), [t_len, b, h]);

    let p = |name: &str| {
        store.get(&format!("gru.{name}")).unwrap().as_tensor().flatten_all().unwrap().to_vec1::<f64>().unwrap()
    };
    let (wi, wh, bi, bh) = (p("weight_ih"), p("weight_hh"), p("bias_ih"), p("bias_hh"));
    let x = xs.flatten_all().unwrap().to_vec1::<f64>().unwrap();
    let got = out.flatten_all().unwrap().to_vec1::<f64>().unwrap();
    for batch in 0..b {
        let mut state = vec![0.0; h];
        for t in 0..t_len {
            let xt = &x[(t * b + batch) * d..(t * b + batch + 1) * d];
            let gi: Vec<f64> = (0..3 * h).map(|r| bi[r] + (0..d).map(|k| wi[r * d + k] * xt[k]).sum::<f64>()).collect();
            let gh: Vec<f64> =
                (0..3 * h).map(|r| bh[r] + (0..h).map(|k| wh[r * h + k] * state[k]).sum::<f64>()).collect();
            let next: Vec<f64> = (0..h)
                .map(|j| {
                    let r = sigmoid(gi[j] + gh[j]);
                    let z = sigmoid(gi[h + j] + gh[h + j]);
                    let n = (gi[2 * h + j] + r * gh[2 * h + j]).tanh();
                    (1.0 - z) * n + z * state[j]
                })
                .collect();
            state = next;
            for j in 0..h {
                let g = got[(t * b + batch) * h + j];
                assert!((g - state[j]).abs() < 1e-12, "t {t} b {batch} j {j}: {g} vs {}", state[j]);
            }
        }
    }

    // An episode start at t = 1 for batch element 0: from there it equals a fresh run on xs[1..].
    let h0 = standard_normal(&mut rng, &[b, h], DType::F64, &Device::Cpu).unwrap();
    let starts = Tensor::new(&[[0f64, 0.0], [1.0, 0.0], [0.0, 0.0]], &Device::Cpu).unwrap();
    let with_reset = gru.forward(&xs, Some(&h0), Some(&starts)).unwrap();
    let fresh = gru.forward(&xs.narrow(0, 1, 2).unwrap(), None, None).unwrap();
    let a = mat(&with_reset.get(2).unwrap());
    let f = mat(&fresh.get(1).unwrap());
    for (x, y) in a[0].iter().zip(&f[0]) {
        assert!((x - y).abs() < 1e-12, "reset row {:?} vs fresh {:?}", a[0], f[0]);
    }
    let no_reset = mat(&gru.forward(&xs, Some(&h0), None).unwrap().get(2).unwrap());
    assert_eq!(a[1], no_reset[1], "element 1 is not reset");
    assert_ne!(a[0], no_reset[0], "element 0 is reset");
    // step() is one column of forward().
    let s0 = gru.step(&xs.get(0).unwrap(), &h0).unwrap();
    assert_eq!(mat(&s0), mat(&gru.forward(&xs, Some(&h0), None).unwrap().get(0).unwrap()));
    assert!(gru.forward(&xs, Some(&Tensor::zeros((b, h + 1), DType::F64, &Device::Cpu).unwrap()), None).is_err());
}

#[test]
fn gru_gradients_match_finite_differences() {
    let mut store = f64_store();
    let mut rng = rng_from_seed(4);
    let gru = GruEncoder::new(&mut store, "gru", 2, 3, &mut rng).unwrap();
    gru.orthogonal_init(1.0, &mut rng).unwrap();
    let xs = standard_normal(&mut rng, &[3, 2, 2], DType::F64, &Device::Cpu).unwrap();
    let c = standard_normal(&mut rng, &[3, 2, 3], DType::F64, &Device::Cpu).unwrap();
    check_gradients(&store, || (gru.forward(&xs, None, None).unwrap() * &c).unwrap().sum_all().unwrap(), 1e-6);
}

#[test]
fn mlp_of_a_linear_model_is_one_affine_map() {
    let mut store = f64_store();
    let net: Mlp =
        MlpConfig::new(2, &[], 1).activation(Activation::Relu).build(&mut store, "v", &mut rng_from_seed(0)).unwrap();
    let w = store.get("v.0.weight").unwrap().as_tensor().to_vec2::<f64>().unwrap();
    let bias = store.get("v.0.bias").unwrap().as_tensor().to_vec1::<f64>().unwrap();
    let y = net.forward(&Tensor::new(&[[1.0f64, -2.0]], &Device::Cpu).unwrap()).unwrap();
    let expected = w[0][0] - 2.0 * w[0][1] + bias[0];
    assert!((mat(&y)[0][0] - expected).abs() < 1e-12, "no activation on the output layer");
}
