//! File importers: bytes of a C3D, BVH or ASF/AMC file in, a [`Take`] out.
//!
//! Every importer returns [`FormatError`] on malformed input, never panics.

pub mod asf_amc;
pub mod bvh;
pub mod bvh_write;
pub mod c3d;
pub mod export;
pub mod units;

use crate::take::Take;
use std::path::{Path, PathBuf};

/// CMU length unit (ASF `:units length 0.45`, inches/0.45) to millimetres: 0.056444 m.
pub const CMU_UNIT_MM: f64 = 1000.0 * 2.54 / 100.0 / 0.45;

/// Why a file could not be read as a take.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// Reading the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file's path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid for its format; `what` names the problem.
    #[error("{file}: {what}")]
    Malformed {
        /// The file's name.
        file: String,
        /// What is wrong.
        what: String,
    },
    /// The file is valid but uses a feature of its format that is not read; `what` names it.
    #[error("{file}: unsupported: {what}")]
    Unsupported {
        /// The file's name.
        file: String,
        /// What is wrong.
        what: String,
    },
    /// The file's length unit could not be decided; `what` says why and names the override.
    #[error("{file}: {what}")]
    Units {
        /// The file's name.
        file: String,
        /// What is wrong.
        what: String,
    },
    /// A length unit given for the file makes its performer no human (see
    /// [`units::check_given`]); `what` names the height it implies and the unit that fits.
    #[error("{file}: {what}")]
    ImplausibleUnit {
        /// The file's name.
        file: String,
        /// The height the unit implies, the unit that would fit, and how to force it.
        what: String,
    },
    /// The extension is not `.c3d`, `.bvh` or `.amc`.
    #[error("{0}: unknown file type (expected .c3d, .bvh or .amc)")]
    UnknownType(PathBuf),
}

impl FormatError {
    /// A [`FormatError::Malformed`] of `file`.
    pub fn malformed(file: &str, what: impl Into<String>) -> Self {
        FormatError::Malformed {
            file: file.to_string(),
            what: what.into(),
        }
    }
}

/// Which importer a path goes to, by extension (case-insensitive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A C3D file (`.c3d`).
    C3d,
    /// A BVH file (`.bvh`).
    Bvh,
    /// An ASF/AMC motion (`.amc`, with its `.asf` skeleton).
    Amc,
}

impl Kind {
    /// The importer for `path`'s extension; `None` for any other.
    pub fn of(path: &Path) -> Option<Kind> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "c3d" => Some(Kind::C3d),
            "bvh" => Some(Kind::Bvh),
            "amc" => Some(Kind::Amc),
            _ => None,
        }
    }
}

/// Loads one take from a file. An `.amc` file needs its skeleton: the `.asf` in the same folder
/// named after the subject (`02_01.amc` -> `02.asf`), or the only `.asf` there.
pub fn load(path: &Path) -> Result<Take, FormatError> {
    let (kind, name) = kind_and_name(path)?;
    match kind {
        Kind::C3d => c3d::parse(&name, &read(path)?),
        Kind::Bvh => bvh::parse(&name, &read(path)?),
        Kind::Amc => {
            let asf_path = asf_amc::find_skeleton(path)?;
            let asf = asf_amc::parse_asf(&asf_path.display().to_string(), &read(&asf_path)?)?;
            asf_amc::parse_amc(&name, &asf, &read(path)?)
        }
    }
}

/// A file's importer and take name (its stem), or the error for an unknown extension.
pub fn kind_and_name(path: &Path) -> Result<(Kind, String), FormatError> {
    let kind = Kind::of(path).ok_or_else(|| FormatError::UnknownType(path.to_path_buf()))?;
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("take")
        .to_string();
    Ok((kind, name))
}

/// A file's bytes; the error names the path.
pub fn read(path: &Path) -> Result<Vec<u8>, FormatError> {
    std::fs::read(path).map_err(|source| FormatError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Expands files and directories (recursively) into the sorted list of importable files.
pub fn collect_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, FormatError> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            walk(p, &mut out)?;
        } else if Kind::of(p).is_some() {
            out.push(p.clone());
        } else if !p.exists() {
            return Err(FormatError::Io {
                path: p.clone(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            });
        } else {
            return Err(FormatError::UnknownType(p.clone()));
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), FormatError> {
    let entries = std::fs::read_dir(dir).map_err(|source| FormatError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    for e in entries {
        let e = e.map_err(|source| FormatError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let p = e.path();
        if p.is_dir() {
            walk(&p, out)?;
        } else if Kind::of(&p).is_some() {
            out.push(p);
        }
    }
    Ok(())
}
