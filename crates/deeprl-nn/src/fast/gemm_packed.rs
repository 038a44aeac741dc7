//! The packed-panel AVX-512 GEMM of [`super::gemm`] for middle layers (m > 16, n > 24, k ≤ 512):
//! each `k × NR` column panel of op(B) is copied (transposed when op(B) = Bᵀ) into a small
//! 64-byte-aligned thread-local buffer, which then stays in L1 while `MR × NR` register tiles
//! sweep down the rows of C, broadcasting op(A) in place. Read in place, B's rows sit a power of
//! two apart (1 KB at n = 256), so a panel falls on a handful of L1 sets and every row tile
//! re-reads it from L2; packed, B is read from L2 once per product. Packing op(A) as well was
//! measured no faster (its broadcasts come from a few sequential streams either way).
//!
//! Every element of C is one FMA chain over k from p = 0 (the panels only reorder m and n),
//! finished as the `gemm` crate finishes it ([`super::skinny::combine`]), so the results are
//! bit-identical to the crate's for k ≤ 512, whatever the tile, the edge or the thread: two
//! threads share out the column panels (cut into row blocks when there are few), never k.

use std::arch::x86_64::*;
use std::cell::RefCell;

/// Rows of C per register tile.
pub(super) const MR: usize = 12;

/// Vectors of 16 lanes per tile row.
const NV: usize = 2;

/// Columns of C per register tile and per packed panel of op(B).
pub(super) const NR: usize = 16 * NV;

/// One product `C = α·op(A)·op(B) + β·C` as raw parts checked by the caller: op(A)(i, p) =
/// `a[i·a_rs + p·a_cs]`, op(B)(p, j) = `b[p·b_rs + j·b_cs]`, C row-major `m × n`.
#[derive(Clone, Copy)]
pub(super) struct Product {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub a: *const f32,
    pub a_rs: usize,
    pub a_cs: usize,
    pub b: *const f32,
    pub b_rs: usize,
    pub b_cs: usize,
    pub alpha: f32,
    pub beta: f32,
}

/// A growable f32 buffer whose working part starts on a 64-byte boundary (so packed rows of
/// op(B) never straddle cache lines; the kernels use unaligned loads, so this is speed only).
struct AlignedBuffer(Vec<f32>);

impl AlignedBuffer {
    /// A pointer to at least `len` writable floats, 64-byte aligned (where the allocation allows).
    fn get(&mut self, len: usize) -> *mut f32 {
        let slack = 16;
        if self.0.len() < len + slack {
            self.0.resize(len + slack, 0.0);
        }
        let base = self.0.as_mut_ptr();
        let offset = base.align_offset(64).min(slack);
        // SAFETY: offset ≤ slack, and the vector holds len + slack floats.
        unsafe { base.add(offset) }
    }
}

thread_local! {
    /// One packed column panel of op(B), reused between panels and products on this thread.
    static PANEL: RefCell<AlignedBuffer> = const { RefCell::new(AlignedBuffer(Vec::new())) };
}

/// The mask of the first `lanes` (≤ 16) lanes.
#[inline(always)]
fn lane_mask(lanes: usize) -> __mmask16 {
    if lanes >= 16 { 0xffff } else { ((1u32 << lanes) - 1) as __mmask16 }
}

/// Copies column panel `q` of op(B) (`k × NR`: columns `q·NR ..`, zero-padded past n) to `dst`
/// row by row (row p at `dst + p·NR`).
///
/// # Safety
/// AVX-512F must be available; `b` readable as [`Product`] says; q < n.div_ceil(NR); `dst`
/// writable for `k·NR` floats.
#[target_feature(enable = "avx512f")]
unsafe fn pack_b_panel(prod: &Product, q: usize, dst: *mut f32) {
    let (k, n) = (prod.k, prod.n);
    let j0 = q * NR;
    // SAFETY (whole body): reads stay inside op(B)'s k × n elements (masked at the edges) and
    // writes inside the panel's k·NR floats.
    unsafe {
        if prod.b_cs == 1 {
            // Rows of op(B) contiguous: copy 16-column pieces of each row.
            let mut masks = [0 as __mmask16; NV];
            for (v, mask) in masks.iter_mut().enumerate() {
                *mask = lane_mask((n - j0).saturating_sub(16 * v));
            }
            for p in 0..k {
                let src = prod.b.add(p * prod.b_rs + j0);
                for (v, &mask) in masks.iter().enumerate() {
                    let x = _mm512_maskz_loadu_ps(mask, src.add(16 * v));
                    _mm512_storeu_ps(dst.add(p * NR + 16 * v), x);
                }
            }
        } else if prod.b_rs == 1 {
            // Columns of op(B) contiguous (B stored n × k): transpose 16 × 16 blocks.
            for v in 0..NV {
                let jv = j0 + 16 * v;
                let cols = n.saturating_sub(jv).min(16);
                for p0 in (0..k).step_by(16) {
                    let depth = (k - p0).min(16);
                    let mask = lane_mask(depth);
                    let mut r = [_mm512_setzero_ps(); 16];
                    for (c, row) in r.iter_mut().enumerate().take(cols) {
                        *row = _mm512_maskz_loadu_ps(mask, prod.b.add((jv + c) * prod.b_cs + p0));
                    }
                    super::avx512::transpose16(&mut r);
                    for (t, row) in r.iter().enumerate().take(depth) {
                        _mm512_storeu_ps(dst.add((p0 + t) * NR + 16 * v), *row);
                    }
                }
            }
        } else {
            for p in 0..k {
                for c in 0..NR {
                    let j = j0 + c;
                    *dst.add(p * NR + c) = if j < n { *prod.b.add(p * prod.b_rs + j * prod.b_cs) } else { 0.0 };
                }
            }
        }
    }
}

/// One `R × 16·V` tile of C at `c` (row stride `ldc`, first `cols` columns) from the rows of
/// op(A) at `a` (element (r, p) at `r·a_rs + p·a_cs`, read in place through broadcasts) and
/// the packed panel `b` (row p at `p·NR`): `C = α·Σ_p a(r, p)·b(p, j) + β·C` with the `gemm`
/// crate's epilogue.
///
/// # Safety
/// AVX-512F must be available; `a` readable at `r·a_rs + p·a_cs` for r < R, p < k; `b`
/// readable for `k·NR` floats; `c` writable (readable when β ≠ 0) at `r·ldc + j` for
/// r < R, j < cols.
#[target_feature(enable = "avx512f,fma")]
#[allow(clippy::too_many_arguments)]
#[allow(clippy::needless_range_loop)] // index loops over the register tile read clearest
unsafe fn tile<const R: usize, const V: usize>(
    k: usize,
    a: *const f32,
    a_rs: usize,
    a_cs: usize,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    cols: usize,
    alpha: f32,
    beta: f32,
) {
    let mut acc = [[_mm512_setzero_ps(); V]; R];
    // SAFETY (whole body): the caller guarantees every address read or written below is in
    // bounds; masked loads and stores touch no lane outside the mask.
    unsafe {
        let (mut a, mut b) = (a, b);
        for _ in 0..k {
            let mut bv = [_mm512_setzero_ps(); V];
            for v in 0..V {
                bv[v] = _mm512_loadu_ps(b.add(16 * v));
            }
            for r in 0..R {
                let x = _mm512_set1_ps(*a.add(r * a_rs));
                for v in 0..V {
                    acc[r][v] = _mm512_fmadd_ps(x, bv[v], acc[r][v]);
                }
            }
            a = a.add(a_cs);
            b = b.add(NR);
        }
        let mut masks = [0 as __mmask16; V];
        for (v, mask) in masks.iter_mut().enumerate() {
            *mask = lane_mask(cols.saturating_sub(16 * v));
        }
        let alpha_v = _mm512_set1_ps(alpha);
        let beta_v = _mm512_set1_ps(beta);
        for (r, row) in acc.iter().enumerate() {
            let c_row = c.add(r * ldc);
            for v in 0..V {
                // As the `gemm` crate finishes an element (see `skinny::combine`).
                let out = if beta == 0.0 {
                    if alpha == 1.0 { row[v] } else { _mm512_mul_ps(alpha_v, row[v]) }
                } else {
                    let old = _mm512_maskz_loadu_ps(masks[v], c_row.add(16 * v));
                    if beta == 1.0 {
                        _mm512_fmadd_ps(alpha_v, row[v], old)
                    } else {
                        _mm512_add_ps(_mm512_mul_ps(beta_v, old), _mm512_mul_ps(alpha_v, row[v]))
                    }
                };
                _mm512_mask_storeu_ps(c_row.add(16 * v), masks[v], out);
            }
        }
    }
}

/// Row tiles `q0 .. q1` (of [`MR`] rows; the last of the product possibly fewer) of the column
/// panel `panel` with `V` vectors per row.
///
/// # Safety
/// As [`tile`], with `b` the packed column panel `panel` of `prod` and `c` its row-major m × n C.
#[target_feature(enable = "avx512f")]
unsafe fn panel_rows<const V: usize>(prod: &Product, b: *const f32, c: *mut f32, q0: usize, q1: usize, panel: usize) {
    let (m, n, k) = (prod.m, prod.n, prod.k);
    let j0 = panel * NR;
    let cols = (n - j0).min(NR);
    let (alpha, beta, a_rs, a_cs) = (prod.alpha, prod.beta, prod.a_rs, prod.a_cs);
    // SAFETY: tiles stay inside rows 0..m and columns j0..j0 + cols ≤ n; the panel holds k·NR
    // floats.
    unsafe {
        for q in q0..q1 {
            let i0 = q * MR;
            let a = prod.a.add(i0 * prod.a_rs);
            let c = c.add(i0 * n + j0);
            match (m - i0).min(MR) {
                12 => tile::<12, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                11 => tile::<11, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                10 => tile::<10, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                9 => tile::<9, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                8 => tile::<8, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                7 => tile::<7, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                6 => tile::<6, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                5 => tile::<5, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                4 => tile::<4, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                3 => tile::<3, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                2 => tile::<2, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
                _ => tile::<1, V>(k, a, a_rs, a_cs, b, c, n, cols, alpha, beta),
            }
        }
    }
}

/// How a product's C is cut into units for [`super::split_units`]: column panels, each split
/// into `row_blocks` blocks of `tiles_per_block` row tiles.
#[derive(Clone, Copy)]
struct Units {
    row_blocks: usize,
    tiles_per_block: usize,
}

/// Runs units `first .. last` (unit u = panel u / row_blocks, row block u % row_blocks): packs
/// the unit's column panel of op(B) into this thread's panel buffer (small enough to stay in L1
/// while the row tiles sweep it), then runs the row tiles.
///
/// # Safety
/// As [`panel_rows`]; units run concurrently write disjoint parts of C.
#[target_feature(enable = "avx512f")]
unsafe fn run_units(prod: &Product, units: Units, c: *mut f32, first: usize, last: usize) {
    let row_tiles = prod.m.div_ceil(MR);
    PANEL.with_borrow_mut(|buf| {
        let pb = buf.get(prod.k * NR);
        for unit in first..last {
            let panel = unit / units.row_blocks;
            let q0 = (unit % units.row_blocks) * units.tiles_per_block;
            let q1 = (q0 + units.tiles_per_block).min(row_tiles);
            let cols = (prod.n - panel * NR).min(NR);
            // SAFETY: panel < n.div_ceil(NR), q0 ≤ q1 ≤ the row tiles of m, and `pb` holds the
            // k·NR floats of the panel.
            unsafe {
                pack_b_panel(prod, panel, pb);
                if cols > 16 {
                    panel_rows::<NV>(prod, pb, c, q0, q1, panel);
                } else {
                    panel_rows::<1>(prod, pb, c, q0, q1, panel);
                }
            }
        }
    });
}

/// `C = α·op(A)·op(B) + β·C` for m, n, k ≥ 1 on up to `threads` threads (the calling thread
/// packs both operands, then the column panels, cut into row blocks when there are few of
/// them, are shared out).
///
/// # Safety
/// AVX-512F must be available; `prod` must describe valid operands and `c` a row-major m × n C
/// that no operand aliases.
pub(super) unsafe fn matmul(prod: &Product, c: *mut f32, threads: usize) {
    let (m, n, k) = (prod.m, prod.n, prod.k);
    let panels = n.div_ceil(NR);
    let row_tiles = m.div_ceil(MR);
    // Enough units for two threads to share evenly even when C has few column panels.
    let row_blocks = if threads > 1 && panels < 4 { row_tiles.min(4 / panels) } else { 1 };
    let units = Units { row_blocks, tiles_per_block: row_tiles.div_ceil(row_blocks) };
    let shared = super::Shared((*prod, c));
    // SAFETY: every unit writes its own block of C (the operands are read-only and stay borrowed
    // until every share has returned); AVX-512F is available (caller).
    super::split_units(panels * units.row_blocks, 2 * m * n * k, threads, &|first, last| unsafe {
        let (prod, c) = *shared.get();
        run_units(&prod, units, c, first, last)
    });
}
