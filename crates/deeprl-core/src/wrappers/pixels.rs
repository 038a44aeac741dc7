//! [`PixelObservation`]: an environment's rendered frames as its observations (learning from
//! images, notes §10.4): each frame box-averaged down to a grey `size × size` image with values
//! in `[0, 1]`, shape `[size, size]` (stack frames with [`FrameStack`](super::FrameStack) for
//! `[k, size, size]`, the channels-first layout the CNN encoders take).

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::render::RgbFrame;
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// Largest side accepted (renders are a few hundred pixels wide).
pub const MAX_PIXEL_SIZE: usize = 256;

/// Box-averages `frame` into `out` (`size × size` grey values in `[0, 1]`, top row first).
pub fn grey_downsample(frame: &RgbFrame, size: usize, out: &mut [f32]) {
    for (i, o) in out.iter_mut().enumerate().take(size * size) {
        let (cy, cx) = (i / size, i % size);
        let span = |c: usize, n: usize| (c * n / size, ((c + 1) * n / size).max(c * n / size + 1).min(n));
        let ((y0, y1), (x0, x1)) = (span(cy, frame.height), span(cx, frame.width));
        let mut sum = 0.0f32;
        for y in y0..y1 {
            for x in x0..x1 {
                let p = &frame.pixels[(y * frame.width + x) * 3..(y * frame.width + x) * 3 + 3];
                sum += (f32::from(p[0]) + f32::from(p[1]) + f32::from(p[2])) / (3.0 * 255.0);
            }
        }
        *o = sum / ((y1 - y0).max(1) * (x1 - x0).max(1)) as f32;
    }
}

/// Replaces the observations of `inner` by its grey, downsampled renders (module docs).
#[derive(Clone, Debug)]
pub struct PixelObservation<E> {
    inner: E,
    size: usize,
    observation_space: Space,
    /// The inner observation (computed by the inner env, then dropped).
    inner_obs: Vec<f32>,
}

impl<E: Env> PixelObservation<E> {
    /// Wraps `inner`; errors for a side of 0 or above [`MAX_PIXEL_SIZE`].
    pub fn new(inner: E, size: usize) -> Result<Self> {
        if size == 0 || size > MAX_PIXEL_SIZE {
            return Err(CoreError::InvalidArgument(format!(
                "{}: pixels must lie in 1..={MAX_PIXEL_SIZE}, got {size}",
                inner.spec().id
            )));
        }
        let space = BoxSpace { low: vec![0.0; size * size], high: vec![1.0; size * size], shape: vec![size, size] };
        let inner_obs = vec![0.0; inner.observation_space().flat_dim()];
        Ok(Self { inner, size, observation_space: Space::Box(space), inner_obs })
    }

    /// The current render as the observation.
    fn write_frame(&self, obs: &mut [f32]) -> Result<()> {
        let id = &self.inner.spec().id;
        if obs.len() != self.size * self.size {
            return Err(CoreError::Shape(format!(
                "{id}: observation buffer has {} values, {}×{} pixels need {}",
                obs.len(),
                self.size,
                self.size,
                self.size * self.size
            )));
        }
        let frame = self
            .inner
            .render()
            .ok_or_else(|| CoreError::InvalidArgument(format!("{id} does not render frames, so it has no pixels")))?;
        grey_downsample(&frame, self.size, obs);
        Ok(())
    }
}

impl<E: Env> Env for PixelObservation<E> {
    forward_env!(spec, action_space, render, state, elapsed_steps, last_episode, snapshot, parameters);

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, &mut self.inner_obs)?;
        self.write_frame(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, &mut self.inner_obs)?;
        self.write_frame(obs)?;
        Ok(outcome)
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, &mut self.inner_obs)?;
        self.write_frame(obs)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(PixelObservation {
            inner,
            size: self.size,
            observation_space: self.observation_space.clone(),
            inner_obs: self.inner_obs.clone(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsampling_averages_boxes_of_pixels() {
        // A 4×4 frame: the left half white, the right half black.
        let mut frame = RgbFrame::new(4, 4, [0, 0, 0]);
        for y in 0..4 {
            for x in 0..2 {
                frame.put(x, y, [255, 255, 255]);
            }
        }
        let mut out = [0.0f32; 4];
        grey_downsample(&frame, 2, &mut out);
        assert_eq!(out, [1.0, 0.0, 1.0, 0.0]);
        let mut one = [0.0f32; 1];
        grey_downsample(&frame, 1, &mut one);
        assert_eq!(one, [0.5]);
    }
}
