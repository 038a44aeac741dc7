//! The one module every matrix product of [`crate::fast`] goes through.
//!
//! All matrices are f32, row-major and contiguous. A product is `C = α·op(A)·op(B) + β·C` where
//! `op` is the identity or the transpose ([`Mat::t`]).
//!
//! Kernels, picked per call:
//! - a matrix–vector product ([`matvec`], vectorised for AVX-512/AVX2 with a fixed summation
//!   order) when op(A) has one row or op(B) one column (batch-1 inference, a critic's one-unit
//!   output layer and its weight gradient), where a tiled GEMM wastes most of its arithmetic;
//! - otherwise the `gemm` crate's kernels (the ones candle 0.11 uses, dispatched at run time to
//!   AVX-512/AVX2/…), or, after [`set_kernel`]`(`[`Kernel::Blocked`]`)`, our own AVX-512 kernel
//!   ([`matmul_blocked`]), whose multi-threaded products are bit-identical to one-thread ones.
//!
//! Products run on the calling thread unless [`set_threads`] says otherwise. Swapping in another
//! kernel (bf16/AMX) is a change to this file only: add a [`Kernel`] variant and its branch.

use std::cell::RefCell;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::mlp::kernels::multiversion;
use crate::error::{NnError, Result};

/// Threads the `gemm` crate may use per product (1: on the calling thread only).
static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets how many threads each matrix product may use (≥ 1; default 1). With more than one, the
/// `gemm` crate runs on the rayon global pool, and [`Kernel::Blocked`] splits products of at
/// least [`PARALLEL_MIN_FLOPS`] over column panels of C between scoped threads; the hand-off
/// costs tens of microseconds, so on small RL networks one thread is faster.
pub fn set_threads(n: usize) -> Result<()> {
    if n == 0 {
        return Err(NnError::InvalidArgument("fast::gemm::set_threads: thread count must be at least 1".into()));
    }
    THREADS.store(n, Ordering::Relaxed);
    Ok(())
}

/// How many threads each matrix product may use now.
pub fn threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// Which kernel family [`matmul`] uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Kernel {
    /// The `gemm` crate's (the default: on this project's loaded 2-core machine it measured as
    /// fast as [`Kernel::Blocked`] or faster).
    #[default]
    GemmCrate,
    /// Ours ([`matmul_blocked`]) on CPUs with AVX-512F, the `gemm` crate's elsewhere. Its
    /// multi-threaded products are bit-identical to its one-thread ones.
    Blocked,
}

/// 0: [`Kernel::GemmCrate`], 1: [`Kernel::Blocked`].
static KERNEL: AtomicUsize = AtomicUsize::new(0);

/// Chooses the kernel family for all later products, on every thread. Results differ between
/// kernels in the last bits (another summation order), so a run is reproducible only with the
/// same choice.
pub fn set_kernel(kernel: Kernel) {
    KERNEL.store(usize::from(kernel == Kernel::Blocked), Ordering::Relaxed);
}

/// The kernel family [`matmul`] uses now.
pub fn kernel() -> Kernel {
    if KERNEL.load(Ordering::Relaxed) == 1 { Kernel::Blocked } else { Kernel::GemmCrate }
}

/// Products smaller than this many floating-point operations (2·m·n·k) stay on one thread.
pub const PARALLEL_MIN_FLOPS: usize = 8 << 20;

fn parallelism() -> gemm::Parallelism {
    match threads() {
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
    if kernel() == Kernel::Blocked && std::arch::is_x86_feature_detected!("avx512f") {
        matmul_avx512(m, n, k, alpha, a, b, beta, c, threads());
        return Ok(());
    }
    matmul_gemm_crate(m, n, k, alpha, a, b, beta, c);
    Ok(())
}

/// [`matmul`] on our AVX-512 kernel with an explicit thread count (≥ 1), whatever
/// [`set_kernel`] and [`set_threads`] say: 12 × 32 register tiles, op(A) read through broadcasts
/// at any stride, B read in place (copied once, transposed, when op(B) = Bᵀ). Products of at
/// least [`PARALLEL_MIN_FLOPS`] are split over column panels of C between scoped threads, never
/// over k, so the result is bit-identical for every thread count. On CPUs without AVX-512F it is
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
    let _ = threads;
    matmul_gemm_crate(m, n, k, alpha, a, b, beta, c);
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
    let n_panels = ops.n.div_ceil(avx512::NR);
    let flops = 2 * ops.m * ops.n * ops.k;
    let workers = if flops >= PARALLEL_MIN_FLOPS { threads.min(n_panels).max(1) } else { 1 };
    let c_ptr = SharedMut(c.as_mut_ptr());
    if workers == 1 {
        // SAFETY: `matmul` checked that `ops` describes op(A) m×k, B k×n (row stride n) and
        // `c` m×n; AVX-512F was detected.
        unsafe { avx512::panels(ops, c_ptr.0, 0, n_panels) };
        return;
    }
    let shared = SharedOps(*ops);
    let per = n_panels.div_ceil(workers);
    std::thread::scope(|scope| {
        for w in 1..workers {
            let (first, last) = (w * per, ((w + 1) * per).min(n_panels));
            if first >= last {
                continue;
            }
            let (shared, c_ptr) = (&shared, &c_ptr);
            // SAFETY: as above; the workers' panel ranges are disjoint column ranges of C, and
            // `c` stays borrowed until the scope has joined every worker.
            scope.spawn(move || unsafe { avx512::panels(&shared.0, c_ptr.0, first, last) });
        }
        // SAFETY: as above, panels 0..per are this thread's alone.
        unsafe { avx512::panels(&shared.0, c_ptr.0, 0, per.min(n_panels)) };
    });
}

/// Operands shared read-only between the threads of one product.
#[cfg(target_arch = "x86_64")]
struct SharedOps(avx512::Operands);
// SAFETY: the pointers are only read, while the borrowed slices outlive the scoped threads.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for SharedOps {}

/// C's base pointer, written by several threads at disjoint column panels.
struct SharedMut(*mut f32);
// SAFETY: each thread writes only its own panels; the scope joins them before `c` is released.
unsafe impl Sync for SharedMut {}

/// [`matmul`] on the `gemm` crate (shapes already checked).
#[allow(clippy::too_many_arguments)]
fn matmul_gemm_crate(m: usize, n: usize, k: usize, alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) {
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
            parallelism(),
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
    if a.transposed {
        // op(A) = Aᵀ with A stored k×m: y = Σ_p x[p]·A[p, :], row by row (contiguous axpys).
        scale(y, beta);
        axpy_rows(a.data, m, k, x, alpha, y);
    } else {
        dot_rows(a.data, k, x, alpha, beta, y);
    }
    Ok(())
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
    #[target_feature(enable = "avx512f")]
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
                    let mut out = if ops.alpha == 1.0 { row[v] } else { _mm512_mul_ps(alpha, row[v]) };
                    if ops.beta != 0.0 {
                        let old = _mm512_maskz_loadu_ps(masks[v], c_row.add(16 * v));
                        out = _mm512_add_ps(out, _mm512_mul_ps(beta, old));
                    }
                    _mm512_mask_storeu_ps(c_row.add(16 * v), masks[v], out);
                }
            }
        }
    }

    /// All row tiles of the column panel `j0 .. j0 + cols` (cols ≤ 16·NV).
    ///
    /// # Safety
    /// As [`tile`], for the whole m × n product with C row-major of row stride `n`.
    #[target_feature(enable = "avx512f")]
    unsafe fn panel<const NV: usize>(ops: &Operands, c: *mut f32, j0: usize, cols: usize) {
        let n = ops.n;
        let mut i0 = 0;
        // SAFETY: row tiles stay inside 0..m and the panel inside 0..n, as `tile` requires.
        unsafe {
            let b = ops.b.add(j0);
            while i0 + MR <= ops.m {
                tile::<MR, NV>(ops, ops.a.add(i0 * ops.a_rs), b, c.add(i0 * n + j0), n, cols);
                i0 += MR;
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
    /// `C = α·op(A)·B + β·C`.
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
                    panel::<2>(ops, c, j0, cols);
                } else {
                    panel::<1>(ops, c, j0, cols);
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
    fn transpose16(r: &mut [__m512; 16]) {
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
