//! The two-thread pieces of the fast path (`fast::parallel::join`, the split Adam step, the
//! summed partial gradients). The thread count is process-wide, so they live in their own
//! binary and take turns.

use std::panic::catch_unwind;
use std::sync::Mutex;

use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::fast::{self, Adam, FastMlp, add_and_sum_of_squares, parallel};
use deeprl_nn::{Activation, MlpConfig};

/// Held by each test while it sets the thread count.
static THREADS: Mutex<()> = Mutex::new(());

fn set_threads(n: usize) {
    fast::gemm::set_threads(n).unwrap();
}

fn ramp(n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|i| ((i * 37 % 101) as f32 - 50.0) * scale).collect()
}

/// Both closures run (side by side with two threads), their results come back in order, they
/// keep their products on their own thread and do not nest, and a panic in either reaches the
/// caller without breaking later joins.
#[test]
fn join_returns_both_results_and_reraises_panics() {
    let _one_at_a_time = THREADS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    for threads in [1, 2] {
        set_threads(threads);
        assert_eq!(parallel::two_threads(), threads == 2);
        let mut left = vec![0u64; 1000];
        let mut right = vec![0u64; 1000];
        let (a, (b, nested)) = parallel::join(
            || {
                left.iter_mut().enumerate().for_each(|(i, v)| *v = i as u64);
                left.iter().sum::<u64>()
            },
            || {
                right.iter_mut().for_each(|v| *v = 2);
                (fast::gemm::threads(), parallel::two_threads())
            },
        );
        assert_eq!(a, 999 * 1000 / 2);
        assert_eq!(b, 1, "threads={threads}: products inside a join stay on their thread");
        assert!(!nested, "threads={threads}: joins must not nest");
        assert!(right.iter().all(|&v| v == 2));
        let caught = catch_unwind(|| parallel::join(|| 1, || -> i32 { panic!("second half failed (expected)") }));
        assert!(caught.is_err(), "threads={threads}: the panic must reach the caller");
        let caught = catch_unwind(|| parallel::join(|| -> i32 { panic!("first half failed (expected)") }, || 1));
        assert!(caught.is_err(), "threads={threads}: the panic must reach the caller");
        assert_eq!(parallel::join(|| 3, || 4), (3, 4));
    }
    set_threads(1);
}

/// The sum is element-wise exact, the squares match an f64 sum of the summed vector, and the
/// result is the same bits on one and two threads.
#[test]
fn add_and_sum_of_squares_is_the_same_on_one_and_two_threads() {
    let _one_at_a_time = THREADS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    for n in [0, 5, 64, 130, 40_003] {
        let (a, b) = (ramp(n, 0.01), ramp(n + 3, 0.02)[3..].to_vec());
        let want: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x + y).collect();
        let naive: f64 = want.iter().map(|&x| f64::from(x) * f64::from(x)).sum();
        let mut results = Vec::new();
        for threads in [1, 2] {
            set_threads(threads);
            let mut acc = a.clone();
            let ss = add_and_sum_of_squares(&mut acc, &b).unwrap();
            assert!(acc.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits()), "n {n}");
            assert!((ss - naive).abs() <= 1e-5 * naive.max(1e-12), "n {n}: {ss} vs {naive}");
            results.push(ss.to_bits());
        }
        set_threads(1);
        assert_eq!(results[0], results[1], "n {n}: one and two threads differ");
    }
    assert!(add_and_sum_of_squares(&mut [0.0; 3], &[0.0; 2]).is_err());
}

/// An Adam step long enough to be split between two threads gives one thread's bits.
#[test]
fn adam_step_on_two_threads_matches_one_thread() {
    let _one_at_a_time = THREADS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let n = fast::adam::PARALLEL_MIN_PARAMS * 2 + 77;
    let grads = ramp(n, 1e-2);
    let mut finals = Vec::new();
    for threads in [1, 2] {
        set_threads(threads);
        let mut adam = Adam::with_lr(n, 1e-3).unwrap();
        let mut p = ramp(n, 1e-3);
        for _ in 0..3 {
            adam.step_scaled(&mut p, &grads, 0.5).unwrap();
        }
        finals.push(p);
    }
    set_threads(1);
    assert!(finals[0].iter().zip(&finals[1]).all(|(a, b)| a.to_bits() == b.to_bits()));
    assert_ne!(finals[0], ramp(n, 1e-3), "the steps moved the parameters");
}

/// A Polyak update of a network large enough to be split between two threads gives one
/// thread's bits.
#[test]
fn polyak_update_on_two_threads_matches_one_thread() {
    let _one_at_a_time = THREADS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    // 16 641 parameters: enough for the two halves to go to two cores.
    let config = MlpConfig::new(128, &[128], 1).activation(Activation::Relu);
    let source = FastMlp::new(&config, &mut rng_from_seed(1)).unwrap();
    let target = FastMlp::new(&config, &mut rng_from_seed(2)).unwrap();
    assert!(source.num_params() >= fast::adam::PARALLEL_MIN_PARAMS);
    let (mut one, mut two) = (target.clone(), target.clone());
    fast::polyak_update(&mut one, &source, 0.005).unwrap();
    set_threads(2);
    fast::polyak_update(&mut two, &source, 0.005).unwrap();
    let bad_tau = fast::polyak_update(&mut two.clone(), &source, 1.5);
    set_threads(1);
    assert_ne!(one.params(), target.params(), "the update moved the target");
    assert!(one.params().iter().zip(two.params()).all(|(a, b)| a.to_bits() == b.to_bits()));
    assert!(bad_tau.is_err());
}
