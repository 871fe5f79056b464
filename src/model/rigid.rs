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
        let poses: Vec<&[f32]> = poses.into_iter().collect();
        self.bones
            .iter()
            .map(|bone| {
                let mut l: Vec<f32> = poses
                    .iter()
                    .map(|p| dist(p, bone.a as usize, bone.b as usize))
                    .collect();
                if l.is_empty() {
                    return bone.mean_mm;
                }
                let mid = l.len() / 2;
                *l.select_nth_unstable_by(mid, f32::total_cmp).1
            })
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

/// Distance (mm) between markers `a` and `b` of `pose`.
fn dist(pose: &[f32], a: usize, b: usize) -> f32 {
    let d = |ax: usize| pose[3 * b + ax] - pose[3 * a + ax];
    (d(0) * d(0) + d(1) * d(1) + d(2) * d(2)).sqrt()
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
}
