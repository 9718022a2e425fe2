//! A lower Cholesky factor `L` (with `L L^T = A`) stored as immutable row blocks.
//!
//! Appending samples adds rows at the bottom of `L` and never changes the rows above, so a new
//! factor shares every old block with its predecessor (`Arc`) and only computes the new rows:
//! `O(N^2 k)` for `k` new samples. A full factorisation is the same operation applied block by
//! block to an empty factor, so the incremental and the batch paths are one code path.
//!
//! Block `b` covers rows `start..start + rows` and is stored row-major with `start + rows`
//! columns (the strictly upper part of its diagonal square is zero). The heavy work of both
//! appending and solving for many right-hand sides is a dense matrix product done by
//! `matrixmultiply`.

use crate::cancel::Cancel;
use crate::error::{CoreError, Result};
use crate::linalg::{dispatch, dot_in, gemm, Isa};
use std::sync::Arc;

/// Rows per block when a batch is factorised from scratch.
pub const BLOCK_ROWS: usize = 64;

/// The largest diagonal jitter, relative to the mean diagonal, tried before giving up.
const MAX_RELATIVE_JITTER: f64 = 1e-4;

#[derive(Debug)]
struct Block {
    start: usize,
    rows: usize,
    /// row-major `rows x (start + rows)`
    data: Vec<f64>,
    /// the inverse of the diagonal square `L[start.., start..]`, row-major `rows x rows`, so
    /// that a batched solve is matrix products only
    inverse: Vec<f64>,
}

impl Block {
    fn width(&self) -> usize {
        self.start + self.rows
    }
}

/// An immutable block-row lower Cholesky factor.
#[derive(Debug, Clone, Default)]
pub struct CholeskyFactor {
    blocks: Vec<Arc<Block>>,
    n: usize,
}

impl CholeskyFactor {
    /// The factor of an empty matrix.
    pub fn empty() -> Self {
        Self::default()
    }

    /// Factorises the symmetric positive definite `a` (row-major `n x n`) block by block.
    pub fn factorize(a: &[f64], n: usize) -> Result<Self> {
        Self::factorize_cancellable(a, n, None)
    }

    /// [`Self::factorize`], checking `cancel` between blocks (and within each block's solve):
    /// [`CoreError::Cancelled`] once it is raised.
    pub fn factorize_cancellable(a: &[f64], n: usize, cancel: Option<&Cancel>) -> Result<Self> {
        let mut f = Self::empty();
        let mut start = 0;
        while start < n {
            let k = BLOCK_ROWS.min(n - start);
            // rows start..start+k, all columns 0..start+k
            let mut cross = Vec::with_capacity(k * start);
            let mut diag = Vec::with_capacity(k * k);
            for r in start..start + k {
                cross.extend_from_slice(&a[r * n..r * n + start]);
                diag.extend_from_slice(&a[r * n + start..r * n + start + k]);
            }
            f = f.append_cancellable(&cross, &diag, k, cancel)?;
            start += k;
        }
        Ok(f)
    }

    /// Order of the factored matrix.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the factored matrix is empty.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The factor of `[[A, C^T], [C, D]]`, given `cross = C` (row-major `k x n`) and the new
    /// diagonal block `diag = D` (row-major `k x k`, symmetric).
    ///
    /// The new rows are `[C L^-T, chol(D - C L^-T (C L^-T)^T)]`. If the Schur complement is
    /// not positive definite, growing jitter (up to `1e-4` of its mean diagonal) is added to
    /// its diagonal; past that, [`CoreError::NotPositiveDefinite`] is returned.
    pub fn append(&self, cross: &[f64], diag: &[f64], k: usize) -> Result<Self> {
        self.append_cancellable(cross, diag, k, None)
    }

    /// [`Self::append`], checking `cancel` between the stripes of the triangular solve (a
    /// stripe is `BLOCK_ROWS` rows of the old factor: milliseconds, even at 20,000 samples).
    pub fn append_cancellable(
        &self,
        cross: &[f64],
        diag: &[f64],
        k: usize,
        cancel: Option<&Cancel>,
    ) -> Result<Self> {
        let n = self.n;
        assert_eq!(cross.len(), k * n, "cross block must be k x n");
        assert_eq!(diag.len(), k * k, "diagonal block must be k x k");
        let mut blocks = self.blocks.clone();
        if k == 0 {
            return Ok(self.clone());
        }
        let w = n + k;
        let mut data = vec![0.0; k * w];
        for r in 0..k {
            data[r * w..r * w + n].copy_from_slice(&cross[r * n..(r + 1) * n]);
        }
        // rows <- rows L^-T on the first n columns
        self.solve_rows_strided(&mut data, k, w, cancel);
        if let Some(cancel) = cancel {
            cancel.check()?;
        }
        // Schur complement S = D - R R^T
        let mut schur = diag.to_vec();
        gemm(
            k,
            n,
            k,
            -1.0,
            &data,
            (w as isize, 1),
            &data,
            (1, w as isize),
            1.0,
            &mut schur,
            k as isize,
        );
        let chol = dense_cholesky(&schur, k)?;
        for r in 0..k {
            data[r * w + n..r * w + n + k].copy_from_slice(&chol[r * k..(r + 1) * k]);
        }
        blocks.push(Arc::new(Block {
            start: n,
            rows: k,
            data,
            inverse: lower_inverse(&chol, k),
        }));
        Ok(Self { blocks, n: w })
    }

    /// In place, every row `x` of the row-major `rows x n` matrix becomes `x L^-T` (that is,
    /// the solution `v` of `L v = x^T`).
    pub fn solve_rows(&self, x: &mut [f64], rows: usize) {
        self.solve_rows_strided(x, rows, self.n, None);
    }

    /// As [`Self::solve_rows`] on the first `n` columns of a row-major matrix of row stride `ld`.
    /// Stops early (leaving `x` partly solved) once `cancel` is raised.
    fn solve_rows_strided(&self, x: &mut [f64], rows: usize, ld: usize, cancel: Option<&Cancel>) {
        self.solve_blocks(x, rows, ld, cancel, |_, _| false);
    }

    /// As [`Self::solve_rows`], for rows that may be settled before they are solved: after
    /// every block of columns, `settled(row, columns)` is asked for each row not settled yet
    /// (`row` its index in the batch, `columns` its values just solved, in column order); a
    /// row it settles is left partly solved and the batch goes on without it, so a row
    /// settled early costs only the blocks before. Returns the rows solved to the end, in the
    /// order they now lie in the first rows of `x`: each is solved by the same products as
    /// [`Self::solve_rows`] (on fewer rows), with the same values.
    pub fn solve_rows_until(
        &self,
        x: &mut [f64],
        rows: usize,
        settled: impl FnMut(usize, &[f64]) -> bool,
    ) -> Vec<usize> {
        self.solve_blocks(x, rows, self.n, None, settled)
    }

    /// The blocked forward solve behind [`Self::solve_rows_strided`] and
    /// [`Self::solve_rows_until`]: block by block of columns, the open rows' products, then
    /// the rows `settled` settles dropped (the open ones moved up, in order). Returns the
    /// open rows' batch indices, as they lie in `x`; a batch below [`SMALL_BATCH`] rows is
    /// substituted row by row and never asked.
    fn solve_blocks(
        &self,
        x: &mut [f64],
        rows: usize,
        ld: usize,
        cancel: Option<&Cancel>,
        mut settled: impl FnMut(usize, &[f64]) -> bool,
    ) -> Vec<usize> {
        let mut open: Vec<usize> = (0..rows).collect();
        if rows < SMALL_BATCH {
            // a product with a handful of rows is not worth packing L: substitute directly
            for r in 0..rows {
                self.forward_from(&mut x[r * ld..r * ld + self.n], 0);
            }
            return open;
        }
        let most = self.blocks.iter().map(|b| b.rows).max().unwrap_or(0);
        let mut scratch = vec![0.0; rows * most];
        for block in &self.blocks {
            if open.is_empty() || cancel.is_some_and(Cancel::is_cancelled) {
                break;
            }
            let (m, s, b, bw) = (open.len(), block.start, block.rows, block.width());
            // t = x[:, s..s+b] - x[:, 0..s] L[s..s+b, 0..s]^T
            let t = &mut scratch[..m * b];
            gather_columns(x, ld, s, t, b);
            if s > 0 {
                gemm(
                    m,
                    s,
                    b,
                    -1.0,
                    x,
                    (ld as isize, 1),
                    &block.data,
                    (1, bw as isize),
                    1.0,
                    t,
                    b as isize,
                );
            }
            // x[:, s..s+b] = t L_bb^-T
            gemm(
                m,
                b,
                b,
                1.0,
                t,
                (b as isize, 1),
                &block.inverse,
                (1, b as isize),
                0.0,
                &mut x[s..],
                ld as isize,
            );
            let mut kept = 0;
            for r in 0..m {
                if settled(open[r], &x[r * ld + s..r * ld + s + b]) {
                    continue;
                }
                if kept != r {
                    x.copy_within(r * ld..(r + 1) * ld, kept * ld);
                }
                open[kept] = open[r];
                kept += 1;
            }
            open.truncate(kept);
        }
        open
    }

    /// In place, every row `v` of the row-major `rows x n` matrix becomes `v L^-1` (that is,
    /// the solution `y` of `L^T y = v^T`): the batched [`Self::backward`], so that
    /// [`Self::solve_rows`] then this give `A^-1 x` for many right-hand sides in matrix
    /// products.
    pub fn solve_rows_transposed(&self, x: &mut [f64], rows: usize) {
        let ld = self.n;
        if rows == 0 {
            return;
        }
        if rows < SMALL_BATCH {
            for r in 0..rows {
                self.backward(&mut x[r * ld..(r + 1) * ld]);
            }
            return;
        }
        let most = self.blocks.iter().map(|b| b.rows).max().unwrap_or(0);
        let mut t = vec![0.0; rows * most];
        let mut y = vec![0.0; rows * most];
        // last block first: y_J = (v_J - sum_{I > J} y_I L_IJ) L_JJ^-1, the sum subtracted
        // from every earlier column as soon as y_I is known
        for block in self.blocks.iter().rev() {
            let (s, b, bw) = (block.start, block.rows, block.width());
            let (t, y) = (&mut t[..rows * b], &mut y[..rows * b]);
            gather_columns(x, ld, s, t, b);
            gemm(
                rows,
                b,
                b,
                1.0,
                t,
                (b as isize, 1),
                &block.inverse,
                (b as isize, 1),
                0.0,
                y,
                b as isize,
            );
            for (r, row) in y.chunks_exact(b).enumerate() {
                x[r * ld + s..r * ld + s + b].copy_from_slice(row);
            }
            if s > 0 {
                // x[:, 0..s] -= y L[s..s+b, 0..s]
                gemm(
                    rows,
                    b,
                    s,
                    -1.0,
                    y,
                    (b as isize, 1),
                    &block.data,
                    (bw as isize, 1),
                    1.0,
                    x,
                    ld as isize,
                );
            }
        }
    }

    /// Solves `L v = b` for one vector, in place.
    pub fn forward(&self, b: &mut [f64]) {
        self.forward_from(b, 0);
    }

    /// Solves `L v = b` for one vector in place, where `b[..from]` already holds the solution
    /// and `from` is the start of a block (as after an append).
    pub fn forward_from(&self, b: &mut [f64], from: usize) {
        forward(&self.blocks, b, from);
    }

    /// Solves `L^T y = v` for one vector, in place.
    pub fn backward(&self, v: &mut [f64]) {
        backward(&self.blocks, v);
    }

    /// Solves `A x = b` in place.
    pub fn solve(&self, b: &mut [f64]) {
        self.forward(b);
        self.backward(b);
    }

    /// `log det A = 2 sum log L_ii`.
    pub fn log_determinant(&self) -> f64 {
        self.blocks
            .iter()
            .map(|bl| {
                (0..bl.rows)
                    .map(|i| bl.data[i * bl.width() + bl.start + i].ln())
                    .sum::<f64>()
            })
            .sum::<f64>()
            * 2.0
    }

    /// The full inverse `A^-1` (row-major `n x n`), for leave-one-out quantities and the
    /// marginal likelihood's trace terms. `O(n^3)`.
    pub fn inverse(&self) -> Vec<f64> {
        let n = self.n;
        // Row i of X = I L^-T is (L^-1 e_i)^T, column i of L^-1; so
        // A^-1 = L^-T L^-1 has entries A^-1[i][j] = X_i . X_j, that is X X^T.
        let mut x = vec![0.0; n * n];
        for i in 0..n {
            x[i * n + i] = 1.0;
        }
        self.solve_rows(&mut x, n);
        let mut inv = vec![0.0; n * n];
        gemm(
            n,
            n,
            n,
            1.0,
            &x,
            (n as isize, 1),
            &x,
            (1, n as isize),
            0.0,
            &mut inv,
            n as isize,
        );
        inv
    }

    /// The factor `L` as a dense row-major `n x n` matrix (for tests and diagnostics).
    pub fn to_dense(&self) -> Vec<f64> {
        let n = self.n;
        let mut l = vec![0.0; n * n];
        for bl in &self.blocks {
            for r in 0..bl.rows {
                let w = bl.width();
                l[(bl.start + r) * n..(bl.start + r) * n + w]
                    .copy_from_slice(&bl.data[r * w..(r + 1) * w]);
            }
        }
        l
    }
}

/// The body of [`CholeskyFactor::forward_from`]: row by row, one [`dot_in`] each.
#[inline(always)]
fn forward_in<I: Isa>(blocks: &[Arc<Block>], b: &mut [f64], from: usize) {
    for block in blocks.iter().filter(|bl| bl.start >= from) {
        let (s, rows, bw) = (block.start, block.rows, block.width());
        for i in 0..rows {
            let li = &block.data[i * bw..i * bw + s + i + 1];
            let v = b[s + i] - dot_in::<I>(&li[..s + i], &b[..s + i]);
            b[s + i] = v / li[s + i];
        }
    }
}

/// The body of [`CholeskyFactor::backward`]: column by column, an `axpy` each.
#[inline(always)]
fn backward_in<I: Isa>(blocks: &[Arc<Block>], v: &mut [f64]) {
    for block in blocks.iter().rev() {
        let (s, b, bw) = (block.start, block.rows, block.width());
        for i in (0..b).rev() {
            let yi = v[s + i] / block.data[i * bw + s + i];
            v[s + i] = yi;
            let row = &block.data[i * bw..i * bw + s + i];
            for (vj, l) in v[..s + i].iter_mut().zip(row) {
                *vj = I::mul_add(-l, yi, *vj);
            }
        }
    }
}

dispatch! {
    fn forward(blocks: &[Arc<Block>], b: &mut [f64], from: usize) = forward_in;
}

dispatch! {
    fn backward(blocks: &[Arc<Block>], v: &mut [f64]) = backward_in;
}

/// Copies columns `s..s + b` of the rows of `x` (row stride `ld`) into `out`, row-major
/// `rows x b` (`rows = out.len() / b`).
fn gather_columns(x: &[f64], ld: usize, s: usize, out: &mut [f64], b: usize) {
    for (r, row) in out.chunks_exact_mut(b).enumerate() {
        row.copy_from_slice(&x[r * ld + s..r * ld + s + b]);
    }
}

/// Below this many right-hand sides, [`CholeskyFactor::solve_rows`] substitutes row by row
/// instead of calling the matrix product.
const SMALL_BATCH: usize = 4;

/// The inverse of a lower triangular `b x b` matrix (row-major), column by column by forward
/// substitution.
fn lower_inverse(l: &[f64], b: usize) -> Vec<f64> {
    let mut inv = vec![0.0; b * b];
    for col in 0..b {
        inv[col * b + col] = 1.0 / l[col * b + col];
        for i in col + 1..b {
            let mut v = 0.0;
            for j in col..i {
                v -= l[i * b + j] * inv[j * b + col];
            }
            inv[i * b + col] = v / l[i * b + i];
        }
    }
    inv
}

/// Dense Cholesky of a small symmetric matrix with bounded jitter.
fn dense_cholesky(a: &[f64], n: usize) -> Result<Vec<f64>> {
    let mean_diag = (0..n).map(|i| a[i * n + i].abs()).sum::<f64>() / n.max(1) as f64;
    let scale = if mean_diag > 0.0 { mean_diag } else { 1.0 };
    let mut jitter = 0.0;
    loop {
        if let Some(l) = try_cholesky(a, n, jitter) {
            return Ok(l);
        }
        jitter = if jitter == 0.0 {
            1e-12 * scale
        } else {
            jitter * 10.0
        };
        if jitter > MAX_RELATIVE_JITTER * scale {
            return Err(CoreError::NotPositiveDefinite {
                jitter: jitter / 10.0,
            });
        }
    }
}

fn try_cholesky(a: &[f64], n: usize, jitter: f64) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            if i == j {
                s += jitter;
            }
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{at_level, Level};
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn spd(n: usize, seed: u64) -> Vec<f64> {
        // B B^T + n I from a deterministic B
        let b: Vec<f64> = (0..n * n)
            .map(|i| (((i as u64 + 1) * (seed + 3)) as f64 * 0.618).sin())
            .collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = (0..n).map(|k| b[i * n + k] * b[j * n + k]).sum::<f64>();
            }
            a[i * n + i] += n as f64;
        }
        a
    }

    /// An `n x n` SPD matrix and its factor built as 200 rows (blocks of 64 and a partial
    /// one) and an append of the rest.
    fn appended(n: usize, seed: u64) -> (Vec<f64>, CholeskyFactor) {
        let a = spd(n, seed);
        let head: Vec<f64> = (0..200)
            .flat_map(|i| a[i * n..i * n + 200].to_vec())
            .collect();
        let cross: Vec<f64> = (200..n)
            .flat_map(|i| a[i * n..i * n + 200].to_vec())
            .collect();
        let diag: Vec<f64> = (200..n)
            .flat_map(|i| a[i * n + 200..i * n + n].to_vec())
            .collect();
        let f = CholeskyFactor::factorize(&head, 200)
            .unwrap()
            .append(&cross, &diag, n - 200)
            .unwrap();
        (a, f)
    }

    #[test]
    fn factor_reproduces_the_matrix_and_solves() {
        let n = 250;
        let a = spd(n, 1);
        let f = CholeskyFactor::factorize(&a, n).unwrap();
        let l = f.to_dense();
        for i in (0..n).step_by(17) {
            for j in (0..n).step_by(13) {
                let v: f64 = (0..n).map(|k| l[i * n + k] * l[j * n + k]).sum();
                assert_relative_eq!(v, a[i * n + j], epsilon = 1e-9, max_relative = 1e-10);
            }
        }
        let b: Vec<f64> = (0..n).map(|i| (i as f64).cos()).collect();
        let mut x = b.clone();
        f.solve(&mut x);
        for i in 0..n {
            let ax: f64 = (0..n).map(|k| a[i * n + k] * x[k]).sum();
            assert_relative_eq!(ax, b[i], epsilon = 1e-9);
        }
        let inv = f.inverse();
        let e: f64 = (0..n).map(|k| a[3 * n + k] * inv[k * n + 3]).sum();
        assert_relative_eq!(e, 1.0, epsilon = 1e-9);
    }

    #[test]
    fn batched_backward_solve_agrees_with_the_vector_one_and_solves_the_system() {
        let n = 237;
        let (a, f) = appended(n, 9);
        for rows in [1, 3, 4, 9] {
            let x: Vec<f64> = (0..rows * n).map(|i| (i as f64 * 0.37).sin()).collect();
            let mut batched = x.clone();
            f.solve_rows_transposed(&mut batched, rows);
            for r in 0..rows {
                let mut one = x[r * n..(r + 1) * n].to_vec();
                f.backward(&mut one);
                for (p, q) in batched[r * n..(r + 1) * n].iter().zip(&one) {
                    assert_relative_eq!(*p, *q, epsilon = 1e-12, max_relative = 1e-10);
                }
            }
            // forward then backward, both batched: A^-1 x
            let mut solved = x.clone();
            f.solve_rows(&mut solved, rows);
            f.solve_rows_transposed(&mut solved, rows);
            for r in 0..rows {
                for i in (0..n).step_by(11) {
                    let ax: f64 = (0..n).map(|k| a[i * n + k] * solved[r * n + k]).sum();
                    assert_relative_eq!(ax, x[r * n + i], epsilon = 1e-9);
                }
            }
        }
    }

    #[test]
    fn rows_settled_early_leave_the_others_solved_as_the_whole_batch_solves_them() {
        let n = 237;
        let (_, f) = appended(n, 5);
        for rows in [2, 4, 9, 30] {
            let x: Vec<f64> = (0..rows * n).map(|i| (i as f64 * 0.29).cos()).collect();
            let mut whole = x.clone();
            f.solve_rows(&mut whole, rows);
            // row r settles after block r % 5 (never, for the last of every five); every
            // block's columns must be those of the whole solve, in order
            let mut partial = x.clone();
            let mut seen = vec![0usize; rows];
            let unsettled = f.solve_rows_until(&mut partial, rows, |r, columns| {
                let from = seen[r];
                assert_eq!(columns, &whole[r * n + from..r * n + from + columns.len()]);
                seen[r] += columns.len();
                let blocks = f.blocks.iter().take_while(|b| b.start < seen[r]).count();
                r % 5 != 4 && blocks > r % 5
            });
            let expected: Vec<usize> = if rows < SMALL_BATCH {
                (0..rows).collect()
            } else {
                (0..rows).filter(|r| r % 5 == 4).collect()
            };
            assert_eq!(unsettled, expected, "rows {rows}");
            for (at, &r) in unsettled.iter().enumerate() {
                assert_eq!(
                    &partial[at * n..(at + 1) * n],
                    &whole[r * n..(r + 1) * n],
                    "rows {rows}, row {r}"
                );
            }
        }
    }

    #[test]
    fn non_positive_definite_is_an_error_not_a_panic() {
        let a = vec![1.0, 2.0, 2.0, 1.0];
        assert!(matches!(
            CholeskyFactor::factorize(&a, 2),
            Err(CoreError::NotPositiveDefinite { .. })
        ));
        let nan = vec![f64::NAN, 0.0, 0.0, 1.0];
        assert!(CholeskyFactor::factorize(&nan, 2).is_err());
    }

    #[test]
    fn every_level_agrees_with_the_baseline() {
        let n = 300;
        let a = spd(n, 4);
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).cos()).collect();
        let rows: Vec<f64> = (0..5 * n).map(|i| (i as f64 * 0.17).sin()).collect();
        let run = || {
            let f = CholeskyFactor::factorize(&a[..], n).unwrap();
            let (mut fw, mut bw) = (b.clone(), b.clone());
            f.forward(&mut fw);
            f.backward(&mut bw);
            let mut few = rows[..3 * n].to_vec();
            f.solve_rows(&mut few, 3);
            let mut many = rows.clone();
            f.solve_rows(&mut many, 5);
            (f.to_dense(), fw, bw, few, many)
        };
        let base = at_level(Level::Baseline, run);
        let close = |x: &[f64], y: &[f64]| {
            let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-12 * scale)
        };
        for level in Level::supported() {
            let got = at_level(level, run);
            assert!(close(&got.0, &base.0), "factor, {level:?}");
            assert!(close(&got.1, &base.1), "forward, {level:?}");
            assert!(close(&got.2, &base.2), "backward, {level:?}");
            assert!(close(&got.3, &base.3), "few rows, {level:?}");
            assert!(close(&got.4, &base.4), "many rows, {level:?}");
            // the rows solved one by one agree with the batched products
            assert!(close(&got.3, &got.4[..3 * n]), "batched, {level:?}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn appending_agrees_with_a_full_factorisation(n in 1usize..220, split in 0usize..220, seed in 0u64..50) {
            let split = split.min(n);
            let a = spd(n, seed);
            let full = CholeskyFactor::factorize(&a, n).unwrap();
            let sub: Vec<f64> = (0..split).flat_map(|i| a[i * n..i * n + split].to_vec()).collect();
            let head = CholeskyFactor::factorize(&sub, split).unwrap();
            let k = n - split;
            let cross: Vec<f64> = (split..n).flat_map(|i| a[i * n..i * n + split].to_vec()).collect();
            let diag: Vec<f64> = (split..n).flat_map(|i| a[i * n + split..i * n + n].to_vec()).collect();
            let grown = head.append(&cross, &diag, k).unwrap();
            let (lf, lg) = (full.to_dense(), grown.to_dense());
            for (x, y) in lf.iter().zip(&lg) {
                prop_assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "{x} vs {y}");
            }
            prop_assert!((full.log_determinant() - grown.log_determinant()).abs() < 1e-9 * full.log_determinant().abs().max(1.0));
        }
    }
}
