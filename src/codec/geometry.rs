//! The model as the codec reads it: [`Geometry`] (leaves, root points, the stream's extra
//! vectors), the shape check every stream relies on, and [`model_fingerprint`].

use super::error::CodecError;
use crate::hash::Fnv64;
use crate::model::linalg::{gram_cholesky, Ridge};
use crate::model::Model;

/// The codec's least squares: a tiny ridge, only to keep a degenerate mask solvable.
pub(super) const CODEC_RIDGE: Ridge = Ridge {
    relative: 1e-9,
    absolute: 1e-12,
};

/// A 64-bit fingerprint of what decoding depends on: labels, root definition, leaf means and
/// bases. A stream decodes only with a model of the same fingerprint.
pub fn model_fingerprint(model: &Model) -> u64 {
    let mut h = Fnv64::new();
    h.word(model.labels.len() as u64);
    for l in &model.labels {
        h.word(l.len() as u64);
        for b in l.bytes() {
            h.word(b as u64);
        }
    }
    h.word(match model.root {
        crate::pose::RootDef::Pelvis { .. } => 1,
        crate::pose::RootDef::Joint { .. } => 2,
    });
    let pts = model.root.points();
    h.word(pts.len() as u64);
    for p in pts {
        h.word(p as u64);
    }
    h.word(model.tree.dim as u64);
    h.word(model.tree.leaves.len() as u64);
    for leaf in &model.tree.leaves {
        h.word(leaf.mean.len() as u64);
        h.word(leaf.basis.len() as u64);
        for v in leaf.mean.iter().chain(&leaf.basis) {
            h.word(v.to_bits() as u64);
        }
    }
    h.finish()
}

/// [`model_fingerprint`] of the model `key` recognises ([`model_key`]), remembered for the last
/// few models seen (encoding and decoding a take against a large model would otherwise spend most
/// of a short take's time hashing the leaves).
pub(super) fn cached_fingerprint(model: &Model, key: ModelKey) -> u64 {
    use std::sync::Mutex;
    static CACHE: Mutex<Vec<(ModelKey, u64)>> = Mutex::new(Vec::new());
    let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(&(_, fp)) = cache.iter().find(|c| c.0 == key) {
        return fp;
    }
    let fp = model_fingerprint(model);
    if cache.len() >= 8 {
        cache.remove(0);
    }
    cache.push((key, fp));
    fp
}

/// What recognises a model in the codec's caches (fingerprint, leaf ranking, model file size).
pub(super) type ModelKey = (usize, u64);

/// Values of the leaves [`model_key`] hashes, spread over all of them.
const KEY_SAMPLES: usize = 256;

/// A model's key: its leaves' address and a hash of its shape (labels, leaves, values) and of
/// [`KEY_SAMPLES`] leaf values spread over all of them. Models are not changed in place once
/// built, and a different model at a reused address (another training, or a model loaded from
/// another file) differs in those values. Computed once per [`Geometry`], so once per encode or
/// decode: 256 values (4,096 before) because each is a cache miss in a large model, and a
/// short take's decode spent a quarter of its time here.
pub(super) fn model_key(model: &Model) -> ModelKey {
    let leaves = &model.tree.leaves;
    let mut h = Fnv64::new();
    h.word(model.labels.len() as u64);
    h.word(leaves.len() as u64);
    let total: usize = leaves.iter().map(|l| l.mean.len() + l.basis.len()).sum();
    h.word(total as u64);
    let stride = (total / KEY_SAMPLES).max(1);
    let mut at = 0usize;
    for l in leaves {
        let len = l.mean.len() + l.basis.len();
        while at < len {
            let v = if at < l.mean.len() {
                l.mean[at]
            } else {
                l.basis[at - l.mean.len()]
            };
            h.word(v.to_bits() as u64);
            at += stride;
        }
        at -= len;
    }
    (leaves.as_ptr() as usize, h.finish())
}

/// Rows [`Geometry::project_ints`] sums side by side.
const ROWS_AT_ONCE: usize = 4;

/// `x.round() as i64` (ties away from zero, saturating, NaN to 0) without a call: the crate's
/// x86-64 baseline has no rounding instruction, so `f64::round` is a libm call, made for every
/// quantised value (`tests::round_i64_is_round_as_i64`).
#[inline(always)]
pub(super) fn round_i64(x: f64) -> i64 {
    // 2^52: from there on every f64 is an integer, and NaN and the infinities convert as
    // `round` would leave them.
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        return x as i64;
    }
    let t = x as i64;
    // Exact: `x` and its integer part share their leading bits.
    let d = x - t as f64;
    t + (d >= 0.5) as i64 - (d <= -0.5) as i64
}

/// The shapes the codec relies on: labels, root points among them, every leaf's mean of `3m` and
/// basis of at least `d × 3m` values.
pub(super) fn check_model(model: &Model) -> Result<(), CodecError> {
    let m = model.labels.len();
    let f = 3 * m;
    let bad = |what: String| {
        Err(CodecError::InvalidOptions(format!(
            "unusable model: {what}"
        )))
    };
    if m == 0 || model.tree.leaves.is_empty() {
        return bad("no markers or no leaves".into());
    }
    if model.root.points().iter().any(|&p| p >= m) {
        return bad("root points beyond the markers".into());
    }
    let d = model.tree.dim;
    for (i, l) in model.tree.leaves.iter().enumerate() {
        if l.mean.len() != f || l.basis.len() < d * f {
            return bad(format!(
                "leaf {i} has {} mean and {} basis values",
                l.mean.len(),
                l.basis.len()
            ));
        }
    }
    Ok(())
}
/// The model's leaves and the stream's extra vectors, as the codec reads them.
pub(super) struct Geometry<'m> {
    pub model: &'m Model,
    pub markers: usize,
    pub f: usize,
    pub d: usize,
    pub leaf_bits: u32,
    pub root_points: Vec<usize>,
    /// `k × f`, row-major: the extra motion vectors (dequantised).
    pub extra: Vec<f64>,
    pub k: usize,
    /// Cholesky factor of the extra vectors' Gram matrix (encoder).
    pub extra_chol: Vec<f64>,
    /// The model's key in the codec's caches, computed once.
    pub key: ModelKey,
}

impl<'m> Geometry<'m> {
    pub fn new(model: &'m Model) -> Geometry<'m> {
        let markers = model.labels.len();
        let leaves = model.tree.leaves.len().max(1);
        Geometry {
            model,
            markers,
            f: 3 * markers,
            d: model.tree.dim,
            leaf_bits: (usize::BITS - (leaves - 1).leading_zeros()).max(1),
            root_points: model.root.points(),
            extra: Vec::new(),
            k: 0,
            extra_chol: Vec::new(),
            key: model_key(model),
        }
    }
    pub fn with_extra(&self, extra: Vec<f64>, chol: bool) -> Geometry<'m> {
        let k = extra.len() / self.f.max(1);
        Geometry {
            extra_chol: if chol {
                gram_cholesky(&extra, self.f, k, None, CODEC_RIDGE)
            } else {
                Vec::new()
            },
            model: self.model,
            markers: self.markers,
            f: self.f,
            d: self.d,
            leaf_bits: self.leaf_bits,
            root_points: self.root_points.clone(),
            k: extra.len() / self.f.max(1),
            extra,
            key: self.key,
        }
    }
    /// [`model_fingerprint`] of the model, cached.
    pub fn fingerprint(&self) -> u64 {
        cached_fingerprint(self.model, self.key)
    }
    pub fn leaf(&self, l: u32) -> (&[f32], &[f32]) {
        let leaf = &self.model.tree.leaves[l as usize];
        (&leaf.mean, &leaf.basis)
    }
    pub fn root_ok(&self, missing: &[bool]) -> bool {
        self.root_points.iter().all(|&p| !missing[p])
    }
    /// `round(B (x - μ) / step)`: the quantised coefficients of `x` in leaf `l`.
    ///
    /// Up to [`ROWS_AT_ONCE`] rows side by side, each its own sum in the order of the
    /// coordinates (the same values as one row after another, which waited on each sum's chain
    /// of additions: a leaf switch's projection was 4% of a short take's decode).
    pub fn project_ints(&self, l: u32, x: &[f64], step: f64, out: &mut [i64]) {
        let (mean, basis) = self.leaf(l);
        project(&mean[..self.f], basis, x, step, out);
    }
}

/// [`Geometry::project_ints`] of a leaf's `mean` (`f` long) and `basis` rows.
fn project(mean: &[f32], basis: &[f32], x: &[f64], step: f64, out: &mut [i64]) {
    let f = mean.len();
    for (r0, outs) in (0..out.len())
        .step_by(ROWS_AT_ONCE)
        .zip(out.chunks_mut(ROWS_AT_ONCE))
    {
        let n = outs.len();
        let rows: [&[f32]; ROWS_AT_ONCE] =
            std::array::from_fn(|i| &basis[(r0 + i.min(n - 1)) * f..][..f]);
        let mut acc = [0.0f64; ROWS_AT_ONCE];
        for (i, (&xi, &m)) in x[..f].iter().zip(mean).enumerate() {
            let dx = xi - m as f64;
            for (a, row) in acc.iter_mut().zip(&rows) {
                *a += row[i] as f64 * dx;
            }
        }
        for (o, &a) in outs.iter_mut().zip(&acc) {
            *o = round_i64(a / step);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::round_i64;

    /// `project_ints` as one row after another (the definition it keeps to).
    fn project_reference(mean: &[f32], basis: &[f32], x: &[f64], step: f64, out: &mut [i64]) {
        let f = mean.len();
        for (k, o) in out.iter_mut().enumerate() {
            let row = &basis[k * f..(k + 1) * f];
            let mut acc = 0.0f64;
            for ((&b, &xi), &m) in row.iter().zip(x).zip(mean) {
                acc += b as f64 * (xi - m as f64);
            }
            *o = (acc / step).round() as i64;
        }
    }

    #[test]
    fn rows_side_by_side_project_as_one_after_another() {
        let mut s = 77u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2000.0
        };
        for (markers, d) in [(41, 6), (19, 7), (21, 4), (3, 1), (5, 9), (4, 0)] {
            let f = 3 * markers;
            let mean: Vec<f32> = (0..f).map(|_| next() as f32).collect();
            let basis: Vec<f32> = (0..d * f).map(|_| (next() / 1000.0) as f32).collect();
            let x: Vec<f64> = (0..f).map(|_| next() * 1.000_000_1).collect();
            for step in [20.0, 0.37, 3.0] {
                let (mut got, mut want) = (vec![0i64; d], vec![0i64; d]);
                super::project(&mean, &basis, &x, step, &mut got);
                project_reference(&mean, &basis, &x, step, &mut want);
                assert_eq!(got, want, "markers {markers} d {d} step {step}");
            }
        }
    }

    #[test]
    fn round_i64_is_round_as_i64() {
        let mut vals = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            9.3e18,
            -9.3e18,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            5e-324,
        ];
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        for _ in 0..200_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let mag = (s >> 11) as f64 / (1u64 << 53) as f64 * 2f64.powi((s % 60) as i32);
            let v = if s & 1 == 0 { mag } else { -mag };
            vals.push(v);
            vals.push((v * 2.0).round() / 2.0);
        }
        for v in vals {
            assert_eq!(round_i64(v), v.round() as i64, "{v:e}");
        }
    }
}
