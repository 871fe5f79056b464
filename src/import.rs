//! A motion file, or an upload's bytes, to a take mocapdb can model: the format's parser, the
//! length unit, and the profile that reads the labels.
//!
//! The principal function is [`apply_profile`], which every door calls after parsing (the CLI
//! through [`load`], the service through [`parse_bytes`] and [`parse_asf_amc`]). With
//! [`ProfileChoice::Auto`], skeleton takes (BVH, ASF/AMC, joint positions in JSON) whose rig a
//! built-in profile knows are renamed onto the canonical humanoid
//! ([`crate::profile::skeleton`]); marker takes get the derived markers of their marker set
//! ([`crate::profile::markers`]); anything else keeps its labels, and a model then says what it
//! lacks. [`ImportInfo`] says what was decided and why, for reports and `GET /v1/takes/{id}`.

use crate::formats::units::{LengthUnit, UnitDecision};
use crate::formats::{self, asf_amc, bvh, c3d, FormatError, Kind};
use crate::model::Model;
use crate::profile::{skeleton, ProfileChoice, ProfileKind};
use crate::take::Take;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How a file is read.
#[derive(Debug, Clone, Default)]
pub struct ImportOptions {
    /// Length unit of BVH files; `None`: decided from the skeleton.
    pub unit: Option<LengthUnit>,
    /// Refuse a `unit` that makes a BVH performer shorter than 1.0 m or taller than 2.3 m
    /// ([`FormatError::ImplausibleUnit`], naming the height and the unit that fits). The doors
    /// where a person gives the unit set it (`--unit`, `?unit=`, `import.unit` for uploads)
    /// unless the person forces the unit (`--unit-force`, `?unit_force=true`); a stored take
    /// read again with the unit recorded at its import is not checked again.
    pub check_unit: bool,
    /// How labels are read: detected (`auto`, the default), raw, or a named profile.
    pub profile: ProfileChoice,
}

impl ImportOptions {
    /// The options a model's takes need: a model trained on a rig's own joint names
    /// (`--profile raw`) reads its takes raw; any other reads them through the profiles.
    pub fn for_model(model: &Model) -> ImportOptions {
        let raw =
            model.profile.kind == ProfileKind::Skeleton && model.profile.name.ends_with("-raw");
        ImportOptions {
            unit: None,
            check_unit: false,
            profile: if raw {
                ProfileChoice::Raw
            } else {
                ProfileChoice::Auto
            },
        }
    }
}

/// What import decided, kept with the take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImportInfo {
    /// `c3d`, `bvh`, `amc` or `json`.
    pub format: String,
    /// The length unit and why; `None` for formats that are in mm by construction (JSON).
    pub unit: Option<UnitDecision>,
    /// The profile that read the labels (`cmu-bvh`, `bandai`, `plug-in-gait`...); `None`: the
    /// labels were kept as they are.
    pub profile: Option<String>,
    /// The labels were renamed onto the canonical humanoid.
    pub canonical: bool,
    /// Canonical joints the rig does not have.
    pub lacking: Vec<String>,
    /// Points in the file, before the profile.
    pub source_points: usize,
    /// The performer the file names: a C3D file's one subject (`SUBJECTS:NAMES`; none when it
    /// names several), a JSON upload's `performer`. `None`: the source does not say (the
    /// take's name may: [`crate::calibration::performer`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub performer: Option<String>,
    /// The model's points the file lacked, estimated by the model in every frame when the take
    /// was stored (`ingest::complete_lacking`): a rig without toe joints. Empty: none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub estimated: Vec<String>,
}

/// A take read from a file, with what import decided.
pub struct Imported {
    /// The take, in mm, Z up, labels as the profile read them.
    pub take: Take,
    /// What import decided (format, unit, profile).
    pub info: ImportInfo,
}

/// Why a file could not be imported.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file could not be read or parsed.
    #[error(transparent)]
    Format(#[from] FormatError),
    /// The profile asked for does not fit the file's labels.
    #[error("{file}: {what}")]
    Profile {
        /// The file's name.
        file: String,
        /// Why the profile does not fit.
        what: String,
    },
}

/// Loads one file (an `.amc` finds its `.asf` as [`formats::load`] does).
pub fn load(path: &Path, opts: &ImportOptions) -> Result<Imported, ImportError> {
    let (kind, name) = formats::kind_and_name(path)?;
    let read = formats::read;
    match kind {
        Kind::Amc => {
            let asf_path = asf_amc::find_skeleton(path)?;
            let asf = read(&asf_path)?;
            parse_asf_amc_named(
                &name,
                &asf_path.display().to_string(),
                &asf,
                &read(path)?,
                opts,
            )
        }
        _ => parse_bytes(kind, &name, &read(path)?, opts),
    }
}

/// Parses a C3D or BVH body.
pub fn parse_bytes(
    kind: Kind,
    name: &str,
    bytes: &[u8],
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    match kind {
        Kind::C3d => {
            let (take, subjects) = c3d::parse_with_subjects(name, bytes)?;
            let unit = UnitDecision::from_file(
                LengthUnit::Mm,
                1.0,
                "C3D POINT:UNITS (converted to mm)".into(),
            );
            let mut imported = apply_profile(take, "c3d", Some(unit), opts)?;
            if let [one] = subjects.as_slice() {
                imported.info.performer = Some(one.clone());
            }
            Ok(imported)
        }
        Kind::Bvh => {
            let rig = match &opts.profile {
                ProfileChoice::Rig(r) => Some(r),
                _ => None,
            };
            let (take, unit) = bvh::parse_with(
                name,
                bytes,
                &bvh::BvhOptions {
                    unit: opts.unit,
                    rig,
                    check_unit: opts.check_unit,
                },
            )?;
            apply_profile(take, "bvh", Some(unit), opts)
        }
        Kind::Amc => Err(ImportError::Profile {
            file: format!("{name}.amc"),
            what: "an AMC file needs its ASF skeleton".into(),
        }),
    }
}

/// Parses an ASF skeleton and an AMC motion.
pub fn parse_asf_amc(
    name: &str,
    asf: &[u8],
    amc: &[u8],
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    parse_asf_amc_named(name, &format!("{name}.asf"), asf, amc, opts)
}

fn parse_asf_amc_named(
    name: &str,
    asf_name: &str,
    asf: &[u8],
    amc: &[u8],
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    let sk = asf_amc::parse_asf(asf_name, asf)?;
    let take = asf_amc::parse_amc(name, &sk, amc)?;
    // `:units length u`: a file unit is 1/u inch; named when it is one of the named units.
    let mm = sk.mm_per_unit();
    let named = LengthUnit::ALL
        .into_iter()
        .find(|u| (u.mm() - mm).abs() < 1e-9 * mm.max(1.0));
    let unit = UnitDecision::from_file(
        named.unwrap_or(LengthUnit::Inch),
        mm,
        format!(
            "ASF :units length {} (a file unit is 1/{} inch)",
            sk.length_unit, sk.length_unit
        ),
    );
    apply_profile(take, "amc", Some(unit), opts)
}

/// Reads a parsed take's labels with the chosen profile (see the module doc).
pub fn apply_profile(
    take: Take,
    format: &str,
    unit: Option<UnitDecision>,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    let source_points = take.points();
    let file = format!("{}.{format}", take.name);
    let info = |profile: Option<String>, canonical: bool, lacking: Vec<String>| ImportInfo {
        format: format.to_string(),
        unit: unit.clone(),
        profile,
        canonical,
        lacking,
        source_points,
        performer: None,
        estimated: Vec::new(),
    };
    let canonical = |take: &Take, m: skeleton::RigMatch| Imported {
        take: skeleton::canonicalise(take, &m),
        info: info(
            Some(m.profile.clone()),
            true,
            m.lacking.iter().map(|s| s.to_string()).collect(),
        ),
    };
    let skeleton_format = matches!(format, "bvh" | "amc" | "json");
    match &opts.profile {
        ProfileChoice::Raw => Ok(Imported {
            take,
            info: info(None, false, Vec::new()),
        }),
        ProfileChoice::Rig(r) => match r.resolve(&take.labels) {
            Some(m) => Ok(canonical(&take, m)),
            None => Err(ImportError::Profile {
                file,
                what: rig_misfit(r, &take.labels),
            }),
        },
        ProfileChoice::Markers(mp) => {
            if !mp.matches(&take.labels) {
                return Err(ImportError::Profile {
                    file,
                    what: format!(
                        "marker profile {:?} does not fit: its pelvis markers {} are not among the labels {}",
                        mp.name,
                        mp.pelvis_left.iter().chain(&mp.pelvis_right).cloned().collect::<Vec<_>>().join(" "),
                        crate::profile::shown(&take.labels)
                    ),
                });
            }
            Ok(Imported {
                take: mp.apply(&take),
                info: info(Some(mp.name.clone()), false, Vec::new()),
            })
        }
        ProfileChoice::Auto => {
            if skeleton_format {
                if let Some(m) = skeleton::detect_for(&take.labels, format == "amc") {
                    return Ok(canonical(&take, m));
                }
            }
            if let Some(mp) = crate::profile::markers::detect(&take.labels) {
                return Ok(Imported {
                    take: mp.apply(&take),
                    info: info(Some(mp.name.clone()), false, Vec::new()),
                });
            }
            Ok(Imported {
                take,
                info: info(None, false, Vec::new()),
            })
        }
    }
}

/// Why a rig profile does not fit `labels`: the names it looked for and did not find.
fn rig_misfit(r: &skeleton::RigProfile, labels: &[String]) -> String {
    let norm: Vec<String> = labels.iter().map(|l| skeleton::normalise_name(l)).collect();
    let has = |n: &String| norm.contains(&skeleton::normalise_name(n));
    let mut lacking: Vec<String> = r.requires.iter().filter(|n| !has(n)).cloned().collect();
    for req in skeleton::REQUIRED {
        if let Some((_, names)) = r.joints.iter().find(|(c, _)| c == req) {
            if !names.iter().any(has) {
                lacking.push(format!("{req} ({})", names.join(" or ")));
            }
        }
    }
    format!(
        "rig profile {:?} does not fit: no {} among the joints {}",
        r.name,
        lacking.join(", "),
        crate::profile::shown(labels)
    )
}

/// Loads every file, in parallel, with one set of options.
pub fn load_all(
    files: &[std::path::PathBuf],
    opts: &ImportOptions,
) -> Result<Vec<Imported>, ImportError> {
    use rayon::prelude::*;
    files.par_iter().map(|p| load(p, opts)).collect()
}
