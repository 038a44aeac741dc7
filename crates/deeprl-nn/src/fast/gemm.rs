//! The one module every matrix product of [`crate::fast`] goes through.
//!
//! All matrices are f32, row-major and contiguous. A product is `C = α·op(A)·op(B) + β·C` where
//! `op` is the identity or the transpose ([`Mat::t`]). The kernels are the `gemm` crate's (the
//! ones candle 0.11 uses, dispatched at run time to AVX-512/AVX2/…), single-threaded unless
//! [`set_threads`] says otherwise; a matrix–vector product ([`matvec`]) serves batch-1 inference,
//! where a GEMM's packing costs more than the arithmetic. Swapping in another kernel (bf16/AMX,
//! a different thread pool) is a change to this file only.

use std::sync::atomic::{AtomicUsize, Ordering};

use crate::error::{NnError, Result};

/// Threads the `gemm` crate may use per product (1: on the calling thread only).
static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets how many threads each matrix product may use (≥ 1; default 1). More than one runs on
/// the rayon global pool; on small RL networks the hand-off costs more than it saves.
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
    Ok(())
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
        for (p, row) in a.data.chunks_exact(m.max(1)).enumerate().take(k) {
            let coef = alpha * x[p];
            y.iter_mut().zip(row).for_each(|(yi, &aij)| *yi += coef * aij);
        }
    } else {
        for (i, yi) in y.iter_mut().enumerate() {
            let dot = dot(&a.data[i * k..(i + 1) * k], x);
            *yi = if beta == 0.0 { alpha * dot } else { alpha * dot + beta * *yi };
        }
    }
    Ok(())
}

/// Dot product with eight independent partial sums, so the loop vectorises without reassociating.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (a_chunks, b_chunks) = (a.chunks_exact(8), b.chunks_exact(8));
    let (a_tail, b_tail) = (a_chunks.remainder(), b_chunks.remainder());
    for (ca, cb) in a_chunks.zip(b_chunks) {
        for l in 0..8 {
            acc[l] += ca[l] * cb[l];
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in a_tail.iter().zip(b_tail) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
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
