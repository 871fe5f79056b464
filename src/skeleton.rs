//! Which points of a pose are joined by bones, so that the viewer draws people, not point clouds.
//!
//! Sources, tried in order:
//! 1. the model's [`BodyProfile`](crate::profile::BodyProfile) bones (the canonical humanoid's
//!    hierarchy, a marker set's table, or a profile file's `bones`), via [`bones_of`];
//! 2. the CMU 41-marker set (a hand-made table: head ring, spine, shoulders, arms to the fingers,
//!    pelvis ring, legs to the toes);
//! 3. the CMU skeletons of the BVH conversion and of ASF/AMC (their joint hierarchies, checked
//!    against the parsers in tests);
//! 4. anything else: a *rigidity* spanning tree over training poses. Points joined by a bone keep
//!    their distance in every frame, so the minimum spanning tree under "how much does this
//!    pair's distance vary" (ties broken toward short pairs) recovers a kinematic tree.

use serde::Serialize;

/// Bones of the CMU 41-marker set, by label.
pub(crate) const CMU41: &[(&str, &str)] = &[
    // Head ring, and the head to the neck.
    ("LFHD", "RFHD"),
    ("RFHD", "RBHD"),
    ("RBHD", "LBHD"),
    ("LBHD", "LFHD"),
    ("LBHD", "C7"),
    ("RBHD", "C7"),
    // Trunk: back and front.
    ("C7", "T10"),
    ("T10", "RBAC"),
    ("C7", "CLAV"),
    ("CLAV", "STRN"),
    ("C7", "LSHO"),
    ("C7", "RSHO"),
    ("CLAV", "LSHO"),
    ("CLAV", "RSHO"),
    ("T10", "LBWT"),
    ("T10", "RBWT"),
    ("STRN", "LFWT"),
    ("STRN", "RFWT"),
    // Pelvis ring.
    ("LFWT", "RFWT"),
    ("RFWT", "RBWT"),
    ("RBWT", "LBWT"),
    ("LBWT", "LFWT"),
    // Arms.
    ("LSHO", "LUPA"),
    ("LUPA", "LELB"),
    ("LELB", "LFRM"),
    ("LFRM", "LWRA"),
    ("LFRM", "LWRB"),
    ("LWRA", "LWRB"),
    ("LWRA", "LFIN"),
    ("LWRB", "LFIN"),
    ("RSHO", "RUPA"),
    ("RUPA", "RELB"),
    ("RELB", "RFRM"),
    ("RFRM", "RWRA"),
    ("RFRM", "RWRB"),
    ("RWRA", "RWRB"),
    ("RWRA", "RFIN"),
    ("RWRB", "RFIN"),
    // Legs.
    ("LFWT", "LTHI"),
    ("LBWT", "LTHI"),
    ("LTHI", "LKNE"),
    ("LKNE", "LSHN"),
    ("LSHN", "LANK"),
    ("LANK", "LHEE"),
    ("LHEE", "LMT5"),
    ("LMT5", "LTOE"),
    ("LANK", "LTOE"),
    ("RFWT", "RTHI"),
    ("RBWT", "RTHI"),
    ("RTHI", "RKNE"),
    ("RKNE", "RSHN"),
    ("RSHN", "RANK"),
    ("RANK", "RHEE"),
    ("RHEE", "RMT5"),
    ("RMT5", "RTOE"),
    ("RANK", "RTOE"),
];

/// (joint, parent) of the CMU skeleton as converted to BVH (cgspeed), End Sites left out.
pub const CMU_BVH: &[(&str, &str)] = &[
    ("LHipJoint", "Hips"),
    ("LeftUpLeg", "LHipJoint"),
    ("LeftLeg", "LeftUpLeg"),
    ("LeftFoot", "LeftLeg"),
    ("LeftToeBase", "LeftFoot"),
    ("RHipJoint", "Hips"),
    ("RightUpLeg", "RHipJoint"),
    ("RightLeg", "RightUpLeg"),
    ("RightFoot", "RightLeg"),
    ("RightToeBase", "RightFoot"),
    ("LowerBack", "Hips"),
    ("Spine", "LowerBack"),
    ("Spine1", "Spine"),
    ("Neck", "Spine1"),
    ("Neck1", "Neck"),
    ("Head", "Neck1"),
    ("LeftShoulder", "Spine1"),
    ("LeftArm", "LeftShoulder"),
    ("LeftForeArm", "LeftArm"),
    ("LeftHand", "LeftForeArm"),
    ("LeftFingerBase", "LeftHand"),
    ("LeftHandIndex1", "LeftFingerBase"),
    ("LThumb", "LeftHand"),
    ("RightShoulder", "Spine1"),
    ("RightArm", "RightShoulder"),
    ("RightForeArm", "RightArm"),
    ("RightHand", "RightForeArm"),
    ("RightFingerBase", "RightHand"),
    ("RightHandIndex1", "RightFingerBase"),
    ("RThumb", "RightHand"),
];

/// (bone, parent) of the CMU ASF skeleton; the point of a bone is its far end.
pub const CMU_ASF: &[(&str, &str)] = &[
    ("lhipjoint", "root"),
    ("rhipjoint", "root"),
    ("lowerback", "root"),
    ("lfemur", "lhipjoint"),
    ("ltibia", "lfemur"),
    ("lfoot", "ltibia"),
    ("ltoes", "lfoot"),
    ("rfemur", "rhipjoint"),
    ("rtibia", "rfemur"),
    ("rfoot", "rtibia"),
    ("rtoes", "rfoot"),
    ("upperback", "lowerback"),
    ("thorax", "upperback"),
    ("lowerneck", "thorax"),
    ("lclavicle", "thorax"),
    ("rclavicle", "thorax"),
    ("upperneck", "lowerneck"),
    ("head", "upperneck"),
    ("lhumerus", "lclavicle"),
    ("lradius", "lhumerus"),
    ("lwrist", "lradius"),
    ("lhand", "lwrist"),
    ("lthumb", "lwrist"),
    ("lfingers", "lhand"),
    ("rhumerus", "rclavicle"),
    ("rradius", "rhumerus"),
    ("rwrist", "rradius"),
    ("rhand", "rwrist"),
    ("rthumb", "rwrist"),
    ("rfingers", "rhand"),
];

/// Where a set of [`Bones`] came from (the sources of the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BoneSource {
    /// The bones the model's profile names.
    Profile,
    /// The table of the CMU 41-marker set.
    Cmu41Markers,
    /// The joint hierarchy of the CMU BVH conversion.
    CmuBvhSkeleton,
    /// The joint hierarchy of the CMU ASF/AMC skeleton.
    CmuAsfSkeleton,
    /// Spanning tree over training poses (an unknown label set).
    Rigidity,
}

/// The bones to draw between a label set's points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bones {
    /// Index pairs into the labels, the lower index first, sorted.
    pub pairs: Vec<[usize; 2]>,
    /// Where they came from.
    pub source: BoneSource,
}

/// The bones of `labels`. `poses` (`frames × 3·labels`, any fixed frame such as the model's
/// normalised training poses) is read only for an unknown label set.
pub fn bones(labels: &[String], poses: &[f32]) -> Bones {
    let tables: [(&[(&str, &str)], BoneSource); 3] = [
        (CMU41, BoneSource::Cmu41Markers),
        (CMU_BVH, BoneSource::CmuBvhSkeleton),
        (CMU_ASF, BoneSource::CmuAsfSkeleton),
    ];
    let index = |l: &str| labels.iter().position(|x| x == l);
    for (table, source) in tables {
        let covered = labels
            .iter()
            .filter(|l| table.iter().any(|(a, b)| a == l || b == l))
            .count();
        // The table must describe (nearly) every label: a few extra or absent points are fine.
        if labels.is_empty() || covered * 10 < labels.len() * 9 {
            continue;
        }
        let pairs = table
            .iter()
            .filter_map(|(a, b)| Some(ordered(index(a)?, index(b)?)))
            .collect();
        return Bones {
            pairs: sorted(pairs),
            source,
        };
    }
    Bones {
        pairs: rigidity_tree(labels.len(), poses),
        source: BoneSource::Rigidity,
    }
}

/// The bones of a model: its profile's, when it names any that join its labels, else
/// [`bones`].
pub fn bones_of(labels: &[String], profile_bones: &[[String; 2]], poses: &[f32]) -> Bones {
    let index = |l: &str| labels.iter().position(|x| x == l);
    let pairs: Vec<[usize; 2]> = profile_bones
        .iter()
        .filter_map(|[a, b]| Some(ordered(index(a)?, index(b)?)))
        .collect();
    if pairs.is_empty() {
        return bones(labels, poses);
    }
    Bones {
        pairs: sorted(pairs),
        source: BoneSource::Profile,
    }
}

/// The CMU BVH or ASF table's bones among `labels`, by label (empty when neither fits).
pub fn table_bones(labels: &[String]) -> Vec<[String; 2]> {
    let b = bones(labels, &[]);
    if matches!(
        b.source,
        BoneSource::CmuBvhSkeleton | BoneSource::CmuAsfSkeleton
    ) {
        b.pairs
            .iter()
            .map(|[i, j]| [labels[*i].clone(), labels[*j].clone()])
            .collect()
    } else {
        Vec::new()
    }
}

/// Minimum spanning tree (Prim) of the complete graph on `m` points, weighted by the standard
/// deviation of each pair's distance over (a subsample of) `poses`, plus 1% of its mean distance
/// so that among rigid pairs the nearer wins.
pub fn rigidity_tree(m: usize, poses: &[f32]) -> Vec<[usize; 2]> {
    let f = m * 3;
    if m < 2 || f == 0 || poses.len() < f {
        return Vec::new();
    }
    let frames = poses.len() / f;
    let step = frames.div_ceil(4000).max(1);
    let mut sum = vec![0f64; m * m];
    let mut sum2 = vec![0f64; m * m];
    let mut n = 0f64;
    for fr in (0..frames).step_by(step) {
        let p = &poses[fr * f..(fr + 1) * f];
        for i in 0..m {
            for j in i + 1..m {
                let d = ((p[3 * i] - p[3 * j]).powi(2)
                    + (p[3 * i + 1] - p[3 * j + 1]).powi(2)
                    + (p[3 * i + 2] - p[3 * j + 2]).powi(2))
                .sqrt() as f64;
                sum[i * m + j] += d;
                sum2[i * m + j] += d * d;
            }
        }
        n += 1.0;
    }
    let weight = |i: usize, j: usize| {
        let (i, j) = (i.min(j), i.max(j));
        let mean = sum[i * m + j] / n;
        let var = (sum2[i * m + j] / n - mean * mean).max(0.0);
        var.sqrt() + 0.01 * mean
    };
    // Prim's algorithm, O(m²): fine for the tens of points of a pose.
    let mut in_tree = vec![false; m];
    let mut best = vec![(f64::INFINITY, 0usize); m];
    in_tree[0] = true;
    for (j, b) in best.iter_mut().enumerate().skip(1) {
        *b = (weight(0, j), 0);
    }
    let mut pairs = Vec::with_capacity(m - 1);
    for _ in 1..m {
        let Some(next) = (0..m)
            .filter(|&j| !in_tree[j])
            .min_by(|&a, &b| best[a].0.total_cmp(&best[b].0))
        else {
            break;
        };
        in_tree[next] = true;
        pairs.push(ordered(next, best[next].1));
        for (j, b) in best.iter_mut().enumerate() {
            if !in_tree[j] {
                let w = weight(next, j);
                if w < b.0 {
                    *b = (w, next);
                }
            }
        }
    }
    sorted(pairs)
}

fn ordered(a: usize, b: usize) -> [usize; 2] {
    [a.min(b), a.max(b)]
}

fn sorted(mut pairs: Vec<[usize; 2]>) -> Vec<[usize; 2]> {
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::markers::CMU_MARKERS;

    fn labels(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    /// Every point reachable from every other: one figure, not fragments.
    fn connected(m: usize, pairs: &[[usize; 2]]) -> bool {
        let mut seen = vec![false; m];
        let mut stack = vec![0];
        seen[0] = true;
        while let Some(i) = stack.pop() {
            for p in pairs {
                for (a, b) in [(p[0], p[1]), (p[1], p[0])] {
                    if a == i && !seen[b] {
                        seen[b] = true;
                        stack.push(b);
                    }
                }
            }
        }
        seen.iter().all(|&s| s)
    }

    #[test]
    fn the_cmu_marker_table_joins_all_41_markers_into_one_figure() {
        let l = labels(&CMU_MARKERS);
        let b = bones(&l, &[]);
        assert_eq!(b.source, BoneSource::Cmu41Markers);
        assert_eq!(
            b.pairs.len(),
            CMU41.len(),
            "every table entry names real markers"
        );
        assert!(connected(41, &b.pairs));
    }

    #[test]
    fn a_label_set_the_tables_do_not_know_gets_a_rigidity_tree() {
        // Three points on a rigid bar and one that slides along the axis: the bar's ends are
        // joined through the middle point (shortest rigid pairs), the slider to its nearest.
        let l = labels(&["a", "b", "c", "d"]);
        let mut poses = Vec::new();
        for t in 0..50 {
            let s = t as f32;
            poses.extend_from_slice(&[0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 200.0, 0.0, 0.0]);
            poses.extend_from_slice(&[300.0 + 5.0 * s, 0.0, 0.0]);
        }
        let b = bones(&l, &poses);
        assert_eq!(b.source, BoneSource::Rigidity);
        assert_eq!(b.pairs, vec![[0, 1], [1, 2], [2, 3]]);
    }
}
