//! The clutter simulator (DESIGN §4), following the data path: scene → physics → camera →
//! heightmap → masks → primitives.

pub mod camera;
pub mod case_file;
pub mod error;
pub mod heightmap;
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
pub use primitives::{Action, Outcome, Primitive, ROTATIONS};
pub use scene::{ObjectSpec, Palette, Pose};
pub use world::{ObjectStatus, Simulator};
