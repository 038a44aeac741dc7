//! A tiny dense linear-algebra helper for the planners: row-major `f64` matrices,
//! products, Cholesky and LU solves. Sizes here are a handful of states and controls,
//! so clarity beats blocking; the `_into` variants write into caller buffers so the
//! iLQR inner loop does not allocate.

use std::fmt;
use std::ops::{Index, IndexMut};

use deeprl_core::{CoreError, Result};

/// A dense row-major matrix of `f64`.
#[derive(Clone, PartialEq)]
pub struct Mat {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl fmt::Debug for Mat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Mat {}x{} [", self.rows, self.cols)?;
        for r in 0..self.rows {
            writeln!(f, "  {:?}", self.row(r))?;
        }
        write!(f, "]")
    }
}

impl Mat {
    /// An all-zero `rows × cols` matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self { rows, cols, data: vec![0.0; rows * cols] }
    }

    /// The `n × n` identity.
    pub fn identity(n: usize) -> Self {
        Self::diag(&vec![1.0; n])
    }

    /// A square matrix with `d` on the diagonal.
    pub fn diag(d: &[f64]) -> Self {
        let mut m = Self::zeros(d.len(), d.len());
        for (i, v) in d.iter().enumerate() {
            m[(i, i)] = *v;
        }
        m
    }

    /// A matrix from row-major data; errors if `data.len() != rows * cols`.
    pub fn from_vec(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self> {
        if data.len() != rows * cols {
            return Err(CoreError::Shape(format!(
                "a {rows}x{cols} matrix needs {} values, got {}",
                rows * cols,
                data.len()
            )));
        }
        Ok(Self { rows, cols, data })
    }

    /// A matrix from rows of equal length; errors on ragged rows.
    pub fn from_rows(rows: &[&[f64]]) -> Result<Self> {
        let cols = rows.first().map_or(0, |r| r.len());
        if let Some(i) = rows.iter().position(|r| r.len() != cols) {
            return Err(CoreError::Shape(format!("row {i} has {} values, row 0 has {cols}", rows[i].len())));
        }
        Ok(Self { rows: rows.len(), cols, data: rows.iter().flat_map(|r| r.iter().copied()).collect() })
    }

    /// A column vector (`n × 1`).
    pub fn column(v: &[f64]) -> Self {
        Self { rows: v.len(), cols: 1, data: v.to_vec() }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The row-major values.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// The row-major values, mutable.
    pub fn data_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// Row `r` as a slice.
    pub fn row(&self, r: usize) -> &[f64] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// Sets every entry to zero (keeps the allocation).
    pub fn fill_zero(&mut self) {
        self.data.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Copies `other` into `self` (same shape required; a programming error otherwise).
    pub fn copy_from(&mut self, other: &Mat) {
        debug_assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        self.data.copy_from_slice(&other.data);
    }

    /// The transpose.
    pub fn transpose(&self) -> Mat {
        let mut t = Mat::zeros(self.cols, self.rows);
        for r in 0..self.rows {
            for c in 0..self.cols {
                t[(c, r)] = self[(r, c)];
            }
        }
        t
    }

    /// `self · other`.
    pub fn matmul(&self, other: &Mat) -> Mat {
        let mut out = Mat::zeros(self.rows, other.cols);
        matmul_into(self, other, &mut out);
        out
    }

    /// `selfᵀ · other`.
    pub fn t_matmul(&self, other: &Mat) -> Mat {
        let mut out = Mat::zeros(self.cols, other.cols);
        t_matmul_into(self, other, &mut out);
        out
    }

    /// `self · v`.
    pub fn mul_vec(&self, v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.rows];
        mul_vec_into(self, v, &mut out);
        out
    }

    /// `selfᵀ · v`.
    pub fn t_mul_vec(&self, v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.cols];
        t_mul_vec_into(self, v, &mut out);
        out
    }

    /// `self + other`.
    pub fn add(&self, other: &Mat) -> Mat {
        debug_assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        Mat { rows: self.rows, cols: self.cols, data: self.data.iter().zip(&other.data).map(|(a, b)| a + b).collect() }
    }

    /// `self − other`.
    pub fn sub(&self, other: &Mat) -> Mat {
        debug_assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        Mat { rows: self.rows, cols: self.cols, data: self.data.iter().zip(&other.data).map(|(a, b)| a - b).collect() }
    }

    /// `s · self`.
    pub fn scale(&self, s: f64) -> Mat {
        Mat { rows: self.rows, cols: self.cols, data: self.data.iter().map(|a| a * s).collect() }
    }

    /// The block of `rows × cols` entries starting at `(r0, c0)`.
    pub fn block(&self, r0: usize, c0: usize, rows: usize, cols: usize) -> Mat {
        let mut b = Mat::zeros(rows, cols);
        for r in 0..rows {
            b.data[r * cols..(r + 1) * cols].copy_from_slice(&self.row(r0 + r)[c0..c0 + cols]);
        }
        b
    }

    /// Writes `b` into `self` with its top-left corner at `(r0, c0)`.
    pub fn set_block(&mut self, r0: usize, c0: usize, b: &Mat) {
        for r in 0..b.rows {
            let start = (r0 + r) * self.cols + c0;
            self.data[start..start + b.cols].copy_from_slice(b.row(r));
        }
    }

    /// Replaces `self` by `(self + selfᵀ) / 2` (square matrices), removing round-off asymmetry.
    pub fn symmetrize(&mut self) {
        for r in 0..self.rows {
            for c in r + 1..self.cols {
                let m = 0.5 * (self[(r, c)] + self[(c, r)]);
                self[(r, c)] = m;
                self[(c, r)] = m;
            }
        }
    }

    /// Largest absolute entry-wise difference to `other` (`inf` if the shapes differ).
    pub fn max_abs_diff(&self, other: &Mat) -> f64 {
        if (self.rows, self.cols) != (other.rows, other.cols) {
            return f64::INFINITY;
        }
        self.data.iter().zip(&other.data).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
    }

    /// The trace (sum of the diagonal).
    pub fn trace(&self) -> f64 {
        (0..self.rows.min(self.cols)).map(|i| self[(i, i)]).sum()
    }

    /// Solves `self · X = b` by LU with partial pivoting; errors if `self` is singular
    /// or the shapes do not fit.
    pub fn solve(&self, b: &Mat) -> Result<Mat> {
        if self.rows != self.cols || b.rows != self.rows {
            return Err(CoreError::Shape(format!(
                "cannot solve a {}x{} system with a {}x{} right-hand side",
                self.rows, self.cols, b.rows, b.cols
            )));
        }
        let n = self.rows;
        let mut a = self.clone();
        let mut x = b.clone();
        let scale = a.data.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
        for col in 0..n {
            let pivot = (col..n).max_by(|&i, &j| a[(i, col)].abs().total_cmp(&a[(j, col)].abs())).unwrap_or(col);
            if a[(pivot, col)].abs() <= 1e-14 * scale {
                return Err(CoreError::InvalidArgument(format!("matrix is singular (pivot {col} vanishes)")));
            }
            if pivot != col {
                swap_rows(&mut a, pivot, col);
                swap_rows(&mut x, pivot, col);
            }
            let p = a[(col, col)];
            for r in col + 1..n {
                let factor = a[(r, col)] / p;
                if factor != 0.0 {
                    for c in col..n {
                        a[(r, c)] -= factor * a[(col, c)];
                    }
                    for c in 0..x.cols {
                        x[(r, c)] -= factor * x[(col, c)];
                    }
                }
            }
        }
        for col in (0..n).rev() {
            let p = a[(col, col)];
            for c in 0..x.cols {
                let mut s = x[(col, c)];
                for k in col + 1..n {
                    s -= a[(col, k)] * x[(k, c)];
                }
                x[(col, c)] = s / p;
            }
        }
        Ok(x)
    }

    /// The inverse, by LU; errors if singular.
    pub fn inverse(&self) -> Result<Mat> {
        self.solve(&Mat::identity(self.rows))
    }
}

fn swap_rows(m: &mut Mat, i: usize, j: usize) {
    for c in 0..m.cols {
        m.data.swap(i * m.cols + c, j * m.cols + c);
    }
}

impl Index<(usize, usize)> for Mat {
    type Output = f64;
    fn index(&self, (r, c): (usize, usize)) -> &f64 {
        &self.data[r * self.cols + c]
    }
}

impl IndexMut<(usize, usize)> for Mat {
    fn index_mut(&mut self, (r, c): (usize, usize)) -> &mut f64 {
        &mut self.data[r * self.cols + c]
    }
}

/// `a += b` elementwise (shapes must fit).
pub fn add_assign(a: &mut Mat, b: &Mat) {
    a.data_mut().iter_mut().zip(b.data()).for_each(|(x, y)| *x += y);
}

/// `out = a · b` (shapes must fit; `out` is overwritten).
pub fn matmul_into(a: &Mat, b: &Mat, out: &mut Mat) {
    debug_assert_eq!(a.cols, b.rows);
    debug_assert_eq!((out.rows, out.cols), (a.rows, b.cols));
    out.fill_zero();
    for i in 0..a.rows {
        for k in 0..a.cols {
            let aik = a.data[i * a.cols + k];
            if aik == 0.0 {
                continue;
            }
            let brow = &b.data[k * b.cols..(k + 1) * b.cols];
            let orow = &mut out.data[i * b.cols..(i + 1) * b.cols];
            for (o, bv) in orow.iter_mut().zip(brow) {
                *o += aik * bv;
            }
        }
    }
}

/// `out = aᵀ · b` (shapes must fit; `out` is overwritten).
pub fn t_matmul_into(a: &Mat, b: &Mat, out: &mut Mat) {
    debug_assert_eq!(a.rows, b.rows);
    debug_assert_eq!((out.rows, out.cols), (a.cols, b.cols));
    out.fill_zero();
    for k in 0..a.rows {
        let brow = &b.data[k * b.cols..(k + 1) * b.cols];
        for i in 0..a.cols {
            let aki = a.data[k * a.cols + i];
            if aki == 0.0 {
                continue;
            }
            let orow = &mut out.data[i * b.cols..(i + 1) * b.cols];
            for (o, bv) in orow.iter_mut().zip(brow) {
                *o += aki * bv;
            }
        }
    }
}

/// `out = a · v`.
pub fn mul_vec_into(a: &Mat, v: &[f64], out: &mut [f64]) {
    debug_assert_eq!(a.cols, v.len());
    for (r, o) in out.iter_mut().enumerate() {
        *o = a.row(r).iter().zip(v).map(|(x, y)| x * y).sum();
    }
}

/// `out = aᵀ · v`.
pub fn t_mul_vec_into(a: &Mat, v: &[f64], out: &mut [f64]) {
    debug_assert_eq!(a.rows, v.len());
    out.iter_mut().for_each(|o| *o = 0.0);
    for (r, vr) in v.iter().enumerate() {
        for (o, x) in out.iter_mut().zip(a.row(r)) {
            *o += x * vr;
        }
    }
}

/// Dot product.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Overwrites the lower triangle of the symmetric matrix `a` with its Cholesky factor
/// `L` (`a = L Lᵀ`); returns `false` (leaving `a` partly overwritten) if `a` is not
/// positive definite.
pub fn cholesky_in_place(a: &mut Mat) -> bool {
    let n = a.rows;
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let ljj = d.sqrt();
        a[(j, j)] = ljj;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / ljj;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place, with `l` a factor from [`cholesky_in_place`].
pub fn cholesky_solve_in_place(l: &Mat, b: &mut [f64]) {
    let n = l.rows;
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_match_hand_values() {
        let a = Mat::from_rows(&[&[1.0, 2.0], &[3.0, 4.0], &[5.0, 6.0]]).unwrap();
        let b = Mat::from_rows(&[&[1.0, -1.0, 0.0], &[2.0, 0.5, 1.0]]).unwrap();
        let ab = a.matmul(&b);
        assert_eq!(ab.data(), &[5.0, 0.0, 2.0, 11.0, -1.0, 4.0, 17.0, -2.0, 6.0]);
        assert_eq!(a.t_matmul(&a).data(), &[35.0, 44.0, 44.0, 56.0]);
        assert_eq!(a.mul_vec(&[1.0, -1.0]), vec![-1.0, -1.0, -1.0]);
        assert_eq!(a.t_mul_vec(&[1.0, 0.0, -1.0]), vec![-4.0, -4.0]);
        assert_eq!(a.transpose().row(1), &[2.0, 4.0, 6.0]);
        assert!(Mat::from_rows(&[&[1.0], &[1.0, 2.0]]).is_err());
    }

    #[test]
    fn lu_and_cholesky_solve() {
        let a = Mat::from_rows(&[&[4.0, 2.0, 0.6], &[2.0, 5.0, 1.0], &[0.6, 1.0, 3.0]]).unwrap();
        let x = [1.0, -2.0, 0.5];
        let b = a.mul_vec(&x);
        let lu = a.solve(&Mat::column(&b)).unwrap();
        for (u, v) in lu.data().iter().zip(&x) {
            assert!((u - v).abs() < 1e-12);
        }
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l));
        let mut y = b.clone();
        cholesky_solve_in_place(&l, &mut y);
        for (u, v) in y.iter().zip(&x) {
            assert!((u - v).abs() < 1e-12);
        }
        let inv = a.inverse().unwrap();
        assert!(inv.matmul(&a).max_abs_diff(&Mat::identity(3)) < 1e-12);
        let singular = Mat::from_rows(&[&[1.0, 2.0], &[2.0, 4.0]]).unwrap();
        assert!(singular.inverse().is_err());
        let mut indefinite = Mat::from_rows(&[&[1.0, 2.0], &[2.0, 1.0]]).unwrap();
        assert!(!cholesky_in_place(&mut indefinite));
    }
}
