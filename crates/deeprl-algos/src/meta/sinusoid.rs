//! The sinusoid regression tasks of Finn et al. (2017, §5.1): each task is `y = A sin(x − φ)`
//! with amplitude `A ~ U[0.1, 5]` and phase `φ ~ U[0, π]`, inputs `x ~ U[−5, 5]`; a learner sees
//! K points of a new task and must predict the whole curve.

use deeprl_core::seeding::DeepRng;
use rand::RngExt;

/// One regression task drawn from a family.
pub trait RegressionTask {
    /// `n` input-target pairs, inputs then targets (row-major).
    fn sample(&self, rng: &mut DeepRng, n: usize) -> (Vec<f32>, Vec<f32>);
}

/// A family of regression tasks with fixed input and output sizes.
pub trait RegressionTasks {
    /// The task type.
    type Task: RegressionTask;
    /// Input width.
    fn input_dim(&self) -> usize;
    /// Output width.
    fn output_dim(&self) -> usize;
    /// A task drawn from the family.
    fn sample_task(&self, rng: &mut DeepRng) -> Self::Task;
}

/// `y = amplitude · sin(x − phase)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sinusoid {
    /// Amplitude `A`.
    pub amplitude: f64,
    /// Phase `φ`.
    pub phase: f64,
}

impl Sinusoid {
    /// The target at `x`.
    pub fn value(&self, x: f64) -> f64 {
        self.amplitude * (x - self.phase).sin()
    }
}

impl RegressionTask for Sinusoid {
    fn sample(&self, rng: &mut DeepRng, n: usize) -> (Vec<f32>, Vec<f32>) {
        let x: Vec<f32> = (0..n).map(|_| rng.random_range(-5.0f32..5.0)).collect();
        let y = x.iter().map(|&x| self.value(f64::from(x)) as f32).collect();
        (x, y)
    }
}

/// The sinusoid family of the MAML paper.
#[derive(Clone, Copy, Debug, Default)]
pub struct SinusoidTasks;

impl RegressionTasks for SinusoidTasks {
    type Task = Sinusoid;

    fn input_dim(&self) -> usize {
        1
    }

    fn output_dim(&self) -> usize {
        1
    }

    fn sample_task(&self, rng: &mut DeepRng) -> Sinusoid {
        Sinusoid { amplitude: rng.random_range(0.1..5.0), phase: rng.random_range(0.0..std::f64::consts::PI) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    #[test]
    fn tasks_and_points_fall_in_the_papers_ranges() {
        let mut rng = rng_from_seed(0);
        for _ in 0..200 {
            let task = SinusoidTasks.sample_task(&mut rng);
            assert!((0.1..5.0).contains(&task.amplitude) && (0.0..std::f64::consts::PI).contains(&task.phase));
            let (x, y) = task.sample(&mut rng, 10);
            for (x, y) in x.iter().zip(&y) {
                assert!((-5.0..5.0).contains(x));
                assert!((f64::from(*y) - task.value(f64::from(*x))).abs() < 1e-5);
            }
        }
        let t = Sinusoid { amplitude: 2.0, phase: 0.5 };
        assert!((t.value(0.5 + std::f64::consts::FRAC_PI_2) - 2.0).abs() < 1e-12);
    }
}
