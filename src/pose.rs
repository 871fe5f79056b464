//! Pose normalisation (§3): every pose is moved so that its root is at the origin and turned
//! about the vertical (Z) axis so that the pelvis' left-to-right axis points along +X.
//!
//! The principal type is [`RootDef`], which says which points define the root and the pelvis
//! axis for a given marker set; [`RootTransform`] is what a frame needs to go back to the world.

use crate::profile::{BodyProfile, NoProfileError, Pelvis};
use serde::{Deserialize, Serialize};

/// How the root position and the left-to-right axis are read off a pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RootDef {
    /// Optical markers: root = midway between the mean of the `left` markers and the mean of the
    /// `right` markers; left-to-right from the former to the latter.
    Pelvis {
        /// Indices of the left pelvis markers (at least one).
        left: Vec<usize>,
        /// Indices of the right pelvis markers (at least one).
        right: Vec<usize>,
    },
    /// A skeleton: root = the `root` joint; left-to-right from the `left` hip to the `right` hip.
    Joint {
        /// Index of the root joint.
        root: usize,
        /// Index of the left hip joint.
        left: usize,
        /// Index of the right hip joint.
        right: usize,
    },
}

/// [`RootDef::from_pelvis`] found some of the pelvis' points missing from the labels (or a side
/// with no markers).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the pelvis points {lacking} are not among the labels")]
pub struct NoRootError {
    /// The pelvis' labels not among the labels, space-separated.
    pub lacking: String,
}

impl RootDef {
    /// Finds the root among `labels` through the profile the labels fit
    /// ([`BodyProfile::detect`]).
    pub fn detect(labels: &[String]) -> Result<RootDef, NoProfileError> {
        let p = BodyProfile::detect(labels)?;
        Ok(
            RootDef::from_pelvis(&p.pelvis, labels)
                .expect("a detected profile's pelvis is present"),
        )
    }

    /// The root points a profile's [`Pelvis`] names, as indices into `labels`.
    pub fn from_pelvis(pelvis: &Pelvis, labels: &[String]) -> Result<RootDef, NoRootError> {
        let find = |name: &str| labels.iter().position(|l| l == name);
        let lacking = || NoRootError {
            lacking: pelvis
                .labels()
                .into_iter()
                .filter(|l| find(l).is_none())
                .collect::<Vec<_>>()
                .join(" "),
        };
        match pelvis {
            Pelvis::Markers { left, right } => {
                let l: Option<Vec<usize>> = left.iter().map(|n| find(n)).collect();
                let r: Option<Vec<usize>> = right.iter().map(|n| find(n)).collect();
                match (l, r) {
                    (Some(left), Some(right)) if !left.is_empty() && !right.is_empty() => {
                        Ok(RootDef::Pelvis { left, right })
                    }
                    _ => Err(lacking()),
                }
            }
            Pelvis::Joint { root, left, right } => match (find(root), find(left), find(right)) {
                (Some(root), Some(left), Some(right)) => Ok(RootDef::Joint { root, left, right }),
                _ => Err(lacking()),
            },
        }
    }

    /// Points this definition reads; a frame where any of them is missing cannot be normalised.
    pub fn points(&self) -> Vec<usize> {
        match self {
            RootDef::Pelvis { left, right } => left.iter().chain(right).copied().collect(),
            RootDef::Joint { root, left, right } => vec![*root, *left, *right],
        }
    }

    /// The root position and heading of one pose (`pose` holds `points * 3` values, mm).
    pub fn transform(&self, pose: &[f32]) -> RootTransform {
        let p = |i: usize| {
            [
                pose[3 * i] as f64,
                pose[3 * i + 1] as f64,
                pose[3 * i + 2] as f64,
            ]
        };
        let mean = |idx: &[usize]| {
            let mut m = [0.0; 3];
            for &i in idx {
                let v = p(i);
                for a in 0..3 {
                    m[a] += v[a] / idx.len() as f64;
                }
            }
            m
        };
        let (origin, l, r) = match self {
            RootDef::Pelvis { left, right } => {
                let (l, r) = (mean(left), mean(right));
                let o = [
                    (l[0] + r[0]) / 2.0,
                    (l[1] + r[1]) / 2.0,
                    (l[2] + r[2]) / 2.0,
                ];
                (o, l, r)
            }
            RootDef::Joint { root, left, right } => (p(*root), p(*left), p(*right)),
        };
        RootTransform {
            origin_mm: origin,
            heading_rad: (r[1] - l[1]).atan2(r[0] - l[0]),
        }
    }
}

/// Where a normalised pose sits in the world: its root position and its heading (the angle of the
/// left-to-right axis from +X, counter-clockwise about +Z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct RootTransform {
    /// The root position in the world, mm.
    pub origin_mm: [f64; 3],
    /// The heading, radians from +X, counter-clockwise about +Z.
    pub heading_rad: f64,
}

impl RootTransform {
    /// World pose to normalised pose: `Rz(-heading) * (p - origin)`, in place.
    pub fn to_local(&self, pose: &mut [f32]) {
        self.to_local_with(self.heading_rad.sin_cos(), pose);
    }

    /// [`RootTransform::to_local`] with the heading's `(sin, cos)` given: the same values.
    pub fn to_local_with(&self, (s, c): (f64, f64), pose: &mut [f32]) {
        for v in pose.chunks_exact_mut(3) {
            let x = v[0] as f64 - self.origin_mm[0];
            let y = v[1] as f64 - self.origin_mm[1];
            let z = v[2] as f64 - self.origin_mm[2];
            v[0] = (c * x + s * y) as f32;
            v[1] = (-s * x + c * y) as f32;
            v[2] = z as f32;
        }
    }

    /// Normalised pose back to the world: `Rz(heading) * p + origin`, in place.
    pub fn to_world(&self, pose: &mut [f32]) {
        self.to_world_with(self.heading_rad.sin_cos(), pose);
    }

    /// [`RootTransform::to_world`] with the heading's `(sin, cos)` given (`heading_rad.sin_cos()`,
    /// computed once for a frame whose points go to the world one at a time): the same values.
    /// The sine and cosine were 12% of the service's CPU on binary estimate requests when each
    /// completed marker computed them again.
    pub fn to_world_with(&self, (s, c): (f64, f64), pose: &mut [f32]) {
        for v in pose.chunks_exact_mut(3) {
            let (x, y, z) = (v[0] as f64, v[1] as f64, v[2] as f64);
            v[0] = (c * x - s * y + self.origin_mm[0]) as f32;
            v[1] = (s * x + c * y + self.origin_mm[1]) as f32;
            v[2] = (z + self.origin_mm[2]) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn a_frame_s_points_to_the_world_one_at_a_time_are_the_whole_pose_s_bits() {
        let t = RootTransform {
            origin_mm: [123.4, -567.8, 901.2],
            heading_rad: 2.345,
        };
        let pose: Vec<f32> = (0..30).map(|i| (i as f32 - 14.5) * 37.3).collect();
        let mut whole = pose.clone();
        t.to_world(&mut whole);
        let sc = t.heading_rad.sin_cos();
        for (p, w) in pose.chunks_exact(3).zip(whole.chunks_exact(3)) {
            let mut v = [p[0], p[1], p[2]];
            t.to_world_with(sc, &mut v);
            assert_eq!(v.map(f32::to_bits), [w[0], w[1], w[2]].map(f32::to_bits));
        }
    }

    #[test]
    fn pelvis_markers_give_origin_and_plus_x_left_to_right() {
        let l = labels(&["LFWT", "RFWT", "LBWT", "RBWT", "HEAD"]);
        let def = RootDef::detect(&l).unwrap();
        // A pelvis facing -X (left-to-right along +Y), 1 m up, at (100, 200).
        let mut pose = vec![
            100.0, 150.0, 1000.0, // LFWT
            100.0, 250.0, 1000.0, // RFWT
            120.0, 150.0, 1000.0, // LBWT
            120.0, 250.0, 1000.0, // RBWT
            110.0, 200.0, 1700.0, // HEAD
        ];
        let world = pose.clone();
        let t = def.transform(&pose);
        assert!((t.origin_mm[0] - 110.0).abs() < 1e-9 && (t.origin_mm[1] - 200.0).abs() < 1e-9);
        assert!((t.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        t.to_local(&mut pose);
        // Left hip at -X, right at +X, head straight above the origin.
        assert!(pose[0] < -40.0 && pose[3] > 40.0);
        assert!(pose[12].abs() < 1e-3 && pose[13].abs() < 1e-3 && (pose[14] - 700.0).abs() < 1e-3);
        t.to_world(&mut pose);
        for (a, b) in pose.iter().zip(&world) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
    }

    #[test]
    fn skeleton_joints_are_detected_and_unknown_sets_are_refused() {
        let def = RootDef::detect(&labels(&["Hips", "LeftUpLeg", "RightUpLeg"])).unwrap();
        assert_eq!(def.points(), vec![0, 1, 2]);
        let err = RootDef::detect(&labels(&["A", "B"])).unwrap_err();
        assert!(err.to_string().contains("A B"), "{err}");
        assert!(err.to_string().contains("plug-in-gait"), "{err}");
    }
}
