//! The AVX-512 kernels [`super::gemm`] uses for skinny products, each reproducing the `gemm`
//! crate's arithmetic for the shapes it is dispatched on, bit for bit:
//!
//! - [`col_blocks`]: C with few columns (n = 2..=24), vectors along the rows of C: for every
//!   element one sequential FMA chain over k from 0, then α/β applied as the `gemm` crate's
//!   micro-kernel does (see [`combine`]);
//! - [`depth2_rows`]: products with k ≤ 2, which the `gemm` crate computes with separately
//!   rounded products and sums (its `gevv` path), vectorised along the rows of C.
//!
//! Both read their operands in place through raw parts the caller has checked.

use std::arch::x86_64::*;

/// `C [m × N] = α·op(A)·op(B) + β·C` (N fixed by the kernel, see [`col_kernel`]) with
/// op(A)(i, p) = `a[i + p·lda]` (the columns of op(A) contiguous) and op(B)(p, j) =
/// `b[p·b_rs + j·b_cs]`; C row-major with row stride N.
#[derive(Clone, Copy)]
pub(super) struct ColOperands {
    pub m: usize,
    pub k: usize,
    pub a: *const f32,
    pub lda: usize,
    pub b: *const f32,
    pub b_rs: usize,
    pub b_cs: usize,
    pub alpha: f32,
    pub beta: f32,
}

/// One element of C from its finished sum, as the `gemm` crate's micro-kernel writes it
/// (its `dst = α_g·dst + β_g·acc` with α_g = our β and β_g = our α): β = 0 ignores the old value,
/// β = 1 is one fused multiply–add, any other β two products and a sum.
#[inline(always)]
pub(super) fn combine(acc: f32, old: f32, alpha: f32, beta: f32) -> f32 {
    if beta == 0.0 {
        if alpha == 1.0 { acc } else { alpha * acc }
    } else if beta == 1.0 {
        alpha.mul_add(acc, old)
    } else {
        beta * old + alpha * acc
    }
}

/// The mask of the first `lanes` (≤ 16) lanes.
#[inline(always)]
fn lane_mask(lanes: usize) -> __mmask16 {
    if lanes >= 16 { 0xffff } else { ((1u32 << lanes) - 1) as __mmask16 }
}

/// Runs the row blocks `first .. last` of a [`ColOperands`] product.
pub(super) type ColBlocksFn = unsafe fn(&ColOperands, *mut f32, usize, usize);

/// The kernel for `n` columns of C and its rows per block, or None for n outside 2..=24
/// (N·V accumulators, V loads and a broadcast fit the 32 vector registers).
pub(super) fn col_kernel(n: usize) -> Option<(ColBlocksFn, usize)> {
    let kernel: (ColBlocksFn, usize) = match n {
        2 => (col_blocks::<2, 4>, 64),
        3 => (col_blocks::<3, 4>, 64),
        4 => (col_blocks::<4, 4>, 64),
        5 => (col_blocks::<5, 4>, 64),
        6 => (col_blocks::<6, 4>, 64),
        7 => (col_blocks::<7, 3>, 48),
        8 => (col_blocks::<8, 3>, 48),
        9 => (col_blocks::<9, 2>, 32),
        10 => (col_blocks::<10, 2>, 32),
        11 => (col_blocks::<11, 2>, 32),
        12 => (col_blocks::<12, 2>, 32),
        13 => (col_blocks::<13, 2>, 32),
        14 => (col_blocks::<14, 2>, 32),
        15 => (col_blocks::<15, 1>, 16),
        16 => (col_blocks::<16, 1>, 16),
        17 => (col_blocks::<17, 1>, 16),
        18 => (col_blocks::<18, 1>, 16),
        19 => (col_blocks::<19, 1>, 16),
        20 => (col_blocks::<20, 1>, 16),
        21 => (col_blocks::<21, 1>, 16),
        22 => (col_blocks::<22, 1>, 16),
        23 => (col_blocks::<23, 1>, 16),
        24 => (col_blocks::<24, 1>, 16),
        _ => return None,
    };
    Some(kernel)
}

/// Row blocks `first .. last` (16·V rows each, the last possibly fewer) of a product with
/// exactly `N` columns.
///
/// # Safety
/// AVX-512F and FMA must be available; `ops` must describe valid operands of a product with N
/// columns and
/// `c` a writable (readable when β ≠ 0) row-major m × N matrix; blocks run concurrently must not
/// overlap.
#[target_feature(enable = "avx512f,fma")]
#[allow(clippy::needless_range_loop)] // index loops over the register tile read clearest
unsafe fn col_blocks<const N: usize, const V: usize>(ops: &ColOperands, c: *mut f32, first: usize, last: usize) {
    let rows_per_block = 16 * V;
    for block in first..last {
        let i0 = block * rows_per_block;
        let rows = (ops.m - i0).min(rows_per_block);
        let mut masks = [0 as __mmask16; V];
        for (v, mask) in masks.iter_mut().enumerate() {
            *mask = lane_mask(rows.saturating_sub(16 * v));
        }
        let mut acc = [[_mm512_setzero_ps(); V]; N];
        // SAFETY (whole block): op(A) rows i0 .. i0 + rows and op(B) are in bounds for every p < k
        // as the caller guarantees; masked-out lanes are neither read nor written, and the
        // pointers to them are only formed with wrapping arithmetic.
        unsafe {
            for p in 0..ops.k {
                let column = ops.a.wrapping_add(i0 + p * ops.lda);
                let mut av = [_mm512_setzero_ps(); V];
                for v in 0..V {
                    av[v] = _mm512_maskz_loadu_ps(masks[v], column.wrapping_add(16 * v));
                }
                let b_row = ops.b.add(p * ops.b_rs);
                for j in 0..N {
                    let x = _mm512_set1_ps(*b_row.add(j * ops.b_cs));
                    for v in 0..V {
                        acc[j][v] = _mm512_fmadd_ps(av[v], x, acc[j][v]);
                    }
                }
            }
            // C's rows i0 .. i0 + rows are one contiguous run of rows·N values: finish them
            // element by element from the sums parked on the stack.
            let mut sums = [[0.0f32; 64]; N];
            for j in 0..N {
                for v in 0..V {
                    _mm512_storeu_ps(sums[j].as_mut_ptr().add(16 * v), acc[j][v]);
                }
            }
            let c_block = c.add(i0 * N);
            for r in 0..rows {
                for j in 0..N {
                    let dst = c_block.add(r * N + j);
                    let old = if ops.beta == 0.0 { 0.0 } else { *dst };
                    *dst = combine(sums[j][r], old, ops.alpha, ops.beta);
                }
            }
        }
    }
}

/// `C [m × n] = α·op(A)·B + β·C` for k ≤ 2 with op(A)(i, p) = `a[i·a_rs + p·a_cs]` and B
/// row-major `k × n` (row stride `ldb`); C row-major with row stride n.
#[derive(Clone, Copy)]
pub(super) struct Depth2Operands {
    pub n: usize,
    pub k: usize,
    pub a: *const f32,
    pub a_rs: usize,
    pub a_cs: usize,
    pub b: *const f32,
    pub ldb: usize,
    pub alpha: f32,
    pub beta: f32,
}

/// Rows `first .. last` of a k ≤ 2 product, with the `gemm` crate's `gevv` arithmetic: each
/// term `B(p, j)·(α·A(i, p))` rounded, then summed from the last term inwards,
/// `t₁ + (t₀ + β·C)` (β = 1: `t₁ + (t₀ + C)`; β = 0: `t₁ + t₀`).
///
/// # Safety
/// AVX-512F must be available; `ops` must describe valid operands (1 ≤ k ≤ 2) and `c` a
/// writable (readable when β ≠ 0) row-major matrix of n columns holding rows `first .. last`;
/// rows run concurrently must not overlap.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn depth2_rows(ops: &Depth2Operands, c: *mut f32, first: usize, last: usize) {
    let n = ops.n;
    let beta = _mm512_set1_ps(ops.beta);
    // SAFETY (whole body): the caller guarantees rows first .. last of op(A) and C and the k rows
    // of B are in bounds; masked lanes outside a row are neither read nor written.
    unsafe {
        for i in first..last {
            let a_row = ops.a.add(i * ops.a_rs);
            let r0 = _mm512_set1_ps(ops.alpha * *a_row);
            let r1 = if ops.k == 2 { _mm512_set1_ps(ops.alpha * *a_row.add(ops.a_cs)) } else { r0 };
            let c_row = c.add(i * n);
            let mut j = 0;
            while j < n {
                let mask = lane_mask(n - j);
                let l0 = _mm512_maskz_loadu_ps(mask, ops.b.add(j));
                let mut t = _mm512_mul_ps(l0, r0);
                if ops.beta != 0.0 {
                    let old = _mm512_maskz_loadu_ps(mask, c_row.add(j));
                    let old = if ops.beta == 1.0 { old } else { _mm512_mul_ps(beta, old) };
                    t = _mm512_add_ps(t, old);
                }
                if ops.k == 2 {
                    let l1 = _mm512_maskz_loadu_ps(mask, ops.b.add(ops.ldb + j));
                    t = _mm512_add_ps(_mm512_mul_ps(l1, r1), t);
                }
                _mm512_mask_storeu_ps(c_row.add(j), mask, t);
                j += 16;
            }
        }
    }
}

/// `y[i] = α·(A[i, :]·x) + β·y[i]` for rows `first .. last` of `A [· × k]` row-major (β = 0
/// ignores `y`), four rows at a time, with exactly the arithmetic of the portable `dot` in
/// [`super::gemm`]: 32 running sums (lane l takes the products p ≡ l mod 32, each product
/// rounded, then added), the tail summed in order, the 32 sums folded in halves (16, 8, 4, 2,
/// 1 lanes), and the tail added last.
///
/// # Safety
/// AVX-512F must be available; `a` must hold rows `first .. last` of k values each, `x` k
/// values and `y` rows `first .. last`.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn dot_rows(
    a: *const f32,
    k: usize,
    x: *const f32,
    alpha: f32,
    beta: f32,
    y: *mut f32,
    first: usize,
    last: usize,
) {
    let k32 = k - k % 32;
    let finish = |acc: [__m512; 2], row: *const f32, i: usize| {
        // SAFETY: register folds; the tail reads stay inside the row and x; y[i] is in bounds.
        unsafe {
            let s16 = _mm512_add_ps(acc[0], acc[1]);
            let hi8 = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(s16)));
            let s8 = _mm256_add_ps(_mm512_castps512_ps256(s16), hi8);
            let s4 = _mm_add_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps::<1>(s8));
            let s2 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
            let s1 = _mm_add_ss(s2, _mm_shuffle_ps::<0b01>(s2, s2));
            let mut tail = 0.0f32;
            for p in k32..k {
                tail += *row.add(p) * *x.add(p);
            }
            let dot = _mm_cvtss_f32(s1) + tail;
            let yi = y.add(i);
            *yi = if beta == 0.0 { alpha * dot } else { alpha * dot + beta * *yi };
        }
    };
    let mut i = first;
    // SAFETY (both loops): rows i .. i + 4 (or i) lie in first .. last, and p + 32 ≤ k32 ≤ k.
    unsafe {
        while i + 4 <= last {
            let rows = [a.add(i * k), a.add((i + 1) * k), a.add((i + 2) * k), a.add((i + 3) * k)];
            let mut acc = [[_mm512_setzero_ps(); 2]; 4];
            let mut p = 0;
            while p < k32 {
                let x0 = _mm512_loadu_ps(x.add(p));
                let x1 = _mm512_loadu_ps(x.add(p + 16));
                for (r, row) in rows.iter().enumerate() {
                    acc[r][0] = _mm512_add_ps(acc[r][0], _mm512_mul_ps(_mm512_loadu_ps(row.add(p)), x0));
                    acc[r][1] = _mm512_add_ps(acc[r][1], _mm512_mul_ps(_mm512_loadu_ps(row.add(p + 16)), x1));
                }
                p += 32;
            }
            for (r, row) in rows.iter().enumerate() {
                finish(acc[r], *row, i + r);
            }
            i += 4;
        }
        while i < last {
            let row = a.add(i * k);
            let mut acc = [_mm512_setzero_ps(); 2];
            let mut p = 0;
            while p < k32 {
                acc[0] = _mm512_add_ps(acc[0], _mm512_mul_ps(_mm512_loadu_ps(row.add(p)), _mm512_loadu_ps(x.add(p))));
                acc[1] = _mm512_add_ps(
                    acc[1],
                    _mm512_mul_ps(_mm512_loadu_ps(row.add(p + 16)), _mm512_loadu_ps(x.add(p + 16))),
                );
                p += 32;
            }
            finish(acc, row, i);
            i += 1;
        }
    }
}

/// `y = β·y + Σ_p (α·x[p])·A[p, :]` for `A [k × m]` row-major, with exactly the arithmetic of
/// the portable `scale` then `axpy_rows` in [`super::gemm`] (β = 0 ignores `y`; each term
/// rounded, then added in order of p), but with up to 128 entries of y held in registers
/// through all k rows.
///
/// # Safety
/// AVX-512F must be available; `a` must hold k·m values, `x` k and `y` m.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn axpy_rows(a: *const f32, m: usize, k: usize, x: *const f32, alpha: f32, beta: f32, y: *mut f32) {
    const V: usize = 8;
    let beta_v = _mm512_set1_ps(beta);
    let mut j0 = 0;
    while j0 < m {
        let mut masks = [0 as __mmask16; V];
        for (v, mask) in masks.iter_mut().enumerate() {
            *mask = lane_mask(m.saturating_sub(j0 + 16 * v));
        }
        let mut acc = [_mm512_setzero_ps(); V];
        // SAFETY: masked lanes outside 0 .. m are neither read nor written; pointers to them are
        // only formed with wrapping arithmetic.
        unsafe {
            if beta != 0.0 {
                for v in 0..V {
                    let old = _mm512_maskz_loadu_ps(masks[v], y.wrapping_add(j0 + 16 * v));
                    acc[v] = if beta == 1.0 { old } else { _mm512_mul_ps(beta_v, old) };
                }
            }
            for p in 0..k {
                let coef = _mm512_set1_ps(alpha * *x.add(p));
                let row = a.wrapping_add(p * m + j0);
                for v in 0..V {
                    let av = _mm512_maskz_loadu_ps(masks[v], row.wrapping_add(16 * v));
                    acc[v] = _mm512_add_ps(acc[v], _mm512_mul_ps(coef, av));
                }
            }
            for v in 0..V {
                _mm512_mask_storeu_ps(y.wrapping_add(j0 + 16 * v), masks[v], acc[v]);
            }
        }
        j0 += 16 * V;
    }
}
