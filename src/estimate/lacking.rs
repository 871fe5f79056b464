//! Points a take never has (a rig without toe joints, a marker set one marker short): each
//! frame's lacking points as their conditional mean given every point it has, under the model's
//! reference poses (its training poses, normalised): a ridge regression fitted once per set of
//! lacking points, applied in the normalised frame.
//!
//! Why not the principal-marker map alone: it sees the principal markers only (on the CMU
//! skeletons: the wrists and ankles), so a toe comes out where the leaf's mean foot points,
//! whatever the knee and ankle say. Leave one performer out on the shared CMU BVH takes, the
//! map's toes were 219 / 254 mm RMS from the truth; the regression on every present point,
//! 63 / 81 mm (BENCHMARKS.md, "Points a rig lacks", with what else was tried).

use crate::model::{Model, NormalisedTake};
use nalgebra::{DMatrix, DVector};

/// Reference poses the regression is fitted on at most (evenly strided): the fit costs
/// `poses × dims²`, and 10,000 poses of a 41-marker model fit in a few tens of milliseconds.
pub const MAX_FIT_POSES: usize = 10_000;

/// Ridge of the fit, as a fraction of the mean variance of the regressors (keeps the solve
/// well-posed where points move together, as a rigid segment's markers do).
const RIDGE: f64 = 1e-3;

/// The lacking points' estimates, per frame `3·lacking.len()` normalised coordinates; `None`
/// for a frame without its root or missing a point the regression reads. `None` overall when
/// the model keeps no reference poses.
pub fn conditional(
    model: &Model,
    norm: &NormalisedTake,
    lacking: &[usize],
) -> Option<Vec<Option<Vec<f32>>>> {
    let m = model.labels.len();
    let w = 3 * m;
    let refs = &model.reference_poses;
    let n_ref = refs.len() / w.max(1);
    if n_ref < 2 || lacking.is_empty() {
        return None;
    }
    let present: Vec<usize> = (0..m).filter(|p| !lacking.contains(p)).collect();
    let xs: Vec<usize> = present
        .iter()
        .flat_map(|&p| [3 * p, 3 * p + 1, 3 * p + 2])
        .collect();
    let ys: Vec<usize> = lacking
        .iter()
        .flat_map(|&p| [3 * p, 3 * p + 1, 3 * p + 2])
        .collect();
    let stride = n_ref.div_ceil(MAX_FIT_POSES).max(1);
    let rows: Vec<&[f32]> = (0..n_ref)
        .step_by(stride)
        .map(|i| &refs[i * w..(i + 1) * w])
        .collect();
    let n = rows.len() as f64;
    let mean = |idx: &[usize]| {
        DVector::from_iterator(
            idx.len(),
            idx.iter()
                .map(|&c| rows.iter().map(|r| r[c] as f64).sum::<f64>() / n),
        )
    };
    let (mx, my) = (mean(&xs), mean(&ys));
    let x = DMatrix::from_fn(rows.len(), xs.len(), |i, j| rows[i][xs[j]] as f64 - mx[j]);
    let y = DMatrix::from_fn(rows.len(), ys.len(), |i, j| rows[i][ys[j]] as f64 - my[j]);
    let mut cxx = x.transpose() * &x / n;
    let ridge = RIDGE * cxx.trace() / xs.len() as f64;
    for i in 0..xs.len() {
        cxx[(i, i)] += ridge.max(1e-9);
    }
    let cxy = x.transpose() * &y / n;
    // B = Cxx⁻¹ Cxy: each lacking coordinate's coefficients on the present ones.
    let b = cxx.cholesky()?.solve(&cxy);
    let out = (0..norm.frames())
        .map(|f| {
            if !norm.root_ok[f] || present.iter().any(|&p| norm.missing[f * m + p]) {
                return None;
            }
            let pose = &norm.poses[f * w..(f + 1) * w];
            let dx = DVector::from_iterator(
                xs.len(),
                xs.iter().enumerate().map(|(j, &c)| pose[c] as f64 - mx[j]),
            );
            let yv = b.transpose() * dx + &my;
            Some(yv.iter().map(|&v| v as f32).collect())
        })
        .collect();
    Some(out)
}
