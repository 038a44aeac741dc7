//! Where training time goes: an opt-in, process-wide profile of wall time by [`Phase`]
//! (environment steps, network forward and backward passes, optimiser steps, buffers, logging).
//!
//! Off by default, and then a [`scope`] costs one relaxed atomic load. When [`enable`]d, each
//! thread keeps a stack of open scopes and charges time *exclusively*: entering a nested scope
//! (a policy forward pass inside an environment-collection scope) pauses the outer one, so the
//! phases add up to at most the wall time of one thread. Threads add into the same totals (a
//! run on two threads can show more phase time than wall time). Timing never changes what a
//! run computes.

use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// What a span of time was spent on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Phase {
    /// Environment `reset` and `step` (physics, rendering of observations).
    Env,
    /// Network forward passes (acting, targets, losses).
    Forward,
    /// Network backward passes (gradients).
    Backward,
    /// Optimiser steps and target-network updates.
    Optimizer,
    /// Replay and rollout buffers: storing, sampling, advantage computation.
    Buffer,
    /// Metrics, TensorBoard events and checkpoints.
    Logging,
}

impl Phase {
    /// Every phase, in report order.
    pub const ALL: [Phase; 6] =
        [Phase::Env, Phase::Forward, Phase::Backward, Phase::Optimizer, Phase::Buffer, Phase::Logging];

    /// The lower-case name reports use.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Env => "env",
            Phase::Forward => "forward",
            Phase::Backward => "backward",
            Phase::Optimizer => "optimizer",
            Phase::Buffer => "buffer",
            Phase::Logging => "logging",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

static ENABLED: AtomicBool = AtomicBool::new(false);
static TOTAL_NS: [AtomicU64; 6] = [const { AtomicU64::new(0) }; 6];
static CALLS: [AtomicU64; 6] = [const { AtomicU64::new(0) }; 6];

/// One thread's open scopes: the phase being charged and when the charge began.
struct Stack {
    open: Vec<Phase>,
    since: Option<Instant>,
}

thread_local! {
    static STACK: RefCell<Stack> = const { RefCell::new(Stack { open: Vec::new(), since: None }) };
}

fn charge(phase: Phase, since: Instant, now: Instant) {
    let ns = u64::try_from(now.duration_since(since).as_nanos()).unwrap_or(u64::MAX);
    TOTAL_NS[phase.index()].fetch_add(ns, Ordering::Relaxed);
}

/// Turns the profile on or off (process-wide); turning it on clears the totals.
pub fn enable(on: bool) {
    if on {
        reset();
    }
    ENABLED.store(on, Ordering::Relaxed);
}

/// Whether the profile is on.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// Clears the totals.
pub fn reset() {
    for (t, c) in TOTAL_NS.iter().zip(&CALLS) {
        t.store(0, Ordering::Relaxed);
        c.store(0, Ordering::Relaxed);
    }
}

/// Time charged so far to each phase, and the number of scopes opened for it.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Totals {
    /// Seconds per phase, in [`Phase::ALL`] order.
    pub seconds: [f64; 6],
    /// Scopes per phase.
    pub calls: [u64; 6],
}

impl Totals {
    /// Seconds charged to `phase`.
    pub fn of(&self, phase: Phase) -> f64 {
        self.seconds[phase.index()]
    }

    /// Seconds charged to any phase.
    pub fn sum(&self) -> f64 {
        self.seconds.iter().sum()
    }
}

/// The totals since the profile was enabled or last [`reset`].
pub fn totals() -> Totals {
    let mut out = Totals::default();
    for (i, (t, c)) in TOTAL_NS.iter().zip(&CALLS).enumerate() {
        out.seconds[i] = t.load(Ordering::Relaxed) as f64 * 1e-9;
        out.calls[i] = c.load(Ordering::Relaxed);
    }
    out
}

/// An open scope; charges its phase until dropped.
#[must_use = "a scope charges its phase until it is dropped"]
pub struct Scope {
    active: bool,
}

/// Opens a scope of `phase` on this thread (nothing when the profile is off).
pub fn scope(phase: Phase) -> Scope {
    if !ENABLED.load(Ordering::Relaxed) {
        return Scope { active: false };
    }
    let now = Instant::now();
    STACK.with(|s| {
        let mut s = s.borrow_mut();
        if let (Some(&outer), Some(since)) = (s.open.last(), s.since) {
            charge(outer, since, now);
        }
        s.open.push(phase);
        s.since = Some(now);
    });
    CALLS[phase.index()].fetch_add(1, Ordering::Relaxed);
    Scope { active: true }
}

impl Drop for Scope {
    fn drop(&mut self) {
        if !self.active {
            return;
        }
        let now = Instant::now();
        STACK.with(|s| {
            let mut s = s.borrow_mut();
            if let (Some(phase), Some(since)) = (s.open.pop(), s.since) {
                charge(phase, since, now);
            }
            s.since = if s.open.is_empty() { None } else { Some(now) };
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spin(ms: u64) {
        let t = Instant::now();
        while t.elapsed().as_millis() < u128::from(ms) {
            std::hint::black_box(0);
        }
    }

    /// One test drives the process-wide switch (tests run in parallel threads), with phases
    /// nothing else in this crate opens.
    #[test]
    fn nested_scopes_charge_exclusively_and_nothing_is_charged_while_off() {
        enable(true);
        let wall = Instant::now();
        {
            let _outer = scope(Phase::Logging);
            spin(20);
            {
                let _inner = scope(Phase::Optimizer);
                spin(30);
            }
            spin(10);
        }
        let wall = wall.elapsed().as_secs_f64();
        let t = totals();
        // At least the spun time in each; exclusive, so together no more than the wall time
        // (charged inclusively, the outer scope alone would take all of it).
        assert!(t.of(Phase::Logging) >= 0.030 && t.of(Phase::Optimizer) >= 0.030, "{t:?}");
        assert!(t.of(Phase::Logging) + t.of(Phase::Optimizer) <= wall + 1e-6, "{t:?} against wall {wall}");
        assert_eq!((t.calls[Phase::Logging.index()], t.calls[Phase::Optimizer.index()]), (1, 1));
        enable(false);
        {
            let _b = scope(Phase::Logging);
            spin(5);
        }
        let mine = |t: Totals| (t.of(Phase::Logging), t.of(Phase::Optimizer));
        assert_eq!(mine(totals()), mine(t), "charged while off");
        enable(true);
        assert_eq!(mine(totals()), (0.0, 0.0), "enabling clears the totals");
        enable(false);
    }
}
