//! # opg-sim — the clutter simulator
//!
//! rapier3d physics of the VPG toy blocks on a table (ARCHITECTURE §4): scenes from random
//! drops and from test-case files, the fixed RGB-D camera with per-pixel object ids, the
//! point-cloud → heightmap projection, visible and amodal masks and occlusion, the push and
//! grasp primitives executed physically, and clones that copy the whole physics state.
//!
//! Principal types: [`Simulator`] (the physical scene, addressed by object index),
//! [`Perception`] (camera + heightmap projector), [`Observation`], [`Action`] and [`Outcome`].
//!
//! Depends on `opg-common` (configuration and the action vocabulary), rapier3d, nalgebra and
//! image; must link neither libtorch nor any IPC, so every tool that only needs a table with
//! blocks on it (the evaluation harness, the amodal module's datasets) stays light.
//!
//! # Layout (the data path)
//! - [`scene`], [`mesh`], [`case_file`]: what is on the table (random drops, case files, the
//!   embedded meshes and their re-framing);
//! - [`world`]: the physics, settling, clones;
//! - [`camera`], [`heightmap`], [`observation`]: the RGB-D render and its heightmap;
//! - [`masks`]: visible and amodal masks, occlusion, target selection;
//! - [`primitives`]: push and grasp, executed physically, and their outcome;
//! - [`images`]: PNG writers; [`cli`]: the `opg-sim` command line; [`error`]: [`SimError`].

pub mod camera;
pub mod case_file;
pub mod cli;
pub mod error;
pub mod heightmap;
pub mod images;
pub mod masks;
pub mod mesh;
pub mod observation;
pub mod primitives;
pub mod scene;
pub mod world;

pub use camera::{Camera, CameraFrame, NO_OBJECT};
pub use case_file::{load_case, parse_case, CaseFile, CaseFormat};
pub use error::SimError;
pub use heightmap::{Heightmap, HeightmapProjector};
pub use masks::{Mask, ObjectMasks, TargetSelection};
pub use observation::{Observation, Perception};
pub use primitives::{rotation_angle, Action, Outcome, Primitive};
pub use scene::{ObjectSpec, Palette, Pose};
pub use world::{BlockDrop, ObjectStatus, Simulator};
