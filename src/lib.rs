//! mocapdb: a database of human motion capture, after Liu, Zhang, Wang and McMillan (SIGMOD
//! 2005), served over HTTP/JSON.
//!
//! A take (any studio's C3D, BVH, ASF/AMC or JSON frames, read through a body [`profile`])
//! becomes one [`Take`]: labelled points in millimetres, Z up. A [`Model`] is trained on takes
//! ([`model::train`]): principal markers chosen by principal feature analysis, then a tree of
//! clusters split by 2-means until each leaf's PCA holds its frames within ε, with a least-squares
//! map per leaf from the principal markers to the full pose. The model is what the rest uses:
//!
//! - [`estimate`]: full poses from the principal markers alone, optionally corrected by a
//!   performer's [`calibration`];
//! - [`codec`]: compression with every decoded frame within ε of the original ([`codec::encode`],
//!   [`codec::decode`]);
//! - [`search`]: each take's cluster transitions as a [`signature`], in an n-gram inverted index
//!   ([`Index`], over the sled-backed [`Store`]) answering k-nearest subsequence queries by
//!   approximate string matching, re-ranked by dynamic time warping.
//!
//! Takes enter the database through [`ingest`]; [`retrain`] builds a new model generation from
//! the stored originals; [`http`] is the service (axum) over all of it. The binary (`mocapdb`)
//! is the command line over the same library. `ARCHITECTURE.md` maps the modules and the rules
//! between them (which are checked by `tests/architecture.rs`).
//!
//! ```no_run
//! use mocapdb::{formats, model};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let takes = vec![formats::load(std::path::Path::new("data/sample/c3d/01_01.c3d"))?];
//! let labels = model::default_marker_set(&takes);
//! let set = model::TrainingSet::build(&takes, &labels)?;
//! let (trained, report) = model::train(&set, &model::TrainConfig::default(), &model::NoProgress)?;
//! println!("{} leaves, {:.1} mm", trained.tree.leaves.len(), report.train_rms_mm);
//! # Ok(())
//! # }
//! ```

#![warn(missing_docs)]

pub mod augment;
pub mod calibration;
pub mod codec;
pub mod estimate;
pub mod fill;
pub mod formats;
pub mod framing;
pub mod hash;
pub mod http;
pub mod import;
pub mod ingest;
pub mod model;
pub mod original;
pub mod pose;
pub mod profile;
pub mod retrain;
pub mod search;
pub mod signature;
pub mod skeleton;
pub mod store;
pub mod take;

pub use model::Model;
pub use search::Index;
pub use store::Store;
pub use take::Take;
