//! Dense statistics over row-major pose matrices: means, scatter matrices, PCA; dot products
//! and the masked least squares in a leaf's subspace that the codec and gap filling share.
//!
//! Scatter matrices are accumulated in row blocks with a packed GEMM (`matrixmultiply`), which is
//! an order of magnitude faster than a naive `Xᵀ·X` on tall matrices. Work is split into a fixed
//! number of chunks (independent of the thread count) and the partial sums are added in order,
//! so results are bit-for-bit deterministic however rayon schedules them.

use nalgebra::{DMatrix, SymmetricEigen};
use rayon::prelude::*;

/// Rows gathered into one GEMM call.
const BLOCK_ROWS: usize = 512;
/// Fixed split of the work, for deterministic reduction order.
const CHUNKS: usize = 16;
/// Below this many rows the work is done on one thread.
const PARALLEL_MIN_ROWS: usize = 4096;

/// A row-major matrix of `f32` rows: `data[row * dim + col]`.
#[derive(Clone, Copy)]
pub struct Rows<'a> {
    /// The values, `rows × dim`.
    pub data: &'a [f32],
    /// Values per row.
    pub dim: usize,
}

impl<'a> Rows<'a> {
    /// `data` as rows of `dim` values (`data.len()` a multiple of `dim`).
    pub fn new(data: &'a [f32], dim: usize) -> Self {
        debug_assert!(dim > 0 && data.len().is_multiple_of(dim));
        Rows { data, dim }
    }
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }
    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    /// Row `i`.
    pub fn row(&self, i: usize) -> &'a [f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

fn chunked<T: Send>(idx: &[u32], f: impl Fn(&[u32]) -> T + Sync) -> Vec<T> {
    if idx.len() < PARALLEL_MIN_ROWS {
        return vec![f(idx)];
    }
    let size = idx.len().div_ceil(CHUNKS);
    idx.par_chunks(size).map(&f).collect()
}

/// Mean of the selected rows.
pub fn mean(rows: Rows, idx: &[u32]) -> Vec<f64> {
    let dim = rows.dim;
    let parts = chunked(idx, |part| {
        let mut s = vec![0.0f64; dim];
        for &i in part {
            for (a, &v) in s.iter_mut().zip(rows.row(i as usize)) {
                *a += v as f64;
            }
        }
        s
    });
    let mut m = vec![0.0; dim];
    for p in parts {
        for (a, b) in m.iter_mut().zip(p) {
            *a += b;
        }
    }
    let n = idx.len().max(1) as f64;
    m.iter_mut().for_each(|v| *v /= n);
    m
}

/// Scatter matrix `Σ (x - mean)(x - mean)ᵀ` of the selected rows (not divided by n).
///
/// Each block of centred rows is multiplied in `f32` (twice the GEMM throughput of `f64`) and
/// added into an `f64` accumulator, so rounding stays at the level of one block.
pub fn scatter(rows: Rows, idx: &[u32], mean: &[f64]) -> DMatrix<f64> {
    let dim = rows.dim;
    let mean32: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
    let parts = chunked(idx, |part| {
        let mut acc = vec![0.0f64; dim * dim];
        let mut prod = vec![0.0f32; dim * dim];
        let mut block = vec![0.0f32; BLOCK_ROWS * dim];
        for rows_idx in part.chunks(BLOCK_ROWS) {
            for (r, &i) in rows_idx.iter().enumerate() {
                let dst = &mut block[r * dim..(r + 1) * dim];
                for ((d, &v), &m) in dst.iter_mut().zip(rows.row(i as usize)).zip(&mean32) {
                    *d = v - m;
                }
            }
            let b = rows_idx.len();
            // prod (dim×dim, row-major) = blockᵀ (dim×b) · block (b×dim).
            // SAFETY: the pointers and strides describe the live `block` and `prod` buffers with
            // exactly these shapes; `prod` does not alias `block`.
            unsafe {
                matrixmultiply::sgemm(
                    dim,
                    b,
                    dim,
                    1.0,
                    block.as_ptr(),
                    1,
                    dim as isize,
                    block.as_ptr(),
                    dim as isize,
                    1,
                    0.0,
                    prod.as_mut_ptr(),
                    dim as isize,
                    1,
                );
            }
            for (a, &p) in acc.iter_mut().zip(&prod) {
                *a += p as f64;
            }
        }
        acc
    });
    let mut out = vec![0.0; dim * dim];
    for p in parts {
        for (a, b) in out.iter_mut().zip(p) {
            *a += b;
        }
    }
    // Symmetric, so row-major equals column-major.
    DMatrix::from_vec(dim, dim, out)
}

/// The `k` leading eigenvectors (as columns, by descending eigenvalue) of a symmetric positive
/// semi-definite matrix, by subspace iteration with a Rayleigh-Ritz step: a few small matrix
/// products instead of a full `O(f³)` decomposition. `warm` (e.g. the parent node's basis) seeds
/// the iteration; columns are completed deterministically.
pub fn top_eigenvectors(sym: &DMatrix<f64>, k: usize, warm: Option<&DMatrix<f64>>) -> DMatrix<f64> {
    let f = sym.nrows();
    let k = k.min(f);
    let p = (k + 8).min(f);
    if p == f {
        let (_, v) = sorted_eigen(sym);
        return v.columns(0, k).into_owned();
    }
    let mut q = DMatrix::<f64>::zeros(f, p);
    let mut filled = 0;
    if let Some(w) = warm {
        for c in 0..w.ncols().min(p) {
            q.set_column(c, &w.column(c));
            filled += 1;
        }
    }
    // Deterministic, well-spread fill: a hashed sign pattern.
    for c in filled..p {
        for r in 0..f {
            let h = (r as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ (c as u64 + 1).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
            q[(r, c)] = ((h >> 11) as f64 / (1u64 << 53) as f64) - 0.5;
        }
    }
    // A parent's basis is already close: fewer iterations reach the same accuracy.
    let iterations = if filled > 0 {
        SUBSPACE_ITERATIONS / 2
    } else {
        SUBSPACE_ITERATIONS
    };
    for _ in 0..iterations {
        let z = sym * &q;
        q = z.qr().q();
    }
    let t = q.transpose() * sym * &q;
    let (_, v) = sorted_eigen(&t);
    (q * v).columns(0, k).into_owned()
}

const SUBSPACE_ITERATIONS: usize = 12;

/// Eigen-decomposition of a symmetric matrix, eigenvalues in descending order; column `i` of the
/// returned matrix is the eigenvector of eigenvalue `i`.
pub fn sorted_eigen(sym: &DMatrix<f64>) -> (Vec<f64>, DMatrix<f64>) {
    let eig = SymmetricEigen::new(sym.clone());
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let values = order.iter().map(|&i| eig.eigenvalues[i].max(0.0)).collect();
    let vectors = DMatrix::from_fn(sym.nrows(), order.len(), |r, c| {
        eig.eigenvectors[(r, order[c])]
    });
    (values, vectors)
}

// ---------------------------------------------------------------------------------------------
// Least squares in a leaf's subspace, over the markers present in a frame.

/// Added to a Gram matrix's diagonal before it is factored: `relative × trace/d + absolute`, so a
/// mask that hides an axis still gives a solvable system.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ridge {
    pub relative: f64,
    pub absolute: f64,
}

/// `d` rows of `f` values (row-major) spanning a subspace, and what is known about them.
pub struct Basis<'a, T> {
    pub rows: &'a [T],
    pub f: usize,
    /// The rows are orthonormal: with nothing masked the projection is the fit.
    pub orthonormal: bool,
    /// The Cholesky factor of the rows' unmasked Gram matrix ([`gram_cholesky`] with `ridge`),
    /// used when nothing is masked.
    pub chol: Option<&'a [f64]>,
    pub ridge: Ridge,
}

/// Least-squares coefficients `argmin_c ‖M(r - Σ c_k row_k)‖² + ridge·‖c‖²` over the present
/// markers (`miss` per marker, 3 coordinates each; `M` masks the missing ones), for the first
/// `out.len()` rows of `basis`: the plain projection when the rows are orthonormal and nothing is
/// missing, the given Cholesky factor when nothing is missing, else the masked Gram matrix
/// factored here. The codec's coefficients and gap filling's subspace fit are both this.
pub fn masked_least_squares<T: Copy + Into<f64>>(
    basis: &Basis<T>,
    r: &[f64],
    miss: &[bool],
    out: &mut [f64],
) {
    let f = basis.f;
    let any_missing = miss.iter().any(|&v| v);
    // The masked residual: zero at missing markers, so the products below skip them.
    let masked: Vec<f64>;
    let r = if any_missing {
        masked = r
            .iter()
            .enumerate()
            .map(|(i, &v)| if miss[i / 3] { 0.0 } else { v })
            .collect();
        &masked[..]
    } else {
        r
    };
    for (o, row) in out.iter_mut().zip(basis.rows.chunks_exact(f)) {
        *o = dot64(row, r);
    }
    if basis.orthonormal && !any_missing {
        return;
    }
    match basis.chol {
        Some(lo) if !any_missing => cholesky_solve(lo, out),
        _ => {
            let mask = any_missing.then_some(miss);
            let lo = gram_cholesky(basis.rows, f, out.len(), mask, basis.ridge);
            cholesky_solve(&lo, out);
        }
    }
}

/// Dot product in `f32` with eight independent accumulators, so the compiler can vectorise it:
/// the tree's classification and PCA errors, which run once per frame per level. [`dot64`] is
/// the `f64` one for least squares; they stay two because one accumulates in `f32` for speed and
/// the other in `f64` for accuracy.
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (xa, xb) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += xa[i] * xb[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `Σ a_i b_i` in f64 with four accumulators.
pub fn dot64<T: Copy + Into<f64>>(a: &[T], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(&x, &y)| x.into() * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for i in 0..4 {
            acc[i] += x[i].into() * y[i];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Cholesky factor (lower, row-major `d × d`) of the Gram matrix of the first `d` rows, over the
/// coordinates of present markers (`miss` per marker, 3 coordinates each), with `ridge` added to
/// its diagonal.
pub fn gram_cholesky<T: Copy + Into<f64>>(
    rows: &[T],
    f: usize,
    d: usize,
    miss: Option<&[bool]>,
    ridge: Ridge,
) -> Vec<f64> {
    let row = |k: usize| &rows[k * f..(k + 1) * f];
    let mut gram = vec![0.0f64; d * d];
    for a in 0..d {
        for b in 0..=a {
            let s: f64 = row(a)
                .iter()
                .zip(row(b))
                .enumerate()
                .filter(|(i, _)| miss.is_none_or(|m| !m[i / 3]))
                .map(|(_, (&x, &y))| x.into() * y.into())
                .sum();
            gram[a * d + b] = s;
            gram[b * d + a] = s;
        }
    }
    let trace: f64 = (0..d).map(|a| gram[a * d + a]).sum();
    for a in 0..d {
        gram[a * d + a] += ridge.relative * (trace / d.max(1) as f64) + ridge.absolute;
    }
    let mut lo = vec![0.0f64; d * d];
    for i in 0..d {
        for j in 0..=i {
            let mut s = gram[i * d + j];
            for k in 0..j {
                s -= lo[i * d + k] * lo[j * d + k];
            }
            if i == j {
                lo[i * d + i] = s.max(1e-12).sqrt();
            } else {
                lo[i * d + j] = s / lo[j * d + j];
            }
        }
    }
    lo
}

/// Solves `L Lᵀ c = b` in place.
pub fn cholesky_solve(lo: &[f64], b: &mut [f64]) {
    let d = b.len();
    for i in 0..d {
        let mut s = b[i];
        for k in 0..i {
            s -= lo[i * d + k] * b[k];
        }
        b[i] = s / lo[i * d + i];
    }
    for i in (0..d).rev() {
        let mut s = b[i];
        for k in i + 1..d {
            s -= lo[k * d + i] * b[k];
        }
        b[i] = s / lo[i * d + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scatter_matches_naive_sum_on_many_rows() {
        let dim = 5;
        let n = 5000;
        let data: Vec<f32> = (0..n * dim)
            .map(|i| ((i * 7919) % 1013) as f32 * 0.01 + (i % dim) as f32)
            .collect();
        let rows = Rows::new(&data, dim);
        let idx: Vec<u32> = (0..n as u32).filter(|i| i % 3 != 0).collect();
        let m = mean(rows, &idx);
        let s = scatter(rows, &idx, &m);
        let mut naive = DMatrix::<f64>::zeros(dim, dim);
        for &i in &idx {
            let r = rows.row(i as usize);
            for a in 0..dim {
                for b in 0..dim {
                    naive[(a, b)] += (r[a] as f64 - m[a]) * (r[b] as f64 - m[b]);
                }
            }
        }
        assert!((s - &naive).abs().max() < 1e-6 * naive.abs().max());
    }

    #[test]
    fn subspace_iteration_captures_the_leading_variance() {
        // A covariance with a decaying spectrum in a random orthonormal basis.
        let f = 60;
        let a = DMatrix::from_fn(f, f, |r, c| (((r * 31 + c * 17) % 23) as f64 - 11.0) / 7.0);
        let basis = a.qr().q();
        let spectrum = DMatrix::from_diagonal(&nalgebra::DVector::from_fn(f, |i, _| {
            1000.0 * 0.7f64.powi(i as i32)
        }));
        let cov = &basis * spectrum * basis.transpose();
        let (vals, _) = sorted_eigen(&cov);
        let v = top_eigenvectors(&cov, 6, None);
        let captured = (v.transpose() * &cov * &v).trace();
        let best: f64 = vals[..6].iter().sum();
        assert!(
            (best - captured).abs() < 1e-9 * best,
            "{captured} vs {best}"
        );
        let gram = v.transpose() * &v;
        assert!((gram - DMatrix::identity(6, 6)).abs().max() < 1e-9);
    }

    #[test]
    fn masked_least_squares_solves_the_ridge_normal_equations_over_present_markers() {
        let (f, d) = (12, 3);
        let rows: Vec<f32> = (0..d * f)
            .map(|i| (((i * 37) % 17) as f32 - 8.0) / 5.0)
            .collect();
        let r: Vec<f64> = (0..f).map(|i| ((i * 13) % 7) as f64 - 3.0).collect();
        let miss = [false, true, false, false];
        let ridge = Ridge {
            relative: 1e-3,
            absolute: 1e-9,
        };
        let basis = Basis {
            rows: &rows,
            f,
            orthonormal: true,
            chol: None,
            ridge,
        };
        let mut c = vec![0.0; d];
        masked_least_squares(&basis, &r, &miss, &mut c);
        let present: Vec<usize> = (0..f).filter(|&i| !miss[i / 3]).collect();
        let a = DMatrix::from_fn(present.len(), d, |p, k| rows[k * f + present[p]] as f64);
        let b = nalgebra::DVector::from_fn(present.len(), |p, _| r[present[p]]);
        let ata = a.transpose() * &a;
        let lambda = ridge.relative * ata.trace() / d as f64 + ridge.absolute;
        let want = (ata + DMatrix::identity(d, d) * lambda)
            .cholesky()
            .unwrap()
            .solve(&(a.transpose() * b));
        for k in 0..d {
            assert!((c[k] - want[k]).abs() < 1e-9, "{c:?} vs {want}");
        }
        // Nothing missing and orthonormal rows: the plain projection.
        let q = DMatrix::from_fn(f, d, |i, k| rows[k * f + i] as f64)
            .qr()
            .q();
        let ortho: Vec<f64> = (0..d * f).map(|i| q[(i % f, i / f)]).collect();
        let basis = Basis {
            rows: &ortho,
            f,
            orthonormal: true,
            chol: None,
            ridge,
        };
        masked_least_squares(&basis, &r, &[false; 4], &mut c);
        for k in 0..d {
            let p: f64 = (0..f).map(|i| ortho[k * f + i] * r[i]).sum();
            assert!((c[k] - p).abs() < 1e-12);
        }
    }

    #[test]
    fn eigenvalues_come_sorted_descending() {
        let m = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 3.0]);
        let (vals, vecs) = sorted_eigen(&m);
        assert_eq!(vals, vec![5.0, 3.0, 1.0]);
        assert!((vecs[(1, 0)].abs() - 1.0).abs() < 1e-12);
    }
}
