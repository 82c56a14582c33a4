//! The amodal segmentation module's network side (ARCHITECTURE §6), defined here beside the
//! Q-networks so that the actors (inference) and `opg-amodal` (training) share one
//! definition: the window a target is seen through, and the completion network.

pub mod net;
pub mod window;

pub use net::{AmodalNet, FramePrediction, NetShape};
pub use window::{FrameView, Window};
