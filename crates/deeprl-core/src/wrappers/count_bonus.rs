//! Count-based exploration bonuses (notes §17.2.1–17.2.4, §17.3.1):
//! `r⁺(s, a) = r(s, a) + β · B(N(s))`, with the count of the state a step reaches.
//!
//! [`CountBonus`] counts the states an agent reaches and adds the bonus of their count to
//! each reward. States are counted exactly by their tabular index, or, for continuous
//! observations, by a [`SimHash`] code — the "hashing" density model of §17.2.4: a k-bit
//! code `sgn(A s)` with a fixed Gaussian matrix `A`, so that nearby states share a count.
//! [`pseudo_count`] turns any density model's before/after probabilities into the
//! effective count of §17.2.2.
//!
//! Put [`RecordEpisodeStatistics`](super::RecordEpisodeStatistics) *inside* this wrapper
//! so that the episode returns it reports stay the environment's own.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::forward_env;
use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::seeding::{DeepRng, mix64};
use crate::space::Space;

/// The bonus `B(N)` as a function of a count (§17.2.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BonusFunction {
    /// `√(2 ln T / N)`, `T` the number of counted steps.
    Ucb,
    /// MBIE-EB: `√(1 / N)`.
    MbieEb,
    /// BEB: `1 / N`.
    Beb,
}

impl BonusFunction {
    /// The names [`BonusFunction::parse`] accepts.
    pub const NAMES: [&'static str; 3] = ["ucb", "mbie-eb", "beb"];

    /// A bonus function by name: `ucb`, `mbie-eb` or `beb`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "ucb" => Ok(Self::Ucb),
            "mbie-eb" => Ok(Self::MbieEb),
            "beb" => Ok(Self::Beb),
            other => Err(CoreError::InvalidArgument(format!(
                "unknown exploration bonus {other:?}; expected one of: {}",
                Self::NAMES.join(", ")
            ))),
        }
    }

    /// The canonical name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Ucb => "ucb",
            Self::MbieEb => "mbie-eb",
            Self::Beb => "beb",
        }
    }

    /// `B(count)` after `total` counted steps; `count ≥ 1` (a state is counted before its
    /// bonus is paid).
    pub fn value(&self, count: f64, total: f64) -> f64 {
        let count = count.max(1.0);
        match self {
            Self::Ucb => (2.0 * total.max(1.0).ln() / count).sqrt(),
            Self::MbieEb => (1.0 / count).sqrt(),
            Self::Beb => 1.0 / count,
        }
    }
}

/// The effective count of a state from a density model (§17.2.2): with `p` the model's
/// density of the state before it is updated on it and `p'` after,
/// `N̂ = n̂ p` with `n̂ = (1 − p') / (p' − p)`.
///
/// (The notes print `n̂` with an extra factor `p`; without it, an empirical density
/// `p = N / n`, `p' = (N + 1) / (n + 1)` gives back `n̂ = n` and `N̂ = N` exactly, as in
/// Bellemare et al., 2016.) `None` when the update did not raise the density (`p' ≤ p`)
/// or a probability is outside `[0, 1]`.
pub fn pseudo_count(p_before: f64, p_after: f64) -> Option<f64> {
    let valid = |p: f64| (0.0..=1.0).contains(&p);
    if !valid(p_before) || !valid(p_after) || p_after <= p_before {
        return None;
    }
    Some((1.0 - p_after) / (p_after - p_before) * p_before)
}

/// Locality-sensitive hashing of observations: bit `i` of the code is `1` when
/// `(A x)_i > 0`, `A` a fixed `bits × dim` matrix of standard normal entries (Charikar's
/// SimHash; Tang et al., 2017, use it for counts). States at a small angle share codes.
///
/// [`SimHash::new`] hashes the observation itself (`x = s`), as the paper does for
/// high-dimensional observations. Its hyperplanes all pass through the origin, which
/// leaves a low-dimensional state space cut into a few angular sectors only, so
/// [`SimHash::for_box`] first maps a bounded Box onto `[-1, 1]` and appends a constant
/// input (`x = [ŝ, 1]`): the hyperplanes then sit at random offsets and cut the whole box
/// into cells.
#[derive(Clone, Debug, PartialEq)]
pub struct SimHash {
    bits: usize,
    dim: usize,
    /// Row-major `bits × inputs`, `inputs = dim` or `dim + 1` (the constant input last).
    projection: Vec<f32>,
    /// `(center, 1 / half-width)` of every dimension for [`SimHash::for_box`].
    normalisation: Option<(Vec<f32>, Vec<f32>)>,
}

impl SimHash {
    /// A hash of `dim`-dimensional observations into `bits` bits (1 to 64), the matrix
    /// drawn from `seed`.
    pub fn new(dim: usize, bits: usize, seed: u64) -> Result<Self> {
        Self::build(dim, bits, seed, None)
    }

    /// A hash of observations in the box `[low, high]` (finite bounds), normalised to
    /// `[-1, 1]` with a constant input appended.
    pub fn for_box(low: &[f32], high: &[f32], bits: usize, seed: u64) -> Result<Self> {
        if low.len() != high.len() {
            return Err(CoreError::Shape(format!("SimHash: {} lower and {} upper bounds", low.len(), high.len())));
        }
        if let Some(i) = (0..low.len()).find(|&i| !(low[i].is_finite() && high[i].is_finite() && high[i] > low[i])) {
            return Err(CoreError::InvalidArgument(format!(
                "SimHash: dimension {i} has bounds [{}, {}]; normalising needs finite bounds with low < high",
                low[i], high[i]
            )));
        }
        let center = low.iter().zip(high).map(|(l, h)| 0.5 * (l + h)).collect();
        let inv_half = low.iter().zip(high).map(|(l, h)| 2.0 / (h - l)).collect();
        Self::build(low.len(), bits, seed, Some((center, inv_half)))
    }

    fn build(dim: usize, bits: usize, seed: u64, normalisation: Option<(Vec<f32>, Vec<f32>)>) -> Result<Self> {
        if !(1..=64).contains(&bits) {
            return Err(CoreError::InvalidArgument(format!("SimHash: bits must lie in 1..=64, got {bits}")));
        }
        if dim == 0 {
            return Err(CoreError::InvalidArgument("SimHash: observations have no values".into()));
        }
        let inputs = dim + usize::from(normalisation.is_some());
        let mut rng = DeepRng::seed_from_u64(seed);
        let projection = (0..bits * inputs).map(|_| StandardNormal.sample(&mut rng)).collect();
        Ok(Self { bits, dim, projection, normalisation })
    }

    /// Code length in bits.
    pub fn bits(&self) -> usize {
        self.bits
    }

    /// The code of `obs` (its `bits` low bits are used).
    pub fn code(&self, obs: &[f32]) -> Result<u64> {
        if obs.len() != self.dim {
            return Err(CoreError::Shape(format!(
                "SimHash: observation has {} values, expected {}",
                obs.len(),
                self.dim
            )));
        }
        let inputs = self.projection.len() / self.bits;
        let mut code = 0u64;
        for (bit, row) in self.projection.chunks_exact(inputs).enumerate() {
            let dot: f32 = match &self.normalisation {
                None => row.iter().zip(obs).map(|(a, s)| a * s).sum(),
                Some((center, inv_half)) => {
                    let scaled = obs.iter().zip(center).zip(inv_half).map(|((s, c), k)| (s - c) * k);
                    row[..self.dim].iter().zip(scaled).map(|(a, s)| a * s).sum::<f32>() + row[self.dim]
                }
            };
            if dot > 0.0 {
                code |= 1 << bit;
            }
        }
        Ok(code)
    }
}

/// How states are told apart for counting.
#[derive(Clone, Debug, PartialEq)]
pub enum StateKey {
    /// The observation's exact values: equal observations share a count, any difference
    /// makes a new state (tabular environments, whose observation is the state index).
    Exact,
    /// The [`SimHash`] code of the observation.
    SimHash(SimHash),
}

impl StateKey {
    /// Boxes wider than this are hashed as they are by [`StateKey::for_space`].
    pub const HASH_RAW_ABOVE: usize = 16;

    /// Exact counts for a `Discrete` observation space, otherwise a `bits`-bit SimHash:
    /// [`SimHash::for_box`] when every bound is finite and the box has at most
    /// [`HASH_RAW_ABOVE`](Self::HASH_RAW_ABOVE) coordinates, else [`SimHash::new`] on the
    /// observation itself, as Tang et al. do for wide observations. Mapping a wide box onto
    /// `[-1, 1]` first puts every one-hot vector at nearly the same angle (all coordinates −1
    /// but one), so all of them would share a code.
    pub fn for_space(space: &Space, bits: usize, seed: u64) -> Result<Self> {
        match space {
            Space::Discrete(_) | Space::MultiDiscrete(_) | Space::MultiBinary(_) => Ok(Self::Exact),
            Space::Box(b) => {
                let finite = b.low.iter().chain(&b.high).all(|v| v.is_finite());
                Ok(Self::SimHash(if finite && b.low.len() <= Self::HASH_RAW_ABOVE {
                    SimHash::for_box(&b.low, &b.high, bits, seed)?
                } else {
                    SimHash::new(b.low.len(), bits, seed)?
                }))
            }
        }
    }

    /// The key of `obs`.
    pub fn key(&self, obs: &[f32]) -> Result<u64> {
        match self {
            // FNV-1a over the values' bits, finished with a mix.
            Self::Exact => Ok(mix64(
                obs.iter()
                    .fold(0xcbf2_9ce4_8422_2325u64, |h, v| (h ^ u64::from(v.to_bits())).wrapping_mul(0x100_0000_01b3)),
            )),
            Self::SimHash(hash) => hash.code(obs),
        }
    }
}

/// Visit counts `N(key)` and their total.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VisitCounts {
    counts: BTreeMap<u64, u64>,
    total: u64,
}

impl VisitCounts {
    /// Counts one visit of `key` and returns its count after it.
    pub fn visit(&mut self, key: u64) -> u64 {
        self.total += 1;
        let n = self.counts.entry(key).or_insert(0);
        *n += 1;
        *n
    }

    /// The count of `key`.
    pub fn count(&self, key: u64) -> u64 {
        self.counts.get(&key).copied().unwrap_or(0)
    }

    /// Visits counted so far.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Distinct keys seen.
    pub fn distinct(&self) -> usize {
        self.counts.len()
    }
}

/// `β · B(N(s))` with its counts: what [`CountBonus`] adds to rewards, for algorithms that
/// add the bonus themselves (and checkpoint the counts).
#[derive(Clone, Debug, PartialEq)]
pub struct CountBasedBonus {
    key: StateKey,
    bonus: BonusFunction,
    scale: f64,
    counts: VisitCounts,
}

impl CountBasedBonus {
    /// Errors on a negative or non-finite `scale`.
    pub fn new(key: StateKey, bonus: BonusFunction, scale: f64) -> Result<Self> {
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(CoreError::InvalidArgument(format!(
                "exploration bonus scale must be finite and ≥ 0, got {scale}"
            )));
        }
        Ok(Self { key, bonus, scale, counts: VisitCounts::default() })
    }

    /// The key of `obs` under this bonus's [`StateKey`].
    pub fn key(&self, obs: &[f32]) -> Result<u64> {
        self.key.key(obs)
    }

    /// Counts one visit of `key` and returns the bonus `β · B(N)` for it.
    pub fn visit(&mut self, key: u64) -> f64 {
        let count = self.counts.visit(key);
        self.scale * self.bonus.value(count as f64, self.counts.total() as f64)
    }

    /// The visit counts so far.
    pub fn counts(&self) -> &VisitCounts {
        &self.counts
    }

    /// Replaces the counts (restoring a checkpoint).
    pub fn set_counts(&mut self, counts: VisitCounts) {
        self.counts = counts;
    }
}

/// Adds `β · B(N(s'))` to every reward, `s'` the state the step reached, counted on
/// arrival (`N(s, a)` of the pair taken instead when `per_action` is set and actions are
/// discrete).
///
/// Paying for the state reached rather than the one left (as RND and Tang et al. compute
/// the bonus on the next observation) makes a step into the unknown pay at once; a bonus
/// on the state left pays nothing for that step itself.
#[derive(Clone, Debug)]
pub struct CountBonus<E> {
    inner: E,
    bonus: CountBasedBonus,
    per_action: bool,
    /// Key of the state the next action is taken in.
    current: Option<u64>,
    last_bonus: f64,
}

impl<E: Env> CountBonus<E> {
    /// Wraps `inner`; errors on a negative or non-finite `scale` or a SimHash of another size.
    pub fn new(inner: E, key: StateKey, bonus: BonusFunction, scale: f64) -> Result<Self> {
        if let StateKey::SimHash(hash) = &key {
            let dim = inner.observation_space().flat_dim();
            if hash.dim != dim {
                return Err(CoreError::Shape(format!(
                    "{}: SimHash expects {} observation values, the environment has {dim}",
                    inner.spec().id,
                    hash.dim
                )));
            }
        }
        Ok(Self {
            inner,
            bonus: CountBasedBonus::new(key, bonus, scale)?,
            per_action: false,
            current: None,
            last_bonus: 0.0,
        })
    }

    /// Counts state-action pairs `N(s, a)` rather than states.
    pub fn per_action(mut self, per_action: bool) -> Self {
        self.per_action = per_action;
        self
    }

    /// The visit counts so far.
    pub fn counts(&self) -> &VisitCounts {
        self.bonus.counts()
    }

    /// The bonus added to the last step's reward.
    pub fn last_bonus(&self) -> f64 {
        self.last_bonus
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }
}

impl<E: Env> Env for CountBonus<E> {
    forward_env!(
        spec,
        observation_space,
        action_space,
        render,
        state,
        elapsed_steps,
        last_episode,
        tabular_state,
        parameters
    );

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)?;
        self.current = Some(self.bonus.key(obs)?);
        Ok(())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, obs)?;
        self.current = Some(self.bonus.key(obs)?);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let Some(state) = self.current else {
            return Err(CoreError::NeedsReset {
                env: self.inner.spec().id.clone(),
                reason: "step called before reset".into(),
            });
        };
        let mut outcome = self.inner.step_into(action, obs)?;
        let next = self.bonus.key(obs)?;
        let key = match (self.per_action, action) {
            (true, Action::Discrete(a)) => mix64(state ^ mix64(*a as u64 + 1)),
            _ => next,
        };
        self.last_bonus = self.bonus.visit(key);
        outcome.reward += self.last_bonus;
        self.current = Some(next);
        Ok(outcome)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(CountBonus {
            inner,
            bonus: self.bonus.clone(),
            per_action: self.per_action,
            current: self.current,
            last_bonus: self.last_bonus,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bonus_functions_match_the_notes() {
        assert_eq!(BonusFunction::Beb.value(4.0, 100.0), 0.25);
        assert_eq!(BonusFunction::MbieEb.value(4.0, 100.0), 0.5);
        let ucb = BonusFunction::Ucb.value(4.0, 100.0);
        assert!((ucb - (2.0 * 100f64.ln() / 4.0).sqrt()).abs() < 1e-15);
        for name in BonusFunction::NAMES {
            assert_eq!(BonusFunction::parse(name).map(|b| b.name()).ok(), Some(name));
        }
        assert!(BonusFunction::parse("rnd").unwrap_err().to_string().contains("mbie-eb"));
    }

    #[test]
    fn pseudo_count_of_an_empirical_density_is_the_count() {
        // N = 3 visits among n = 10 states seen: p = 3/10, p' = 4/11.
        let n_hat = pseudo_count(3.0 / 10.0, 4.0 / 11.0).expect("density rose");
        assert!((n_hat - 3.0).abs() < 1e-12, "{n_hat}");
        // A never-seen state: p = 0 gives N̂ = 0.
        assert_eq!(pseudo_count(0.0, 1.0 / 11.0), Some(0.0));
        assert_eq!(pseudo_count(0.5, 0.5), None);
        assert_eq!(pseudo_count(0.5, 1.5), None);
    }

    #[test]
    fn simhash_is_invariant_to_scale_and_separates_opposite_states() {
        let hash = SimHash::new(3, 16, 7).expect("hash");
        let s = [0.3f32, -1.2, 0.5];
        let code = hash.code(&s).expect("code");
        assert_eq!(hash.code(&[0.6, -2.4, 1.0]).expect("code"), code, "the code depends on direction only");
        // The opposite direction flips every bit whose projection is non-zero.
        assert_eq!(hash.code(&[-0.3, 1.2, -0.5]).expect("code"), !code & 0xFFFF);
        assert!(hash.code(&[1.0, 2.0]).is_err());
        assert!(SimHash::new(3, 65, 0).is_err());
    }

    #[test]
    fn a_box_hash_cuts_a_small_box_into_many_cells_and_keeps_near_states_together() {
        // MountainCar's box: an angular hash of the raw state would see a few sectors.
        let (low, high) = ([-1.2f32, -0.07], [0.6f32, 0.07]);
        let hash = SimHash::for_box(&low, &high, 16, 3).expect("hash");
        let mut codes = std::collections::HashSet::new();
        for i in 0..50 {
            for j in 0..50 {
                let s = [-1.2 + 1.8 * i as f32 / 49.0, -0.07 + 0.14 * j as f32 / 49.0];
                codes.insert(hash.code(&s).expect("code"));
            }
        }
        assert!(codes.len() > 60, "only {} cells over the box", codes.len());
        let s = [-0.5f32, 0.01];
        assert_eq!(hash.code(&s).expect("code"), hash.code(&[-0.5 + 1e-6, 0.01]).expect("code"));
        assert!(SimHash::for_box(&[0.0], &[f32::INFINITY], 8, 0).is_err());
    }
}
