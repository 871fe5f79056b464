//! Bone lengths: what a skeleton keeps constant, used to make estimates hold a body together.
//!
//! A joint skeleton's bones (a BVH or ASF rig) keep their length for a whole take; two markers on
//! one rigid segment nearly do. Estimation from principal markers ignores this: each frame's
//! pose comes from a linear map fitted on other people, so an unseen performer's forearm is
//! longer in one frame and shorter in the next, and on average the training set's length. Here
//! the profile's bones that the training set holds rigid ([`Rigid::measure`]) become constraints:
//! every estimated pose is projected onto the lengths the performer has ([`Rigid::project`]),
//! the measured markers (the principal ones, and a root that never moves in the normalised
//! frame) held where they are.
//!
//! The lengths come from the performer: a calibration segment measures them
//! ([`crate::calibration`]); without one, each bone's median length over the estimates of the
//! whole take ([`Rigid::take_lengths`]) — the take's own consensus, which a single frame cannot
//! give. Pure, deterministic. BENCHMARKS.md, "Bone lengths held", has what each buys.

use super::TrainingSet;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Most a bone's length may vary within a training take (its standard deviation over its mean,
/// averaged over the takes, weighted by frames) and still count as rigid: a joint skeleton's
/// bones vary by nothing, markers on one segment by a percent or two, markers across a joint
/// by far more.
pub const MAX_SPREAD: f64 = 0.03;

/// Passes of the projection over every bone (Gauss-Seidel: each bone in turn is set to its
/// length, moving its free ends). 4 is within 0.5% of 10 in error on the CMU sets, at twice the
/// speed (BENCHMARKS.md, "Bone lengths held").
pub const PASSES: usize = 4;

/// One bone the training set holds rigid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bone {
    /// Marker indices into the model's labels.
    pub a: u32,
    /// The other end.
    pub b: u32,
    /// Mean length over the training frames (mm): the population's, for information; an
    /// estimate uses the performer's.
    pub mean_mm: f32,
    /// Within-take standard deviation over mean (see [`MAX_SPREAD`]).
    pub spread: f32,
}

/// The bones an estimate is held to, and the markers that do not move in the normalised frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Rigid {
    /// The profile's bones the training set holds rigid, in the profile's order (root outward).
    pub bones: Vec<Bone>,
    /// Markers at a fixed place in the normalised frame (a joint-skeleton root), ascending:
    /// held, like the measured markers.
    pub still: Vec<u32>,
}

impl Rigid {
    /// The rigid bones of `set` (its profile's bones, restricted to its labels, whose length
    /// varies within takes by at most [`MAX_SPREAD`]) and its still markers (variance under
    /// 1 mm² over the training frames; `variance` per feature, the set's covariance diagonal).
    pub fn measure(set: &TrainingSet, variance: &[f64]) -> Rigid {
        let m = set.labels.len();
        let f = 3 * m;
        debug_assert_eq!(variance.len(), f);
        let index = |l: &str| set.labels.iter().position(|x| x == l);
        let pairs: Vec<(usize, usize)> = set
            .profile
            .bones
            .iter()
            .filter_map(|[a, b]| Some((index(a)?, index(b)?)))
            .filter(|(a, b)| a != b)
            .collect();
        let poses = &set.poses;
        let n = set.frames();
        // Per pair: frame-weighted sum over takes of each take's spread, and the overall sum of
        // lengths. Frames of one take are contiguous in the set.
        let mut spread_sum = vec![0f64; pairs.len()];
        let mut length_sum = vec![0f64; pairs.len()];
        let mut start = 0;
        while start < n {
            let take = set.frame_take[start];
            let mut end = start;
            while end < n && set.frame_take[end] == take {
                end += 1;
            }
            let k = (end - start) as f64;
            for (p, &(a, b)) in pairs.iter().enumerate() {
                let (mut s1, mut s2) = (0f64, 0f64);
                for fr in start..end {
                    let l = dist(&poses[fr * f..(fr + 1) * f], a, b) as f64;
                    s1 += l;
                    s2 += l * l;
                }
                let mean = s1 / k;
                let var = (s2 / k - mean * mean).max(0.0);
                if mean > 1e-6 {
                    spread_sum[p] += var.sqrt() / mean * k;
                } else {
                    spread_sum[p] += k; // a zero-length bone is no constraint
                }
                length_sum[p] += s1;
            }
            start = end;
        }
        let bones = pairs
            .iter()
            .enumerate()
            .map(|(p, &(a, b))| Bone {
                a: a as u32,
                b: b as u32,
                mean_mm: (length_sum[p] / n.max(1) as f64) as f32,
                spread: (spread_sum[p] / n.max(1) as f64) as f32,
            })
            .filter(|bone| n > 0 && (bone.spread as f64) <= MAX_SPREAD)
            .collect();
        let still = (0..m)
            .filter(|&p| {
                n > 0 && (0..3).all(|a| variance.get(3 * p + a).is_some_and(|&v| v < 1.0 / 3.0))
            })
            .map(|p| p as u32)
            .collect();
        Rigid { bones, still }
    }

    /// Whether there is anything to hold (no bones: projection changes nothing).
    pub fn is_empty(&self) -> bool {
        self.bones.is_empty()
    }

    /// Each bone's length (mm), mean over `poses` (full normalised poses): what a calibration
    /// segment measures.
    pub fn measured_lengths<'a>(&self, poses: impl IntoIterator<Item = &'a [f32]>) -> Vec<f32> {
        let mut sum = vec![0f64; self.bones.len()];
        let mut n = 0usize;
        for pose in poses {
            for (s, bone) in sum.iter_mut().zip(&self.bones) {
                *s += dist(pose, bone.a as usize, bone.b as usize) as f64;
            }
            n += 1;
        }
        sum.iter().map(|s| (s / n.max(1) as f64) as f32).collect()
    }

    /// Each bone's median length (mm) over `poses` (a take's estimates): the lengths the
    /// estimates agree on, robust to the frames whose estimate is off.
    pub fn take_lengths<'a>(&self, poses: impl IntoIterator<Item = &'a [f32]>) -> Vec<f32> {
        let mut rows = Vec::new();
        let mut row = vec![0f32; self.bones.len()];
        for pose in poses {
            self.lengths_of(pose, &mut row);
            rows.extend_from_slice(&row);
        }
        self.medians(&rows)
    }

    /// Each bone's length (mm) in `pose`, into `out` (one per bone).
    pub fn lengths_of(&self, pose: &[f32], out: &mut [f32]) {
        for (o, bone) in out.iter_mut().zip(&self.bones) {
            *o = dist(pose, bone.a as usize, bone.b as usize);
        }
    }

    /// Each bone's median over `rows` (`frames × bones`, from [`Rigid::lengths_of`]); a bone's
    /// mean length where there are no rows.
    pub fn medians(&self, rows: &[f32]) -> Vec<f32> {
        let nb = self.bones.len();
        let mut scratch = Vec::new();
        (0..nb)
            .map(|b| {
                let mut column: Vec<f32> = rows.iter().skip(b).step_by(nb).copied().collect();
                if column.is_empty() {
                    return self.bones[b].mean_mm;
                }
                median(&mut column, &mut scratch)
            })
            .collect()
    }

    /// [`Rigid::take_lengths`] over the frames of `poses` (`frames × f`) for which `estimated`
    /// holds, in parallel: the lengths by chunks of `chunk` frames, bone by bone, then each
    /// bone's median.
    pub fn take_lengths_of(
        &self,
        poses: &[f32],
        f: usize,
        chunk: usize,
        estimated: impl Fn(usize) -> bool + Sync,
    ) -> Vec<f32> {
        let nb = self.bones.len();
        if nb == 0 || f == 0 {
            return Vec::new();
        }
        let chunk = chunk.max(1);
        let parts: Vec<LengthPart> = poses
            .par_chunks(f * chunk)
            .enumerate()
            .map(|(c, ps)| self.chunk_lengths(ps, f, |i| estimated(c * chunk + i)))
            .collect();
        self.medians_of_parts(&parts)
    }

    /// The squared length of every bone in the frames of `ps` (`frames × f`, a chunk of a
    /// take) for which `estimated` holds (by the frame's index in the chunk): bone-major, with
    /// how many frames, for [`Rigid::medians_of_parts`]. Each frame is read once, all its bones
    /// at once (bone by bone over the chunk read each pose once per bone: 4.6% of a profile of
    /// the four estimates, BENCHMARKS.md "Held at the unheld speed").
    pub fn chunk_lengths(
        &self,
        ps: &[f32],
        f: usize,
        estimated: impl Fn(usize) -> bool,
    ) -> LengthPart {
        let nb = self.bones.len();
        if nb == 0 || f == 0 {
            return (Vec::new(), 0);
        }
        let k = (0..ps.len() / f).filter(|&i| estimated(i)).count();
        let mut out = vec![0f32; nb * k];
        let frames = ps
            .chunks_exact(f)
            .enumerate()
            .filter(|&(i, _)| estimated(i))
            .map(|(_, p)| p);
        for (i, p) in frames.enumerate() {
            // Squared: the root is taken of the median alone (`sqrt` keeps the order, so the
            // median of the lengths is the root of the median of their squares, bit for bit).
            for (o, bone) in out[i..].iter_mut().step_by(k).zip(&self.bones) {
                let (a, b) = (3 * bone.a as usize, 3 * bone.b as usize);
                let (pa, pb) = (&p[a..a + 3], &p[b..b + 3]);
                let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
                *o = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            }
        }
        (out, k)
    }

    /// Each bone's median length over the chunks' squared lengths `parts` (from
    /// [`Rigid::chunk_lengths`], in any order), the bones in parallel; a bone's mean length
    /// where no frame was estimated.
    pub fn medians_of_parts(&self, parts: &[LengthPart]) -> Vec<f32> {
        (0..self.bones.len())
            .into_par_iter()
            .map_init(
                || (Vec::new(), Vec::new()),
                |(column, scratch), b| {
                    column.clear();
                    for (part, k) in parts {
                        column.extend_from_slice(&part[b * k..(b + 1) * k]);
                    }
                    if column.is_empty() {
                        return self.bones[b].mean_mm;
                    }
                    median(column, scratch).sqrt()
                },
            )
            .collect()
    }

    /// Which markers `project` holds: the given ones (`principal`, indices into the labels) and
    /// the still ones; `markers` labels in all.
    pub fn held(&self, principal: &[usize], markers: usize) -> Vec<bool> {
        let mut held = vec![false; markers];
        for &p in principal {
            held[p] = true;
        }
        for &p in &self.still {
            if let Some(h) = held.get_mut(p as usize) {
                *h = true;
            }
        }
        held
    }

    /// Moves the free markers of `pose` (not `held`) so each bone has its length in `lengths`
    /// (one per bone; a non-finite or non-positive length leaves its bone alone): [`PASSES`]
    /// passes, each setting every bone in turn by moving its free ends along it (both halves
    /// when both are free).
    pub fn project(&self, pose: &mut [f32], held: &[bool], lengths: &[f32]) {
        if lengths.len() != self.bones.len() {
            return;
        }
        for _ in 0..PASSES {
            for (bone, &want) in self.bones.iter().zip(lengths) {
                let (a, b) = (bone.a as usize, bone.b as usize);
                let (fa, fb) = (!held[a], !held[b]);
                if !(fa || fb) || !want.is_finite() || want <= 0.0 {
                    continue;
                }
                let d = [
                    pose[3 * b] - pose[3 * a],
                    pose[3 * b + 1] - pose[3 * a + 1],
                    pose[3 * b + 2] - pose[3 * a + 2],
                ];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if l < 1e-6 {
                    continue;
                }
                let k = (l - want) / l;
                let (wa, wb) = match (fa, fb) {
                    (true, true) => (0.5, 0.5),
                    (true, false) => (1.0, 0.0),
                    _ => (0.0, 1.0),
                };
                for ax in 0..3 {
                    pose[3 * a + ax] += k * d[ax] * wa;
                    pose[3 * b + ax] -= k * d[ax] * wb;
                }
            }
        }
    }
}

/// A chunk's squared bone lengths, bone-major, and its frames ([`Rigid::chunk_lengths`]).
pub type LengthPart = (Vec<f32>, usize);

/// Poses [`Rigid::project_block`] holds at once, one per SIMD lane.
/// One AVX2 vector (a `GROUP`): two (16 lanes, two independent chains of each bone's
/// dependent steps) made the projection slower, 9.4% → 12.7% of a profile of the four
/// estimates (BENCHMARKS.md, "Held at the unheld speed, third pass"); the code takes any
/// multiple of `GROUP`.
pub const LANES: usize = 8;

/// Lanes of one AVX2 vector (one 8 × 8 transpose).
const GROUP: usize = 8;

impl Rigid {
    /// [`Rigid::project`] on up to [`LANES`] poses at once, `poses[i]` with its held markers
    /// `held[i]` (`held.len() == poses.len()`), one pose per SIMD lane. Gauss-Seidel is
    /// sequential within a pose; across poses it is not, which is what the lanes use. `scratch`
    /// is reused between calls.
    ///
    /// With AVX2 (where the processor has it) each bone's `(l − want) / l` is `1 − want / l`
    /// with `1 / l` from the processor's reciprocal square root and one Newton step (about
    /// 1e-7 relative), not a square root and a division: those two, each waiting on the one
    /// before, were the projection's time (BENCHMARKS.md, "Held at the unheld speed, third
    /// pass"). So a pose is within a thousandth of a millimetre of `project`'s, not bit for
    /// bit; the portable loop gives `project`'s bits (both tested).
    pub fn project_block(
        &self,
        poses: &mut [&mut [f32]],
        held: &[&[bool]],
        lengths: &[f32],
        scratch: &mut BlockScratch,
    ) {
        if lengths.len() != self.bones.len() || poses.is_empty() {
            return;
        }
        debug_assert!(poses.len() <= LANES && held.len() == poses.len());
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor reports AVX2.
            unsafe { self.project_block_avx2(poses, held, lengths, scratch) };
            return;
        }
        self.project_block_portable::<false>(poses, held, lengths, scratch)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn project_block_avx2(
        &self,
        poses: &mut [&mut [f32]],
        held: &[&[bool]],
        lengths: &[f32],
        scratch: &mut BlockScratch,
    ) {
        self.project_block_portable::<true>(poses, held, lengths, scratch)
    }

    /// The lanes' loop; `RSQRT`: `1 / l` by the reciprocal square root (only ever `true` inside
    /// [`Rigid::project_block_avx2`], which has AVX2), else `project`'s square root and division.
    #[inline(always)]
    fn project_block_portable<const RSQRT: bool>(
        &self,
        poses: &mut [&mut [f32]],
        held: &[&[bool]],
        lengths: &[f32],
        scratch: &mut BlockScratch,
    ) {
        let n = poses.len().min(held.len()).min(LANES);
        let f = poses[0].len();
        // The bones' weights per lane, and the markers they touch, from the held markers and
        // lengths: the same from one block to the next unless the held markers change.
        let same = scratch.n == n
            && scratch.lengths.len() == lengths.len()
            && scratch
                .lengths
                .iter()
                .zip(lengths)
                .all(|(a, b)| a.to_bits() == b.to_bits())
            && (0..n).all(|l| scratch.held[l] == held[l]);
        if !same {
            scratch.n = n;
            scratch.lengths.clear();
            scratch.lengths.extend_from_slice(lengths);
            for (mine, h) in scratch.held.iter_mut().zip(held).take(n) {
                mine.clear();
                mine.extend_from_slice(h);
            }
            self.lane_bones(held, n, lengths, f, scratch);
        }
        let BlockScratch { x, bones, .. } = scratch;
        // Every coordinate, lane per pose (lanes past `n` repeat the first), by 8 × 8
        // transposes: a scalar copy of the touched markers, in and out, was a third of the
        // projection's time (BENCHMARKS.md, "Held at the unheld speed"). Untouched and held
        // coordinates go back as they came.
        x.clear();
        x.resize(f, [0.0; LANES]);
        let lanes: [&[f32]; LANES] = std::array::from_fn(|l| &*poses[l.min(n - 1)]);
        to_lanes(&lanes, x);
        for _ in 0..PASSES {
            for bone in bones.iter() {
                let (a, b) = (3 * bone.a, 3 * bone.b);
                let (mut pa, mut pb) = ([x[a], x[a + 1], x[a + 2]], [x[b], x[b + 1], x[b + 2]]);
                let mut d = [[0f32; LANES]; 3];
                for ax in 0..3 {
                    for l in 0..LANES {
                        d[ax][l] = pb[ax][l] - pa[ax][l];
                    }
                }
                let mut k = [0f32; LANES];
                let mut apply = [0u32; LANES];
                if RSQRT {
                    let mut l2 = [0f32; LANES];
                    for l in 0..LANES {
                        l2[l] = d[0][l] * d[0][l] + d[1][l] * d[1][l] + d[2][l] * d[2][l];
                    }
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: `RSQRT` is true only in `project_block_avx2`, which has AVX2.
                    let inv = unsafe { simd::inverse_sqrt(l2) };
                    #[cfg(not(target_arch = "x86_64"))]
                    let inv = l2.map(|v| 1.0 / v.sqrt());
                    for l in 0..LANES {
                        k[l] = 1.0 - bone.want * inv[l];
                        // As below: `l ≥ 1e-6` (or NaN) is `l² ≥ 1e-12` (or NaN).
                        let free = bone.wa[l] + bone.wb[l] > 0.0;
                        let long = l2[l] >= 1e-12 || l2[l].is_nan();
                        apply[l] = ((free & long) as u32).wrapping_neg();
                    }
                } else {
                    for l in 0..LANES {
                        let len =
                            (d[0][l] * d[0][l] + d[1][l] * d[1][l] + d[2][l] * d[2][l]).sqrt();
                        k[l] = (len - bone.want) / len;
                        // All ones where `project` would move this bone: a free end, and a
                        // length (`project` skips only a length under 1e-6, not a NaN).
                        let free = bone.wa[l] + bone.wb[l] > 0.0;
                        apply[l] = ((free & (len >= 1e-6 || len.is_nan())) as u32).wrapping_neg();
                    }
                }
                for ax in 0..3 {
                    for l in 0..LANES {
                        let na = pa[ax][l] + k[l] * d[ax][l] * bone.wa[l];
                        let nb = pb[ax][l] - k[l] * d[ax][l] * bone.wb[l];
                        let m = apply[l];
                        pa[ax][l] = f32::from_bits((na.to_bits() & m) | (pa[ax][l].to_bits() & !m));
                        pb[ax][l] = f32::from_bits((nb.to_bits() & m) | (pb[ax][l].to_bits() & !m));
                    }
                }
                x[a..a + 3].copy_from_slice(&pa);
                x[b..b + 3].copy_from_slice(&pb);
            }
        }
        from_lanes(x, &mut poses[..n]);
    }

    /// Into `scratch`: every bone that can move in some lane, with each lane's weights
    /// (`project`'s; none where both ends are held) and its ends.
    fn lane_bones(
        &self,
        held: &[&[bool]],
        n: usize,
        lengths: &[f32],
        f: usize,
        scratch: &mut BlockScratch,
    ) {
        let BlockScratch { bones, .. } = scratch;
        bones.clear();
        for (bone, &want) in self.bones.iter().zip(lengths) {
            let (a, b) = (bone.a as usize, bone.b as usize);
            if !want.is_finite() || want <= 0.0 || 3 * a.max(b) + 2 >= f {
                continue;
            }
            let mut lanes = LaneBone {
                a: 0,
                b: 0,
                want,
                wa: [0.0; LANES],
                wb: [0.0; LANES],
            };
            for l in 0..LANES {
                let h = held[l.min(n - 1)];
                (lanes.wa[l], lanes.wb[l]) = match (!h[a], !h[b]) {
                    (true, true) => (0.5, 0.5),
                    (true, false) => (1.0, 0.0),
                    (false, true) => (0.0, 1.0),
                    (false, false) => (0.0, 0.0),
                };
            }
            if (0..LANES).any(|l| lanes.wa[l] + lanes.wb[l] > 0.0) {
                // Every coordinate is in the lanes ([`to_lanes`]).
                (lanes.a, lanes.b) = (a, b);
                bones.push(lanes);
            }
        }
    }
}

/// What [`Rigid::project_block`] reuses between calls: the poses by lane, and the bones'
/// weights for the held markers and lengths it last saw.
#[derive(Default)]
pub struct BlockScratch {
    x: Vec<[f32; LANES]>,
    bones: Vec<LaneBone>,
    n: usize,
    held: [Vec<bool>; LANES],
    lengths: Vec<f32>,
}

/// A bone of [`Rigid::project_block`] with each lane's weights.
struct LaneBone {
    /// Its ends' markers.
    a: usize,
    b: usize,
    want: f32,
    wa: [f32; LANES],
    wb: [f32; LANES],
}

/// `x[j][l] = lanes[l][j]` for every coordinate `j` of the poses (`x.len()` of them).
fn to_lanes(lanes: &[&[f32]; LANES], x: &mut [[f32; LANES]]) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor reports AVX2.
        done = unsafe { simd::to_lanes(lanes, x) };
    }
    for (j, xs) in x.iter_mut().enumerate().skip(done) {
        for (v, pose) in xs.iter_mut().zip(lanes) {
            *v = pose[j];
        }
    }
}

/// `poses[l][j] = x[j][l]` for every coordinate `j` and pose `l` (at most [`LANES`]).
fn from_lanes(x: &[[f32; LANES]], poses: &mut [&mut [f32]]) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor reports AVX2.
        done = unsafe { simd::from_lanes(x, poses) };
    }
    for (j, xs) in x.iter().enumerate().skip(done) {
        for (pose, &v) in poses.iter_mut().zip(xs) {
            pose[j] = v;
        }
    }
}

/// The 8 × 8 transposes of [`to_lanes`] and [`from_lanes`] with AVX2, [`GROUP`] lanes each.
#[cfg(target_arch = "x86_64")]
mod simd {
    use super::LANES;
    use std::arch::x86_64::*;

    use super::GROUP;

    // The transposes are of 8 lanes, `LANES / GROUP` of them per block of coordinates.
    const _: () = assert!(GROUP == 8 && LANES.is_multiple_of(GROUP));

    /// `1 / √x` per lane: the processor's estimate (12 bits) and one Newton step, about 1e-7
    /// relative (infinite or NaN where `x` is 0 or negative: the caller leaves those bones).
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn inverse_sqrt(x: [f32; LANES]) -> [f32; LANES] {
        let mut out = [0f32; LANES];
        for g in (0..LANES).step_by(GROUP) {
            // SAFETY: `g + 8 <= LANES`, within both arrays.
            let v = _mm256_loadu_ps(x.as_ptr().add(g));
            let r = _mm256_rsqrt_ps(v);
            // r (1.5 − 0.5 x r²)
            let half_x_r2 =
                _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(0.5), v), _mm256_mul_ps(r, r));
            let y = _mm256_mul_ps(r, _mm256_sub_ps(_mm256_set1_ps(1.5), half_x_r2));
            _mm256_storeu_ps(out.as_mut_ptr().add(g), y);
        }
        out
    }

    /// The rows of `r` as its columns.
    #[inline(always)]
    unsafe fn transpose(r: [__m256; 8]) -> [__m256; 8] {
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ]
    }

    /// [`super::to_lanes`] for the coordinates in whole blocks of 8; returns how many.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn to_lanes(lanes: &[&[f32]; LANES], x: &mut [[f32; LANES]]) -> usize {
        let f = lanes
            .iter()
            .map(|p| p.len())
            .min()
            .unwrap_or(0)
            .min(x.len());
        let full = f / 8 * 8;
        for j in (0..full).step_by(8) {
            for g in (0..LANES).step_by(GROUP) {
                // SAFETY: `j + 8 <= f`, no longer than any pose; `x[j..j + 8]` exists and
                // `g + 8 <= LANES`.
                let mut r = [_mm256_setzero_ps(); 8];
                for (v, pose) in r.iter_mut().zip(&lanes[g..g + GROUP]) {
                    *v = _mm256_loadu_ps(pose.as_ptr().add(j));
                }
                for (k, v) in transpose(r).into_iter().enumerate() {
                    _mm256_storeu_ps(x[j + k].as_mut_ptr().add(g), v);
                }
            }
        }
        full
    }

    /// [`super::from_lanes`] for the coordinates in whole blocks of 8 (`poses`: [`LANES`] of
    /// them); returns how many.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn from_lanes(x: &[[f32; LANES]], poses: &mut [&mut [f32]]) -> usize {
        let f = poses
            .iter()
            .map(|p| p.len())
            .min()
            .unwrap_or(0)
            .min(x.len());
        let full = f / 8 * 8;
        for j in (0..full).step_by(8) {
            for g in (0..poses.len().min(LANES)).step_by(GROUP) {
                // SAFETY: as in `to_lanes`.
                let mut r = [_mm256_setzero_ps(); 8];
                for (v, xs) in r.iter_mut().zip(&x[j..j + 8]) {
                    *v = _mm256_loadu_ps(xs.as_ptr().add(g));
                }
                for (pose, v) in poses[g..].iter_mut().zip(transpose(r)) {
                    _mm256_storeu_ps(pose.as_mut_ptr().add(j), v);
                }
            }
        }
        full
    }
}

/// Smallest count [`median`] samples for its bracket; below it, a plain selection.
const MEDIAN_SAMPLE_FROM: usize = 2048;

/// The element of rank `values.len() / 2` in [`f32::total_cmp`]'s order: what
/// `select_nth_unstable_by(len / 2, f32::total_cmp)` picks, bit for bit. From a sorted sample,
/// a bracket that holds that rank with near certainty; one branchless pass counts the values
/// below it and gathers those in it (`scratch`), and only those are selected among (the whole
/// slice when the bracket missed). `values` may be reordered.
pub fn median(values: &mut [f32], scratch: &mut Vec<f32>) -> f32 {
    let n = values.len();
    let mid = n / 2;
    if n < MEDIAN_SAMPLE_FROM {
        return *values.select_nth_unstable_by(mid, f32::total_cmp).1;
    }
    // `total_cmp`'s order as an integer order.
    let key = |v: f32| {
        let b = v.to_bits() as i32;
        b ^ (((b >> 31) as u32) >> 1) as i32
    };
    let k = (n / 8).min(4096);
    let step = n / k;
    let mut sample: Vec<i32> = (0..k).map(|i| key(values[i * step + step / 2])).collect();
    sample.sort_unstable();
    // The median's rank in the sample spreads by √k / 2; 4.5 of those either side.
    let margin = (2.25 * (k as f64).sqrt()).ceil() as usize + 2;
    let (lo, hi) = (
        sample[(k / 2).saturating_sub(margin)],
        sample[(k / 2 + margin).min(k - 1)],
    );
    scratch.clear();
    scratch.resize(n + 1, 0.0);
    let (mut below, mut inside) = (0usize, 0usize);
    for &v in values.iter() {
        let kv = key(v);
        below += (kv < lo) as usize;
        scratch[inside] = v;
        inside += (kv >= lo && kv <= hi) as usize;
    }
    if below <= mid && mid < below + inside {
        return *scratch[..inside]
            .select_nth_unstable_by(mid - below, f32::total_cmp)
            .1;
    }
    *values.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Distance (mm) between markers `a` and `b` of `pose`.
#[inline]
fn dist(pose: &[f32], a: usize, b: usize) -> f32 {
    dist2(pose, a, b).sqrt()
}

/// Squared distance (mm²) between markers `a` and `b` of `pose`.
#[inline]
fn dist2(pose: &[f32], a: usize, b: usize) -> f32 {
    let (pa, pb) = (&pose[3 * a..3 * a + 3], &pose[3 * b..3 * b + 3]);
    let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain() -> Rigid {
        Rigid {
            bones: vec![
                Bone {
                    a: 0,
                    b: 1,
                    mean_mm: 100.0,
                    spread: 0.0,
                },
                Bone {
                    a: 1,
                    b: 2,
                    mean_mm: 100.0,
                    spread: 0.0,
                },
            ],
            still: vec![0],
        }
    }

    #[test]
    fn projection_sets_lengths_and_keeps_held_markers() {
        let r = chain();
        // Root at 0 (still), elbow free, wrist given.
        let mut pose = vec![0.0, 0.0, 0.0, 80.0, 30.0, 0.0, 150.0, 0.0, 0.0];
        let held = r.held(&[2], 3);
        assert_eq!(held, vec![true, false, true]);
        r.project(&mut pose, &held, &[100.0, 90.0]);
        assert_eq!(&pose[0..3], &[0.0, 0.0, 0.0]);
        assert_eq!(&pose[6..9], &[150.0, 0.0, 0.0]);
        assert!((dist(&pose, 0, 1) - 100.0).abs() < 0.5, "{pose:?}");
        assert!((dist(&pose, 1, 2) - 90.0).abs() < 0.5, "{pose:?}");
    }

    #[test]
    fn lengths_mismatch_or_bad_values_change_nothing() {
        let r = chain();
        let pose0 = vec![0.0, 0.0, 0.0, 80.0, 30.0, 0.0, 150.0, 0.0, 0.0];
        let held = r.held(&[2], 3);
        for lengths in [vec![100.0], vec![f32::NAN, -1.0]] {
            let mut pose = pose0.clone();
            r.project(&mut pose, &held, &lengths);
            assert_eq!(pose, pose0);
        }
    }

    #[test]
    fn take_lengths_are_medians() {
        let r = chain();
        let poses = [
            vec![0.0, 0.0, 0.0, 90.0, 0.0, 0.0, 180.0, 0.0, 0.0],
            vec![0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 210.0, 0.0, 0.0],
            vec![0.0, 0.0, 0.0, 400.0, 0.0, 0.0, 500.0, 0.0, 0.0],
        ];
        let l = r.take_lengths(poses.iter().map(Vec::as_slice));
        assert_eq!(l, vec![100.0, 100.0]);
        let m = r.measured_lengths(poses.iter().map(Vec::as_slice));
        assert!((m[0] - 196.666).abs() < 0.01);
    }

    #[test]
    fn a_block_of_lanes_holds_each_pose_as_project_does() {
        let bones: Vec<Bone> = [(0, 1), (1, 2), (2, 3), (1, 4), (4, 5), (0, 5), (3, 3)]
            .iter()
            .map(|&(a, b)| Bone {
                a,
                b,
                mean_mm: 100.0,
                spread: 0.0,
            })
            .collect();
        let r = Rigid {
            bones,
            still: vec![0],
        };
        let lengths = [100.0, 90.0, f32::NAN, 120.0, -1.0, 140.0, 50.0];
        let mut seed = 7u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1 << 24) as f32
        };
        for n in 1..=LANES {
            let mut poses: Vec<Vec<f32>> = (0..n)
                .map(|_| (0..18).map(|_| 400.0 * next() - 200.0).collect())
                .collect();
            // One pose with two coincident markers (a bone of no length is left alone).
            if n > 2 {
                let (a, b) = poses[2].split_at_mut(3);
                b[..3].copy_from_slice(&a[..3]);
            }
            let held: Vec<Vec<bool>> = (0..n)
                .map(|i| (0..6).map(|p| p == 0 || (p + i) % 4 == 0).collect())
                .collect();
            let want: Vec<Vec<f32>> = poses
                .iter()
                .zip(&held)
                .map(|(p, h)| {
                    let mut p = p.clone();
                    r.project(&mut p, h, &lengths);
                    p
                })
                .collect();
            let masks: Vec<&[bool]> = held.iter().map(Vec::as_slice).collect();
            // The portable lanes: `project`'s bits.
            let mut portable = poses.clone();
            let mut views: Vec<&mut [f32]> = portable.iter_mut().map(Vec::as_mut_slice).collect();
            r.project_block_portable::<false>(
                &mut views,
                &masks,
                &lengths,
                &mut BlockScratch::default(),
            );
            for (got, want) in portable.iter().zip(&want) {
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(got), bits(want));
            }
            // As dispatched (the reciprocal square root with AVX2): within a thousandth of a
            // millimetre, and the same markers untouched.
            let mut views: Vec<&mut [f32]> = poses.iter_mut().map(Vec::as_mut_slice).collect();
            r.project_block(&mut views, &masks, &lengths, &mut BlockScratch::default());
            for (got, want) in poses.iter().zip(&want) {
                for (&g, &w) in got.iter().zip(want) {
                    assert!((g - w).abs() <= 1e-3, "{g} against {w}");
                }
            }
        }
    }

    #[test]
    fn the_median_is_what_a_full_selection_picks() {
        let mut seed = 11u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1 << 24) as f32
        };
        let mut scratch = Vec::new();
        for n in [1, 2, 3, 100, 2047, 2048, 5001, 40_000] {
            let sets: [Vec<f32>; 4] = [
                (0..n).map(|_| 300.0 + 5.0 * next()).collect(),
                (0..n).map(|_| (10.0 * next()).round()).collect(),
                (0..n).map(|i| i as f32).collect(),
                (0..n)
                    .map(|i| {
                        if i % 2 == 0 {
                            -0.0
                        } else {
                            1e-3 * next() - 5e-4
                        }
                    })
                    .collect(),
            ];
            for v in sets {
                let mut a = v.clone();
                let mut b = v.clone();
                let want = *a.select_nth_unstable_by(n / 2, f32::total_cmp).1;
                assert_eq!(
                    median(&mut b, &mut scratch).to_bits(),
                    want.to_bits(),
                    "{n}"
                );
            }
        }
    }
}
