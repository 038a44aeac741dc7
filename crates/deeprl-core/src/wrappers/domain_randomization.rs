//! [`DomainRandomization`]: physical parameters resampled every episode (notes §15.1c), so that
//! a policy trained across a range of simulators works on any of them, the real one included.

use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, Mutex, PoisonError};

use rand::RngExt;

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::seeding::{DeepRng, rng_from_seed};
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// A physical parameter and the interval it is drawn from uniformly (`low == high` fixes it).
#[derive(Clone, Debug, PartialEq)]
pub struct ParameterRange {
    /// The parameter's name, one of the env's [`Env::parameters`].
    pub name: String,
    /// Lower end.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

impl FromStr for ParameterRange {
    type Err = CoreError;

    /// `name=low:high`, or `name=value` for a fixed value.
    fn from_str(s: &str) -> Result<Self> {
        let bad = |why: &str| CoreError::InvalidArgument(format!("`{s}`: {why} (write NAME=LOW:HIGH or NAME=VALUE)"));
        let (name, range) = s.split_once('=').ok_or_else(|| bad("no `=`"))?;
        let number = |t: &str| t.trim().parse::<f64>().map_err(|_| bad(&format!("`{t}` is not a number")));
        let (low, high) = match range.split_once(':') {
            Some((lo, hi)) => (number(lo)?, number(hi)?),
            None => (number(range)?, number(range)?),
        };
        if low.is_nan() || high.is_nan() || low > high {
            return Err(bad("the low end is above the high end"));
        }
        let name = name.trim();
        if name.is_empty() {
            return Err(bad("no parameter name"));
        }
        Ok(Self { name: name.to_string(), low, high })
    }
}

impl fmt::Display for ParameterRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.low == self.high {
            write!(f, "{}={}", self.name, self.low)
        } else {
            write!(f, "{}={}:{}", self.name, self.low, self.high)
        }
    }
}

/// The parameters each episode ran with, in the order episodes started (all the copies of a
/// vector env write into one log).
pub type SharedParameterLog = Arc<Mutex<Vec<Vec<f64>>>>;

/// Draws each [`ParameterRange`] anew before every reset and sets it on the wrapped env.
///
/// The draws come from the wrapper's own generator, seeded from the first seeded reset (mixed
/// so it does not repeat the env's own stream), so a run's parameter sequence follows its seed.
/// Snapshots carry the generator and the current values, so a resumed run continues the same
/// sequence.
#[derive(Clone, Debug)]
pub struct DomainRandomization<E> {
    inner: E,
    ranges: Vec<ParameterRange>,
    rng: DeepRng,
    current: Vec<f64>,
    log: Option<SharedParameterLog>,
    /// With [`with_context`](Self::with_context): the inner space with the parameters appended.
    context_space: Option<Space>,
}

/// Mixed into the reset seed for the wrapper's generator.
const SEED_MIX: u64 = 0x6472_5f70_6172_616d;

impl<E: Env> DomainRandomization<E> {
    /// Wraps `env`; errors name a parameter the env does not have or a value it refuses.
    pub fn new(mut env: E, ranges: Vec<ParameterRange>) -> Result<Self> {
        let mut current = Vec::with_capacity(ranges.len());
        for r in &ranges {
            // Both ends must be values the env accepts; it keeps the low one until the first reset.
            env.set_parameter(&r.name, r.high)?;
            env.set_parameter(&r.name, r.low)?;
            current.push(r.low);
        }
        Ok(Self { inner: env, ranges, rng: rng_from_seed(SEED_MIX), current, log: None, context_space: None })
    }

    /// Appends the episode's parameters to every observation (notes §15.2: a contextual policy
    /// that is told its task); errors unless the inner observation space is a flat Box.
    pub fn with_context(mut self) -> Result<Self> {
        let Space::Box(b) = self.inner.observation_space() else {
            return Err(CoreError::InvalidArgument(format!(
                "{}: the task context is appended to a Box observation, not {}",
                self.inner.spec().id,
                self.inner.observation_space()
            )));
        };
        let mut low = b.low.clone();
        let mut high = b.high.clone();
        low.extend(self.ranges.iter().map(|r| r.low as f32));
        high.extend(self.ranges.iter().map(|r| r.high as f32));
        self.context_space = Some(Space::Box(BoxSpace::new(low, high)));
        Ok(self)
    }

    /// Writes the context after the inner observation, when there is one.
    fn write_context(&self, obs: &mut [f32]) {
        if self.context_space.is_some() {
            let start = obs.len() - self.current.len();
            obs[start..].iter_mut().zip(&self.current).for_each(|(o, &v)| *o = v as f32);
        }
    }

    /// The inner environment's part of `obs`.
    fn inner_part<'a>(&self, obs: &'a mut [f32]) -> &'a mut [f32] {
        let n = if self.context_space.is_some() { obs.len().saturating_sub(self.current.len()) } else { obs.len() };
        &mut obs[..n]
    }

    /// Also appends every episode's parameters to `log`.
    pub fn with_log(mut self, log: SharedParameterLog) -> Self {
        self.log = Some(log);
        self
    }

    /// The parameters of the current episode, in the order of the ranges.
    pub fn current(&self) -> &[f64] {
        &self.current
    }

    fn apply(&mut self) -> Result<()> {
        for (r, &v) in self.ranges.iter().zip(&self.current) {
            self.inner.set_parameter(&r.name, v)?;
        }
        Ok(())
    }
}

impl<E: Env> Env for DomainRandomization<E> {
    forward_env!(spec, action_space, render, state, elapsed_steps, last_episode, mdp, tabular_state, parameters);

    fn observation_space(&self) -> &Space {
        self.context_space.as_ref().unwrap_or_else(|| self.inner.observation_space())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, self.inner_part(obs))?;
        self.write_context(obs);
        Ok(())
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        if let Some(seed) = seed {
            self.rng = rng_from_seed(seed ^ SEED_MIX);
        }
        for (r, v) in self.ranges.iter().zip(self.current.iter_mut()) {
            *v = if r.low == r.high { r.low } else { self.rng.random_range(r.low..r.high) };
        }
        self.apply()?;
        if let Some(log) = &self.log {
            log.lock().unwrap_or_else(PoisonError::into_inner).push(self.current.clone());
        }
        self.inner.reset_into(seed, self.inner_part(obs))?;
        self.write_context(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, self.inner_part(obs))?;
        self.write_context(obs);
        Ok(outcome)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("DomainRandomization");
        out.rng(&self.rng);
        out.f64s(&self.current);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("DomainRandomization")?;
        let rng = input.rng()?;
        let current = input.f64s()?;
        input.check_len(current.len(), self.ranges.len(), "randomised parameters")?;
        (self.rng, self.current) = (rng, current);
        self.apply()
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(DomainRandomization {
            inner,
            ranges: self.ranges.clone(),
            rng: self.rng.clone(),
            current: self.current.clone(),
            log: self.log.clone(),
            context_space: self.context_space.clone(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvSpec;
    use crate::space::{BoxSpace, Space};

    /// Observes its own parameter `k`; `step` adds `k` to a running sum kept in its snapshot.
    #[derive(Clone)]
    struct Spring {
        spec: EnvSpec,
        space: Space,
        k: f64,
        sum: f64,
    }

    impl Spring {
        fn new() -> Self {
            let space = Space::Box(BoxSpace::new(vec![0.0, 0.0], vec![100.0, 1e6]));
            Self { spec: EnvSpec::new("Spring-v0"), space, k: 1.0, sum: 0.0 }
        }
    }

    impl Env for Spring {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn observation_space(&self) -> &Space {
            &self.space
        }
        fn action_space(&self) -> &Space {
            &self.space
        }
        fn reset_into(&mut self, _seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
            self.sum = 0.0;
            obs.copy_from_slice(&[self.k as f32, 0.0]);
            Ok(())
        }
        fn step_into(&mut self, _action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
            self.sum += self.k;
            obs.copy_from_slice(&[self.k as f32, self.sum as f32]);
            Ok(StepOutcome { reward: 0.0, terminated: false, truncated: false })
        }
        fn parameters(&self) -> Vec<(&'static str, f64)> {
            vec![("k", self.k)]
        }
        fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
            crate::env::check_parameter(&self.spec.id, &self.parameters(), name, value)?;
            self.k = value;
            Ok(())
        }
        fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
            out.f64(self.sum);
            Ok(())
        }
        fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
            self.sum = input.f64()?;
            Ok(())
        }
    }

    fn range(spec: &str) -> Vec<ParameterRange> {
        vec![spec.parse().unwrap()]
    }

    #[test]
    fn every_episode_draws_in_range_the_sequence_follows_the_seed_and_is_logged() {
        let log = SharedParameterLog::default();
        let mut env = DomainRandomization::new(Spring::new(), range("k=2:4")).unwrap().with_log(log.clone());
        let mut obs = [0.0f32; 2];
        let mut draws = Vec::new();
        env.reset_into(Some(7), &mut obs).unwrap();
        draws.push(obs[0]);
        for _ in 0..50 {
            env.reset_into(None, &mut obs).unwrap();
            draws.push(obs[0]);
            assert_eq!(f64::from(obs[0]) as f32, env.current()[0] as f32, "the env runs with the drawn value");
        }
        assert!(draws.iter().all(|&k| (2.0..4.0).contains(&k)), "{draws:?}");
        assert!(draws.iter().any(|&k| k < 2.5) && draws.iter().any(|&k| k > 3.5), "spread over the range");
        assert_eq!(log.lock().unwrap().len(), 51);
        // The same seed, the same sequence; another seed, another one.
        let mut again = DomainRandomization::new(Spring::new(), range("k=2:4")).unwrap();
        again.reset_into(Some(7), &mut obs).unwrap();
        assert_eq!(obs[0], draws[0]);
        again.reset_into(Some(8), &mut obs).unwrap();
        assert_ne!(obs[0], draws[0]);
        // A fixed value is just set.
        let mut fixed = DomainRandomization::new(Spring::new(), range("k=3")).unwrap();
        fixed.reset_into(Some(1), &mut obs).unwrap();
        assert_eq!(obs[0], 3.0);
    }

    #[test]
    fn a_snapshot_continues_the_parameter_sequence_and_the_episode() {
        let mut env = DomainRandomization::new(Spring::new(), range("k=1:10")).unwrap();
        let mut obs = [0.0f32; 2];
        env.reset_into(Some(3), &mut obs).unwrap();
        env.step_into(&Action::Discrete(0), &mut obs).unwrap();
        let mut out = SnapshotWriter::new();
        env.save_snapshot(&mut out).unwrap();
        let bytes = out.into_bytes();
        let mut restored = DomainRandomization::new(Spring::new(), range("k=1:10")).unwrap();
        restored.load_snapshot(&mut SnapshotReader::new(&bytes)).unwrap();
        let (mut a, mut b) = ([0.0f32; 2], [0.0f32; 2]);
        env.step_into(&Action::Discrete(0), &mut a).unwrap();
        restored.step_into(&Action::Discrete(0), &mut b).unwrap();
        assert_eq!(a, b, "same parameter, same running sum");
        env.reset_into(None, &mut a).unwrap();
        restored.reset_into(None, &mut b).unwrap();
        assert_eq!(a, b, "same next draw");
    }

    #[test]
    fn the_context_option_appends_the_episodes_parameters_to_each_observation() {
        let mut env = DomainRandomization::new(Spring::new(), range("k=2:4")).unwrap().with_context().unwrap();
        let Space::Box(b) = env.observation_space().clone() else { panic!("a Box") };
        assert_eq!((b.low, b.high), (vec![0.0, 0.0, 2.0], vec![100.0, 1e6, 4.0]));
        let mut obs = [0.0f32; 3];
        env.reset_into(Some(1), &mut obs).unwrap();
        assert_eq!(obs[2], obs[0], "the context is the drawn k, which Spring also observes");
        env.step_into(&Action::Discrete(0), &mut obs).unwrap();
        assert_eq!((obs[1], obs[2]), (obs[0], obs[0]), "one step adds k; the context stays");
    }

    #[test]
    fn unknown_parameters_bad_values_and_bad_specs_are_errors_naming_them() {
        let err = DomainRandomization::new(Spring::new(), range("mass=1:2")).err().unwrap().to_string();
        assert!(err.contains("no physical parameter `mass`") && err.contains("it has: k"), "{err}");
        let err = DomainRandomization::new(Spring::new(), range("k=-1:2")).err().unwrap().to_string();
        assert!(err.contains("finite and positive"), "{err}");
        for bad in ["k", "k=a:2", "k=3:1", "=1:2"] {
            let err = bad.parse::<ParameterRange>().unwrap_err().to_string();
            assert!(err.contains(bad) && err.contains("NAME=LOW:HIGH"), "{err}");
        }
        assert_eq!(range("k=0.5:2")[0].to_string(), "k=0.5:2");
        assert_eq!(range("k=3")[0].to_string(), "k=3");
    }
}
