//! LeRobot datasets (docs/lerobot.md): readers of codebase versions v2.0/v2.1 and v3.0, the
//! per-dataset mapping into pelican's 28-d unified layout, and the v3.0 writer used to export
//! imagined or simulated rollouts. Only this module knows LeRobot's files; the layers above
//! see [`LeRobotDataset`], [`Episode`] and [`Mapping`].
//!
//! Module map:
//! - [`error`]: [`LeRobotError`], naming file, episode and field.
//! - [`info`]: `meta/info.json`, the codebase version and the path templates.
//! - [`episodes`]: the episodes metadata (boundaries, video segments) and the task table.
//! - [`table`]: one episode's parquet rows through arrow.
//! - [`video`]: camera frames decoded through libav*, chosen by timestamp.
//! - [`dataset`]: [`LeRobotDataset`], episode-by-episode reading.
//! - [`encode`]: [`VideoEncoder`](encode::VideoEncoder), one camera's MP4 through libav*.
//! - [`writer`]: [`LeRobotWriter`], a v3.0 dataset written atomically.
//! - [`from_episodes`]: an `episodes-v1` dataset exported as v3.0.
//! - [`mapping`]: [`Mapping`], the per-dataset TOML into the unified layout.

pub mod dataset;
pub mod encode;
pub mod episodes;
pub mod error;
pub mod from_episodes;
pub mod info;
pub mod mapping;
pub mod table;
pub mod video;
pub mod writer;

pub use dataset::{Episode, LeRobotDataset, ReadOptions};
pub use encode::{EncodeOptions, VideoCodec};
pub use episodes::{EpisodeMeta, VideoSegment};
pub use error::LeRobotError;
pub use from_episodes::{ExportSummary, episodes_to_lerobot};
pub use info::{Feature, Info, Layout};
pub use mapping::{MappedEpisode, Mapping, slot_index, slot_name};
pub use table::Column;
pub use video::{DEFAULT_TOLERANCE_S, FrameQuery, decode_frames};
pub use writer::{
    CameraFeature, EpisodeInput, LeRobotWriter, NumericDtype, NumericFeature, WriterSpec,
};
