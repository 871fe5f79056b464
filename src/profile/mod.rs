//! What a set of point labels means as a body: which points are the pelvis (root position and
//! heading), which are left/right pairs (for mirroring), and which to join as bones (for
//! drawing).
//!
//! The principal type is [`BodyProfile`]: a model records one, and normalisation, augmentation
//! and the viewer read it. It comes from one of two kinds of source profile:
//!
//! - [`skeleton::RigProfile`]: a skeleton rig (BVH, ASF/AMC, joint positions in JSON). Its joints
//!   are renamed onto one **canonical humanoid** ([`skeleton::CANONICAL`]), so takes of different
//!   rigs (CMU's BVH and AMC, a game studio's BVH, Mixamo...) go into one model and one index.
//! - [`markers::MarkerProfile`]: an optical marker set (C3D). Marker sets do not map onto each
//!   other, so labels stay the set's own; the profile names the pelvis markers, the pairs, the
//!   bones and the set's markers (so that a file's analysis channels, such as Plug-in Gait's
//!   `LKneeAngles`, are not taken for markers).
//!
//! Built-in profiles are detected from the labels; any other rig or marker set is described by a
//! small TOML file ([`file`](mod@file)).

pub mod file;
pub mod markers;
pub mod parts;
pub mod skeleton;

pub use parts::{parts, PART_CARRIES_BODY, PART_NAMES};

use serde::{Deserialize, Serialize};

/// The points that define the root and the heading of a pose.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Pelvis {
    /// Optical markers: root = midpoint of the means of the `left` and the `right` markers;
    /// left-to-right from the one mean to the other.
    Markers {
        /// Labels of the left pelvis markers.
        left: Vec<String>,
        /// Labels of the right pelvis markers.
        right: Vec<String>,
    },
    /// A skeleton: root = the `root` joint; left-to-right from the `left` hip to the `right`.
    Joint {
        /// Label of the root joint.
        root: String,
        /// Label of the left hip joint.
        left: String,
        /// Label of the right hip joint.
        right: String,
    },
}

impl Pelvis {
    /// Every label it names: left then right markers, or root, left and right joints.
    pub fn labels(&self) -> Vec<&str> {
        match self {
            Pelvis::Markers { left, right } => {
                left.iter().chain(right).map(|s| s.as_str()).collect()
            }
            Pelvis::Joint { root, left, right } => vec![root, left, right],
        }
    }
}

/// Whether the labels are skeleton joints or optical markers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProfileKind {
    /// Skeleton joints (BVH, ASF/AMC, joint positions in JSON).
    Skeleton,
    /// Optical markers (C3D).
    Markers,
}

/// A body's labels as the rest of mocapdb reads them (see the module doc).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BodyProfile {
    /// `canonical-humanoid`, `cmu-41`, `plug-in-gait`, a user profile's `name`, or `cmu-bvh-raw`
    /// / `cmu-asf-raw` for skeletons kept under their rig's names.
    pub name: String,
    /// Whether its labels are joints or markers.
    pub kind: ProfileKind,
    /// The points that define the root and heading.
    pub pelvis: Pelvis,
    /// Left/right counterparts, `[left, right]`.
    pub pairs: Vec<[String; 2]>,
    /// Bones to draw, by label. Empty: the viewer derives them from the poses.
    pub bones: Vec<[String; 2]>,
}

/// No built-in profile fits the labels: none finds its pelvis among them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot find a pelvis in the labels {labels}: tried the profiles {tried}; name the pelvis in a profile file (--profile FILE, see the README)")]
pub struct NoProfileError {
    /// The first 16 labels, space-separated (`...` after them when there are more).
    pub labels: String,
    /// Names of the profiles tried, comma-separated.
    pub tried: String,
}

/// The first labels, for messages.
pub(crate) fn shown(labels: &[String]) -> String {
    let mut s: Vec<&str> = labels.iter().take(16).map(String::as_str).collect();
    if labels.len() > 16 {
        s.push("...");
    }
    if s.is_empty() {
        "(none)".into()
    } else {
        s.join(" ")
    }
}

impl BodyProfile {
    /// The profile of a model's label set: the canonical humanoid, a built-in marker set, or a
    /// CMU skeleton under its rig's names (models trained with `--profile raw`).
    pub fn detect(labels: &[String]) -> Result<BodyProfile, NoProfileError> {
        if let Some(p) = skeleton::canonical_body(labels) {
            return Ok(p);
        }
        if let Some(mp) = markers::detect(labels) {
            return Ok(mp.body(labels));
        }
        for rig in skeleton::RAW_RIGS {
            if let Some(p) = rig.body(labels) {
                return Ok(p);
            }
        }
        let mut tried = vec!["canonical-humanoid".to_string()];
        tried.extend(markers::builtin().iter().map(|m| m.name.clone()));
        tried.push("asis-pelvis".into());
        tried.extend(skeleton::RAW_RIGS.iter().map(|r| r.name.to_string()));
        Err(NoProfileError {
            labels: shown(labels),
            tried: tried.join(", "),
        })
    }

    /// This profile restricted to `labels` (pairs and bones whose ends are both there); `None`
    /// when the pelvis is not among them.
    pub fn restrict(&self, labels: &[String]) -> Option<BodyProfile> {
        let has = |l: &str| labels.iter().any(|x| x == l);
        if !self.pelvis.labels().iter().all(|l| has(l)) {
            return None;
        }
        let keep = |v: &[[String; 2]]| {
            v.iter()
                .filter(|[a, b]| has(a) && has(b))
                .cloned()
                .collect::<Vec<_>>()
        };
        Some(BodyProfile {
            name: self.name.clone(),
            kind: self.kind,
            pelvis: self.pelvis.clone(),
            pairs: keep(&self.pairs),
            bones: keep(&self.bones),
        })
    }

    /// For each label, the index of its mirror counterpart (itself when it has none).
    pub fn mirror_map(&self, labels: &[String]) -> Vec<usize> {
        mirror_map(&self.pairs, labels)
    }
}

/// `take`'s mirror image: world X negated and each point's samples taken from its left/right
/// counterpart by `pairs` (points without one keep their own), so a left-hand wave becomes a
/// right-hand one. Named `<name>-mirrored`.
pub fn mirror_take(take: &crate::take::Take, pairs: &[[String; 2]]) -> crate::take::Take {
    let p = take.points();
    let source = mirror_map(pairs, &take.labels);
    let mut positions_mm = Vec::with_capacity(take.positions_mm.len());
    let mut missing = Vec::with_capacity(take.missing.len());
    for f in 0..take.frames() {
        for &src in &source {
            let a = (f * p + src) * 3;
            positions_mm.extend_from_slice(&[
                -take.positions_mm[a],
                take.positions_mm[a + 1],
                take.positions_mm[a + 2],
            ]);
            missing.push(take.missing[f * p + src]);
        }
    }
    crate::take::Take {
        name: format!("{}-mirrored", take.name),
        fps: take.fps,
        labels: take.labels.clone(),
        positions_mm,
        missing,
    }
}

/// For each label, the index of its counterpart under `pairs` (itself when it has none).
pub fn mirror_map(pairs: &[[String; 2]], labels: &[String]) -> Vec<usize> {
    let index = |l: &str| labels.iter().position(|x| x == l);
    (0..labels.len())
        .map(|i| {
            let l = &labels[i];
            pairs
                .iter()
                .find_map(|[a, b]| {
                    if a == l {
                        index(b)
                    } else if b == l {
                        index(a)
                    } else {
                        None
                    }
                })
                .unwrap_or(i)
        })
        .collect()
}

/// Left/right pairs by name among `labels`: `L`/`R`, `l`/`r`, `Left`/`Right`, `left_`/`right_`
/// prefixes and `_L`/`_R`, `_l`/`_r` suffixes; for labels no profile describes.
pub fn pairs_by_name(labels: &[String]) -> Vec<[String; 2]> {
    const PREFIX: [(&str, &str); 4] = [
        ("Left", "Right"),
        ("left_", "right_"),
        ("L", "R"),
        ("l", "r"),
    ];
    const SUFFIX: [(&str, &str); 2] = [("_L", "_R"), ("_l", "_r")];
    let mut out = Vec::new();
    for l in labels {
        let other = PREFIX
            .iter()
            .find_map(|(a, b)| l.strip_prefix(a).map(|rest| format!("{b}{rest}")))
            .filter(|o| labels.contains(o))
            .or_else(|| {
                SUFFIX
                    .iter()
                    .find_map(|(a, b)| l.strip_suffix(a).map(|rest| format!("{rest}{b}")))
                    .filter(|o| labels.contains(o))
            });
        if let Some(o) = other {
            let pair = [l.clone(), o];
            if !out.iter().any(|p: &[String; 2]| p[1] == pair[0]) {
                out.push(pair);
            }
        }
    }
    out
}

/// How the joint or marker names of a file are read, chosen by `--profile`, the config or an
/// upload's `profile` parameter.
#[derive(Debug, Clone, Default)]
pub enum ProfileChoice {
    /// Detect a built-in profile from the labels (the default).
    #[default]
    Auto,
    /// Keep a skeleton's own joint names (no canonical mapping), as mocapdb did before profiles.
    Raw,
    /// Map a skeleton's joints onto the canonical humanoid with this rig profile.
    Rig(skeleton::RigProfile),
    /// Read optical markers with this marker-set profile.
    Markers(markers::MarkerProfile),
}

impl ProfileChoice {
    /// `auto`, `raw` or the name of a built-in profile; never reads a file.
    pub fn builtin(s: &str) -> Option<ProfileChoice> {
        let s = s.trim();
        match s {
            "" | "auto" => return Some(ProfileChoice::Auto),
            "raw" => return Some(ProfileChoice::Raw),
            _ => {}
        }
        if let Some(r) = skeleton::builtin().into_iter().find(|r| r.name == s) {
            return Some(ProfileChoice::Rig(r));
        }
        markers::builtin()
            .into_iter()
            .find(|m| m.name == s)
            .map(ProfileChoice::Markers)
    }

    /// `auto`, `raw`, the name of a built-in profile, or the path of a profile TOML file.
    pub fn parse(s: &str) -> Result<ProfileChoice, file::ProfileFileError> {
        let s = s.trim();
        if let Some(c) = Self::builtin(s) {
            return Ok(c);
        }
        let path = std::path::Path::new(s);
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
            || path.exists()
        {
            return file::load(path);
        }
        Err(file::ProfileFileError::Unknown {
            name: s.to_string(),
            known: builtin_names().join(", "),
        })
    }

    /// `auto`, `raw` or the profile's name: what [`ProfileChoice::builtin`] reads back for a
    /// built-in one.
    pub fn name(&self) -> String {
        match self {
            ProfileChoice::Auto => "auto".into(),
            ProfileChoice::Raw => "raw".into(),
            ProfileChoice::Rig(r) => r.name.clone(),
            ProfileChoice::Markers(m) => m.name.clone(),
        }
    }
}

/// Names `--profile` accepts besides a file: `auto`, `raw` and every built-in profile.
pub fn builtin_names() -> Vec<String> {
    let mut v = vec!["auto".to_string(), "raw".to_string()];
    v.extend(skeleton::builtin().into_iter().map(|r| r.name));
    v.extend(markers::builtin().into_iter().map(|m| m.name));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn pairs_by_name_finds_every_convention_once() {
        let l = labels(&[
            "LKNE",
            "RKNE",
            "LeftArm",
            "RightArm",
            "Hand_L",
            "Hand_R",
            "C7",
            "left_hip",
            "right_hip",
        ]);
        let p = pairs_by_name(&l);
        assert_eq!(p.len(), 4, "{p:?}");
        let m = mirror_map(&p, &l);
        assert_eq!(m, vec![1, 0, 3, 2, 5, 4, 6, 8, 7]);
    }
}
