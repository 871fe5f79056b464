//! Profile files: a rig or a marker set that no built-in profile knows, described in TOML.
//!
//! A skeleton rig maps canonical joints (see [`super::skeleton::CANONICAL`]) to its own joint
//! names; a name may be a list of alternatives:
//!
//! ```toml
//! name = "studio-rig"
//! kind = "skeleton"
//! [joints]
//! pelvis = "Root_M"
//! left_hip = "Hip_L"
//! right_hip = "Hip_R"
//! left_knee = ["Knee_L", "KneePart1_L"]
//! ```
//!
//! A marker set names its pelvis markers and, optionally, its markers, pairs and bones:
//!
//! ```toml
//! name = "clinic-clusters"
//! kind = "markers"
//! pelvis_left = ["PV1", "PV4"]
//! pelvis_right = ["PV2", "PV3"]
//! markers = ["PV1", "PV2", "PV3", "PV4", "LTH1", "RTH1"]   # default: every label
//! pairs = [["LTH1", "RTH1"]]                               # default: by L/R prefixes
//! bones = [["PV1", "LTH1"]]                                # default: derived from the poses
//! ```
//!
//! Unknown keys, unknown canonical joints, two canonical joints on one rig joint, and a rig
//! without `pelvis`, `left_hip` and `right_hip` are errors that say so.

use super::markers::MarkerProfile;
use super::skeleton::{normalise_name, RigProfile, CANONICAL, REQUIRED};
use super::ProfileChoice;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Largest profile file read (a profile is a few hundred bytes).
pub const MAX_PROFILE_BYTES: u64 = 64 * 1024;

/// Why a profile could not be had from a `--profile` value or a profile file.
#[derive(Debug, thiserror::Error)]
pub enum ProfileFileError {
    /// The file could not be opened or read.
    #[error("profile {path}: {source}")]
    Io {
        /// The file's path, as given.
        path: String,
        /// The error reading it.
        #[source]
        source: std::io::Error,
    },
    /// The file is too large, not UTF-8, not valid TOML, or describes no usable profile
    /// (unknown keys or joints, a missing pelvis, two canonical joints on one rig joint...).
    #[error("profile {path}: {what}")]
    Invalid {
        /// The file's path, as given.
        path: String,
        /// What is wrong with it.
        what: String,
    },
    /// The value is neither a built-in profile's name nor a profile file (it neither ends in
    /// `.toml` nor exists).
    #[error("unknown profile {name:?}: expected a profile file (.toml) or one of {known}")]
    Unknown {
        /// The value given.
        name: String,
        /// The built-in profiles' names, comma-separated.
        known: String,
    },
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Names {
    One(String),
    Many(Vec<String>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    name: String,
    kind: String,
    #[serde(default)]
    joints: BTreeMap<String, Names>,
    #[serde(default)]
    requires: Vec<String>,
    #[serde(default)]
    markers: Vec<String>,
    #[serde(default)]
    pelvis_left: Vec<String>,
    #[serde(default)]
    pelvis_right: Vec<String>,
    #[serde(default)]
    pairs: Vec<[String; 2]>,
    #[serde(default)]
    bones: Vec<[String; 2]>,
}

/// Reads a profile TOML file (at most [`MAX_PROFILE_BYTES`]): a rig
/// ([`ProfileChoice::Rig`]) or a marker set ([`ProfileChoice::Markers`]).
pub fn load(path: &Path) -> Result<ProfileChoice, ProfileFileError> {
    let shown = path.display().to_string();
    let io = |source| ProfileFileError::Io {
        path: shown.clone(),
        source,
    };
    // Read at most one byte past the limit, whatever the file claims to be (`/dev/zero`).
    let mut bytes = Vec::new();
    {
        use std::io::Read;
        std::fs::File::open(path)
            .map_err(io)?
            .take(MAX_PROFILE_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
    }
    if bytes.len() as u64 > MAX_PROFILE_BYTES {
        return Err(ProfileFileError::Invalid {
            path: shown,
            what: format!("more than the {MAX_PROFILE_BYTES} bytes a profile may have"),
        });
    }
    let text = String::from_utf8(bytes).map_err(|_| ProfileFileError::Invalid {
        path: shown.clone(),
        what: "not UTF-8 text".into(),
    })?;
    parse(&shown, &text)
}

/// Parses a profile file's text; `path` is for messages.
pub fn parse(path: &str, text: &str) -> Result<ProfileChoice, ProfileFileError> {
    let invalid = |what: String| ProfileFileError::Invalid {
        path: path.to_string(),
        what,
    };
    let raw: Raw = toml::from_str(text).map_err(|e| invalid(e.message().to_string()))?;
    if raw.name.trim().is_empty() {
        return Err(invalid("`name` is empty".into()));
    }
    match raw.kind.as_str() {
        "skeleton" => {
            for (k, v) in [
                ("markers", raw.markers.is_empty()),
                ("pelvis_left", raw.pelvis_left.is_empty()),
                ("pelvis_right", raw.pelvis_right.is_empty()),
                ("pairs", raw.pairs.is_empty()),
                ("bones", raw.bones.is_empty()),
            ] {
                if !v {
                    return Err(invalid(format!(
                        "`{k}` is for kind = \"markers\"; a skeleton maps [joints]"
                    )));
                }
            }
            let mut joints = Vec::new();
            // Rig name (normalised) -> the canonical joint that took it.
            let mut owner: BTreeMap<String, String> = BTreeMap::new();
            for (c, names) in raw.joints {
                if !CANONICAL.contains(&c.as_str()) {
                    return Err(invalid(format!(
                        "[joints] {c:?} is not a canonical joint (expected one of {})",
                        CANONICAL.join(" ")
                    )));
                }
                let names = match names {
                    Names::One(n) => vec![n],
                    Names::Many(v) => v,
                };
                if names.is_empty() || names.iter().any(|n| n.trim().is_empty()) {
                    return Err(invalid(format!("[joints] {c}: an empty joint name")));
                }
                for n in &names {
                    if let Some(prev) = owner
                        .insert(normalise_name(n), c.clone())
                        .filter(|p| *p != c)
                    {
                        return Err(invalid(format!(
                            "[joints] maps two joints to one: {prev} and {c} are both {n:?}"
                        )));
                    }
                }
                joints.push((c, names));
            }
            let lacking: Vec<&str> = REQUIRED
                .iter()
                .filter(|r| !joints.iter().any(|(c, _)| c == *r))
                .copied()
                .collect();
            if !lacking.is_empty() {
                return Err(invalid(format!(
                    "a rig with no pelvis: [joints] must map {} (the root and the heading)",
                    lacking.join(", ")
                )));
            }
            Ok(ProfileChoice::Rig(RigProfile {
                name: raw.name,
                joints,
                requires: raw.requires,
            }))
        }
        "markers" => {
            if !raw.joints.is_empty() {
                return Err(invalid("[joints] is for kind = \"skeleton\"".into()));
            }
            if raw.pelvis_left.is_empty() || raw.pelvis_right.is_empty() {
                return Err(invalid(
                    "a marker set with no pelvis: pelvis_left and pelvis_right must each name at least one marker".into(),
                ));
            }
            let mut seen = std::collections::HashSet::new();
            for m in &raw.markers {
                if !seen.insert(m) {
                    return Err(invalid(format!("marker {m:?} listed twice")));
                }
            }
            if !raw.markers.is_empty() {
                let known = |l: &String| raw.markers.contains(l);
                for m in raw.pelvis_left.iter().chain(&raw.pelvis_right) {
                    if !known(m) {
                        return Err(invalid(format!("pelvis marker {m:?} is not in `markers`")));
                    }
                }
                for [a, b] in raw.pairs.iter().chain(&raw.bones) {
                    for x in [a, b] {
                        if !known(x) {
                            return Err(invalid(format!(
                                "{x:?} (in pairs or bones) is not in `markers`"
                            )));
                        }
                    }
                }
            }
            let mut paired = std::collections::HashSet::new();
            for [a, b] in &raw.pairs {
                if a == b || !paired.insert(a) || !paired.insert(b) {
                    return Err(invalid(format!(
                        "pair [{a:?}, {b:?}]: a marker has one counterpart"
                    )));
                }
            }
            let exclusive = !raw.markers.is_empty();
            Ok(ProfileChoice::Markers(MarkerProfile {
                name: raw.name,
                markers: raw.markers,
                pelvis_left: raw.pelvis_left,
                pelvis_right: raw.pelvis_right,
                pairs: raw.pairs,
                exclusive,
                bones: raw.bones,
                derived: Vec::new(),
            }))
        }
        other => Err(invalid(format!(
            "kind = {other:?}: expected \"skeleton\" or \"markers\""
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        parse("p.toml", text).unwrap_err().to_string()
    }

    #[test]
    fn a_rig_file_maps_names_and_alternatives() {
        let p = parse(
            "p.toml",
            "name = \"r\"\nkind = \"skeleton\"\n[joints]\npelvis = \"Root\"\nleft_hip = [\"HipL\", \"Hip_L\"]\nright_hip = \"HipR\"\n",
        )
        .unwrap();
        let ProfileChoice::Rig(r) = p else { panic!() };
        let labels: Vec<String> = ["Root", "Hip_L", "HipR"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let m = r.resolve(&labels).unwrap();
        assert_eq!(
            m.joints,
            vec![("pelvis", 0), ("left_hip", 1), ("right_hip", 2)]
        );
    }

    #[test]
    fn bad_profiles_say_what_is_wrong() {
        assert!(err("name = \"r\"\nkind = \"skeleton\"\n[joints]\npelvis = \"A\"\nleft_hip = \"A\"\nright_hip = \"B\"").contains("maps two joints to one"));
        assert!(err(
            "name = \"r\"\nkind = \"skeleton\"\n[joints]\nleft_hip = \"A\"\nright_hip = \"B\""
        )
        .contains("no pelvis"));
        assert!(
            err("name = \"r\"\nkind = \"skeleton\"\n[joints]\nelbow = \"A\"")
                .contains("not a canonical joint")
        );
        assert!(err("name = \"r\"\nkind = \"skeleton\"\nwhat = 1").contains("unknown field"));
        assert!(
            err("name = \"r\"\nkind = \"markers\"\npelvis_left = []\npelvis_right = [\"B\"]")
                .contains("no pelvis")
        );
        assert!(err("name = \"r\"\nkind = \"bones\"").contains("expected \"skeleton\""));
        assert!(err("name = = 1").contains("p.toml"));
    }
}
