//! The field in per-cell power form, for queries.
//!
//! Inside cell `(i, j)` of the grid (grid coordinates `i <= u < i + 1`, `j <= v < j + 1`) the
//! bicubic B-spline is a polynomial in the position within the cell `(s, t) = (u - i, v - j)`:
//!
//! ```text
//! g = sum_{a,b} w_a(s) w_b(t) c[i-1+a, j-1+b] = sum_{p,q} A[p][q] s^p t^q
//! ```
//!
//! with `w_a(s) = sum_p M[a][p] s^p` the cubic B-spline basis, so `A = M' C M` for the 4 x 4
//! block `C` of coefficients acting on the cell. Storing `A` per cell (16 numbers, contiguous)
//! turns a query point into one table row and three 4-wide Horner steps in `t` plus three
//! scalar ones in `s`, instead of two basis evaluations, four strided coefficient rows and 20
//! multiply-adds. The table is derived from the coefficients (never stored in a snapshot);
//! beyond the supported square, where the field is extended linearly, queries fall back to the
//! B-spline stencil ([`Grid::value`]).

use super::bspline::Grid;
use crate::linalg::Isa;

/// `M[a][p]`: the coefficient of `s^p` in the cubic B-spline basis function `w_a(s)`.
const M: [[f64; 4]; 4] = [
    [1.0 / 6.0, -0.5, 0.5, -1.0 / 6.0],
    [4.0 / 6.0, 0.0, -1.0, 0.5],
    [1.0 / 6.0, 0.5, 0.5, -0.5],
    [0.0, 0.0, 0.0, 1.0 / 6.0],
];

/// `Q[k][p]`: the weight of the power coefficient `a_p` in the `k`-th Bernstein (Bezier)
/// coefficient of a cubic on `[0, 1]`.
const Q: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [1.0, 1.0 / 3.0, 0.0, 0.0],
    [1.0, 2.0 / 3.0, 1.0 / 3.0, 0.0],
    [1.0, 1.0, 1.0, 1.0],
];

/// `A[p][q]` of cell `(i, j)` (`1 <= i, j <= size - 3`) of the `size x size` table `c`:
/// `A = M' C M`, `C` the block of coefficients `(i - 1 .. i + 3, j - 1 .. j + 3)`.
fn power_form(c: &[f64], size: usize, i: usize, j: usize) -> [[f64; 4]; 4] {
    // b[a][q] = sum_b C[a][b] M[b][q]
    let mut b = [[0.0f64; 4]; 4];
    for (a, row) in b.iter_mut().enumerate() {
        let start = (i - 1 + a) * size + j - 1;
        for (q, out) in row.iter_mut().enumerate() {
            *out = (0..4).map(|bb| c[start + bb] * M[bb][q]).sum();
        }
    }
    let mut out = [[0.0f64; 4]; 4];
    for (p, row) in out.iter_mut().enumerate() {
        for (q, x) in row.iter_mut().enumerate() {
            *x = (0..4).map(|a| M[a][p] * b[a][q]).sum();
        }
    }
    out
}

/// For every cell `(i, j)` with `i, j` in `1..=size - 3` (at `i * size + j`, other entries
/// `-inf`), a lower bound of the field over the cell: the least of its 16 Bezier control
/// points. The Bernstein basis is non-negative and sums to 1 on the cell, so the field there
/// is a convex combination of the control points; unlike the least of the 16 B-spline
/// coefficients acting on the cell, which bounds the field over a neighbourhood about two
/// cells wider, this follows the field within `O(h^2 g'')`.
pub(crate) fn cell_minima(grid: &Grid, c: &[f64]) -> Vec<f64> {
    let k = grid.size;
    let mut out = vec![f64::NEG_INFINITY; k * k];
    for i in 1..k - 2 {
        for j in 1..k - 2 {
            let a = power_form(c, k, i, j);
            let mut m = f64::INFINITY;
            for qk in &Q {
                // r[q] = sum_p Q[k][p] A[p][q]
                let mut r = [0.0f64; 4];
                for (q, x) in r.iter_mut().enumerate() {
                    *x = (0..4).map(|p| qk[p] * a[p][q]).sum();
                }
                for ql in &Q {
                    m = m.min((0..4).map(|q| ql[q] * r[q]).sum());
                }
            }
            out[i * k + j] = m;
        }
    }
    out
}

/// Grids larger than this per axis keep no table (about 8 MB at the limit); their queries use
/// the stencil everywhere.
pub(crate) const MAX_TABLE_SIZE: usize = 256;

/// Per-cell power-basis coefficients of the field (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CellTable {
    /// Cells per axis: `size - 3` (cells `1..=size - 3` of the grid); 0 without a table.
    cells: usize,
    /// `16` numbers per cell, row-major over the cells; within a cell `q * 4 + p` holds
    /// `A[p][q]`, so that the four coefficients of `t^q` are contiguous.
    data: Vec<f64>,
}

impl CellTable {
    /// The table of coefficients `c` on `grid` (empty for grids above [`MAX_TABLE_SIZE`]).
    pub fn new(grid: &Grid, c: &[f64]) -> Self {
        let k = grid.size;
        if !(4..=MAX_TABLE_SIZE).contains(&k) || c.len() != k * k {
            return Self {
                cells: 0,
                data: vec![],
            };
        }
        let cells = k - 3;
        let mut data = vec![0.0; cells * cells * 16];
        for i in 0..cells {
            for j in 0..cells {
                let a = power_form(c, k, i + 1, j + 1);
                let cell = &mut data[(i * cells + j) * 16..][..16];
                for p in 0..4 {
                    for q in 0..4 {
                        cell[q * 4 + p] = a[p][q];
                    }
                }
            }
        }
        Self { cells, data }
    }

    /// Whether the table exists (the grid is at most [`MAX_TABLE_SIZE`] per axis).
    #[cfg(test)]
    pub fn is_available(&self) -> bool {
        self.cells > 0
    }

    /// The field at grid coordinates `(u, v)` when the point lies in the supported square
    /// (`1 <= u, v <= size - 2`), `None` otherwise (and always without a table).
    #[inline(always)]
    pub fn value_in<I: Isa>(&self, u: f64, v: f64) -> Option<f64> {
        let top = (self.cells + 1) as f64;
        // NaN fails both comparisons
        if !(u >= 1.0 && v >= 1.0 && u <= top && v <= top) {
            return None;
        }
        let last = self.cells - 1;
        let (i, j) = (((u as usize) - 1).min(last), ((v as usize) - 1).min(last));
        let (s, t) = (u - (i + 1) as f64, v - (j + 1) as f64);
        let a: &[f64; 16] = self.data[(i * self.cells + j) * 16..][..16]
            .try_into()
            .expect("a cell of 16");
        let mut r = [a[12], a[13], a[14], a[15]];
        for q in (0..3).rev() {
            for p in 0..4 {
                r[p] = I::mul_add(r[p], t, a[q * 4 + p]);
            }
        }
        Some(I::mul_add(
            I::mul_add(I::mul_add(r[3], s, r[2]), s, r[1]),
            s,
            r[0],
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{at_level, Baseline, Level};

    #[inline(always)]
    fn value_generic<I: Isa>(table: &CellTable, u: f64, v: f64) -> Option<f64> {
        table.value_in::<I>(u, v)
    }

    crate::linalg::dispatch! {
        /// [`CellTable::value_in`] at the current level.
        fn value_dispatched(table: &CellTable, u: f64, v: f64) -> Option<f64> = value_generic;
    }

    fn coefficients(g: &Grid) -> Vec<f64> {
        (0..g.len())
            .map(|k| (k as f64 * 0.37).sin() + 0.01 * k as f64)
            .collect()
    }

    #[test]
    fn agrees_with_the_stencil_inside_and_declines_outside() {
        let g = Grid::covering(2.0, 0.3).unwrap();
        let c = coefficients(&g);
        let table = CellTable::new(&g, &c);
        assert!(table.is_available());
        let (lo, hi) = g.supported();
        let mut checked = 0;
        for a in 0..=60 {
            for b in 0..=60 {
                // the corners of the supported square, less a rounding's worth
                let f = |k: usize| 1e-12 + (1.0 - 2e-12) * k as f64 / 60.0;
                let (x, y) = (lo + (hi - lo) * f(a), lo + (hi - lo) * f(b));
                let (u, v) = ((x - g.origin) / g.spacing, (y - g.origin) / g.spacing);
                let got = table.value_in::<Baseline>(u, v).expect("inside");
                let want = g.value(&c, [x, y]);
                assert!((got - want).abs() <= 1e-12 * (1.0 + want.abs()), "{x} {y}");
                checked += 1;
            }
        }
        assert_eq!(checked, 61 * 61);
        let top = (g.size - 2) as f64;
        for (u, v) in [
            (0.99, 2.0),
            (2.0, top + 1e-9),
            (f64::NAN, 2.0),
            (-5.0, -5.0),
        ] {
            assert_eq!(table.value_in::<Baseline>(u, v), None);
        }
    }

    #[test]
    fn cell_minima_bound_the_field_and_are_tighter_than_the_coefficients() {
        let g = Grid::covering(2.0, 0.3).unwrap();
        let c = coefficients(&g);
        let minima = cell_minima(&g, &c);
        let k = g.size;
        let mut gap = 0.0;
        for i in 1..k - 2 {
            for j in 1..k - 2 {
                let bound = minima[i * k + j];
                let mut least = f64::INFINITY;
                for a in 0..=8 {
                    for b in 0..=8 {
                        let x = g.origin + (i as f64 + a as f64 / 8.0) * g.spacing;
                        let y = g.origin + (j as f64 + b as f64 / 8.0) * g.spacing;
                        least = least.min(g.value(&c, [x, y]));
                    }
                }
                assert!(bound <= least + 1e-12, "cell {i} {j}: {bound} > {least}");
                let coefficient_min = (i - 1..i + 3)
                    .flat_map(|a| (j - 1..j + 3).map(move |b| (a, b)))
                    .map(|(a, b)| c[a * k + b])
                    .fold(f64::INFINITY, f64::min);
                assert!(bound >= coefficient_min - 1e-12);
                gap += least - bound;
            }
        }
        assert!(gap / (((k - 3) * (k - 3)) as f64) < 0.1, "{gap}");
        assert!(minima[0].is_infinite() && minima[k * k - 1].is_infinite());
    }

    #[test]
    fn every_level_agrees_and_large_grids_have_no_table() {
        let g = Grid::covering(3.0, 0.25).unwrap();
        let c = coefficients(&g);
        let table = CellTable::new(&g, &c);
        let probe = |u: f64, v: f64| table.value_in::<Baseline>(u, v).unwrap();
        for level in Level::supported() {
            at_level(level, || {
                for (u, v) in [(1.0, 1.0), (3.7, 9.2), (11.5, 4.25)] {
                    let x = value_dispatched(&table, u, v).unwrap();
                    assert!((x - probe(u, v)).abs() <= 1e-13, "{level:?}");
                }
            });
        }
        let big = Grid::covering(40.0, 0.25).unwrap();
        assert!(big.size > MAX_TABLE_SIZE);
        let t = CellTable::new(&big, &vec![0.0; big.len()]);
        assert!(!t.is_available());
        assert_eq!(t.value_in::<Baseline>(5.0, 5.0), None);
    }
}
