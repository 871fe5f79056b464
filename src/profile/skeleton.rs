//! Skeleton rigs onto one canonical humanoid.
//!
//! The principal type is [`RigProfile`]: for each canonical joint, the names a rig may give it.
//! Every canonical point is a **joint centre**, the origin of a segment as BVH, FBX, Unity and
//! SMPL place it (`left_knee` is where the shin starts). ASF/AMC points are bone *ends*, so the
//! CMU ASF profile names the bone that ends at the joint (`left_knee` = the end of `lfemur`).
//!
//! The canonical set is the one most rigs share, 21 joints: `pelvis spine chest neck head` and
//! per side `clavicle shoulder elbow wrist hip knee ankle toe`. `pelvis`, `left_hip` and
//! `right_hip` are required (root and heading); a rig that lacks others is mapped with what it
//! has, and a model names the joints a take lacks. The CMU skeletons map no `clavicle`: in the
//! cgspeed BVH it coincides with `chest`, in the ASF with the neck's base.
//!
//! Names are matched ignoring case, a namespace (`mixamorig:`), and `_`, `-`, `.` and spaces.

use super::{BodyProfile, Pelvis, ProfileKind};
use crate::take::Take;

/// The canonical humanoid's joints, in the order of a canonical take.
pub const CANONICAL: [&str; 21] = [
    "pelvis",
    "spine",
    "chest",
    "neck",
    "head",
    "left_clavicle",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_clavicle",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_hip",
    "left_knee",
    "left_ankle",
    "left_toe",
    "right_hip",
    "right_knee",
    "right_ankle",
    "right_toe",
];

/// The joints a rig must map: the root and the heading.
pub const REQUIRED: [&str; 3] = ["pelvis", "left_hip", "right_hip"];

/// Each canonical joint's parent, for bones (a joint a rig lacks is skipped over).
const PARENT: [(&str, &str); 20] = [
    ("spine", "pelvis"),
    ("chest", "spine"),
    ("neck", "chest"),
    ("head", "neck"),
    ("left_clavicle", "chest"),
    ("left_shoulder", "left_clavicle"),
    ("left_elbow", "left_shoulder"),
    ("left_wrist", "left_elbow"),
    ("right_clavicle", "chest"),
    ("right_shoulder", "right_clavicle"),
    ("right_elbow", "right_shoulder"),
    ("right_wrist", "right_elbow"),
    ("left_hip", "pelvis"),
    ("left_knee", "left_hip"),
    ("left_ankle", "left_knee"),
    ("left_toe", "left_ankle"),
    ("right_hip", "pelvis"),
    ("right_knee", "right_hip"),
    ("right_ankle", "right_knee"),
    ("right_toe", "right_ankle"),
];

/// The canonical parent of canonical joint `joint` (`None` for `pelvis` and non-canonical names).
pub fn parent(joint: &str) -> Option<&'static str> {
    PARENT.iter().find(|(j, _)| *j == joint).map(|(_, p)| *p)
}

/// Whether `label` is one of the [`CANONICAL`] joints.
pub fn is_canonical(label: &str) -> bool {
    CANONICAL.contains(&label)
}

/// How a rig names the canonical joints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RigProfile {
    /// A built-in rig's name (`cmu-bvh`, `cmu-asf`...) or a profile file's `name`.
    pub name: String,
    /// Canonical joint, then the rig's names for it, tried in order.
    pub joints: Vec<(String, Vec<String>)>,
    /// Detection: the rig's labels must contain all of these (beside the joints above).
    pub requires: Vec<String>,
}

/// `mixamorig:LeftUpLeg` and `left_up-leg` both become `leftupleg`.
pub fn normalise_name(s: &str) -> String {
    let s = s.rsplit(':').next().unwrap_or(s);
    s.chars()
        .filter(|c| !matches!(c, '_' | '-' | '.' | ' '))
        .flat_map(|c| c.to_lowercase())
        .collect()
}

/// A rig matched to a take's labels: for each canonical joint it maps, the label's index.
#[derive(Debug, Clone, PartialEq)]
pub struct RigMatch {
    /// Name of the rig profile that matched.
    pub profile: String,
    /// `(canonical joint, index into the labels)`, in [`CANONICAL`] order.
    pub joints: Vec<(&'static str, usize)>,
    /// Canonical joints the rig could not supply.
    pub lacking: Vec<&'static str>,
}

impl RigProfile {
    fn table(name: &str, requires: &[&str], joints: &[(&str, &[&str])]) -> RigProfile {
        RigProfile {
            name: name.into(),
            joints: joints
                .iter()
                .map(|(c, names)| (c.to_string(), names.iter().map(|s| s.to_string()).collect()))
                .collect(),
            requires: requires.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// Matches the rig to `labels`; `None` when a [`REQUIRED`] joint or a `requires` name is
    /// absent. One label serves one canonical joint at most.
    pub fn resolve(&self, labels: &[String]) -> Option<RigMatch> {
        let norm: Vec<String> = labels.iter().map(|l| normalise_name(l)).collect();
        let find = |name: &str| {
            let n = normalise_name(name);
            norm.iter().position(|x| *x == n)
        };
        if !self.requires.iter().all(|r| find(r).is_some()) {
            return None;
        }
        let mut joints = Vec::new();
        let mut lacking = Vec::new();
        let mut used = vec![false; labels.len()];
        for c in CANONICAL {
            let hit = self
                .joints
                .iter()
                .filter(|(j, _)| j == c)
                .flat_map(|(_, names)| names)
                .find_map(|n| find(n).filter(|&i| !used[i]));
            match hit {
                Some(i) => {
                    used[i] = true;
                    joints.push((c, i));
                }
                None => lacking.push(c),
            }
        }
        if REQUIRED.iter().any(|r| lacking.contains(r)) {
            return None;
        }
        Some(RigMatch {
            profile: self.name.clone(),
            joints,
            lacking,
        })
    }
}

/// The built-in rigs, in detection order (the first that maps the most joints wins).
pub fn builtin() -> Vec<RigProfile> {
    vec![
        RigProfile {
            name: "canonical".into(),
            joints: CANONICAL
                .iter()
                .map(|c| (c.to_string(), vec![c.to_string()]))
                .collect(),
            requires: Vec::new(),
        },
        // The CMU database as converted to BVH by B. Hahne (cgspeed): `Neck` and `LeftShoulder`
        // have zero offsets (they sit on `Spine1`), so the neck is `Neck1`.
        RigProfile::table(
            "cmu-bvh",
            &["LHipJoint", "LowerBack"],
            &[
                ("pelvis", &["Hips"]),
                ("spine", &["Spine"]),
                ("chest", &["Spine1"]),
                ("neck", &["Neck1"]),
                ("head", &["Head"]),
                ("left_shoulder", &["LeftArm"]),
                ("left_elbow", &["LeftForeArm"]),
                ("left_wrist", &["LeftHand"]),
                ("right_shoulder", &["RightArm"]),
                ("right_elbow", &["RightForeArm"]),
                ("right_wrist", &["RightHand"]),
                ("left_hip", &["LeftUpLeg"]),
                ("left_knee", &["LeftLeg"]),
                ("left_ankle", &["LeftFoot"]),
                ("left_toe", &["LeftToeBase"]),
                ("right_hip", &["RightUpLeg"]),
                ("right_knee", &["RightLeg"]),
                ("right_ankle", &["RightFoot"]),
                ("right_toe", &["RightToeBase"]),
            ],
        ),
        // CMU ASF/AMC: a point is a bone's far end, so each joint is the bone that ends there.
        RigProfile::table(
            "cmu-asf",
            &["lhipjoint", "lfemur"],
            &[
                ("pelvis", &["root"]),
                ("spine", &["lowerback"]),
                ("chest", &["upperback"]),
                ("neck", &["lowerneck"]),
                ("head", &["upperneck"]),
                ("left_shoulder", &["lclavicle"]),
                ("left_elbow", &["lhumerus"]),
                ("left_wrist", &["lradius"]),
                ("right_shoulder", &["rclavicle"]),
                ("right_elbow", &["rhumerus"]),
                ("right_wrist", &["rradius"]),
                ("left_hip", &["lhipjoint"]),
                ("left_knee", &["lfemur"]),
                ("left_ankle", &["ltibia"]),
                ("left_toe", &["lfoot"]),
                ("right_hip", &["rhipjoint"]),
                ("right_knee", &["rfemur"]),
                ("right_ankle", &["rtibia"]),
                ("right_toe", &["rfoot"]),
            ],
        ),
        // Bandai Namco Research Motion Dataset (`joint_Root` is a floor joint above `Hips`).
        RigProfile::table(
            "bandai",
            &["UpperLeg_L", "LowerLeg_L"],
            &[
                ("pelvis", &["Hips"]),
                ("spine", &["Spine"]),
                ("chest", &["Chest"]),
                ("neck", &["Neck"]),
                ("head", &["Head"]),
                ("left_clavicle", &["Shoulder_L"]),
                ("left_shoulder", &["UpperArm_L"]),
                ("left_elbow", &["LowerArm_L"]),
                ("left_wrist", &["Hand_L"]),
                ("right_clavicle", &["Shoulder_R"]),
                ("right_shoulder", &["UpperArm_R"]),
                ("right_elbow", &["LowerArm_R"]),
                ("right_wrist", &["Hand_R"]),
                ("left_hip", &["UpperLeg_L"]),
                ("left_knee", &["LowerLeg_L"]),
                ("left_ankle", &["Foot_L"]),
                ("left_toe", &["Toes_L"]),
                ("right_hip", &["UpperLeg_R"]),
                ("right_knee", &["LowerLeg_R"]),
                ("right_ankle", &["Foot_R"]),
                ("right_toe", &["Toes_R"]),
            ],
        ),
        // Unity's Humanoid avatar (`LeftUpperLeg`), also what many retargeting tools write.
        RigProfile::table(
            "unity-humanoid",
            &["LeftUpperLeg"],
            &[
                ("pelvis", &["Hips"]),
                ("spine", &["Spine"]),
                ("chest", &["Chest", "UpperChest"]),
                ("neck", &["Neck"]),
                ("head", &["Head"]),
                ("left_clavicle", &["LeftShoulder"]),
                ("left_shoulder", &["LeftUpperArm"]),
                ("left_elbow", &["LeftLowerArm"]),
                ("left_wrist", &["LeftHand"]),
                ("right_clavicle", &["RightShoulder"]),
                ("right_shoulder", &["RightUpperArm"]),
                ("right_elbow", &["RightLowerArm"]),
                ("right_wrist", &["RightHand"]),
                ("left_hip", &["LeftUpperLeg"]),
                ("left_knee", &["LeftLowerLeg"]),
                ("left_ankle", &["LeftFoot"]),
                ("left_toe", &["LeftToes"]),
                ("right_hip", &["RightUpperLeg"]),
                ("right_knee", &["RightLowerLeg"]),
                ("right_ankle", &["RightFoot"]),
                ("right_toe", &["RightToes"]),
            ],
        ),
        // Xsens MVN (segment names; `L3` and `T8` along the spine).
        RigProfile::table(
            "xsens-mvn",
            &["T8", "RightUpperLeg"],
            &[
                ("pelvis", &["Pelvis"]),
                ("spine", &["L3", "L5"]),
                ("chest", &["T8", "T12"]),
                ("neck", &["Neck"]),
                ("head", &["Head"]),
                ("left_clavicle", &["LeftShoulder"]),
                ("left_shoulder", &["LeftUpperArm"]),
                ("left_elbow", &["LeftForeArm"]),
                ("left_wrist", &["LeftHand"]),
                ("right_clavicle", &["RightShoulder"]),
                ("right_shoulder", &["RightUpperArm"]),
                ("right_elbow", &["RightForeArm"]),
                ("right_wrist", &["RightHand"]),
                ("left_hip", &["LeftUpperLeg"]),
                ("left_knee", &["LeftLowerLeg"]),
                ("left_ankle", &["LeftFoot"]),
                ("left_toe", &["LeftToe"]),
                ("right_hip", &["RightUpperLeg"]),
                ("right_knee", &["RightLowerLeg"]),
                ("right_ankle", &["RightFoot"]),
                ("right_toe", &["RightToe"]),
            ],
        ),
        // SMPL / SMPL-X body joints (`left_foot` is the ball of the foot, `left_collar` the
        // clavicle).
        RigProfile::table(
            "smpl",
            &["left_collar", "spine1"],
            &[
                ("pelvis", &["pelvis"]),
                ("spine", &["spine1"]),
                ("chest", &["spine3", "spine2"]),
                ("neck", &["neck"]),
                ("head", &["head"]),
                ("left_clavicle", &["left_collar"]),
                ("left_shoulder", &["left_shoulder"]),
                ("left_elbow", &["left_elbow"]),
                ("left_wrist", &["left_wrist"]),
                ("right_clavicle", &["right_collar"]),
                ("right_shoulder", &["right_shoulder"]),
                ("right_elbow", &["right_elbow"]),
                ("right_wrist", &["right_wrist"]),
                ("left_hip", &["left_hip"]),
                ("left_knee", &["left_knee"]),
                ("left_ankle", &["left_ankle"]),
                ("left_toe", &["left_foot"]),
                ("right_hip", &["right_hip"]),
                ("right_knee", &["right_knee"]),
                ("right_ankle", &["right_ankle"]),
                ("right_toe", &["right_foot"]),
            ],
        ),
        // Xsens MVN's own BVH export (`Chest`..`Chest4`, `LeftCollar`, `LeftHip`).
        RigProfile::table(
            "xsens-mvn-bvh",
            &["LeftCollar", "Chest2"],
            &[
                ("pelvis", &["Hips"]),
                ("spine", &["Chest"]),
                ("chest", &["Chest3", "Chest2"]),
                ("neck", &["Neck"]),
                ("head", &["Head"]),
                ("left_clavicle", &["LeftCollar"]),
                ("left_shoulder", &["LeftShoulder"]),
                ("left_elbow", &["LeftElbow"]),
                ("left_wrist", &["LeftWrist"]),
                ("right_clavicle", &["RightCollar"]),
                ("right_shoulder", &["RightShoulder"]),
                ("right_elbow", &["RightElbow"]),
                ("right_wrist", &["RightWrist"]),
                ("left_hip", &["LeftHip"]),
                ("left_knee", &["LeftKnee"]),
                ("left_ankle", &["LeftAnkle"]),
                ("left_toe", &["LeftToe"]),
                ("right_hip", &["RightHip"]),
                ("right_knee", &["RightKnee"]),
                ("right_ankle", &["RightAnkle"]),
                ("right_toe", &["RightToe"]),
            ],
        ),
        // SMPL joints as SMPL-to-BVH tools name them (`L_Hip`, `L_Collar`).
        RigProfile::table(
            "smpl-bvh",
            &["L_Collar", "Spine1"],
            &[
                ("pelvis", &["Pelvis"]),
                ("spine", &["Spine1"]),
                ("chest", &["Spine3", "Spine2"]),
                ("neck", &["Neck"]),
                ("head", &["Head"]),
                ("left_clavicle", &["L_Collar"]),
                ("left_shoulder", &["L_Shoulder"]),
                ("left_elbow", &["L_Elbow"]),
                ("left_wrist", &["L_Wrist"]),
                ("right_clavicle", &["R_Collar"]),
                ("right_shoulder", &["R_Shoulder"]),
                ("right_elbow", &["R_Elbow"]),
                ("right_wrist", &["R_Wrist"]),
                ("left_hip", &["L_Hip"]),
                ("left_knee", &["L_Knee"]),
                ("left_ankle", &["L_Ankle"]),
                ("left_toe", &["L_Foot"]),
                ("right_hip", &["R_Hip"]),
                ("right_knee", &["R_Knee"]),
                ("right_ankle", &["R_Ankle"]),
                ("right_toe", &["R_Foot"]),
            ],
        ),
        // Mixamo, HumanIK and MotionBuilder (`LeftUpLeg`, often under a `mixamorig:` namespace).
        RigProfile::table(
            "mixamo",
            &["LeftUpLeg"],
            &[
                ("pelvis", &["Hips"]),
                ("spine", &["Spine"]),
                ("chest", &["Spine2", "Spine1"]),
                ("neck", &["Neck"]),
                ("head", &["Head"]),
                ("left_clavicle", &["LeftShoulder"]),
                ("left_shoulder", &["LeftArm"]),
                ("left_elbow", &["LeftForeArm"]),
                ("left_wrist", &["LeftHand"]),
                ("right_clavicle", &["RightShoulder"]),
                ("right_shoulder", &["RightArm"]),
                ("right_elbow", &["RightForeArm"]),
                ("right_wrist", &["RightHand"]),
                ("left_hip", &["LeftUpLeg"]),
                ("left_knee", &["LeftLeg"]),
                ("left_ankle", &["LeftFoot"]),
                ("left_toe", &["LeftToeBase", "LeftToe"]),
                ("right_hip", &["RightUpLeg"]),
                ("right_knee", &["RightLeg"]),
                ("right_ankle", &["RightFoot"]),
                ("right_toe", &["RightToeBase", "RightToe"]),
            ],
        ),
    ]
}

/// The built-in rig that fits `labels` most specifically: the most `requires` names (a rig's
/// own landmarks, such as CMU's `LHipJoint`, outrank names many rigs share), then the most
/// canonical joints mapped; ties go to the earlier.
pub fn detect(labels: &[String]) -> Option<RigMatch> {
    detect_for(labels, true)
}

/// [`detect`]; `bone_ends` says the points are bone ends (ASF/AMC), the only reading the
/// `cmu-asf` rig fits: a BVH with ASF bone names places its joints at bone *starts*.
pub fn detect_for(labels: &[String], bone_ends: bool) -> Option<RigMatch> {
    let mut best: Option<((usize, usize), RigMatch)> = None;
    for rig in builtin() {
        if rig.name == "cmu-asf" && !bone_ends {
            continue;
        }
        if let Some(m) = rig.resolve(labels) {
            let score = (rig.requires.len(), m.joints.len());
            if best.as_ref().is_none_or(|(b, _)| score > *b) {
                best = Some((score, m));
            }
        }
    }
    best.map(|(_, m)| m)
}

/// The take with its rig's joints renamed onto the canonical humanoid, in [`CANONICAL`] order;
/// joints the rig has beyond those are left out.
pub fn canonicalise(take: &Take, m: &RigMatch) -> Take {
    let (n, p) = (take.frames(), take.points());
    let k = m.joints.len();
    let mut positions_mm = Vec::with_capacity(n * k * 3);
    let mut missing = Vec::with_capacity(n * k);
    for f in 0..n {
        for &(_, i) in &m.joints {
            let s = (f * p + i) * 3;
            positions_mm.extend_from_slice(&take.positions_mm[s..s + 3]);
            missing.push(take.missing[f * p + i]);
        }
    }
    Take {
        name: take.name.clone(),
        fps: take.fps,
        labels: m.joints.iter().map(|(c, _)| c.to_string()).collect(),
        positions_mm,
        missing,
    }
}

/// Bones between canonical joints: each to its nearest ancestor among `labels`.
pub fn canonical_bones(labels: &[String]) -> Vec<[String; 2]> {
    let has = |l: &str| labels.iter().any(|x| x == l);
    let mut out = Vec::new();
    for l in labels {
        let mut p = parent(l);
        while let Some(q) = p {
            if has(q) {
                out.push([q.to_string(), l.clone()]);
                break;
            }
            p = parent(q);
        }
    }
    out
}

/// The profile of a canonical label set (every label canonical, the required joints there).
pub fn canonical_body(labels: &[String]) -> Option<BodyProfile> {
    if labels.is_empty() || !labels.iter().all(|l| is_canonical(l)) {
        return None;
    }
    if !REQUIRED.iter().all(|r| labels.iter().any(|l| l == r)) {
        return None;
    }
    let pairs = labels
        .iter()
        .filter_map(|l| {
            let rest = l.strip_prefix("left_")?;
            let r = format!("right_{rest}");
            labels.contains(&r).then(|| [l.clone(), r])
        })
        .collect();
    Some(BodyProfile {
        name: "canonical-humanoid".into(),
        kind: ProfileKind::Skeleton,
        pelvis: Pelvis::Joint {
            root: "pelvis".into(),
            left: "left_hip".into(),
            right: "right_hip".into(),
        },
        pairs,
        bones: canonical_bones(labels),
    })
}

/// A skeleton kept under its rig's own names (`--profile raw`): the CMU rigs mocapdb read before
/// profiles, so that models trained that way still load.
pub struct RawRig {
    /// The profile's name (`cmu-bvh-raw`, `cmu-asf-raw`).
    pub name: &'static str,
    /// The rig's root joint.
    pub root: &'static str,
    /// The rig's left hip joint.
    pub left: &'static str,
    /// The rig's right hip joint.
    pub right: &'static str,
}

/// The CMU BVH and ASF rigs that may be kept under their own names.
pub const RAW_RIGS: [RawRig; 2] = [
    RawRig {
        name: "cmu-bvh-raw",
        root: "Hips",
        left: "LeftUpLeg",
        right: "RightUpLeg",
    },
    RawRig {
        name: "cmu-asf-raw",
        root: "root",
        left: "lhipjoint",
        right: "rhipjoint",
    },
];

impl RawRig {
    /// The profile of `labels` under this rig's names, when its root and hips are among them.
    pub fn body(&self, labels: &[String]) -> Option<BodyProfile> {
        let has = |l: &str| labels.iter().any(|x| x == l);
        if !(has(self.root) && has(self.left) && has(self.right)) {
            return None;
        }
        let bones = crate::skeleton::table_bones(labels);
        Some(BodyProfile {
            name: self.name.into(),
            kind: ProfileKind::Skeleton,
            pelvis: Pelvis::Joint {
                root: self.root.into(),
                left: self.left.into(),
                right: self.right.into(),
            },
            pairs: super::pairs_by_name(labels),
            bones,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn names_match_across_namespaces_case_and_separators() {
        assert_eq!(normalise_name("mixamorig:LeftUpLeg"), "leftupleg");
        assert_eq!(normalise_name("Left_Up-Leg"), "leftupleg");
    }

    #[test]
    fn every_builtin_maps_only_canonical_joints_once() {
        for rig in builtin() {
            let mut seen = std::collections::HashSet::new();
            for (c, names) in &rig.joints {
                assert!(is_canonical(c), "{}: {c}", rig.name);
                assert!(seen.insert(c.clone()), "{}: {c} twice", rig.name);
                assert!(!names.is_empty());
            }
            for r in REQUIRED {
                assert!(seen.contains(r), "{} lacks {r}", rig.name);
            }
        }
    }

    #[test]
    fn a_mixamo_rig_is_told_from_the_cmu_bvh_rig() {
        let mixamo = labels(&[
            "mixamorig:Hips",
            "mixamorig:Spine",
            "mixamorig:Spine1",
            "mixamorig:Spine2",
            "mixamorig:Neck",
            "mixamorig:Head",
            "mixamorig:LeftUpLeg",
            "mixamorig:LeftLeg",
            "mixamorig:RightUpLeg",
            "mixamorig:RightLeg",
        ]);
        let m = detect(&mixamo).unwrap();
        assert_eq!(m.profile, "mixamo");
        assert!(m.joints.contains(&("chest", 3)), "{m:?}");
        let cmu = labels(&[
            "Hips",
            "LHipJoint",
            "LeftUpLeg",
            "RHipJoint",
            "RightUpLeg",
            "LowerBack",
            "Spine",
            "Spine1",
            "Neck",
            "Neck1",
        ]);
        let m = detect(&cmu).unwrap();
        assert_eq!(m.profile, "cmu-bvh");
        assert!(m.joints.contains(&("neck", 9)), "{m:?}");
        assert!(m.lacking.contains(&"left_clavicle"));
    }

    #[test]
    fn xsens_and_smpl_bvh_exports_are_told_apart_from_the_other_rigs() {
        let xs = labels(&[
            "Hips",
            "Chest",
            "Chest2",
            "Chest3",
            "Chest4",
            "Neck",
            "Head",
            "LeftCollar",
            "LeftShoulder",
            "LeftElbow",
            "LeftWrist",
            "RightCollar",
            "RightShoulder",
            "LeftHip",
            "LeftKnee",
            "LeftAnkle",
            "LeftToe",
            "RightHip",
            "RightKnee",
        ]);
        let m = detect(&xs).unwrap();
        assert_eq!(m.profile, "xsens-mvn-bvh");
        assert!(m.joints.contains(&("left_shoulder", 8)), "{m:?}");
        let smpl = labels(&[
            "Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle",
            "R_Ankle", "Spine3", "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head",
        ]);
        let m = detect(&smpl).unwrap();
        assert_eq!(m.profile, "smpl-bvh");
        assert!(m.joints.contains(&("left_toe", 10)), "{m:?}");
    }

    #[test]
    fn a_bvh_with_asf_bone_names_is_not_read_as_bone_ends() {
        let asf = labels(&[
            "root",
            "lhipjoint",
            "lfemur",
            "ltibia",
            "rhipjoint",
            "rfemur",
            "rtibia",
            "lowerback",
        ]);
        assert_eq!(detect_for(&asf, true).unwrap().profile, "cmu-asf");
        assert!(detect_for(&asf, false).is_none());
    }

    #[test]
    fn canonical_bones_skip_joints_a_rig_lacks() {
        let l = labels(&["pelvis", "chest", "left_hip", "right_hip", "left_shoulder"]);
        let b = canonical_bones(&l);
        assert!(b.contains(&["pelvis".into(), "chest".into()]));
        assert!(b.contains(&["chest".into(), "left_shoulder".into()]));
        assert_eq!(b.len(), 4);
    }
}
