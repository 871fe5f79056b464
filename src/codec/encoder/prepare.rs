//! [`prepare`]: what encoding needs of every frame, computed once (in parallel) for all the
//! settings the search tries: the missing mask, world coordinates, the quantised root
//! trajectory, local targets under the decoded roots, leaves, coefficients, and the take's extra
//! motion vectors.

use super::super::error::CodecError;
use super::super::geometry::{Geometry, CODEC_RIDGE};
use super::super::options::EncodeOptions;
use super::super::root::Root;
use super::super::{MAX_ABS_MM, MAX_EXTRA};
use super::leaves::{choose_leaves, Leaves};
use crate::model::linalg::{masked_least_squares, Basis};
use crate::take::Take;
use rayon::prelude::*;

/// What encoding needs of every frame, computed once (in parallel) for all settings.
pub(super) struct Prepared {
    pub frames: usize,
    /// frames × markers.
    pub missing: Vec<bool>,
    /// frames × 3·markers, world, as in the take (zero where missing).
    pub world: Vec<f64>,
    pub root_ok: Vec<bool>,
    pub root_q: Vec<[i64; 4]>,
    pub roots: Vec<Root>,
    /// frames × 3·markers: the world pose in the local frame of the *decoded* root.
    pub local: Vec<f64>,
    pub leaf: Vec<u32>,
    /// Unquantised coefficients of `local` in `leaf` (least squares over present markers).
    pub coef: Vec<f64>,
    pub leaf_misfit: usize,
    pub leaf_switches: usize,
    /// Largest |coordinate|, for the f32 rounding margin.
    pub max_abs: f64,
    /// `MAX_EXTRA × f`: the take's motion vectors, best first, unquantised.
    pub extra: Vec<f64>,
}

/// Per frame: mask, root quantisation, local targets, leaf choice and coefficients; then the
/// take's extra motion vectors.
pub(super) fn prepare(
    g: &Geometry,
    sel: &Take,
    tol: f64,
    s_o: f64,
    s_h: f64,
    opts: &EncodeOptions,
) -> Result<Prepared, CodecError> {
    let m = g.markers;
    let (missing, world, max_abs) = world_coordinates(sel, g.f)?;
    let root_ok: Vec<bool> = missing
        .chunks_exact(m)
        .map(|miss| g.root_ok(miss))
        .collect();
    let raw_root = root_trajectory(g, &world, &root_ok);
    // Any root trajectory decodes exactly (the local targets follow it), so a smoothed one is
    // used: cheaper to predict.
    let smooth = smooth_roots(&raw_root, &root_ok, opts.root_smoothing);
    let key_interval = match opts.key_interval {
        None => super::super::DEFAULT_KEY_INTERVAL,
        Some(0) => sel.frames().max(1),
        Some(k) => k,
    };
    let (root_q, roots) = quantise_roots(&smooth, &root_ok, s_o, s_h, key_interval)?;
    let local = local_targets(g, &world, &missing, &root_ok, &roots);
    let Leaves {
        leaf,
        switches,
        misfit,
    } = choose_leaves(g, &local, &missing, &root_ok, tol, opts);
    let coef = leaf_coefficients(g, &local, &missing, &root_ok, &leaf);
    let wanted = match opts.steps.extra_vectors {
        Some(k) => k,
        None if opts.search && sel.frames() >= super::search::EXTRA_MIN_FRAMES => 12,
        None => 0,
    };
    let extra = motion_vectors(g, &local, &missing, &root_ok, &leaf, wanted.min(MAX_EXTRA));
    Ok(Prepared {
        frames: sel.frames(),
        missing,
        world,
        root_ok,
        root_q,
        roots,
        local,
        leaf,
        coef,
        leaf_misfit: misfit,
        leaf_switches: switches,
        max_abs,
        extra,
    })
}

/// The missing mask (a non-finite sample counts as missing), the world coordinates as f64 (zero
/// where missing) and the largest |coordinate|; a coordinate beyond [`MAX_ABS_MM`] is refused.
fn world_coordinates(sel: &Take, f: usize) -> Result<(Vec<bool>, Vec<f64>, f64), CodecError> {
    let n = sel.frames();
    let mut missing = sel.missing.clone();
    let mut world = vec![0.0f64; n * f];
    let mut max_abs = 0.0f64;
    for ((v, w), miss) in sel
        .positions_mm
        .chunks_exact(3)
        .zip(world.chunks_exact_mut(3))
        .zip(missing.iter_mut())
    {
        if v.iter().any(|c| !c.is_finite()) {
            *miss = true;
        }
        if *miss {
            continue;
        }
        for (o, &c) in w.iter_mut().zip(v) {
            max_abs = max_abs.max((c as f64).abs());
            *o = c as f64;
        }
    }
    if max_abs > MAX_ABS_MM {
        return Err(CodecError::Unrepresentable(format!(
            "{}: a coordinate of {max_abs:.3e} mm is beyond ±{MAX_ABS_MM:.0e} mm",
            sel.name
        )));
    }
    Ok((missing, world, max_abs))
}

/// The root (origin and heading) of every normalised frame, the heading unwrapped along the
/// take; zero elsewhere.
fn root_trajectory(g: &Geometry, world: &[f64], root_ok: &[bool]) -> Vec<[f64; 4]> {
    let f = g.f;
    let mut raw_root = vec![[0.0f64; 4]; root_ok.len()];
    let mut last_heading: Option<f64> = None;
    let tau = std::f64::consts::TAU;
    let mut pose = vec![0f32; f];
    for (fr, _) in root_ok.iter().enumerate().filter(|(_, &ok)| ok) {
        for (p, &w) in pose.iter_mut().zip(&world[fr * f..(fr + 1) * f]) {
            *p = w as f32;
        }
        let t = g.model.root.transform(&pose);
        let mut h = t.heading_rad;
        if !h.is_finite() {
            h = last_heading.unwrap_or(0.0);
        }
        if let Some(prev) = last_heading {
            h = prev + (h - prev - tau * ((h - prev) / tau).round());
        }
        last_heading = Some(h);
        raw_root[fr] = [t.origin_mm[0], t.origin_mm[1], t.origin_mm[2], h];
    }
    raw_root
}

/// A centred moving average of half-width `w` within runs of normalised frames.
fn smooth_roots(raw_root: &[[f64; 4]], root_ok: &[bool], w: usize) -> Vec<[f64; 4]> {
    let n = raw_root.len();
    let mut smooth = raw_root.to_vec();
    if w == 0 {
        return smooth;
    }
    let mut start = 0;
    while start < n {
        if !root_ok[start] {
            start += 1;
            continue;
        }
        let mut end = start;
        while end < n && root_ok[end] {
            end += 1;
        }
        for fr in start..end {
            let (lo, hi) = (fr.saturating_sub(w).max(start), (fr + w + 1).min(end));
            let mut acc = [0.0f64; 4];
            for r in &raw_root[lo..hi] {
                for (a, v) in acc.iter_mut().zip(r) {
                    *a += v;
                }
            }
            for (o, a) in smooth[fr].iter_mut().zip(acc) {
                *o = a / (hi - lo) as f64;
            }
        }
        start = end;
    }
    smooth
}

/// The root's prediction order (the stream's `root_order`; [`quantise_roots`] predicts as the
/// decoder will).
pub(super) const ROOT_ORDER: u8 = 2;

/// How far (in steps) the decoded root may stay from the smoothed one before a frame's root
/// departs from its prediction (format 2).
const ROOT_DEAD_ZONE: f64 = 1.0;

/// The root trajectory quantised to steps `s_o` (origin) and `s_h` (heading), and the roots the
/// decoder makes of it (identity where the root is missing). Closed loop on the decoder's own
/// prediction (order 2, fresh at every key frame): a channel keeps its predicted value while
/// that is within [`ROOT_DEAD_ZONE`] steps of the smoothed root, else moves the least that
/// brings it within, so most root integers are 0. Any decoded root is exact for the bound (the
/// local targets follow it).
fn quantise_roots(
    smooth: &[[f64; 4]],
    root_ok: &[bool],
    s_o: f64,
    s_h: f64,
    key_interval: usize,
) -> Result<(Vec<[i64; 4]>, Vec<Root>), CodecError> {
    let n = smooth.len();
    let mut root_q = vec![[0i64; 4]; n];
    let identity = Root {
        o: [0.0; 3],
        s: 0.0,
        c: 1.0,
    };
    let dz = ROOT_DEAD_ZONE;
    let mut roots = vec![identity; n];
    let (mut r1, mut r2, mut run, mut seen) = ([0i64; 4], [0i64; 4], 0u32, false);
    for fr in 0..n {
        if fr % key_interval.max(1) == 0 {
            (r1, r2, run, seen) = ([0; 4], [0; 4], 0, false);
        }
        if !root_ok[fr] {
            run = 0;
            continue;
        }
        let r = smooth[fr];
        let target = [r[0] / s_o, r[1] / s_o, r[2] / s_o, r[3] / s_h];
        let mut q = [0i64; 4];
        for ch in 0..4 {
            q[ch] = if !seen {
                target[ch].round() as i64
            } else {
                let pred = if run >= 2 {
                    r1[ch].saturating_mul(2).saturating_sub(r2[ch])
                } else {
                    r1[ch]
                };
                let d = target[ch] - pred as f64;
                if d.abs() <= dz {
                    pred
                } else {
                    pred.saturating_add((d.signum() * (d.abs() - dz).ceil()) as i64)
                }
            };
        }
        if q.iter().any(|v| v.unsigned_abs() >= 1 << 50) {
            return Err(CodecError::Unrepresentable(
                "root trajectory out of range for its quantisation".into(),
            ));
        }
        (r2, r1, run, seen) = (r1, q, run + 1, true);
        root_q[fr] = q;
        roots[fr] = Root::from_ints(&q, s_o, s_h);
    }
    Ok((root_q, roots))
}

/// Frames a parallel loop over frames gives each thread at least. A shorter take runs on the
/// calling thread: handing a few microseconds of work to the pool woke both workers, whose
/// spinning for more was 7-8% of the CPU of a short take's encode (BENCHMARKS.md, "Encoding
/// speed, fourth pass"). The results do not depend on it.
pub(super) const MIN_PAR_FRAMES: usize = 512;

/// Every normalised frame's present markers in the local frame of its *decoded* root.
fn local_targets(
    g: &Geometry,
    world: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    roots: &[Root],
) -> Vec<f64> {
    let (m, f) = (g.markers, g.f);
    let mut local = vec![0.0f64; root_ok.len() * f];
    let chunks = local.par_chunks_mut(f).with_min_len(MIN_PAR_FRAMES);
    chunks.enumerate().for_each(|(fr, out)| {
        if !root_ok[fr] {
            return;
        }
        let miss = &missing[fr * m..(fr + 1) * m];
        for (j, (o, w)) in out
            .chunks_exact_mut(3)
            .zip(world[fr * f..(fr + 1) * f].chunks_exact(3))
            .enumerate()
        {
            if !miss[j] {
                o.copy_from_slice(&roots[fr].local_of(w));
            }
        }
    });
    local
}

/// Unquantised coefficients of every normalised frame in its leaf (least squares over the
/// present markers).
fn leaf_coefficients(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    leaf: &[u32],
) -> Vec<f64> {
    let (m, f, d) = (g.markers, g.f, g.d);
    let mut coef = vec![0.0f64; root_ok.len() * d];
    if d > 0 {
        let chunks = coef.par_chunks_mut(d).with_min_len(MIN_PAR_FRAMES);
        chunks.enumerate().for_each(|(fr, out)| {
            if !root_ok[fr] {
                return;
            }
            let x = &local[fr * f..(fr + 1) * f];
            let miss = &missing[fr * m..(fr + 1) * m];
            let (mean, basis) = g.leaf(leaf[fr]);
            let r: Vec<f64> = x.iter().zip(mean).map(|(&a, &b)| a - b as f64).collect();
            let basis = Basis {
                rows: basis,
                f,
                orthonormal: true,
                chol: None,
                ridge: CODEC_RIDGE,
            };
            masked_least_squares(&basis, &r, miss, out);
        });
    }
    coef
}

/// The take's motion the leaves miss: the leading eigenvectors of the covariance of
/// `(I - BᵀB)(xₜ - xₜ₋₁)` over consecutive normalised frames with every marker present.
fn motion_vectors(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    leaf: &[u32],
    k: usize,
) -> Vec<f64> {
    let (m, f, d) = (g.markers, g.f, g.d);
    let n = root_ok.len();
    let full = |fr: usize| root_ok[fr] && missing[fr * m..(fr + 1) * m].iter().all(|&x| !x);
    let pairs: Vec<usize> = (1..n).filter(|&fr| full(fr) && full(fr - 1)).collect();
    if pairs.len() < 2 || k == 0 {
        return Vec::new();
    }
    // At most ~20000 samples, evenly spread.
    let stride = pairs.len().div_ceil(20_000);
    let chosen: Vec<usize> = pairs.iter().step_by(stride).copied().collect();
    // Z: one row per sample, then the covariance ZᵀZ by GEMM.
    let mut z = vec![0.0f64; chosen.len() * f];
    z.par_chunks_mut(f).zip(&chosen).for_each(|(zr, &fr)| {
        for (o, (a, b)) in zr.iter_mut().zip(
            local[fr * f..(fr + 1) * f]
                .iter()
                .zip(&local[(fr - 1) * f..fr * f]),
        ) {
            *o = a - b;
        }
        let (_, basis) = g.leaf(leaf[fr]);
        for row in basis.chunks_exact(f).take(d) {
            let c: f64 = row.iter().zip(zr.iter()).map(|(&b, &v)| b as f64 * v).sum();
            for (o, &b) in zr.iter_mut().zip(row) {
                *o -= c * b as f64;
            }
        }
    });
    let mut cov = vec![0.0f64; f * f];
    let s = chosen.len();
    // SAFETY: `z` is s × f and `cov` f × f, row-major, as the strides say; no aliasing.
    unsafe {
        matrixmultiply::dgemm(
            f,
            s,
            f,
            1.0,
            z.as_ptr(),
            1,
            f as isize,
            z.as_ptr(),
            f as isize,
            1,
            0.0,
            cov.as_mut_ptr(),
            f as isize,
            1,
        );
    }
    let eig = nalgebra::SymmetricEigen::new(nalgebra::DMatrix::from_vec(f, f, cov));
    let mut order: Vec<usize> = (0..f).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut out = Vec::with_capacity(k * f);
    for &i in order.iter().take(k.min(f)) {
        if eig.eigenvalues[i] <= 0.0 {
            break;
        }
        out.extend(eig.eigenvectors.column(i).iter());
    }
    out
}
