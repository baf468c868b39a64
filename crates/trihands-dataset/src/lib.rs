//! # trihands-dataset
//!
//! Turns human hand trajectories and robot demonstrations into one training-data format: action chunks in a
//! shared, camera-frame action space, per-dataset normalisation, image preprocessing, LeRobot v2.1/v3.0 IO
//! and embodiment-balanced sampling. This crate never depends on burn (or on the hand-model crate: the human
//! builder takes camera-frame tool poses and ego camera poses as plain [`trihands_geometry::Pose`]s).
//!
//! # Conventions and choices
//! * Transforms are `b_from_a` (`world_from_camera`, `camera_from_tool`); metres, radians; camera frame x right,
//!   y down, z forward (as in trihands-geometry).
//! * [`action`]: `[x, y, z, rotation (6D or 9 entries, never normalised), grasp]`; grasp is ternary
//!   (open +1, close −1, no-op 0): humans always no-op, robots latch open/close from changes of the commanded
//!   gripper larger than a threshold (rule in [`action::grasp_from_gripper`]).
//! * [`chunk`]: `H = 30` at 30 fps; each chunk is re-expressed in the camera frame at observation time
//!   (`camera_t_from_world · world_from_camera_{t+k} · camera_{t+k}_from_tool`); episode ends are padded with
//!   the last action plus a pad mask (lerobot's behaviour) or dropped.
//! * [`stats`]: exact quantiles (numpy `linear`), streaming and mergeable across shards with bit-identical
//!   results (shard states are files: [`stats::StatsShard`], [`stats::merge_shards`]); only positions are
//!   normalised: mean-centred and scaled by the larger distance to q01/q99
//!   (or lerobot's quantile mapping), with `clip` or `drop` for values outside, recorded in the JSON; in drop
//!   mode [`trainset::TrainSet::sample_filter`] lists the samples the samplers may draw.
//! * [`lerobot`]: reads v2.1 and v3.0 into memory with typed validation errors naming file and row; writes
//!   v3.0 atomically (temp directory + rename) in the shape lerobot 0.4.4 loads.
//! * [`video`]: LeRobot `video` features located by lerobot's timestamp rule and decoded to RGB8 with FFmpeg
//!   (crate feature `video`; without it the decoders return a typed `Unsupported` error).
//! * [`lazy`]: training sets opened without their images (parquet projection), image cells read on demand
//!   by row (one selective read per row group), for the streaming loader.
//! * [`video_write`]: mp4 encoding (lerobot's libsvtav1, else libx264 or mpeg4) and v3.0 writes with video features.
//! * [`trainset`]: the training-set columns both embodiments share (`action.chunk` flattened `H·D`), plus
//!   `meta/trihands.json` and `meta/trihands_stats.json`.
//! * [`image`]: decode → optional undistortion → square crop → resize (224) → seeded colour jitter.
//! * [`sampler`]: `B_H` + `B_R` independent seeded epoch permutations (and the uniform-concatenation
//!   baseline), plus a multi-threaded prefetching loader that preserves order.
//! * [`plot`]: human-vs-robot translation marginals before/after normalisation, PNG without text.

pub mod action;
pub mod chunk;
pub mod error;
pub mod image;
pub mod integrity;
pub mod io_util;
pub mod lazy;
pub mod lerobot;
pub mod plot;
pub mod sampler;
pub mod stats;
pub mod trainset;
pub mod video;
pub mod video_write;

pub use action::{ActionSpace, Grasp, RotationRepr};
pub use chunk::{ChunkConfig, ChunkEnd, Chunks};
pub use error::{DatasetError, Result};
pub use lerobot::LeRobotDataset;
pub use stats::{Normalizer, OutlierMode, Scaling, StatsAccumulator, StatsFile};
pub use trainset::{BuildConfig, HumanEpisode, TrainSet};
