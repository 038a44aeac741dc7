//! DQN's grouped training phase: the target network is fixed between environment steps, so a
//! phase's mini-batches (uniform or n-step replay) are drawn ahead in groups and the target
//! evaluates all their successors in a few large forward passes — the same draws and targets
//! as one batch at a time (checked in `super::tests`), at a lower cost per row.

use super::*;

/// Most rows drawn at once for a group of gradient steps ([`Dqn::train_phase`]).
const GROUP_ROWS: usize = 4096;
/// Rows per target-network forward pass over a group (rounded down to whole mini-batches).
pub(super) const TARGET_CHUNK_ROWS: usize = 512;

impl Dqn {
    /// Whether a training phase may draw its mini-batches ahead and evaluate the target network
    /// on all their successors at once: uniform or n-step replay (sampling then draws nothing
    /// but the indices, and priorities do not change within the phase), a one-network target
    /// (§7.2, or §7.3's first form), the MLP back end and no exploration bonus (it is added
    /// per mini-batch, and RND's predictor steps on each).
    pub(super) fn batched_targets(&self) -> bool {
        matches!(self.replay, Replay::Uniform(_) | Replay::NStep(_))
            && matches!(self.config.double_q, DoubleQ::None | DoubleQ::Target)
            && self.q.spec().resolved_encoder() == EncoderKind::Mlp
            && self.bonus.is_none()
    }

    /// One training phase of `steps` gradient steps, adding each step's figures to `stats`.
    ///
    /// The target network is fixed during a phase (it changes only between environment steps),
    /// so where [`Self::batched_targets`] allows, the mini-batches of up to
    /// `GROUP_ROWS / batch_size` steps are drawn in one go (the same draws in the same order as
    /// one batch at a time) and the target network evaluates all their successors in forward
    /// passes of `target_chunk` rows, which run faster per row than batch-sized ones.
    pub(super) fn train_phase(&mut self, steps: u64, stats: &mut TrainStats) -> Result<()> {
        if !self.batched_targets() {
            for _ in 0..steps {
                stats.add(self.gradient_step()?);
            }
            return Ok(());
        }
        let group_max = (GROUP_ROWS / self.config.batch_size).max(1) as u64;
        let mut left = steps;
        while left > 0 {
            let group = left.min(group_max) as usize;
            self.sample_group(group)?;
            for k in 0..group {
                stats.add(self.grouped_step(k)?);
            }
            left -= group as u64;
        }
        Ok(())
    }

    /// Draws the mini-batches of `group` gradient steps into the scratch batch and evaluates
    /// the target network on every successor (plus, without double Q, the TD targets).
    pub(super) fn sample_group(&mut self, group: usize) -> Result<()> {
        let c = &self.config;
        let (b, n, d) = (c.batch_size, self.n_actions, self.encoding.dim());
        let rows = group * b;
        let s = &mut self.scratch;
        self.replay.sample_into(rows, &mut self.rng, &mut s.batch)?;
        let target =
            self.q_target.as_mut().ok_or_else(|| HarnessError::InvalidArgument("DQN: no target network".into()))?;
        let chunk = target.max_batch();
        s.q_next.resize(rows * n, 0.0);
        for first in (0..rows).step_by(chunk) {
            let len = chunk.min(rows - first);
            let q = target
                .q_values(&s.batch.next_obs[first * d..(first + len) * d], len)
                .map_err(nn_err("target network forward pass"))?;
            s.q_next[first * n..(first + len) * n].copy_from_slice(q);
        }
        s.actions.clear();
        s.actions.extend(s.batch.actions.iter().map(|&a| a as usize));
        s.next_values.resize(rows, 0.0);
        s.targets.resize(rows, 0.0);
        if c.double_q == DoubleQ::None {
            // §7.2: y = r + γ max_a' Q_φ'(s', a'), for the whole group at once.
            greedy_next_values(&s.q_next, &s.q_next, n, &mut s.next_values);
            td_targets(&s.batch, c.gamma as f32, &s.next_values, &mut s.targets);
        }
        Ok(())
    }

    /// Gradient step `k` of the group drawn by [`Self::sample_group`].
    fn grouped_step(&mut self, k: usize) -> Result<(f64, f64, f64)> {
        let c = &self.config;
        let (b, n, d) = (c.batch_size, self.n_actions, self.encoding.dim());
        let rows = k * b..(k + 1) * b;
        let s = &mut self.scratch;
        if c.double_q == DoubleQ::Target {
            // §7.3, first form: the online network (as it is now) selects, the target evaluates.
            let sel = self
                .q
                .q_values(&s.batch.next_obs[rows.start * d..rows.end * d], b)
                .map_err(nn_err("double-Q selection"))?;
            greedy_next_values(sel, &s.q_next[rows.start * n..rows.end * n], n, &mut s.next_values[rows.clone()]);
            let discounts = s.batch.discounts.get(rows.clone()).unwrap_or(&[]);
            td_target_rows(
                &s.batch.rewards[rows.clone()],
                &s.batch.terminated[rows.clone()],
                discounts,
                c.gamma as f32,
                &s.next_values[rows.clone()],
                &mut s.targets[rows.clone()],
            );
        }
        let fit = FitRows {
            obs: &s.batch.obs[rows.start * d..rows.end * d],
            actions: &s.actions[rows.clone()],
            targets: &s.targets[rows.clone()],
            weights: &[],
        };
        let out = fit.step(&mut self.q, c, &mut s.grad_q, &mut s.td_errors, (self.step, self.n_updates))?;
        self.n_updates += 1;
        Ok(out)
    }
}
