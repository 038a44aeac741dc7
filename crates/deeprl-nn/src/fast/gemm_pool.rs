//! The persistent helper threads of [`super::gemm`]: a product split into units (column panels
//! or row blocks of C, never k) is shared out unit by unit between the calling thread and
//! helpers that spin briefly for work and then park, so a hand-off costs about a microsecond
//! instead of a thread spawn. Units are claimed from one counter, so when a helper is slow to
//! wake (or descheduled on a loaded machine) the caller simply computes more of them itself.
//!
//! One product at a time uses the helpers; a product started on another thread meanwhile runs
//! wholly on its own thread (same results: the split never changes any element's arithmetic).

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

/// A share of a product: runs units `first .. last` of the operands behind `ctx`.
///
/// # Safety
/// `ctx` must point at whatever the task expects, valid until the task returns; shares of one
/// product run concurrently must write disjoint parts of C.
pub(in crate::fast) type Task = unsafe fn(ctx: *const (), first: usize, last: usize);

/// How long an idle helper spins before parking: long enough to bridge the gaps between the
/// products of one training step, short enough not to hold a core through an environment step.
const SPIN: Duration = Duration::from_micros(50);

/// One product as the helpers see it.
#[derive(Clone, Copy)]
struct Job {
    task: Task,
    ctx: usize,
    units: usize,
    /// The product's sequence number (the high half of [`CLAIMS`] and [`FINISHED`]).
    seq: u32,
    /// The caller's SSE control word (flush-to-zero / denormals-are-zero are per thread).
    csr: u32,
}

/// The next unclaimed unit of the current product, tagged with its sequence number:
/// `seq << 32 | unit`. A claim is a compare-and-swap, so a helper still holding an older job
/// can never claim a unit of a newer one.
static CLAIMS: AtomicU64 = AtomicU64::new(0);

/// Units of the current product finished so far, tagged the same way.
static FINISHED: AtomicU64 = AtomicU64::new(0);

/// A helper thread's mailbox.
struct Helper {
    job: Mutex<Option<Job>>,
    /// Sequence number of the latest job posted to this helper.
    posted: AtomicUsize,
    /// Set while the helper is parked (or about to park).
    parked: AtomicBool,
    thread: std::thread::Thread,
}

/// The helpers (created on first use) and the last sequence number; holding the lock is holding
/// the helpers for one product.
static HELPERS: Mutex<(Vec<&'static Helper>, u32)> = Mutex::new((Vec::new(), 0));

fn lock_ignoring_poison<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[cfg(target_arch = "x86_64")]
fn read_csr() -> u32 {
    // SAFETY: reading the SSE control word has no effect.
    #[allow(deprecated)]
    unsafe {
        std::arch::x86_64::_mm_getcsr()
    }
}

#[cfg(target_arch = "x86_64")]
fn write_csr(csr: u32) {
    // SAFETY: only the rounding/flush bits the caller's thread already runs with are copied.
    #[allow(deprecated)]
    unsafe {
        std::arch::x86_64::_mm_setcsr(csr)
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn read_csr() -> u32 {
    0
}

#[cfg(not(target_arch = "x86_64"))]
fn write_csr(_csr: u32) {}

/// Claims and runs units of product `seq` until none is left.
///
/// # Safety
/// As [`Task`], for the job's task and context, while product `seq` is being waited for.
unsafe fn work_on(job: &Job) {
    let tag = u64::from(job.seq) << 32;
    loop {
        let current = CLAIMS.load(Ordering::Acquire);
        if current & !0xffff_ffff != tag {
            return;
        }
        let unit = (current & 0xffff_ffff) as usize;
        if unit >= job.units {
            return;
        }
        if CLAIMS.compare_exchange_weak(current, current + 1, Ordering::AcqRel, Ordering::Acquire).is_err() {
            continue;
        }
        // SAFETY: the unit was claimed by this thread alone, and the poster waits until every
        // unit of `seq` is counted in FINISHED, so `ctx` is alive.
        unsafe { (job.task)(job.ctx as *const (), unit, unit + 1) };
        FINISHED.fetch_add(1, Ordering::AcqRel);
    }
}

fn helper_loop(helper: &'static Helper) {
    let mut seen = 0usize;
    loop {
        let mut idle_since = Instant::now();
        let mut spins = 0u32;
        loop {
            let posted = helper.posted.load(Ordering::Acquire);
            if posted != seen {
                seen = posted;
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(64) || idle_since.elapsed() < SPIN {
                std::hint::spin_loop();
                continue;
            }
            // Announce the park, then look once more, so a job posted in between is not missed
            // (the poster unparks whenever it sees the flag; an early unpark makes park return).
            helper.parked.store(true, Ordering::SeqCst);
            if helper.posted.load(Ordering::SeqCst) == seen {
                std::thread::park();
            }
            helper.parked.store(false, Ordering::SeqCst);
            idle_since = Instant::now();
        }
        let job = *lock_ignoring_poison(&helper.job);
        if let Some(job) = job {
            let saved = read_csr();
            write_csr(job.csr);
            // SAFETY: see `work_on`; a stale job finds its sequence number gone and returns.
            unsafe { work_on(&job) };
            write_csr(saved);
        }
    }
}

fn spawn_helper() -> Option<&'static Helper> {
    let (sender, receiver) = std::sync::mpsc::channel::<&'static Helper>();
    let handle = std::thread::Builder::new()
        .name("deeprl-gemm".into())
        .spawn(move || {
            if let Ok(helper) = receiver.recv() {
                helper_loop(helper);
            }
        })
        .ok()?;
    let helper: &'static Helper = Box::leak(Box::new(Helper {
        job: Mutex::new(None),
        posted: AtomicUsize::new(0),
        parked: AtomicBool::new(false),
        thread: handle.thread().clone(),
    }));
    sender.send(helper).ok()?;
    Some(helper)
}

/// Runs `task` over units `0 .. units` (fewer than 2³² of them) on the calling thread and up to
/// `threads - 1` helpers, each unit on whichever thread claims it first; returns when all are
/// done. Runs everything on the calling thread while another product holds the helpers or when
/// no helper can start.
///
/// # Safety
/// As [`Task`]: `ctx` valid for the whole call, and distinct units writing disjoint parts of C.
pub(in crate::fast) unsafe fn run_split(task: Task, ctx: *const (), units: usize, threads: usize) {
    let wanted_helpers = threads.min(units).saturating_sub(1);
    let mut guard = match (wanted_helpers > 0 && units < 1 << 32).then(|| HELPERS.try_lock()) {
        Some(Ok(guard)) => guard,
        Some(Err(TryLockError::Poisoned(poisoned))) => poisoned.into_inner(),
        Some(Err(TryLockError::WouldBlock)) | None => {
            // SAFETY: forwarded.
            unsafe { task(ctx, 0, units) };
            return;
        }
    };
    let (helpers, last_seq) = &mut *guard;
    while helpers.len() < wanted_helpers {
        match spawn_helper() {
            Some(helper) => helpers.push(helper),
            None => break,
        }
    }
    // 0 is the retired tag.
    let seq = last_seq.wrapping_add(1).max(1);
    *last_seq = seq;
    let tag = u64::from(seq) << 32;
    FINISHED.store(tag, Ordering::SeqCst);
    CLAIMS.store(tag, Ordering::SeqCst);
    let job = Job { task, ctx: ctx as usize, units, seq, csr: read_csr() };
    for helper in helpers.iter().take(wanted_helpers) {
        *lock_ignoring_poison(&helper.job) = Some(job);
        helper.posted.fetch_add(1, Ordering::SeqCst);
        if helper.parked.load(Ordering::SeqCst) {
            helper.thread.unpark();
        }
    }
    // SAFETY: forwarded; this thread claims units like any helper.
    unsafe { work_on(&job) };
    let mut spins = 0u32;
    while FINISHED.load(Ordering::Acquire) != tag | units as u64 {
        spins = spins.wrapping_add(1);
        // A helper is finishing a unit it claimed; on a loaded machine it may be descheduled.
        if spins.is_multiple_of(1024) {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
    // Retire the sequence number so a late helper claims nothing.
    CLAIMS.store(0, Ordering::SeqCst);
}
