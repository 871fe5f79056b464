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
    pub fn project_ints(&self, l: u32, x: &[f64], step: f64, out: &mut [i64]) {
        let (mean, basis) = self.leaf(l);
        for (k, o) in out.iter_mut().enumerate() {
            let row = &basis[k * self.f..(k + 1) * self.f];
            let mut acc = 0.0f64;
            for ((&b, &xi), &m) in row.iter().zip(x).zip(mean) {
                acc += b as f64 * (xi - m as f64);
            }
            *o = (acc / step).round() as i64;
        }
    }
}
