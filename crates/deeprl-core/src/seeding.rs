//! Seeding: one run seed derives independent ChaCha streams per environment and per
//! component, so adding a consumer of randomness never shifts another's stream.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The generator used throughout deeprl.
pub type DeepRng = ChaCha8Rng;

/// SplitMix64 finaliser: a bijective 64-bit mix with good avalanche behaviour.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn hash_str(s: &str) -> u64 {
    // FNV-1a: stable across platforms and Rust versions (unlike `DefaultHasher`).
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3))
}

/// Derives seeds and generators for the parts of a run from one seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeedSequence {
    seed: u64,
}

impl SeedSequence {
    /// A sequence rooted at `seed`.
    pub fn new(seed: u64) -> Self {
        Self { seed }
    }

    /// The root seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// A 64-bit seed for the named component (e.g. `"policy-init"`, `"minibatch"`).
    pub fn component_seed(&self, name: &str) -> u64 {
        mix64(self.seed ^ mix64(hash_str(name)))
    }

    /// The seed for environment number `index` of the run.
    pub fn env_seed(&self, index: usize) -> u64 {
        mix64(self.component_seed("env") ^ mix64(index as u64))
    }

    /// A generator for the named component.
    pub fn rng(&self, name: &str) -> DeepRng {
        DeepRng::seed_from_u64(self.component_seed(name))
    }

    /// A generator for environment number `index`.
    pub fn env_rng(&self, index: usize) -> DeepRng {
        DeepRng::seed_from_u64(self.env_seed(index))
    }

    /// A child sequence for a named sub-component (e.g. each evaluation run).
    pub fn child(&self, name: &str) -> SeedSequence {
        SeedSequence { seed: self.component_seed(name) }
    }
}

/// A generator from a plain seed.
pub fn rng_from_seed(seed: u64) -> DeepRng {
    DeepRng::seed_from_u64(seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_reproducible_and_independent() {
        let s = SeedSequence::new(42);
        let a: Vec<u64> = (0..8).map(|_| 0).scan(s.rng("policy"), |r, _: u64| Some(r.random())).collect();
        let b: Vec<u64> = (0..8).map(|_| 0).scan(s.rng("policy"), |r, _: u64| Some(r.random())).collect();
        let c: Vec<u64> = (0..8).map(|_| 0).scan(s.rng("buffer"), |r, _: u64| Some(r.random())).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(s.env_seed(0), s.env_seed(1));
        assert_ne!(SeedSequence::new(43).env_seed(0), s.env_seed(0));
        assert_eq!(s.child("eval").seed(), s.component_seed("eval"));
    }
}
