//! Optical marker sets. The principal type is [`MarkerProfile`]: a set's markers, its pelvis,
//! its left/right pairs, its bones, and markers it can derive from others.
//!
//! Built in: the CMU/HDM05 Vicon set (pelvis `LFWT RFWT LBWT RBWT`) and Vicon Plug-in Gait
//! (pelvis `LASI RASI` with `LPSI RPSI` or `SACR`). Plug-in Gait's two pelvis variants are one
//! profile: the root is the midpoint of the ASIS markers, the heading `LASI` to `RASI`, and
//! `SACR` is derived as the midpoint of `LPSI` and `RPSI` where a file has those instead (as
//! Plug-in Gait itself defines it), so takes of both variants go into one model.

use super::{pairs_by_name, BodyProfile, Pelvis, ProfileKind};
use crate::take::Take;

/// The 41 markers of the CMU Vicon set, in the canonical order of `05_13.c3d`.
pub const CMU_MARKERS: [&str; 41] = [
    "LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAC", "LSHO", "LUPA", "LELB",
    "LFRM", "LWRA", "LWRB", "LFIN", "RSHO", "RUPA", "RELB", "RFRM", "RWRA", "RWRB", "RFIN", "LFWT",
    "RFWT", "LBWT", "RBWT", "LTHI", "LKNE", "LSHN", "LANK", "LHEE", "LTOE", "LMT5", "RTHI", "RKNE",
    "RSHN", "RANK", "RHEE", "RTOE", "RMT5",
];

/// An optical marker set: what its labels mean as a body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MarkerProfile {
    /// The set's name: `cmu-41`, `plug-in-gait`, `asis-pelvis` (detected), or a profile file's
    /// `name`.
    pub name: String,
    /// The set's markers, in model order; empty: every label of the take.
    pub markers: Vec<String>,
    /// The left pelvis markers: with the right ones, the root and the heading.
    pub pelvis_left: Vec<String>,
    /// The right pelvis markers.
    pub pelvis_right: Vec<String>,
    /// Explicit left/right pairs; empty: by name (`L`/`R` prefixes and the like).
    pub pairs: Vec<[String; 2]>,
    /// Bones to draw, by label; empty: the viewer derives them from the poses.
    pub bones: Vec<[String; 2]>,
    /// `(marker, sources)`: where a take lacks `marker` but has every source, the marker is
    /// their mean (missing where any source is).
    pub derived: Vec<(String, Vec<String>)>,
    /// Only `markers` are markers: a take's other points (Plug-in Gait's angles, forces and
    /// segment axes) are never modelled by default. When false, the set is modelled only when a
    /// take has all of it, and otherwise every label is (CMU files with extra markers).
    pub exclusive: bool,
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn pairs(v: &[(&str, &str)]) -> Vec<[String; 2]> {
    v.iter()
        .map(|(a, b)| [a.to_string(), b.to_string()])
        .collect()
}

/// Plug-in Gait's full-body markers (lower-body files have a subset).
const PIG_MARKERS: [&str; 38] = [
    "LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAK", "LSHO", "LUPA", "LELB",
    "LFRM", "LWRA", "LWRB", "LFIN", "RSHO", "RUPA", "RELB", "RFRM", "RWRA", "RWRB", "RFIN", "LASI",
    "RASI", "SACR", "LTHI", "LKNE", "LTIB", "LANK", "LHEE", "LTOE", "RTHI", "RKNE", "RTIB", "RANK",
    "RHEE", "RTOE",
];

const PIG_BONES: [(&str, &str); 41] = [
    ("LFHD", "RFHD"),
    ("RFHD", "RBHD"),
    ("RBHD", "LBHD"),
    ("LBHD", "LFHD"),
    ("LBHD", "C7"),
    ("RBHD", "C7"),
    ("C7", "T10"),
    ("T10", "RBAK"),
    ("C7", "CLAV"),
    ("CLAV", "STRN"),
    ("CLAV", "LSHO"),
    ("CLAV", "RSHO"),
    ("LSHO", "LUPA"),
    ("LUPA", "LELB"),
    ("LELB", "LFRM"),
    ("LFRM", "LWRA"),
    ("LWRA", "LWRB"),
    ("LWRA", "LFIN"),
    ("RSHO", "RUPA"),
    ("RUPA", "RELB"),
    ("RELB", "RFRM"),
    ("RFRM", "RWRA"),
    ("RWRA", "RWRB"),
    ("RWRA", "RFIN"),
    ("T10", "SACR"),
    ("STRN", "LASI"),
    ("LASI", "RASI"),
    ("RASI", "SACR"),
    ("SACR", "LASI"),
    ("LASI", "LTHI"),
    ("LTHI", "LKNE"),
    ("LKNE", "LTIB"),
    ("LTIB", "LANK"),
    ("LANK", "LHEE"),
    ("LANK", "LTOE"),
    ("RASI", "RTHI"),
    ("RTHI", "RKNE"),
    ("RKNE", "RTIB"),
    ("RTIB", "RANK"),
    ("RANK", "RHEE"),
    ("RANK", "RTOE"),
];

/// The built-in marker sets, in detection order.
pub fn builtin() -> Vec<MarkerProfile> {
    vec![
        MarkerProfile {
            name: "cmu-41".into(),
            markers: strings(&CMU_MARKERS),
            pelvis_left: strings(&["LFWT", "LBWT"]),
            pelvis_right: strings(&["RFWT", "RBWT"]),
            pairs: Vec::new(),
            bones: crate::skeleton::CMU41
                .iter()
                .map(|(a, b)| [a.to_string(), b.to_string()])
                .collect(),
            derived: Vec::new(),
            exclusive: false,
        },
        MarkerProfile {
            name: "plug-in-gait".into(),
            markers: strings(&PIG_MARKERS),
            pelvis_left: strings(&["LASI"]),
            pelvis_right: strings(&["RASI"]),
            pairs: Vec::new(),
            bones: pairs(&PIG_BONES),
            derived: vec![("SACR".into(), strings(&["LPSI", "RPSI"]))],
            exclusive: true,
        },
    ]
}

impl MarkerProfile {
    /// `labels` plus the markers this profile can derive from them.
    fn with_derived(&self, labels: &[String]) -> Vec<String> {
        let mut all = labels.to_vec();
        for (m, src) in &self.derived {
            if !all.contains(m) && src.iter().all(|s| labels.contains(s)) {
                all.push(m.clone());
            }
        }
        all
    }

    /// The pelvis markers are among `labels` (or derivable from them).
    pub fn matches(&self, labels: &[String]) -> bool {
        let all = self.with_derived(labels);
        self.pelvis_left
            .iter()
            .chain(&self.pelvis_right)
            .all(|m| all.contains(m))
    }

    /// The markers of `labels` to model (see [`MarkerProfile::exclusive`]), in the profile's
    /// order, derived ones included.
    pub fn present(&self, labels: &[String]) -> Vec<String> {
        let all = self.with_derived(labels);
        if self.markers.is_empty() {
            return all;
        }
        let have: Vec<String> = self
            .markers
            .iter()
            .filter(|m| all.contains(m))
            .cloned()
            .collect();
        if self.exclusive || have.len() == self.markers.len() {
            have
        } else {
            let mut seen = std::collections::HashSet::new();
            all.into_iter().filter(|l| seen.insert(l.clone())).collect()
        }
    }

    /// Adds the derived markers a take lacks (see [`MarkerProfile::derived`]).
    pub fn apply(&self, take: &Take) -> Take {
        let mut out = take.clone();
        for (m, src) in &self.derived {
            if out.point_index(m).is_some() {
                continue;
            }
            let Some(idx) = src
                .iter()
                .map(|s| out.point_index(s))
                .collect::<Option<Vec<_>>>()
            else {
                continue;
            };
            out = add_mean_point(&out, m, &idx);
        }
        out
    }

    /// The body profile of a model trained on `labels` with this marker set.
    pub fn body(&self, labels: &[String]) -> BodyProfile {
        let has = |l: &str| labels.iter().any(|x| x == l);
        let keep = |v: &[[String; 2]]| {
            v.iter()
                .filter(|[a, b]| has(a) && has(b))
                .cloned()
                .collect::<Vec<_>>()
        };
        let pairs = if self.pairs.is_empty() {
            pairs_by_name(labels)
        } else {
            keep(&self.pairs)
        };
        BodyProfile {
            name: self.name.clone(),
            kind: ProfileKind::Markers,
            pelvis: Pelvis::Markers {
                left: self.pelvis_left.clone(),
                right: self.pelvis_right.clone(),
            },
            pairs,
            bones: keep(&self.bones),
        }
    }
}

/// A new point `label`, the mean of the points `idx`, appended to every frame.
fn add_mean_point(take: &Take, label: &str, idx: &[usize]) -> Take {
    let (n, p) = (take.frames(), take.points());
    let mut positions_mm = Vec::with_capacity(n * (p + 1) * 3);
    let mut missing = Vec::with_capacity(n * (p + 1));
    for f in 0..n {
        positions_mm.extend_from_slice(&take.positions_mm[f * p * 3..(f + 1) * p * 3]);
        missing.extend_from_slice(&take.missing[f * p..(f + 1) * p]);
        let mut m = [0f32; 3];
        let mut gone = false;
        for &i in idx {
            gone |= take.missing[f * p + i];
            for (a, v) in m.iter_mut().enumerate() {
                *v += take.positions_mm[(f * p + i) * 3 + a] / idx.len() as f32;
            }
        }
        positions_mm.extend_from_slice(&m);
        missing.push(gone);
    }
    let mut labels = take.labels.clone();
    labels.push(label.to_string());
    Take {
        name: take.name.clone(),
        fps: take.fps,
        labels,
        positions_mm,
        missing,
    }
}

/// The built-in marker set whose pelvis `labels` has and which covers most of them; else, for
/// clinical sets under other spellings, [`asis_pelvis`].
pub fn detect(labels: &[String]) -> Option<MarkerProfile> {
    let mut best: Option<(usize, MarkerProfile)> = None;
    for m in builtin().into_iter().filter(|m| m.matches(labels)) {
        let n = m.present(labels).len();
        if best.as_ref().is_none_or(|(b, _)| n > *b) {
            best = Some((n, m));
        }
    }
    best.map(|(_, m)| m).or_else(|| asis_pelvis(labels))
}

/// A marker set with the anterior superior iliac spines under another spelling (`L_ASIS`,
/// `l asis`, `L.ASIS`, `Lasi`, `LeftASI`...): pelvis = the left and right ASIS, every label a
/// marker except computed outputs (`...Angles`, `...Force`, `...Moment`, `...Power`). Named
/// `asis-pelvis`.
pub fn asis_pelvis(labels: &[String]) -> Option<MarkerProfile> {
    let norm = |l: &str| -> String {
        l.rsplit(':')
            .next()
            .unwrap_or(l)
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .flat_map(|c| c.to_lowercase())
            .collect()
    };
    let side = |prefixes: &[&str]| {
        labels.iter().find(|l| {
            let n = norm(l);
            prefixes
                .iter()
                .any(|p| n == format!("{p}asi") || n == format!("{p}asis"))
        })
    };
    let left = side(&["l", "left", "pleft"])?.clone();
    let right = side(&["r", "right", "pright"])?.clone();
    let computed = |l: &str| {
        ["angles", "angle", "force", "moment", "power"]
            .iter()
            .any(|s| norm(l).ends_with(s))
    };
    let mut seen = std::collections::HashSet::new();
    let markers: Vec<String> = labels
        .iter()
        .filter(|l| !computed(l) && seen.insert(l.as_str()))
        .cloned()
        .collect();
    Some(MarkerProfile {
        name: "asis-pelvis".into(),
        markers,
        pelvis_left: vec![left],
        pelvis_right: vec![right],
        pairs: Vec::new(),
        bones: Vec::new(),
        derived: Vec::new(),
        exclusive: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn both_plug_in_gait_pelvis_variants_give_one_marker_set() {
        let psis = labels(&[
            "LASI",
            "RASI",
            "LPSI",
            "RPSI",
            "LKNE",
            "RKNE",
            "LKneeAngles",
        ]);
        let sacr = labels(&["LASI", "RASI", "SACR", "LKNE", "RKNE", "LHipPower"]);
        let a = detect(&psis).unwrap();
        let b = detect(&sacr).unwrap();
        assert_eq!(a.name, "plug-in-gait");
        assert_eq!(b.name, "plug-in-gait");
        assert_eq!(a.present(&psis), b.present(&sacr));
        assert_eq!(
            a.present(&psis),
            labels(&["LASI", "RASI", "SACR", "LKNE", "RKNE"])
        );
    }

    #[test]
    fn sacr_is_the_mean_of_the_psis_markers_and_missing_with_either() {
        let t = Take {
            name: "t".into(),
            fps: 100.0,
            labels: labels(&["LPSI", "RPSI"]),
            positions_mm: vec![
                0.0, 0.0, 0.0, 100.0, 20.0, 40.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0,
            ],
            missing: vec![false, false, true, false],
        };
        let pig = &builtin()[1];
        let out = pig.apply(&t);
        assert_eq!(out.labels, labels(&["LPSI", "RPSI", "SACR"]));
        assert_eq!(out.position(0, 2), [50.0, 10.0, 20.0]);
        assert!(!out.is_missing(0, 2) && out.is_missing(1, 2));
    }

    #[test]
    fn other_spellings_of_the_asis_give_the_pelvis() {
        for (l, r) in [
            ("L_ASIS", "R_ASIS"),
            ("l asis", "r asis"),
            ("L.ASIS", "R.ASIS"),
            ("Lasi", "Rasi"),
            ("pLeftASI", "pRightASI"),
        ] {
            let set = labels(&[l, "SACRUM", r, "LKneeAngles", "L_THIGH"]);
            let m = detect(&set).unwrap();
            assert_eq!(m.name, "asis-pelvis");
            assert_eq!(
                (m.pelvis_left[0].as_str(), m.pelvis_right[0].as_str()),
                (l, r)
            );
            assert_eq!(m.present(&set), labels(&[l, "SACRUM", r, "L_THIGH"]));
        }
        assert!(detect(&labels(&["LASIX", "RASI"])).is_none());
    }

    #[test]
    fn cmu_markers_are_detected_and_every_bone_names_a_marker() {
        for m in builtin() {
            for [a, b] in &m.bones {
                assert!(
                    m.markers.contains(a) && m.markers.contains(b),
                    "{}: {a}-{b}",
                    m.name
                );
            }
        }
        let cmu = labels(&CMU_MARKERS);
        assert_eq!(detect(&cmu).unwrap().name, "cmu-41");
    }
}
