//! Two independent pieces of work on two cores: [`join`] runs them on the calling thread and
//! one of [`super::gemm`]'s persistent helper threads (a hand-off of about a microsecond, no
//! thread spawn), for callers that split a whole training step between the cores (each half of
//! a mini-batch, or each of twin critics) instead of splitting every matrix product.

use std::cell::{Cell, UnsafeCell};
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};

use super::gemm;

thread_local! {
    /// Set while this thread runs one of a [`join`]'s closures.
    static IN_JOIN: Cell<bool> = const { Cell::new(false) };
}

/// Whether [`join`] would run its two closures side by side: [`gemm::set_threads`] allows two
/// threads or more and the caller is not itself one of a `join`'s closures (whose work already
/// has a core of its own). Callers use it to decide whether splitting work pays.
pub fn two_threads() -> bool {
    gemm::allowed_threads() >= 2 && !IN_JOIN.with(Cell::get)
}

/// Runs `f` as one of a join's closures: products on this thread, no nested joins.
fn as_joined<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            IN_JOIN.with(|j| j.set(self.0));
        }
    }
    let _restore = Restore(IN_JOIN.with(|j| j.replace(true)));
    gemm::on_this_thread(f)
}

/// Runs `a` and `b` and returns both results. With [`two_threads`], one runs on this thread
/// and the other on a helper thread, each with every matrix product it makes kept on its own
/// thread ([`gemm::on_this_thread`]); otherwise (or while another thread holds the helpers)
/// `a` then `b` on this thread. The closures' arithmetic does not depend on where they run,
/// so results are the same bits either way. A panic in either is re-raised here, after both
/// have finished.
pub fn join<RA: Send, RB: Send>(a: impl FnOnce() -> RA + Send, b: impl FnOnce() -> RB + Send) -> (RA, RB) {
    if !two_threads() {
        return (a(), b());
    }
    join_on_two(a, b)
}

#[cfg(target_arch = "x86_64")]
fn join_on_two<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    /// The two closures and their results, each slot touched by the one thread that claims
    /// its unit (unit 0: `a`, unit 1: `b`).
    struct Pair<A, B, RA, RB> {
        a: UnsafeCell<Option<A>>,
        b: UnsafeCell<Option<B>>,
        ra: UnsafeCell<Option<std::thread::Result<RA>>>,
        rb: UnsafeCell<Option<std::thread::Result<RB>>>,
    }
    // SAFETY: each closure and its result slot is used by exactly one thread (the claimer of
    // its unit), and the caller reads the results only after every unit has finished.
    unsafe impl<A: Send, B: Send, RA: Send, RB: Send> Sync for Pair<A, B, RA, RB> {}

    /// # Safety
    /// `ctx` points at a live `Pair`, and each unit is run once.
    unsafe fn run_units<A, B, RA, RB>(ctx: *const (), first: usize, last: usize)
    where
        A: FnOnce() -> RA + Send,
        B: FnOnce() -> RB + Send,
    {
        // SAFETY: `join_on_two` passes its `Pair`, alive until `run_split` returns.
        let pair = unsafe { &*(ctx as *const Pair<A, B, RA, RB>) };
        for unit in first..last {
            // SAFETY: unit `unit` is claimed by this thread alone, so its slots are ours.
            unsafe {
                if unit == 0 {
                    if let Some(f) = (*pair.a.get()).take() {
                        *pair.ra.get() = Some(catch_unwind(AssertUnwindSafe(|| as_joined(f))));
                    }
                } else if let Some(f) = (*pair.b.get()).take() {
                    *pair.rb.get() = Some(catch_unwind(AssertUnwindSafe(|| as_joined(f))));
                }
            }
        }
    }

    let pair = Pair {
        a: UnsafeCell::new(Some(a)),
        b: UnsafeCell::new(Some(b)),
        ra: UnsafeCell::new(None),
        rb: UnsafeCell::new(None),
    };
    // SAFETY: `pair` outlives the call (run_split returns once both units are done); the units
    // touch disjoint slots; panics are caught inside the units, so none unwinds into the pool.
    unsafe { gemm::pool::run_split(run_units::<A, B, RA, RB>, &pair as *const Pair<A, B, RA, RB> as *const (), 2, 2) };
    let (ra, rb) = (pair.ra.into_inner(), pair.rb.into_inner());
    match (ra, rb) {
        (Some(Ok(ra)), Some(Ok(rb))) => (ra, rb),
        (Some(Err(panic)), _) | (_, Some(Err(panic))) => resume_unwind(panic),
        // run_split runs every unit before it returns.
        _ => unreachable!("fast::parallel::join: a unit did not run"),
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn join_on_two<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    std::thread::scope(|scope| {
        let handle = scope.spawn(move || as_joined(b));
        let ra = as_joined(a);
        let rb = handle.join().unwrap_or_else(|panic| resume_unwind(panic));
        (ra, rb)
    })
}

/// The split point of `len` elements into two halves for [`join`], rounded to a multiple of 64
/// (whole cache lines of f32, and whole vectors for the kernels).
pub fn halfway(len: usize) -> usize {
    (len / 2).next_multiple_of(64).min(len)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halfway_splits_on_cache_lines() {
        assert_eq!(halfway(0), 0);
        assert_eq!(halfway(100), 64);
        assert_eq!(halfway(128), 64);
        assert_eq!(halfway(1000), 512);
        assert_eq!(halfway(10), 10);
    }
}
