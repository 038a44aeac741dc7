//! Skill-conditioned observations (notes §19.3): at every reset a skill `z` is drawn from the
//! uniform prior `p(z)` over `K` skills (or fixed with [`SkillConditioned::fix_skill`]) and
//! its one-hot code is appended to each observation, so a policy `π(a | s, z)` and a
//! discriminator `q(z | s)` read it from the data. The wrapper's generator and current skill
//! are part of its snapshot.

use rand::{RngExt, SeedableRng};

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::seeding::DeepRng;
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// Appends the one-hot code of a per-episode skill to the observations of `inner`.
#[derive(Clone, Debug)]
pub struct SkillConditioned<E> {
    inner: E,
    skills: usize,
    skill: usize,
    fixed: Option<usize>,
    rng: DeepRng,
    observation_space: Space,
    inner_obs: Vec<f32>,
}

impl<E: Env> SkillConditioned<E> {
    /// Wraps `inner` (a `Box` observation space) with `skills` skills drawn from `seed`.
    pub fn new(inner: E, skills: usize, seed: u64) -> Result<Self> {
        let id = inner.spec().id.clone();
        let Space::Box(b) = inner.observation_space() else {
            return Err(CoreError::InvalidArgument(format!("{id}: skills need Box observations")));
        };
        if skills < 2 {
            return Err(CoreError::InvalidArgument(format!("{id}: skills must be at least 2, got {skills}")));
        }
        let mut low = b.low.clone();
        let mut high = b.high.clone();
        low.extend(std::iter::repeat_n(0.0, skills));
        high.extend(std::iter::repeat_n(1.0, skills));
        let n = low.len();
        let observation_space = Space::Box(BoxSpace { low, high, shape: vec![n] });
        let inner_obs = vec![0.0; b.dim()];
        Ok(Self {
            inner,
            skills,
            skill: 0,
            fixed: None,
            rng: DeepRng::seed_from_u64(seed),
            observation_space,
            inner_obs,
        })
    }

    /// The skill of the current episode.
    pub fn skill(&self) -> usize {
        self.skill
    }

    /// Uses `skill` for every later episode (`None`: draw from the prior again).
    pub fn fix_skill(&mut self, skill: Option<usize>) -> Result<()> {
        if let Some(z) = skill
            && z >= self.skills
        {
            return Err(CoreError::InvalidArgument(format!("skill {z} is not below {}", self.skills)));
        }
        self.fixed = skill;
        Ok(())
    }

    fn write(&self, obs: &mut [f32]) -> Result<()> {
        let d = self.inner_obs.len();
        if obs.len() != d + self.skills {
            return Err(CoreError::Shape(format!(
                "{}: observation buffer has {} values, {d} + {} skills need {}",
                self.inner.spec().id,
                obs.len(),
                self.skills,
                d + self.skills
            )));
        }
        obs[..d].copy_from_slice(&self.inner_obs);
        obs[d..].fill(0.0);
        obs[d + self.skill] = 1.0;
        Ok(())
    }
}

impl<E: Env> Env for SkillConditioned<E> {
    forward_env!(spec, action_space, render, state, elapsed_steps, last_episode, parameters);

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, &mut self.inner_obs)?;
        self.skill = match self.fixed {
            Some(z) => z,
            None => self.rng.random_range(0..self.skills),
        };
        self.write(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, &mut self.inner_obs)?;
        self.write(obs)?;
        Ok(outcome)
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, &mut self.inner_obs)?;
        self.write(obs)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("SkillConditioned");
        out.f32s(&self.inner_obs);
        out.usize(self.skill);
        out.opt_u64(self.fixed.map(|z| z as u64));
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("SkillConditioned")?;
        input.f32s_into(&mut self.inner_obs, "the inner observation")?;
        let skill = input.usize()?;
        let fixed = input.opt_u64()?.map(|z| z as usize);
        if skill >= self.skills || fixed.is_some_and(|z| z >= self.skills) {
            return Err(CoreError::InvalidArgument(format!("a snapshot skill of {} skills", self.skills)));
        }
        (self.skill, self.fixed) = (skill, fixed);
        self.rng = input.rng()?;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(SkillConditioned {
            inner,
            skills: self.skills,
            skill: self.skill,
            fixed: self.fixed,
            rng: self.rng.clone(),
            observation_space: self.observation_space.clone(),
            inner_obs: self.inner_obs.clone(),
        }))
    }
}
