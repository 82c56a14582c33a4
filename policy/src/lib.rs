//! # opg-policy — the networks, defined once
//!
//! Owns what the learner trains and the actors run: the push and grasp deep Q-networks over
//! colour, depth and amodal-mask heightmaps at 16 rotations ([`QNetwork`]), the coordinator
//! MLP ([`Coordinator`]), both bundled with their parameter files as a [`Policy`], and the
//! checkpoint format with its reading (evaluation loads weights without the learner).
//! Also the amodal completion network ([`amodal::AmodalNet`]) that predicts a target's whole
//! mask from the camera frame, shared by the actors and `opg-amodal`.
//!
//! Depends on `opg-common`, `tch` and safetensors; must not depend on the simulator, on any IPC
//! or on any process crate (actor and learner both depend on this one).
//!
//! # Layout (the data path of one decision)
//! - [`input`]: heightmaps → the network's input planes (I, D, A).
//! - [`rotation`]: padding and the rotations into and out of each primitive's frame.
//! - [`net`]: the input convolutions, the trunks (light, DenseNet-121) and the two heads.
//! - [`densenet`]: DenseNet-121 features in torchvision's layout and the ImageNet loader.
//! - [`coordinator`]: the push-or-grasp classifier on (q_p, q_g, o, a_b, a_n, f_c).
//! - [`params`]: named tensors ↔ safetensors bytes, strict loading with named mismatches.
//! - [`restrict`]: which cells a decision takes its argmax over (mask, reach of a push).
//! - [`policy`]: the DQN and the coordinator together, as actors and learner hold them.
//! - [`checkpoint`]: the on-disk checkpoint format; reading a checkpoint's weights.
//! - [`device`]: `auto | cpu | cuda[:N]` resolution and a runtime report.
//! - [`amodal`]: the window around a target's visible part and the amodal completion network.
//! - [`candidate_evaluator`]: GE-Grasp's evaluators, scoring one action candidate each from
//!   (height, target mask, action mask) — a baseline of the paper's Table I.

pub mod amodal;
pub mod candidate_evaluator;
pub mod checkpoint;
pub mod coordinator;
pub mod densenet;
pub mod device;
pub mod error;
pub mod input;
pub mod net;
pub mod params;
pub mod policy;
pub mod restrict;
pub mod rotation;

pub use coordinator::Coordinator;
pub use error::PolicyError;
pub use net::QNetwork;
pub use policy::Policy;
