//! # opg-actor — the actor side of OPG
//!
//! Owns the clutter simulator (DESIGN §4): rapier3d physics of the VPG blocks on a table,
//! scenes from random drops and from test-case files, the fixed RGB-D camera with per-pixel
//! object ids, the point-cloud → heightmap projection, visible/amodal masks and occlusion, and
//! the push and grasp primitives executed physically. Later issues add the environment
//! (episodes, curriculum), policy inference and the `opg-actor` and `opg-eval` binaries.
//!
//! Principal types: [`sim::Simulator`] (the physical scene, addressed by object index),
//! [`sim::Perception`] (camera + heightmap projector), [`sim::Observation`], [`sim::Action`] and
//! [`sim::Outcome`].
//!
//! Depends on `opg-common`; must not depend on the replay or learner crates.
//!
//! # Layout
//! - [`sim`]: scene → physics → camera → heightmap → masks → primitives.
//! - [`sim_cli`]: the `opg-sim` command line (render, step, bench), kept in the library so tests
//!   reach it.
//! - [`images`]: PNG writers for frames, masks and heightmaps.

pub mod images;
pub mod sim;
pub mod sim_cli;
