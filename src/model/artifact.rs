//! The model file: a versioned binary artifact.
//!
//! Layout (little-endian): magic `MOCAPMDL` (8 bytes), format version `u32`, payload length
//! `u64`, CRC-32 of the payload `u32`, then the payload: the [`Model`] in bincode. A file that
//! is not a model, truncated, corrupt, or written by a newer format gives a distinct error.

use super::Model;
use crate::framing::{self, FrameError};
use bincode::Options;
use std::path::Path;

/// The first eight bytes of every model file.
pub const MAGIC: &[u8; 8] = b"MOCAPMDL";
/// Bump when the serialised [`Model`] changes shape; older versions are refused, not misread,
/// except those [`from_bytes`] still converts.
///
/// - 3: the model records its rigid bones ([`Model::rigid`]).
/// - 2: the model records its [`BodyProfile`](crate::profile::BodyProfile).
/// - 1: no profile. Still loaded: the profile is detected from the labels as version 1 did
///   (CMU markers, CMU BVH or ASF joint names under their own names).
pub const FORMAT_VERSION: u32 = 3;

/// Why a model file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    /// Reading or writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file's path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with [`MAGIC`].
    #[error("not a mocapdb model file (bad magic bytes)")]
    NotAModel,
    /// The file ends before its header or payload does.
    #[error("model file truncated: {0}")]
    Truncated(String),
    /// The file's format version is newer than [`FORMAT_VERSION`].
    #[error("model file format {found} is newer than this build supports ({supported}); upgrade mocapdb")]
    Newer {
        /// The file's format version.
        found: u32,
        /// The format version this build writes.
        supported: u32,
    },
    /// The file's format version is older than this build still reads.
    #[error("model file format {found} is older than this build supports ({supported}); retrain the model")]
    Older {
        /// The file's format version.
        found: u32,
        /// The format version this build writes.
        supported: u32,
    },
    /// The payload's CRC-32 does not match the header's.
    #[error("model file corrupt: checksum mismatch")]
    Checksum,
    /// The payload does not decode as a model (or bytes follow it).
    #[error("model file corrupt: {0}")]
    Decode(String),
}

fn options() -> impl Options {
    bincode::DefaultOptions::new()
}

/// The model as a model file's bytes (header and bincode payload).
pub fn to_bytes(model: &Model) -> Vec<u8> {
    let payload = options()
        .serialize(model)
        .expect("a Model always serialises");
    framing::seal(MAGIC, FORMAT_VERSION, &payload)
}

/// A version-1 model: [`Model`] without its profile, field for field.
#[derive(serde::Deserialize)]
struct ModelV1 {
    labels: Vec<String>,
    principal_markers: Vec<usize>,
    root: crate::pose::RootDef,
    params: super::tree::TreeParams,
    principal: super::PrincipalSummary,
    tree: super::tree::Tree,
    maps: Vec<super::linear_map::LinearMap>,
    global_map: super::linear_map::LinearMap,
    shrinkage: super::Shrinkage,
    cv: Vec<super::CvPoint>,
    trained_on: Vec<super::TakeUsage>,
    reference_poses: Vec<f32>,
}

/// A model from a model file's bytes, converting a version-1 or -2 file (which estimate without
/// bone lengths: they were not measured).
pub fn from_bytes(bytes: &[u8]) -> Result<Model, ArtifactError> {
    let model = decode(bytes)?;
    // Indices are used unchecked later: a model naming a marker it lacks is corrupt.
    let m = model.labels.len() as u32;
    let rigid = &model.rigid;
    if rigid.bones.iter().any(|b| b.a >= m || b.b >= m) || rigid.still.iter().any(|&p| p >= m) {
        return Err(ArtifactError::Decode(
            "a rigid bone or still marker names a marker the model lacks".into(),
        ));
    }
    Ok(model)
}

fn decode(bytes: &[u8]) -> Result<Model, ArtifactError> {
    match framing::open(bytes, MAGIC, FORMAT_VERSION) {
        Err(FrameError::Older { found: 1, .. }) => from_v1(bytes),
        Err(FrameError::Older { found: 2, .. }) => from_v2(bytes),
        Err(e) => Err(frame_error(e)),
        Ok(payload) => options()
            .with_limit(payload.len() as u64)
            .deserialize(payload)
            .map_err(|e| ArtifactError::Decode(e.to_string())),
    }
}

/// A version-2 payload is a version-3 one without its last field, the rigid bones: bincode
/// writes a struct's fields one after another, so the payload followed by an empty
/// [`Rigid`](super::rigid::Rigid) decodes as the model, estimating without bone lengths.
fn from_v2(bytes: &[u8]) -> Result<Model, ArtifactError> {
    let payload = framing::open(bytes, MAGIC, 2).map_err(frame_error)?;
    let mut v3 = payload.to_vec();
    v3.extend(
        options()
            .serialize(&super::rigid::Rigid::default())
            .expect("an empty Rigid serialises"),
    );
    options()
        .with_limit(v3.len() as u64)
        .deserialize(&v3)
        .map_err(|e| ArtifactError::Decode(e.to_string()))
}

fn from_v1(bytes: &[u8]) -> Result<Model, ArtifactError> {
    let payload = framing::open(bytes, MAGIC, 1).map_err(frame_error)?;
    let m: ModelV1 = options()
        .with_limit(payload.len() as u64)
        .deserialize(payload)
        .map_err(|e| ArtifactError::Decode(e.to_string()))?;
    let profile = crate::profile::BodyProfile::detect(&m.labels)
        .map_err(|e| ArtifactError::Decode(format!("format 1 model: {e}")))?;
    Ok(Model {
        labels: m.labels,
        profile,
        principal_markers: m.principal_markers,
        root: m.root,
        params: m.params,
        principal: m.principal,
        tree: m.tree,
        maps: m.maps,
        global_map: m.global_map,
        shrinkage: m.shrinkage,
        cv: m.cv,
        trained_on: m.trained_on,
        reference_poses: m.reference_poses,
        rigid: Default::default(),
    })
}

fn frame_error(e: FrameError) -> ArtifactError {
    match e {
        FrameError::BadMagic => ArtifactError::NotAModel,
        FrameError::Truncated(what) => ArtifactError::Truncated(what),
        FrameError::Newer { found, supported } => ArtifactError::Newer { found, supported },
        FrameError::Older { found, supported } => ArtifactError::Older { found, supported },
        FrameError::Trailing(n) => ArtifactError::Decode(format!("{n} bytes after the payload")),
        FrameError::Checksum => ArtifactError::Checksum,
    }
}

/// Writes the model atomically: to a temporary file beside `path`, synced, then renamed.
pub fn save(model: &Model, path: &Path) -> Result<(), ArtifactError> {
    let io = |source| ArtifactError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("tmp-write");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&to_bytes(model)).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)
}

/// Reads a model file.
pub fn load(path: &Path) -> Result<Model, ArtifactError> {
    let bytes = std::fs::read(path).map_err(|source| ArtifactError::Io {
        path: path.display().to_string(),
        source,
    })?;
    from_bytes(&bytes)
}
