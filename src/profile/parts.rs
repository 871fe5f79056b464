//! The parts of a body a search may compare alone (`parts` on `POST /v1/search`): arms, legs,
//! each of them by side, torso and head.
//!
//! The principal function is [`parts`]: a body's labels grouped by part. The side of a point is
//! its side in the profile's left/right pairs (a point with no counterpart is on neither side,
//! so it is torso or head); its limb comes from its name, by the words skeleton rigs and marker
//! sets use (`left_elbow`, `LELB`, `LFRM`, `LowerArm_L`...). That covers the canonical humanoid
//! and the built-in marker sets; a point whose name says nothing is torso, which keeps every
//! point in exactly one of `torso`, `head`, `left_arm`, `right_arm`, `left_leg`, `right_leg`.

use super::BodyProfile;

/// Every part name a search may ask for, in the order they are listed.
pub const PART_NAMES: [&str; 8] = [
    "arms",
    "legs",
    "left_arm",
    "right_arm",
    "left_leg",
    "right_leg",
    "torso",
    "head",
];

/// Parts whose motion carries the body: a search of one of them also compares the turn and the
/// travel (the motion channels), which the others leave out (a wave is a wave while walking).
pub const PART_CARRIES_BODY: [&str; 3] = ["legs", "left_leg", "right_leg"];

/// Name fragments of head points (checked first).
const HEAD: [&str; 3] = ["HEAD", "HD", "NECK"];
/// Name fragments of pelvis markers: torso although they come in pairs.
const PELVIS: [&str; 4] = ["WT", "ASI", "PSI", "PELV"];
/// Name fragments of arm points (paired points only).
const ARM: [&str; 10] = [
    "SHO", "CLAV", "UPA", "ARM", "ELB", "FRM", "WR", "FIN", "HAND", "THUMB",
];
/// Name fragments of leg points (paired points only).
const LEG: [&str; 11] = [
    "HIP", "THI", "KNE", "SHN", "TIB", "ANK", "HEE", "TOE", "MT", "FOOT", "LEG",
];

/// The point's limb: `head`, `arm`, `leg` or `torso`.
fn limb(label: &str, paired: bool) -> &'static str {
    let up = label.rsplit(':').next().unwrap_or(label).to_uppercase();
    let has = |words: &[&str]| words.iter().any(|w| up.contains(w));
    if has(&HEAD) {
        "head"
    } else if !paired || has(&PELVIS) {
        "torso"
    } else if has(&ARM) {
        "arm"
    } else if has(&LEG) {
        "leg"
    } else {
        "torso"
    }
}

/// `labels` (a model's, in its order) grouped by part: `(part, indices into labels)`, in
/// [`PART_NAMES`] order, parts with no point left out.
pub fn parts(body: &BodyProfile, labels: &[String]) -> Vec<(&'static str, Vec<usize>)> {
    let side = |l: &str| {
        body.pairs.iter().find_map(|[a, b]| {
            if a == l {
                Some("left")
            } else if b == l {
                Some("right")
            } else {
                None
            }
        })
    };
    let mut out: Vec<(&'static str, Vec<usize>)> =
        PART_NAMES.iter().map(|&p| (p, Vec::new())).collect();
    for (i, l) in labels.iter().enumerate() {
        let s = side(l);
        let part = match (limb(l, s.is_some()), s) {
            ("arm", Some("left")) => ["arms", "left_arm"].as_slice(),
            ("arm", _) => &["arms", "right_arm"],
            ("leg", Some("left")) => &["legs", "left_leg"],
            ("leg", _) => &["legs", "right_leg"],
            ("head", _) => &["head"],
            _ => &["torso"],
        };
        for p in part {
            if let Some(g) = out.iter_mut().find(|g| g.0 == *p) {
                g.1.push(i);
            }
        }
    }
    out.retain(|g| !g.1.is_empty());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::skeleton::CANONICAL;

    fn names(body: &BodyProfile, labels: &[String], part: &str) -> Vec<String> {
        parts(body, labels)
            .into_iter()
            .find(|g| g.0 == part)
            .map(|g| g.1.iter().map(|&i| labels[i].clone()).collect())
            .unwrap_or_default()
    }

    #[test]
    fn the_canonical_humanoid_splits_into_limbs_by_side() {
        let labels: Vec<String> = CANONICAL.iter().map(|s| s.to_string()).collect();
        let body = BodyProfile::detect(&labels).unwrap();
        assert_eq!(
            names(&body, &labels, "left_arm"),
            ["left_clavicle", "left_shoulder", "left_elbow", "left_wrist"]
        );
        assert_eq!(
            names(&body, &labels, "right_leg"),
            ["right_hip", "right_knee", "right_ankle", "right_toe"]
        );
        assert_eq!(names(&body, &labels, "torso"), ["pelvis", "spine", "chest"]);
        assert_eq!(names(&body, &labels, "head"), ["neck", "head"]);
        assert_eq!(names(&body, &labels, "arms").len(), 8);
        // Every point is in exactly one of the six base parts.
        let base = [
            "torso",
            "head",
            "left_arm",
            "right_arm",
            "left_leg",
            "right_leg",
        ];
        let n: usize = base.iter().map(|p| names(&body, &labels, p).len()).sum();
        assert_eq!(n, labels.len());
    }

    #[test]
    fn a_marker_set_splits_by_its_pairs_and_names() {
        let labels: Vec<String> = "LFHD RFHD C7 CLAV LSHO LELB LWRA LFIN RSHO RELB RWRA RFIN LFWT RFWT LKNE LANK LTOE RKNE RANK RTOE"
            .split(' ')
            .map(String::from)
            .collect();
        let body = BodyProfile {
            name: "test".into(),
            kind: crate::profile::ProfileKind::Markers,
            pelvis: crate::profile::Pelvis::Markers {
                left: vec!["LFWT".into()],
                right: vec!["RFWT".into()],
            },
            pairs: crate::profile::pairs_by_name(&labels),
            bones: Vec::new(),
        };
        assert_eq!(
            names(&body, &labels, "left_arm"),
            ["LSHO", "LELB", "LWRA", "LFIN"]
        );
        assert_eq!(names(&body, &labels, "right_leg"), ["RKNE", "RANK", "RTOE"]);
        assert_eq!(
            names(&body, &labels, "torso"),
            ["C7", "CLAV", "LFWT", "RFWT"]
        );
        assert_eq!(names(&body, &labels, "head"), ["LFHD", "RFHD"]);
    }
}
