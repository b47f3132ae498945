//! pelican-data: the on-disk contracts of pelican and the small types several layers share
//! (docs/ARCHITECTURE.md, "Crates"). It sits below every crate that reads or writes files and
//! depends on no other pelican crate, so the simulator, the models, the trainers, the engine
//! and the CLI read one definition of each format.
//!
//! Module map:
//! - [`error`]: [`DataError`], the crate's one error enum.
//! - [`checklist`]: [`Checklist`], a task's success criteria and failure modes.
//! - [`episodes`]: the `episodes-v1` dataset (manifest, packed tensors, writer, readers,
//!   validation); its format is documented on that module.
//! - [`lerobot`]: LeRobot datasets (v2.x and v3.0 readers, the mapping file, the v3.0
//!   writer); its layout is documented in docs/lerobot.md.
//! - [`checkpoint`]: file names of the model checkpoint folders.
//! - [`interval`]: [`Interval`], a closed interval (statistics, reports, the API).

pub mod checklist;
pub mod checkpoint;
pub mod episodes;
pub mod error;
pub mod interval;
pub mod lerobot;

pub use checklist::Checklist;
pub use episodes::{
    DatasetWriter, EpisodeDataset, EpisodeRecord, Manifest, ManifestTask, read_manifest,
};
pub use error::DataError;
pub use interval::Interval;
