//! Sparsity pattern of the sequence fit's normal equations `JᵀJ`, upper triangle in compressed sparse columns.
//!
//! Unknowns: `m` per frame (frame `u` at `u·m`), then the `nb` shared ones (β) at `F·m`. Nonzero blocks:
//! * each frame's own `m × m` block (dense upper triangle: its keypoint Jacobian);
//! * frame–frame couplings at lags 1 and 2 inside a run, from the second differences, which act component by
//!   component, so only the entry `(u − lag, c) × (u, c)` of such a block is nonzero;
//! * the shared columns: dense against every frame (β moves every frame's keypoints) and among themselves.
//!
//! In each column the rows are sorted: lag-2 entry, lag-1 entry, the frame's own rows; in a shared column all
//! frame rows, then the shared rows. The diagonal is therefore always a column's last entry.

use faer::sparse::SymbolicSparseColMatRef;
#[cfg(test)]
use nalgebra::DMatrix;

/// Pattern of the upper triangle (see the module docs) with direct value offsets.
#[derive(Debug, Clone)]
pub(crate) struct Pattern {
    frames: usize,
    m: usize,
    nb: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Per frame: coupled to the previous frame / to the one before it.
    lag1: Vec<bool>,
    lag2: Vec<bool>,
}

impl Pattern {
    /// `linked[u]`: frames `u`, `u + 1`, `u + 2` form a second difference (they are consecutive).
    pub(crate) fn new(m: usize, nb: usize, linked: &[bool]) -> Self {
        let frames = linked.len();
        let lag2: Vec<bool> = (0..frames).map(|u| u >= 2 && linked[u - 2]).collect();
        let lag1: Vec<bool> = (0..frames).map(|u| u >= 1 && (lag2[u] || (u + 1 < frames && linked[u - 1]))).collect();
        let mut col_ptr = Vec::with_capacity(frames * m + nb + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for u in 0..frames {
            for c in 0..m {
                if lag2[u] {
                    row_idx.push((u - 2) * m + c);
                }
                if lag1[u] {
                    row_idx.push((u - 1) * m + c);
                }
                row_idx.extend(u * m..=u * m + c);
                col_ptr.push(row_idx.len());
            }
        }
        for l in 0..nb {
            row_idx.extend(0..=frames * m + l);
            col_ptr.push(row_idx.len());
        }
        Self { frames, m, nb, col_ptr, row_idx, lag1, lag2 }
    }

    /// Number of unknowns.
    pub(crate) fn dim(&self) -> usize {
        self.frames * self.m + self.nb
    }

    /// Number of stored entries.
    pub(crate) fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// The faer view of the pattern.
    pub(crate) fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        SymbolicSparseColMatRef::new_checked(self.dim(), self.dim(), &self.col_ptr, None, &self.row_idx)
    }

    /// Offset of the diagonal entry of column `j`.
    pub(crate) fn diagonal(&self, j: usize) -> usize {
        self.col_ptr[j + 1] - 1
    }

    /// Offset of `(u·m + a, u·m + c)`, `a ≤ c`.
    fn own(&self, u: usize, a: usize, c: usize) -> usize {
        let j = u * self.m + c;
        self.col_ptr[j] + usize::from(self.lag2[u]) + usize::from(self.lag1[u]) + a
    }

    /// Offset of `((u − lag)·m + c, u·m + c)` for `lag` 1 or 2 (the coupling must exist).
    fn lagged(&self, u: usize, lag: usize, c: usize) -> usize {
        let start = self.col_ptr[u * self.m + c];
        if lag == 2 { start } else { start + usize::from(self.lag2[u]) }
    }

    /// Offset of `(row, F·m + l)` for a row above the diagonal of shared column `l`.
    fn shared(&self, row: usize, l: usize) -> usize {
        self.col_ptr[self.frames * self.m + l] + row
    }

    /// Adds frame `u`'s `JᵀJ` (`n × n` column-major, `n ≥ m + nb`: its `m` frame unknowns, then the `nb` shared
    /// ones; upper triangle read) and `Jᵀr` into the values and the gradient.
    pub(crate) fn add_frame(&self, values: &mut [f64], grad: &mut [f64], u: usize, n: usize, jtj: &[f64], jtr: &[f64]) {
        let m = self.m;
        for c in 0..m {
            let start = self.own(u, 0, c);
            for (v, h) in values[start..=start + c].iter_mut().zip(&jtj[c * n..=c * n + c]) {
                *v += h;
            }
            grad[u * m + c] += jtr[c];
        }
        for l in 0..self.nb {
            let col = &jtj[(m + l) * n..(m + l + 1) * n];
            let start = self.shared(u * m, l);
            for (v, h) in values[start..start + m].iter_mut().zip(&col[..m]) {
                *v += h;
            }
            let start = self.shared(self.frames * m, l);
            for (v, h) in values[start..=start + l].iter_mut().zip(&col[m..=m + l]) {
                *v += h;
            }
            grad[self.frames * m + l] += jtr[m + l];
        }
    }

    /// Adds `h` to the entry `(u·m + c, u·m + c)`.
    pub(crate) fn add_diagonal(&self, values: &mut [f64], u: usize, c: usize, h: f64) {
        values[self.own(u, c, c)] += h;
    }

    /// Adds `h` to the diagonal entry of shared unknown `l`.
    pub(crate) fn add_shared_diagonal(&self, values: &mut [f64], l: usize, h: f64) {
        values[self.diagonal(self.frames * self.m + l)] += h;
    }

    /// Adds `h` to the symmetric pair `((u − lag)·m + c, u·m + c)`, stored once in the upper triangle.
    pub(crate) fn add_lagged(&self, values: &mut [f64], u: usize, lag: usize, c: usize, h: f64) {
        values[self.lagged(u, lag, c)] += h;
    }

    /// The upper triangle as a dense symmetric matrix (tests).
    #[cfg(test)]
    pub(crate) fn to_dense(&self, values: &[f64]) -> DMatrix<f64> {
        let n = self.dim();
        let mut out = DMatrix::zeros(n, n);
        for j in 0..n {
            for k in self.col_ptr[j]..self.col_ptr[j + 1] {
                let i = self.row_idx[k];
                out[(i, j)] = values[k];
                out[(j, i)] = values[k];
            }
        }
        out
    }
}
