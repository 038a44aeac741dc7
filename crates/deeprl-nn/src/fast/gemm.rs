//! The one module every matrix product of [`crate::fast`] goes through.
//!
//! All matrices are f32, row-major and contiguous. A product is `C = α·op(A)·op(B) + β·C` where
//! `op` is the identity or the transpose ([`Mat::t`]).
//!
//! Kernels, picked per call:
//! - a matrix–vector product ([`matvec`], vectorised for AVX-512/AVX2 with a fixed summation
//!   order) when op(A) has one row or op(B) one column (batch-1 inference, a critic's one-unit
//!   output layer and its weight gradient), where a tiled GEMM wastes most of its arithmetic;
//! - otherwise, by default ([`Kernel::GemmCrate`]), the `gemm` crate's results (the kernels
//!   candle 0.11 uses): on CPUs with AVX-512F our own kernels compute the shapes of RL networks
//!   the crate is slow at (k ≤ 512: few columns or rows, k ≤ 2; middle layers too when
//!   splitting over threads, and shallow weight gradients, on packed column panels of op(B)
//!   that stay in L1, see gemm_packed.rs) with exactly the crate's arithmetic per element, so
//!   the results are bit-identical to the crate's; the rest goes to the crate itself.
//!   [`Kernel::GemmCrateOnly`] sends everything to the crate, and [`Kernel::Blocked`]
//!   everything to our register-blocked kernel ([`matmul_blocked`]).
//!
//! Products run on the calling thread unless [`set_threads`] says otherwise; then big products
//! are split over column panels or row blocks of C (never over k) between the caller and
//! persistent helper threads, so results do not depend on the thread count.
//! Swapping in another kernel (bf16/AMX) is a change to this file only: add a [`Kernel`] variant
//! and its branch.

use std::cell::{Cell, RefCell};
use std::sync::atomic::{AtomicUsize, Ordering};

use super::multiversion::multiversion;
use crate::error::{NnError, Result};

#[path = "gemm_packed.rs"]
#[cfg(target_arch = "x86_64")]
mod packed;
#[path = "gemm_pool.rs"]
#[cfg(target_arch = "x86_64")]
pub(super) mod pool;
#[path = "gemm_skinny.rs"]
#[cfg(target_arch = "x86_64")]
mod skinny;

/// Threads each product may use (1: on the calling thread only).
static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets how many threads each matrix product may use (≥ 1; default 1). With more than one, our
/// kernels split products of at least [`PARALLEL_MIN_FLOPS`] over column panels or row blocks of
/// C between the calling thread and persistent helper threads (which spin for about 50 µs after
/// a product, then park), bit-identical to one thread; products left to the `gemm` crate run on
/// the rayon global pool.
pub fn set_threads(n: usize) -> Result<()> {
    if let Err(deeprl_core::CoreError::InvalidArgument(why)) =
        deeprl_core::resources::check_threads("fast::gemm::set_threads: thread count", n)
    {
        return Err(NnError::InvalidArgument(why));
    }
    THREADS.store(n, Ordering::Relaxed);
    Ok(())
}

/// How many threads each matrix product may use now (on this thread: 1 inside
/// [`on_this_thread`]).
pub fn threads() -> usize {
    if LOCAL_ONLY.with(Cell::get) { 1 } else { THREADS.load(Ordering::Relaxed) }
}

/// How many threads [`set_threads`] allows, whatever [`on_this_thread`] says: what a caller
/// reads to decide whether to run independent work on several threads itself.
pub fn allowed_threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

thread_local! {
    /// Set inside [`on_this_thread`].
    static LOCAL_ONLY: Cell<bool> = const { Cell::new(false) };
}

/// Restores the previous [`LOCAL_ONLY`] value, also when `f` panics.
struct LocalOnlyGuard(bool);

impl Drop for LocalOnlyGuard {
    fn drop(&mut self) {
        LOCAL_ONLY.with(|l| l.set(self.0));
    }
}

/// Runs `f` with every product it makes on the calling thread, whatever [`set_threads`] says:
/// for callers that already keep each core busy with independent work (an agent's two critics
/// on two threads), where splitting each product as well would put three threads on two cores.
/// Results are the same bits either way (the split never changes any element's arithmetic).
pub fn on_this_thread<R>(f: impl FnOnce() -> R) -> R {
    let _restore = LocalOnlyGuard(LOCAL_ONLY.with(|l| l.replace(true)));
    f()
}

/// Which kernel family [`matmul`] uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Kernel {
    /// The `gemm` crate's results (the default): with AVX-512F, the shapes it is slow at run on
    /// our kernels with its arithmetic (bit-identical results), the rest on the crate.
    #[default]
    GemmCrate,
    /// Ours ([`matmul_blocked`]) on CPUs with AVX-512F, the `gemm` crate's elsewhere. Its
    /// multi-threaded products are bit-identical to its one-thread ones.
    Blocked,
    /// Every product on the `gemm` crate itself (the same results as [`Kernel::GemmCrate`],
    /// slower; for comparisons).
    GemmCrateOnly,
}

/// 0: [`Kernel::GemmCrate`], 1: [`Kernel::Blocked`], 2: [`Kernel::GemmCrateOnly`].
static KERNEL: AtomicUsize = AtomicUsize::new(0);

/// Chooses the kernel family for all later products, on every thread. [`Kernel::Blocked`]
/// differs from the others in the last bits on some shapes (k ≤ 2, k > 512, small forward
/// products), so a run is reproducible only with the same choice.
pub fn set_kernel(kernel: Kernel) {
    let code = match kernel {
        Kernel::GemmCrate => 0,
        Kernel::Blocked => 1,
        Kernel::GemmCrateOnly => 2,
    };
    KERNEL.store(code, Ordering::Relaxed);
}

/// The kernel family [`matmul`] uses now.
pub fn kernel() -> Kernel {
    match KERNEL.load(Ordering::Relaxed) {
        1 => Kernel::Blocked,
        2 => Kernel::GemmCrateOnly,
        _ => Kernel::GemmCrate,
    }
}

/// Products smaller than this many floating-point operations (2·m·n·k) stay on one thread
/// (below it the hand-off to a helper costs more than it saves).
pub const PARALLEL_MIN_FLOPS: usize = 1 << 20;

fn parallelism(threads: usize) -> gemm::Parallelism {
    match threads {
        0 | 1 => gemm::Parallelism::None,
        n => gemm::Parallelism::Rayon(n),
    }
}

/// A borrowed row-major `rows × cols` matrix, used as itself or transposed.
#[derive(Clone, Copy, Debug)]
pub struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    transposed: bool,
}

impl<'a> Mat<'a> {
    /// Views `data` as a row-major `rows × cols` matrix; errors unless `data.len() == rows·cols`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Result<Self> {
        if rows.checked_mul(cols) != Some(data.len()) {
            return Err(NnError::Shape(format!(
                "fast::gemm::Mat: {} values cannot form a {rows}x{cols} matrix",
                data.len()
            )));
        }
        Ok(Self { data, rows, cols, transposed: false })
    }

    /// The transpose (no copy: only the strides change).
    pub fn t(self) -> Self {
        Self { transposed: !self.transposed, ..self }
    }

    /// Rows of op(self).
    pub fn op_rows(&self) -> usize {
        if self.transposed { self.cols } else { self.rows }
    }

    /// Columns of op(self).
    pub fn op_cols(&self) -> usize {
        if self.transposed { self.rows } else { self.cols }
    }

    /// (row stride, column stride) of op(self) in elements.
    fn op_strides(&self) -> (isize, isize) {
        let (stored_row, stored_col) = (self.cols as isize, 1isize);
        if self.transposed { (stored_col, stored_row) } else { (stored_row, stored_col) }
    }

    /// Element (i, j) of op(self).
    fn at(&self, i: usize, j: usize) -> f32 {
        if self.transposed { self.data[j * self.cols + i] } else { self.data[i * self.cols + j] }
    }
}

/// Checks the shapes of `C = op(A)·op(B)` against `c.len()` and returns (m, n, k).
fn product_shape(a: &Mat<'_>, b: &Mat<'_>, c_len: usize) -> Result<(usize, usize, usize)> {
    let (m, k) = (a.op_rows(), a.op_cols());
    let n = b.op_cols();
    if b.op_rows() != k {
        return Err(NnError::Shape(format!(
            "fast::gemm: op(A) is {m}x{k} but op(B) is {}x{n}: inner dimensions differ",
            b.op_rows()
        )));
    }
    if m * n != c_len {
        return Err(NnError::Shape(format!("fast::gemm: C has {c_len} values, the {m}x{n} product needs {}", m * n)));
    }
    Ok((m, n, k))
}

/// `c = alpha·op(a)·op(b) + beta·c`, with `c` a row-major `m × n` slice. With `beta == 0` the old
/// contents of `c` are ignored (NaN included), as in BLAS.
pub fn matmul(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) -> Result<()> {
    matmul_on(kernel(), threads(), alpha, a, b, beta, c)
}

/// [`matmul`] with the kernel family and thread count given rather than read from the globals.
#[allow(clippy::too_many_arguments)]
fn matmul_on(
    kernel: Kernel,
    threads: usize,
    alpha: f32,
    a: Mat<'_>,
    b: Mat<'_>,
    beta: f32,
    c: &mut [f32],
) -> Result<()> {
    let (m, n, k) = product_shape(&a, &b, c.len())?;
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 || alpha == 0.0 {
        scale(c, beta);
        return Ok(());
    }
    // One row or one column: a matrix–vector product (a 1 × k or k × 1 operand is contiguous
    // whichever way it is stored).
    if n == 1 {
        return matvec(alpha, a, b.data, beta, c);
    }
    if m == 1 {
        return matvec(alpha, b.t(), a.data, beta, c);
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        match kernel {
            Kernel::Blocked => {
                matmul_avx512(m, n, k, alpha, a, b, beta, c, threads);
                return Ok(());
            }
            Kernel::GemmCrate => {
                if let Some(path) = crate_identical_path(m, n, k, &a, &b, threads) {
                    // SAFETY: AVX-512F was detected; the shapes were checked above.
                    unsafe { run_path(path, m, n, k, alpha, a, b, beta, c, threads) };
                    return Ok(());
                }
            }
            Kernel::GemmCrateOnly => {}
        }
    }
    matmul_gemm_crate(m, n, k, alpha, a, b, beta, c, threads);
    Ok(())
}

/// Our kernels that reproduce the `gemm` crate's arithmetic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Path {
    /// k ≤ 2: the crate's `gevv` (separately rounded terms), [`skinny::depth2_rows`].
    Depth2,
    /// 2 ≤ n ≤ 8: one FMA chain per element, vectors along the rows of C.
    FewColumns,
    /// One FMA chain per element in 12 × 32 register tiles ([`avx512::panels`]).
    Tiles,
    /// One FMA chain per element in 12 × 32 register tiles over packed column panels of op(B)
    /// ([`packed::matmul`]).
    Packed,
}

/// Deepest k for which the `gemm` crate sums every element in one FMA chain (its depth blocks
/// are at least 512 deep, `k.min(512)` for small products); deeper products go to the crate.
const MAX_SEQUENTIAL_DEPTH: usize = 512;

/// Widest C for [`Path::FewColumns`].
const FEW_COLUMNS_MAX: usize = 24;

/// Which of our kernels computes `op(A)·op(B)` (m, n ≥ 2, k ≥ 1) exactly as the `gemm` crate
/// 0.19 would on an AVX-512 CPU and is the fastest for the shape on `threads` threads, or None
/// to leave the product to the crate.
///
/// The crate works on Cᵀ (our C is row-major); with both operands contiguous along k
/// (op(A) = A, op(B) = Bᵀ) and m·n ≤ 256 it uses horizontal dot-product kernels (lane-wise
/// partial sums), which stay with the crate; otherwise k ≤ 2 goes to its `gevv` and everything
/// else to its micro-kernel: per element one FMA chain over k from 0 for k ≤ 512, then
/// `α·acc` (β = 0), `fma(α, acc, C)` (β = 1) or `β·C + α·acc`.
fn crate_identical_path(m: usize, n: usize, k: usize, a: &Mat<'_>, b: &Mat<'_>, threads: usize) -> Option<Path> {
    let horizontal = !a.transposed && b.transposed && m * n <= 256;
    if horizontal || k > MAX_SEQUENTIAL_DEPTH {
        return None;
    }
    if k <= 2 {
        return Some(Path::Depth2);
    }
    // Few columns: vectors along the rows of C, unless op(A) would need a transposed copy that
    // costs more than the lanes the tiles waste (forward products with n ≤ 8).
    if n <= FEW_COLUMNS_MAX && (a.transposed || n > 8) {
        return Some(Path::FewColumns);
    }
    // Few rows or few columns: the 12 × 32 tiles reading B in place waste the least (no lane
    // spent on a packing edge).
    if m <= 16 || n <= 8 {
        return Some(Path::Tiles);
    }
    // Middle layers on one thread: measured (benches/gemm.rs, loaded 2-core box, best of 150
    // 1 ms windows) the crate and our packed panels are within ±10% of each other at 64–400
    // rows/columns and k = 64–400, except forward products of at most 64 rows (our in-place
    // tiles 1.1–1.3× faster) and weight gradients of depth ≤ 64 (packed panels 1.0–1.15×).
    // With more threads our packed panels run them all, split over the helpers (0.9–1.9× the
    // crate on rayon, measured with the second core often busy; mostly at least as fast as the
    // in-place tiles, whose transposed copy of B is made on the calling thread alone).
    if threads <= 1 {
        if !a.transposed && b.transposed && m <= 64 {
            return Some(Path::Tiles);
        }
        if a.transposed && !b.transposed && k <= 64 {
            return Some(Path::Packed);
        }
        return None;
    }
    Some(Path::Packed)
}

/// Runs `f(first, last)` over units `0 .. units` of a product of `flops` operations, split
/// between `threads` threads when it is at least [`PARALLEL_MIN_FLOPS`].
#[cfg(target_arch = "x86_64")]
fn split_units<F: Fn(usize, usize) + Sync>(units: usize, flops: usize, threads: usize, f: &F) {
    if threads <= 1 || units < 2 || flops < PARALLEL_MIN_FLOPS {
        f(0, units);
        return;
    }
    /// # Safety
    /// `ctx` points at a live `F`.
    unsafe fn trampoline<F: Fn(usize, usize) + Sync>(ctx: *const (), first: usize, last: usize) {
        // SAFETY: `split_units` passes `f`, borrowed for the whole `run_split` call.
        unsafe { (*(ctx as *const F))(first, last) }
    }
    // SAFETY: `f` outlives the call (run_split returns only when every share is done) and is
    // Sync; the kernels' unit ranges write disjoint parts of C.
    unsafe { pool::run_split(trampoline::<F>, f as *const F as *const (), units, threads) };
}

/// Read-only operands and C's base pointer, shared between the threads of one product.
#[cfg(target_arch = "x86_64")]
struct Shared<T>(T);
// SAFETY: used only for kernel operands (read-only pointers into slices the caller keeps
// borrowed until every share has finished) and C's base pointer (shares write disjoint parts).
#[cfg(target_arch = "x86_64")]
unsafe impl<T> Sync for Shared<T> {}

#[cfg(target_arch = "x86_64")]
impl<T> Shared<T> {
    /// The wrapped value (a method, so closures capture the whole Sync wrapper).
    fn get(&self) -> &T {
        &self.0
    }
}

thread_local! {
    /// The transposed copy of A, reused between products on this thread.
    static TRANSPOSED_A: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Runs `path` (from [`crate_identical_path`]) on the checked shapes.
///
/// # Safety
/// AVX-512F must be available; m, n, k ≥ 1 and the operands must match them.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
unsafe fn run_path(
    path: Path,
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: Mat<'_>,
    b: Mat<'_>,
    beta: f32,
    c: &mut [f32],
    threads: usize,
) {
    let flops = 2 * m * n * k;
    match path {
        Path::Tiles => matmul_avx512(m, n, k, alpha, a, b, beta, c, threads),
        Path::Packed => {
            let (a_rs, a_cs) = a.op_strides();
            let (b_rs, b_cs) = b.op_strides();
            let prod = packed::Product {
                m,
                n,
                k,
                a: a.data.as_ptr(),
                a_rs: a_rs as usize,
                a_cs: a_cs as usize,
                b: b.data.as_ptr(),
                b_rs: b_rs as usize,
                b_cs: b_cs as usize,
                alpha,
                beta,
            };
            // SAFETY: AVX-512F was detected; the operands hold the checked shapes and `c` is a
            // unique borrow of m·n values.
            unsafe { packed::matmul(&prod, c.as_mut_ptr(), threads) };
        }
        Path::Depth2 => {
            let (a_rs, a_cs) = if a.transposed { (1, a.cols) } else { (a.cols, 1) };
            let run = |b_data: &[f32], c: &mut [f32]| {
                let ops = skinny::Depth2Operands {
                    n,
                    k,
                    a: a.data.as_ptr(),
                    a_rs,
                    a_cs,
                    b: b_data.as_ptr(),
                    ldb: n,
                    alpha,
                    beta,
                };
                let shared = Shared((ops, c.as_mut_ptr()));
                // SAFETY: rows first .. last of C are written by one share only; AVX-512F was
                // detected and the operands hold the checked shapes.
                split_units(m, flops, threads, &|first, last| unsafe {
                    skinny::depth2_rows(&shared.get().0, shared.get().1, first, last)
                });
            };
            if b.transposed {
                TRANSPOSED_B.with_borrow_mut(|buf| {
                    buf.resize(k * n, 0.0);
                    // SAFETY: AVX-512F was detected; `b` holds n·k values and `buf` k·n.
                    unsafe { avx512::transpose(b.data, n, k, buf) };
                    run(buf, c);
                });
            } else {
                run(b.data, c);
            }
        }
        Path::FewColumns => {
            let Some((kernel, rows_per_block)) = skinny::col_kernel(n) else {
                matmul_avx512(m, n, k, alpha, a, b, beta, c, threads);
                return;
            };
            let (b_rs, b_cs) = b.op_strides();
            let run = |a_cols: &[f32], c: &mut [f32]| {
                let ops = skinny::ColOperands {
                    m,
                    k,
                    a: a_cols.as_ptr(),
                    lda: m,
                    b: b.data.as_ptr(),
                    b_rs: b_rs as usize,
                    b_cs: b_cs as usize,
                    alpha,
                    beta,
                };
                let shared = Shared((ops, c.as_mut_ptr()));
                // SAFETY: row blocks first .. last of C are written by one share only; AVX-512F
                // (and with it FMA) was detected and the operands hold the checked shapes.
                split_units(m.div_ceil(rows_per_block), flops, threads, &|first, last| unsafe {
                    kernel(&shared.get().0, shared.get().1, first, last)
                });
            };
            if a.transposed {
                // op(A) = Aᵀ with A stored k × m: its columns are A's rows, contiguous already.
                run(a.data, c);
            } else {
                TRANSPOSED_A.with_borrow_mut(|buf| {
                    buf.resize(k * m, 0.0);
                    // SAFETY: AVX-512F was detected; `a` holds m·k values and `buf` k·m.
                    unsafe { avx512::transpose(a.data, m, k, buf) };
                    run(buf, c);
                });
            }
        }
    }
}

/// [`matmul`] on our AVX-512 kernel with an explicit thread count (≥ 1), whatever
/// [`set_kernel`] and [`set_threads`] say: 12 × 32 register tiles, op(A) read through broadcasts
/// at any stride, B read in place (copied once, transposed, when op(B) = Bᵀ). Products of at
/// least [`PARALLEL_MIN_FLOPS`] are split over column panels of C between the caller and helper
/// threads, never over k, so the result is bit-identical for every thread count (and, for
/// 3 ≤ k ≤ 512 outside the `gemm` crate's horizontal kernels, to [`Kernel::GemmCrate`]). On CPUs without AVX-512F it is
/// the `gemm` crate's one-thread product.
pub fn matmul_blocked(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32], threads: usize) -> Result<()> {
    let (m, n, k) = product_shape(&a, &b, c.len())?;
    if threads == 0 {
        return Err(NnError::InvalidArgument("fast::gemm::matmul_blocked: thread count must be at least 1".into()));
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 || alpha == 0.0 {
        scale(c, beta);
        return Ok(());
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        matmul_avx512(m, n, k, alpha, a, b, beta, c, threads);
        return Ok(());
    }
    matmul_gemm_crate(m, n, k, alpha, a, b, beta, c, threads);
    Ok(())
}

thread_local! {
    /// The transposed copy of B, reused between products on this thread.
    static TRANSPOSED_B: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// [`matmul`] on the AVX-512 kernel (shapes already checked; m, n, k ≥ 1).
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn matmul_avx512(
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: Mat<'_>,
    b: Mat<'_>,
    beta: f32,
    c: &mut [f32],
    threads: usize,
) {
    let (a_rs, a_cs) = if a.transposed { (1, a.cols) } else { (a.cols, 1) };
    let run = |b_data: &[f32], c: &mut [f32]| {
        let ops = avx512::Operands { m, n, k, a: a.data.as_ptr(), a_rs, a_cs, b: b_data.as_ptr(), ldb: n, alpha, beta };
        run_panels(&ops, c, threads);
    };
    if b.transposed {
        // op(B) = Bᵀ with B stored n × k: copy it once into k × n so the kernel reads rows.
        TRANSPOSED_B.with_borrow_mut(|buf| {
            buf.resize(k * n, 0.0);
            // SAFETY: AVX-512F was detected; `b` holds n·k values and `buf` k·n.
            unsafe { avx512::transpose(b.data, n, k, buf) };
            run(buf, c);
        });
    } else {
        run(b.data, c);
    }
}

/// Splits the column panels of C between up to `threads` threads (one when the product is
/// small) and runs them.
#[cfg(target_arch = "x86_64")]
fn run_panels(ops: &avx512::Operands, c: &mut [f32], threads: usize) {
    let shared = Shared((*ops, c.as_mut_ptr()));
    let flops = 2 * ops.m * ops.n * ops.k;
    // SAFETY: `matmul` checked that `ops` describes op(A) m×k, B k×n (row stride n) and `c`
    // m×n; AVX-512F was detected; each share writes its own column panels.
    split_units(ops.n.div_ceil(avx512::NR), flops, threads, &|first, last| unsafe {
        avx512::panels(&shared.get().0, shared.get().1, first, last)
    });
}

/// [`matmul`] on the `gemm` crate (shapes already checked), on the rayon pool when `threads > 1`.
#[allow(clippy::too_many_arguments)]
fn matmul_gemm_crate(
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: Mat<'_>,
    b: Mat<'_>,
    beta: f32,
    c: &mut [f32],
    threads: usize,
) {
    let (a_rs, a_cs) = a.op_strides();
    let (b_rs, b_cs) = b.op_strides();
    // SAFETY: `product_shape` checked that `a` holds op(A) (m×k), `b` holds op(B) (k×n) and `c`
    // holds m×n values under the strides passed; `c` is a unique borrow, so no operand aliases it.
    // The gemm crate computes dst = alpha_g·dst + beta_g·lhs·rhs, hence the swapped scalars.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            beta != 0.0,
            a.data.as_ptr(),
            a_cs,
            a_rs,
            b.data.as_ptr(),
            b_cs,
            b_rs,
            beta,
            alpha,
            false,
            false,
            false,
            parallelism(threads),
        );
    }
}

/// `c = beta·c`, where `beta == 0` writes zeros whatever `c` held.
fn scale(c: &mut [f32], beta: f32) {
    if beta == 0.0 {
        c.fill(0.0);
    } else if beta != 1.0 {
        c.iter_mut().for_each(|x| *x *= beta);
    }
}

/// `y = alpha·op(a)·x + beta·y` (a matrix–vector product; `beta == 0` ignores the old `y`).
pub fn matvec(alpha: f32, a: Mat<'_>, x: &[f32], beta: f32, y: &mut [f32]) -> Result<()> {
    let (m, k) = (a.op_rows(), a.op_cols());
    if x.len() != k || y.len() != m {
        return Err(NnError::Shape(format!(
            "fast::gemm::matvec: op(A) is {m}x{k}, x has {} values and y {}",
            x.len(),
            y.len()
        )));
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: AVX-512F was detected; `a` holds m·k values, `x` k and `y` m (checked above).
        unsafe {
            if a.transposed {
                skinny::axpy_rows(a.data.as_ptr(), m, k, x.as_ptr(), alpha, beta, y.as_mut_ptr());
            } else {
                skinny::dot_rows(a.data.as_ptr(), k, x.as_ptr(), alpha, beta, y.as_mut_ptr(), 0, m);
            }
        }
        return Ok(());
    }
    matvec_portable(alpha, a, x, beta, y);
    Ok(())
}

/// [`matvec`] without intrinsics (shapes already checked): the arithmetic every version of it
/// reproduces.
fn matvec_portable(alpha: f32, a: Mat<'_>, x: &[f32], beta: f32, y: &mut [f32]) {
    let (m, k) = (a.op_rows(), a.op_cols());
    if a.transposed {
        // op(A) = Aᵀ with A stored k×m: y = Σ_p x[p]·A[p, :], row by row (contiguous axpys).
        scale(y, beta);
        axpy_rows(a.data, m, k, x, alpha, y);
    } else {
        dot_rows(a.data, k, x, alpha, beta, y);
    }
}

multiversion! {
    /// `y += alpha · Σ_p x[p]·A[p, :]` for `A [k × m]` row-major.
    fn axpy_rows(a: &[f32], m: usize, k: usize, x: &[f32], alpha: f32, y: &mut [f32]) {
        for (p, row) in a.chunks_exact(m.max(1)).enumerate().take(k) {
            let coef = alpha * x[p];
            y.iter_mut().zip(row).for_each(|(yi, &aij)| *yi += coef * aij);
        }
    }
}

multiversion! {
    /// `y[i] = alpha·(A[i, :]·x) + beta·y[i]` for `A [m × k]` row-major (`beta == 0` ignores `y`).
    fn dot_rows(a: &[f32], k: usize, x: &[f32], alpha: f32, beta: f32, y: &mut [f32]) {
        for (i, yi) in y.iter_mut().enumerate() {
            let dot = dot(&a[i * k..(i + 1) * k], x);
            *yi = if beta == 0.0 { alpha * dot } else { alpha * dot + beta * *yi };
        }
    }
}

/// Lanes of [`dot`]'s partial sums: two AVX-512 registers, so two addition chains overlap.
const DOT_LANES: usize = 32;

/// Dot product with [`DOT_LANES`] independent partial sums, so the loop vectorises without
/// reassociating (the same sum on every instruction set).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; DOT_LANES];
    let (a_chunks, b_chunks) = (a.chunks_exact(DOT_LANES), b.chunks_exact(DOT_LANES));
    let (a_tail, b_tail) = (a_chunks.remainder(), b_chunks.remainder());
    for (ca, cb) in a_chunks.zip(b_chunks) {
        for l in 0..DOT_LANES {
            acc[l] += ca[l] * cb[l];
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in a_tail.iter().zip(b_tail) {
        tail += x * y;
    }
    let mut width = DOT_LANES;
    while width > 1 {
        width /= 2;
        for l in 0..width {
            acc[l] += acc[l + width];
        }
    }
    acc[0] + tail
}

/// The textbook triple loop with f64 accumulation: the reference the kernels are tested against.
pub fn matmul_reference(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) -> Result<()> {
    let (m, n, k) = product_shape(&a, &b, c.len())?;
    for i in 0..m {
        for j in 0..n {
            let dot: f64 = (0..k).map(|p| f64::from(a.at(i, p)) * f64::from(b.at(p, j))).sum();
            let old = if beta == 0.0 { 0.0 } else { f64::from(beta) * f64::from(c[i * n + j]) };
            c[i * n + j] = (f64::from(alpha) * dot + old) as f32;
        }
    }
    Ok(())
}

/// The AVX-512 kernels: a register-blocked `MR × 16·NV` micro-kernel that reads op(A) through
/// broadcasts (any strides) and a row-major B directly, so only a transposed B is copied.
///
/// Every element of C is one sequential sum over k (FMA by FMA, p = 0, 1, …) whatever the tile,
/// the edge or the thread that computes it, so results do not depend on the thread count.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Rows of op(A) per micro-tile.
    pub(super) const MR: usize = 12;

    /// Operands of one product, as raw parts (checked by the caller).
    #[derive(Clone, Copy)]
    pub(super) struct Operands {
        pub m: usize,
        pub n: usize,
        pub k: usize,
        /// op(A)(i, p) = a[i·a_rs + p·a_cs].
        pub a: *const f32,
        pub a_rs: usize,
        pub a_cs: usize,
        /// op(B)(p, j) = b[p·ldb + j] (row-major).
        pub b: *const f32,
        pub ldb: usize,
        pub alpha: f32,
        pub beta: f32,
    }

    /// The mask of the first `cols` (≤ 16) lanes.
    #[inline(always)]
    fn lane_mask(cols: usize) -> __mmask16 {
        if cols >= 16 { 0xffff } else { ((1u32 << cols) - 1) as __mmask16 }
    }

    /// One `R × 16·NV` tile: `C[i, j] = α·Σ_p op(A)(i, p)·B(p, j) + β·C[i, j]` for the first `rows`
    /// (= R) rows and `cols` ≤ 16·NV columns starting at `a`, `b`, `c`.
    ///
    /// # Safety
    /// AVX-512F must be available; `a` must be readable at `r·a_rs + p·a_cs` for r < R, p < k;
    /// `b` at `p·ldb + j` for j < cols; `c` writable (and readable when β ≠ 0) at `r·ldc + j`.
    #[target_feature(enable = "avx512f,fma")]
    #[allow(clippy::needless_range_loop)] // index loops over the register tile read clearest
    unsafe fn tile<const R: usize, const NV: usize>(
        ops: &Operands,
        a: *const f32,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        cols: usize,
    ) {
        let mut masks = [0 as __mmask16; NV];
        for (v, mask) in masks.iter_mut().enumerate() {
            *mask = lane_mask(cols.saturating_sub(16 * v));
        }
        let mut acc = [[_mm512_setzero_ps(); NV]; R];
        let (a_rs, a_cs, ldb) = (ops.a_rs, ops.a_cs, ops.ldb);
        // SAFETY (whole body): the caller guarantees every address read or written below is in
        // bounds; masked loads and stores touch no lane outside the mask.
        unsafe {
            for p in 0..ops.k {
                let b_row = b.add(p * ldb);
                let mut bv = [_mm512_setzero_ps(); NV];
                for v in 0..NV {
                    // A masked load costs the same as a plain one and never reads past the edge.
                    bv[v] = _mm512_maskz_loadu_ps(masks[v], b_row.add(16 * v));
                }
                let a_col = a.add(p * a_cs);
                for r in 0..R {
                    let x = _mm512_set1_ps(*a_col.add(r * a_rs));
                    for v in 0..NV {
                        acc[r][v] = _mm512_fmadd_ps(x, bv[v], acc[r][v]);
                    }
                }
            }
            let alpha = _mm512_set1_ps(ops.alpha);
            let beta = _mm512_set1_ps(ops.beta);
            for (r, row) in acc.iter().enumerate() {
                let c_row = c.add(r * ldc);
                for v in 0..NV {
                    // As the `gemm` crate finishes an element (see `skinny::combine`).
                    let out = if ops.beta == 0.0 {
                        if ops.alpha == 1.0 { row[v] } else { _mm512_mul_ps(alpha, row[v]) }
                    } else {
                        let old = _mm512_maskz_loadu_ps(masks[v], c_row.add(16 * v));
                        if ops.beta == 1.0 {
                            _mm512_fmadd_ps(alpha, row[v], old)
                        } else {
                            _mm512_add_ps(_mm512_mul_ps(beta, old), _mm512_mul_ps(alpha, row[v]))
                        }
                    };
                    _mm512_mask_storeu_ps(c_row.add(16 * v), masks[v], out);
                }
            }
        }
    }

    /// All row tiles (`TM` rows each, the last possibly fewer) of the column panel
    /// `j0 .. j0 + cols` (cols ≤ 16·NV).
    ///
    /// # Safety
    /// As [`tile`], for the whole m × n product with C row-major of row stride `n`; TM ≤ 12.
    #[target_feature(enable = "avx512f")]
    unsafe fn panel<const TM: usize, const NV: usize>(ops: &Operands, c: *mut f32, j0: usize, cols: usize) {
        let n = ops.n;
        let mut i0 = 0;
        // SAFETY: row tiles stay inside 0..m and the panel inside 0..n, as `tile` requires.
        unsafe {
            let b = ops.b.add(j0);
            while i0 + TM <= ops.m {
                tile::<TM, NV>(ops, ops.a.add(i0 * ops.a_rs), b, c.add(i0 * n + j0), n, cols);
                i0 += TM;
            }
            let a = ops.a.add(i0 * ops.a_rs);
            let c = c.add(i0 * n + j0);
            match ops.m - i0 {
                0 => {}
                1 => tile::<1, NV>(ops, a, b, c, n, cols),
                2 => tile::<2, NV>(ops, a, b, c, n, cols),
                3 => tile::<3, NV>(ops, a, b, c, n, cols),
                4 => tile::<4, NV>(ops, a, b, c, n, cols),
                5 => tile::<5, NV>(ops, a, b, c, n, cols),
                6 => tile::<6, NV>(ops, a, b, c, n, cols),
                7 => tile::<7, NV>(ops, a, b, c, n, cols),
                8 => tile::<8, NV>(ops, a, b, c, n, cols),
                9 => tile::<9, NV>(ops, a, b, c, n, cols),
                10 => tile::<10, NV>(ops, a, b, c, n, cols),
                _ => tile::<11, NV>(ops, a, b, c, n, cols),
            }
        }
    }

    /// Columns per panel.
    pub(super) const NR: usize = 32;

    /// The column panels `first .. last` (each [`NR`] wide, the last one possibly narrower) of
    /// `C = α·op(A)·B + β·C`, in 12 × 32 register tiles.
    ///
    /// # Safety
    /// AVX-512F must be available and `ops` must describe valid operands for a row-major m × n
    /// `c`; panels computed concurrently must not overlap.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn panels(ops: &Operands, c: *mut f32, first: usize, last: usize) {
        for panel_index in first..last {
            let j0 = panel_index * NR;
            let cols = (ops.n - j0).min(NR);
            // SAFETY: forwarded; j0 + cols ≤ n.
            unsafe {
                if cols > 16 {
                    panel::<MR, 2>(ops, c, j0, cols);
                } else {
                    panel::<MR, 1>(ops, c, j0, cols);
                }
            }
        }
    }

    /// `dst [k × n] = srcᵀ` for `src [n × k]` row-major: 16 × 16 blocks transposed in registers,
    /// the edges element by element.
    ///
    /// # Safety
    /// AVX-512F must be available; `src` holds n·k values and `dst` room for k·n.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn transpose(src: &[f32], n: usize, k: usize, dst: &mut [f32]) {
        debug_assert!(src.len() >= n * k && dst.len() >= n * k);
        let (s, d) = (src.as_ptr(), dst.as_mut_ptr());
        let (n16, k16) = (n - n % 16, k - k % 16);
        // SAFETY: every block read lies in rows j < n16 ≤ n, columns p < k16 ≤ k of `src`, and
        // every write in rows p < k, columns j < n of `dst`; the edge loops stay inside too.
        unsafe {
            for jb in (0..n16).step_by(16) {
                for pb in (0..k16).step_by(16) {
                    let mut r = [_mm512_setzero_ps(); 16];
                    for (i, row) in r.iter_mut().enumerate() {
                        *row = _mm512_loadu_ps(s.add((jb + i) * k + pb));
                    }
                    transpose16(&mut r);
                    for (i, row) in r.iter().enumerate() {
                        _mm512_storeu_ps(d.add((pb + i) * n + jb), *row);
                    }
                }
                for j in jb..jb + 16 {
                    for p in k16..k {
                        *d.add(p * n + j) = *s.add(j * k + p);
                    }
                }
            }
            for j in n16..n {
                for p in 0..k {
                    *d.add(p * n + j) = *s.add(j * k + p);
                }
            }
        }
    }

    /// Transposes 16 rows of 16 floats in registers (unpack pairs, then 64-bit pairs, then
    /// 128-bit lanes twice).
    #[inline(always)]
    pub(super) fn transpose16(r: &mut [__m512; 16]) {
        // SAFETY: register-only AVX-512F shuffles; callers run with AVX-512F enabled.
        unsafe {
            let mut t = [_mm512_setzero_ps(); 16];
            for i in 0..8 {
                t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
                t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
            }
            for q in 0..4 {
                let b = 4 * q;
                let (lo0, hi0) = (_mm512_castps_pd(t[b]), _mm512_castps_pd(t[b + 2]));
                let (lo1, hi1) = (_mm512_castps_pd(t[b + 1]), _mm512_castps_pd(t[b + 3]));
                r[b] = _mm512_castpd_ps(_mm512_unpacklo_pd(lo0, hi0));
                r[b + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(lo0, hi0));
                r[b + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(lo1, hi1));
                r[b + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(lo1, hi1));
            }
            for h in 0..2 {
                let b = 8 * h;
                for i in 0..4 {
                    t[b + i] = _mm512_shuffle_f32x4::<0x88>(r[b + i], r[b + 4 + i]);
                    t[b + 4 + i] = _mm512_shuffle_f32x4::<0xdd>(r[b + i], r[b + 4 + i]);
                }
            }
            for i in 0..8 {
                r[i] = _mm512_shuffle_f32x4::<0x88>(t[i], t[8 + i]);
                r[8 + i] = _mm512_shuffle_f32x4::<0xdd>(t[i], t[8 + i]);
            }
        }
    }

    #[cfg(test)]
    mod tests {
        #[test]
        fn block_transpose_matches_the_definition() {
            if !std::arch::is_x86_feature_detected!("avx512f") {
                return;
            }
            for (n, k) in [(16, 16), (37, 53), (5, 40), (48, 7), (1, 1)] {
                let src: Vec<f32> = (0..n * k).map(|v| v as f32).collect();
                let mut dst = vec![-1.0; n * k];
                // SAFETY: AVX-512F was detected; the sizes match.
                unsafe { super::transpose(&src, n, k, &mut dst) };
                for j in 0..n {
                    for p in 0..k {
                        assert_eq!(dst[p * n + j], src[j * k + p], "{n}x{k} at ({j}, {p})");
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in about [-2, 2) with varied low bits (a small LCG).
    fn values(seed: u64, n: usize) -> Vec<f32> {
        let mut state = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
            })
            .collect()
    }

    /// op(A) `m × k` and op(B) `k × n`, stored transposed where asked.
    struct Case {
        a: Vec<f32>,
        b: Vec<f32>,
        m: usize,
        n: usize,
        k: usize,
        a_t: bool,
        b_t: bool,
    }

    impl Case {
        fn new(m: usize, n: usize, k: usize, a_t: bool, b_t: bool, seed: u64) -> Self {
            Self { a: values(seed, m * k), b: values(seed + 1, k * n), m, n, k, a_t, b_t }
        }

        fn mats(&self) -> (Mat<'_>, Mat<'_>) {
            let (m, n, k) = (self.m, self.n, self.k);
            let a = if self.a_t { Mat::new(&self.a, k, m).unwrap().t() } else { Mat::new(&self.a, m, k).unwrap() };
            let b = if self.b_t { Mat::new(&self.b, n, k).unwrap().t() } else { Mat::new(&self.b, k, n).unwrap() };
            (a, b)
        }

        /// C after `kernel` on `threads` threads, starting from `c0` (NaN when β = 0).
        fn run(&self, kernel: Kernel, threads: usize, alpha: f32, beta: f32, c0: &[f32]) -> Vec<f32> {
            let (a, b) = self.mats();
            let mut c = if beta == 0.0 { vec![f32::NAN; c0.len()] } else { c0.to_vec() };
            matmul_on(kernel, threads, alpha, a, b, beta, &mut c).unwrap();
            c
        }

        fn gemm_crate(&self, alpha: f32, beta: f32, c0: &[f32]) -> Vec<f32> {
            let (a, b) = self.mats();
            let mut c = if beta == 0.0 { vec![f32::NAN; c0.len()] } else { c0.to_vec() };
            if self.m == 1 || self.n == 1 {
                // matvec's own order, as in `matmul`.
                matmul_on(Kernel::GemmCrateOnly, 1, alpha, a, b, beta, &mut c).unwrap();
            } else {
                matmul_gemm_crate(self.m, self.n, self.k, alpha, a, b, beta, &mut c, 1);
            }
            c
        }

        fn label(&self, alpha: f32, beta: f32) -> String {
            format!("{}x{}x{} a_t={} b_t={} alpha={alpha} beta={beta}", self.m, self.n, self.k, self.a_t, self.b_t)
        }
    }

    const SCALARS: [(f32, f32); 4] = [(1.0, 0.0), (1.0, 1.0), (0.5, -1.5), (1.25, 1.0)];

    fn assert_bits_equal(got: &[f32], want: &[f32], label: &str) {
        assert_eq!(got.len(), want.len());
        for (idx, (g, w)) in got.iter().zip(want).enumerate() {
            assert_eq!(g.to_bits(), w.to_bits(), "{label}: element {idx}: {g} vs the gemm crate's {w}");
        }
    }

    fn check_identical(case: &Case) {
        for (alpha, beta) in SCALARS {
            let c0 = values(99, case.m * case.n);
            let want = case.gemm_crate(alpha, beta, &c0);
            for threads in [1, 2] {
                let got = case.run(Kernel::GemmCrate, threads, alpha, beta, &c0);
                assert_bits_equal(&got, &want, &format!("{} threads={threads}", case.label(alpha, beta)));
            }
        }
    }

    const SMALL: [usize; 12] = [1, 2, 3, 4, 5, 8, 9, 15, 16, 17, 24, 33];

    #[test]
    fn default_kernels_match_the_gemm_crate_bit_for_bit_on_small_shapes() {
        for &m in &SMALL {
            for &n in &SMALL {
                for k in [1, 2, 3, 4, 7, 17, 33] {
                    for (a_t, b_t) in [(false, false), (false, true), (true, false), (true, true)] {
                        check_identical(&Case::new(m, n, k, a_t, b_t, (m * 1000 + n * 10 + k) as u64));
                    }
                }
            }
        }
    }

    #[test]
    fn default_kernels_match_the_gemm_crate_bit_for_bit_on_network_shapes() {
        // (m, n, k) of forward X·Wᵀ, dW = dZᵀ·H and dH = dZ·W in 4-64-64-2, 4-256-256-2,
        // 17-256-256-6, 3-400-300-1 networks at batch 64..256, and the depth-block edge.
        let shapes = [
            (256, 64, 4),
            (256, 64, 64),
            (256, 2, 64),
            (2, 64, 256),
            (256, 64, 2),
            (64, 64, 256),
            (64, 4, 256),
            (64, 256, 256),
            (256, 256, 17),
            (256, 6, 256),
            (256, 17, 256),
            (64, 24, 100),
            (6, 256, 256),
            (100, 400, 300),
            (100, 300, 400),
            (300, 400, 100),
            (400, 3, 100),
            (64, 2, 256),
            (48, 7, 512),
            (50, 5, 513),
        ];
        for (s, &(m, n, k)) in shapes.iter().enumerate() {
            for (a_t, b_t) in [(false, false), (false, true), (true, false), (true, true)] {
                check_identical(&Case::new(m, n, k, a_t, b_t, 7 + s as u64));
            }
        }
    }

    #[test]
    fn packed_panels_match_the_gemm_crate_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        // Rows and columns off the 12 × 32 tile (and under one tile), depths 3..=512, the DQN,
        // SAC and TD3 middle layers; every pattern, α ≠ 1, β ∈ {0, 1, 0.5, -1.5} (-1.5·C is
        // rounded, so a fused β·C + α·acc would show), one and two threads.
        let shapes = [
            (25, 33, 3),
            (13, 70, 100),
            (37, 49, 512),
            (257, 31, 17),
            (64, 256, 256),
            (100, 300, 400),
            (256, 400, 300),
            (300, 400, 64),
            (50, 17, 5),
        ];
        for (s, &(m, n, k)) in shapes.iter().enumerate() {
            for (a_t, b_t) in [(false, true), (false, false), (true, false), (true, true)] {
                let case = Case::new(m, n, k, a_t, b_t, 40 + s as u64);
                let c0 = values(41 + s as u64, m * n);
                for (alpha, beta) in [(1.0, 0.0), (0.75, 0.0), (0.75, 1.0), (1.0, 1.0), (-1.25, 0.5), (0.5, -1.5)] {
                    let want = case.gemm_crate(alpha, beta, &c0);
                    for threads in [1, 2] {
                        let (a, b) = case.mats();
                        let mut got = if beta == 0.0 { vec![f32::NAN; m * n] } else { c0.clone() };
                        // SAFETY: AVX-512F was detected; the operands hold the case's shapes.
                        unsafe { run_path(Path::Packed, m, n, k, alpha, a, b, beta, &mut got, threads) };
                        assert_bits_equal(
                            &got,
                            &want,
                            &format!("packed {} threads={threads}", case.label(alpha, beta)),
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn every_kernel_matches_the_f64_reference() {
        for &m in &SMALL {
            for &n in &SMALL {
                for k in [1, 2, 3, 5, 16, 33, 70] {
                    for (a_t, b_t) in [(false, false), (false, true), (true, false), (true, true)] {
                        let case = Case::new(m, n, k, a_t, b_t, (m * 7 + n * 3 + k) as u64);
                        for (alpha, beta) in SCALARS {
                            let c0 = values(5, m * n);
                            let (a, b) = case.mats();
                            let mut want = c0.clone();
                            matmul_reference(alpha, a, b, beta, &mut want).unwrap();
                            for kernel in [Kernel::GemmCrate, Kernel::Blocked, Kernel::GemmCrateOnly] {
                                for threads in [1, 2] {
                                    let got = case.run(kernel, threads, alpha, beta, &c0);
                                    for (g, w) in got.iter().zip(&want) {
                                        // Terms are below 4 in size: k·4·|α| bounds each sum.
                                        let tol = 1e-5 * (k as f32 * 4.0 + 2.0) * 2.0;
                                        assert!(
                                            (g - w).abs() <= tol,
                                            "{kernel:?} threads={threads} {}: {g} vs {w}",
                                            case.label(alpha, beta)
                                        );
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn vectorised_matvec_matches_the_portable_one_bit_for_bit() {
        for m in [1, 2, 3, 4, 5, 7, 16, 33, 129, 256] {
            for k in [1, 3, 31, 32, 33, 64, 100, 257] {
                for transposed in [false, true] {
                    let a = values((m * 31 + k) as u64, m * k);
                    let x = values(3, k);
                    let mat = if transposed { Mat::new(&a, k, m).unwrap().t() } else { Mat::new(&a, m, k).unwrap() };
                    for (alpha, beta) in SCALARS {
                        let y0 = values(8, m);
                        let mut want = if beta == 0.0 { vec![f32::NAN; m] } else { y0.clone() };
                        let mut got = want.clone();
                        matvec_portable(alpha, mat, &x, beta, &mut want);
                        matvec(alpha, mat, &x, beta, &mut got).unwrap();
                        let label = format!("matvec {m}x{k} transposed={transposed} alpha={alpha} beta={beta}");
                        assert_bits_equal(&got, &want, &label);
                        let mut reference = y0.clone();
                        let xm = Mat::new(&x, k, 1).unwrap();
                        matmul_reference(alpha, mat, xm, beta, &mut reference).unwrap();
                        for (g, r) in got.iter().zip(&reference) {
                            assert!((g - r).abs() <= 1e-5 * (4.0 * k as f32 + 2.0) * 2.0, "{label}: {g} vs {r}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn big_products_split_over_two_threads_are_bit_identical_to_one() {
        for (m, n, k) in [(256, 256, 256), (256, 6, 512), (1024, 2, 300), (300, 400, 100), (2048, 128, 2)] {
            for (a_t, b_t) in [(false, true), (true, false), (false, false)] {
                assert!(2 * m * n * k >= PARALLEL_MIN_FLOPS);
                let case = Case::new(m, n, k, a_t, b_t, 3);
                let c0 = values(4, m * n);
                for kernel in [Kernel::GemmCrate, Kernel::Blocked] {
                    let one = case.run(kernel, 1, 1.0, 0.5, &c0);
                    let two = case.run(kernel, 2, 1.0, 0.5, &c0);
                    assert_bits_equal(&two, &one, &format!("{kernel:?} {}", case.label(1.0, 0.5)));
                }
            }
        }
    }

    #[test]
    fn network_training_steps_match_the_gemm_crate_bit_for_bit() {
        use crate::{Activation, MlpConfig};
        // Other tests of this binary only ever see bit-identical results while the global kernel
        // switches between these two.
        let nets = [
            (MlpConfig::new(4, &[64, 64], 2), 256),
            (MlpConfig::new(4, &[256, 256], 2).activation(Activation::Relu), 64),
            (MlpConfig::new(17, &[256, 256], 6).activation(Activation::Relu), 256),
            (MlpConfig::new(3, &[400, 300], 1).activation(Activation::Relu), 100),
        ];
        for (config, batch) in nets {
            let net = crate::fast::FastMlp::new(&config, &mut deeprl_core::seeding::rng_from_seed(5)).unwrap();
            let x = values(11, batch * config.input_dim);
            let grad_out = values(12, batch * config.output_dim);
            let run = |kernel: Kernel, threads: usize| {
                set_kernel(kernel);
                set_threads(threads).unwrap();
                let mut ws = net.workspace(batch).unwrap();
                let out = net.forward_ws(&x, batch, &mut ws).unwrap().to_vec();
                let mut grads = net.zero_grads();
                let mut grad_in = vec![0.0; x.len()];
                net.backward(&mut ws, &grad_out, &mut grads, Some(&mut grad_in)).unwrap();
                net.backward_accumulate(&mut ws, &grad_out, &mut grads, Some(&mut grad_in)).unwrap();
                set_kernel(Kernel::default());
                set_threads(1).unwrap();
                (out, grads, grad_in)
            };
            let want = run(Kernel::GemmCrateOnly, 1);
            for threads in [1, 2] {
                let got = run(Kernel::GemmCrate, threads);
                let label = format!("{config:?} batch {batch} threads {threads}");
                assert_bits_equal(&got.0, &want.0, &format!("{label} output"));
                assert_bits_equal(&got.1, &want.1, &format!("{label} parameter gradient"));
                assert_bits_equal(&got.2, &want.2, &format!("{label} input gradient"));
            }
        }
    }

    #[test]
    fn skinny_kernels_cover_the_shapes_they_are_meant_for() {
        let case = |m, n, k, a_t, b_t| {
            let c = Case::new(m, n, k, a_t, b_t, 1);
            let (a, b) = c.mats();
            crate_identical_path(m, n, k, &a, &b, 1)
        };
        assert_eq!(case(256, 2, 64, false, true), Some(Path::Tiles));
        assert_eq!(case(256, 17, 64, false, true), Some(Path::FewColumns));
        assert_eq!(case(256, 17, 256, true, false), Some(Path::FewColumns));
        assert_eq!(case(64, 4, 256, true, false), Some(Path::FewColumns));
        assert_eq!(case(256, 64, 2, false, false), Some(Path::Depth2));
        assert_eq!(case(64, 256, 256, false, true), Some(Path::Tiles));
        assert_eq!(case(2, 64, 256, true, false), Some(Path::Tiles));
        // Middle layers: the crate on one thread (but shallow weight gradients on the packed
        // panels), the packed panels (split over the helpers) on two.
        assert_eq!(case(256, 64, 64, false, true), None);
        assert_eq!(case(256, 64, 64, false, false), None);
        assert_eq!(case(256, 256, 64, true, false), Some(Path::Packed));
        assert_eq!(case(256, 256, 256, true, false), None);
        for (a_t, b_t) in [(false, true), (false, false), (true, false)] {
            let c = Case::new(256, 64, 64, a_t, b_t, 1);
            let (a, b) = c.mats();
            assert_eq!(crate_identical_path(256, 64, 64, &a, &b, 2), Some(Path::Packed));
        }
        // The crate's horizontal kernels and split depth blocks stay with the crate.
        assert_eq!(case(64, 2, 64, false, true), None);
        assert_eq!(case(64, 64, 600, true, false), None);
    }
}
