//! OPG's amodal segmentation module (ARCHITECTURE §6, paper §III-B): the data it learns from and
//! the measurements that say whether it beats the visible mask.
//!
//! Owns the dataset format (scene files with the camera's RGB-D frame and, per candidate
//! target, its visible and exact amodal masks, under a manifest), its generation from the
//! actors' simulator, the completion network with its training and checkpoints, and the mask
//! metrics (amodal IoU and invisible-part IoU by occlusion band). Depends on `opg-actor` for
//! the simulator and `opg-policy` for parameter files; it starts no iceoryx2 service.
//!
//! # Layout
//! - [`generate`]: random scenes → targets → visible and amodal masks.
//! - [`dataset`]: the on-disk format, written atomically and read with every length and CRC
//!   checked.
//! - [`metrics`]: IoU maths and the by-band table.
//! - [`train`]: windows, the held-out split, the training loop. The network itself and the
//!   window it sees are `opg_policy::amodal`, where the actors load it from too.
//! - [`eval`]: IoU tables against the visible-mask baseline, `eval.json`, `examples.png`.
//! - [`error`]: the crate's error type, [`AmodalError`].
//! - [`cli`]: `opg-amodal` (its binary only parses and calls in).

pub mod cli;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod generate;
pub mod metrics;
pub mod train;

pub use dataset::{Dataset, Manifest, Sample, SampleId, SceneRecord};
pub use error::AmodalError;
pub use generate::{generate, GenerateOptions};
