//! The simulator (ARCHITECTURE §4): the action space's rotations, the workspace, physics,
//! settling, random drops, the camera, the heightmap and the two primitives.

use serde::{Deserialize, Serialize};

use super::Validator;

/// The simulator: the action space, workspace, physics, scenes, camera, heightmap and
/// primitives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Rotations of the primitives, θ_k = k·360°/rotations (ARCHITECTURE §4): the simulator
    /// turns by it, the wire records k, the networks compute one Q map per k. Paper: 16
    /// (22.5° steps).
    pub rotations: usize,
    /// The workspace box in world coordinates (metres, z up, table top at z = 0).
    pub workspace: WorkspaceConfig,
    /// Rigid-body physics (rapier3d).
    pub physics: PhysicsConfig,
    /// When the scene counts as at rest.
    pub settle: SettleConfig,
    /// Random scenes: how objects are dropped.
    pub drop: DropConfig,
    /// The fixed RGB-D camera.
    pub camera: CameraConfig,
    /// The orthographic heightmap grid.
    pub heightmap: HeightmapConfig,
    /// The push primitive.
    pub push: PushConfig,
    /// The grasp primitive.
    pub grasp: GraspConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            rotations: 16,
            workspace: WorkspaceConfig::default(),
            physics: PhysicsConfig::default(),
            settle: SettleConfig::default(),
            drop: DropConfig::default(),
            camera: CameraConfig::default(),
            heightmap: HeightmapConfig::default(),
            push: PushConfig::default(),
            grasp: GraspConfig::default(),
        }
    }
}

impl SimConfig {
    /// The action space: every heightmap cell at every rotation.
    pub fn action_space(&self) -> crate::action::ActionSpace {
        crate::action::ActionSpace {
            side: self.heightmap_side(),
            rotations: self.rotations,
        }
    }

    /// Heightmap cells per side (224 at the defaults): the workspace width over the resolution.
    pub fn heightmap_side(&self) -> usize {
        ((self.workspace.x[1] - self.workspace.x[0]) / self.heightmap.resolution).round() as usize
    }

    /// A push's length in heightmap cells (50 at the defaults).
    pub fn push_length_cells(&self) -> f64 {
        f64::from(self.push.length) / f64::from(self.heightmap.resolution)
    }
}

/// The workspace box. Objects whose centre leaves it leave the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkspaceConfig {
    /// x range in metres.
    pub x: [f32; 2],
    /// y range in metres.
    pub y: [f32; 2],
    /// z range in metres (table top at 0).
    pub z: [f32; 2],
}

impl Default for WorkspaceConfig {
    fn default() -> Self {
        Self {
            x: [-0.724, -0.276],
            y: [-0.224, 0.224],
            z: [0.0, 0.4],
        }
    }
}

/// Rigid-body physics parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Simulation rate in steps per second.
    pub timestep_hz: f32,
    /// rapier's length unit: the typical object size, which scales its tolerances.
    pub length_unit: f32,
    /// Solver iterations per step.
    pub solver_iterations: u32,
    /// Natural frequency of rapier's contact constraints, Hz. rapier's default (30) lets a
    /// 40 N gripper squeeze its fingers through a 2.5 cm block; 60 holds.
    pub contact_natural_frequency: f32,
    /// Friction coefficient of the blocks.
    pub object_friction: f32,
    /// Friction coefficient of the table.
    pub table_friction: f32,
    /// Density of the blocks in kg/m³ (wood-like).
    pub object_density: f32,
    /// The speed no object may exceed when a primitive's tool leaves the scene (falling left
    /// out), m/s: a faster one was launched by the physics, not moved by the gripper (pushes
    /// move at `push.speed`, grasps close at `grasp.close_speed` and lift at
    /// `grasp.lift_speed`). Reported per primitive as `Outcome::fastest_after`; the
    /// simulator's physical-primitives test holds it.
    pub max_speed_after_primitive: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            timestep_hz: 240.0,
            length_unit: 0.05,
            solver_iterations: 4,
            contact_natural_frequency: 60.0,
            object_friction: 0.6,
            table_friction: 0.5,
            object_density: 700.0,
            max_speed_after_primitive: 1.0,
        }
    }
}

/// Settle detection: the scene is at rest when every object is asleep or slower than the
/// thresholds for `quiet_steps` consecutive steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleConfig {
    /// Linear speed below which an object counts as still, m/s.
    pub linear_speed: f32,
    /// Angular speed below which an object counts as still, rad/s.
    pub angular_speed: f32,
    /// Consecutive still steps required.
    pub quiet_steps: u32,
    /// Give up waiting after this much simulated time, s.
    pub max_seconds: f32,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self {
            linear_speed: 0.005,
            angular_speed: 0.05,
            quiet_steps: 6,
            max_seconds: 3.0,
        }
    }
}

/// Random scenes: objects are dropped one by one and each is let settle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DropConfig {
    /// Drop positions are drawn inside the workspace shrunk by this margin, m.
    pub margin: f32,
    /// Height of the dropped object's centre, m.
    pub height: f32,
    /// Longest wait for one dropped object to come to rest, s.
    pub max_seconds_per_object: f32,
}

impl Default for DropConfig {
    fn default() -> Self {
        Self {
            margin: 0.1,
            height: 0.15,
            max_seconds_per_object: 1.0,
        }
    }
}

/// The fixed RGB-D camera: pinhole intrinsics and a look-at pose in world coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x in pixels.
    pub fx: f32,
    /// Focal length along y in pixels.
    pub fy: f32,
    /// Principal point x in pixels.
    pub cx: f32,
    /// Principal point y in pixels.
    pub cy: f32,
    /// Camera centre in world coordinates, m. Default [-0.5, 0.0, 0.65]: straight above the
    /// workspace centre, high enough that the 480-pixel side sees the whole 0.448 m workspace.
    pub eye: [f32; 3],
    /// The point the optical axis passes through, m.
    pub look_at: [f32; 3],
    /// World direction that appears as "up" in the image.
    pub up: [f32; 3],
    /// Farthest depth the sensor reports, m; beyond it depth is 0 (no return).
    pub max_depth: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 618.62,
            fy: 618.62,
            cx: 320.0,
            cy: 240.0,
            eye: [-0.5, 0.0, 0.65],
            look_at: [-0.5, 0.0, 0.0],
            up: [1.0, 0.0, 0.0],
            max_depth: 2.0,
        }
    }
}

/// The orthographic heightmap over the workspace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeightmapConfig {
    /// Cell size in metres; the workspace is 0.448 m square, so 0.002 gives 224 × 224.
    pub resolution: f32,
}

impl Default for HeightmapConfig {
    fn default() -> Self {
        Self { resolution: 0.002 }
    }
}

/// The push primitive: a closed gripper tip lowered next to the chosen pixel and moved along θ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PushConfig {
    /// Push length along the rotation angle, m.
    pub length: f32,
    /// The tip starts this far above the local surface, m.
    pub approach_height: f32,
    /// Width of the closed fingertip (square footprint side), m.
    pub tip_width: f32,
    /// Height of the fingertip, m.
    pub tip_height: f32,
    /// Gap kept between the tip and the surface below it, m.
    pub clearance: f32,
    /// Tip speed while pushing, m/s.
    pub speed: f32,
}

impl Default for PushConfig {
    fn default() -> Self {
        Self {
            length: 0.10,
            approach_height: 0.10,
            tip_width: 0.02,
            tip_height: 0.05,
            clearance: 0.003,
            speed: 0.25,
        }
    }
}

/// The grasp primitive: an RG2-like parallel-jaw gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// Distance between the open finger pads, m.
    pub opening: f32,
    /// Finger width across the closing axis, m.
    pub finger_width: f32,
    /// Finger thickness along the closing axis, m.
    pub finger_thickness: f32,
    /// Finger length (vertical), m.
    pub finger_length: f32,
    /// The gripper starts this far above the local surface, m.
    pub approach_height: f32,
    /// The grasp point (the middle of the finger pads, VPG's grasp position) goes this far
    /// below the local surface height, m.
    pub depth_below_surface: f32,
    /// ... but never lower than this above the table, m.
    pub min_grasp_height: f32,
    /// The fingertips reach this far below the grasp point, m.
    pub tip_below_grasp_point: f32,
    /// Closing force limit of each finger motor, N.
    pub max_force: f32,
    /// Finger closing speed, m/s.
    pub close_speed: f32,
    /// Friction coefficient of the finger pads.
    pub finger_friction: f32,
    /// How far the gripper lifts after closing, m.
    pub lift_height: f32,
    /// Lift speed, m/s.
    pub lift_speed: f32,
    /// Seconds held at the top before the outcome is read.
    pub hold_seconds: f32,
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            opening: 0.085,
            finger_width: 0.02,
            finger_thickness: 0.008,
            finger_length: 0.05,
            approach_height: 0.15,
            depth_below_surface: 0.04,
            min_grasp_height: 0.02,
            tip_below_grasp_point: 0.015,
            max_force: 40.0,
            close_speed: 0.25,
            finger_friction: 2.0,
            lift_height: 0.15,
            lift_speed: 0.5,
            hold_seconds: 0.1,
        }
    }
}

impl SimConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let s = self;
        if s.rotations == 0 || s.rotations > 64 || s.rotations % 4 != 0 {
            v.fail(
                "sim.rotations",
                "must be a multiple of 4 in 4..=64 (rotation maps are exact at 90°)",
            );
        }
        for (name, range) in [
            ("sim.workspace.x", s.workspace.x),
            ("sim.workspace.y", s.workspace.y),
            ("sim.workspace.z", s.workspace.z),
        ] {
            v.finite(name, &range);
            if range[0] >= range[1] || range.iter().any(|x| x.is_nan()) {
                v.fail(name, "must be [min, max] with min < max");
            }
        }
        if (s.workspace.x[1] - s.workspace.x[0] - (s.workspace.y[1] - s.workspace.y[0])).abs()
            > 1e-4
        {
            v.fail(
                "sim.workspace",
                "x and y extents must be equal (the heightmap is square)",
            );
        }
        v.numbers("sim.physics", &s.physics)
            .positive(&["timestep_hz", "length_unit", "contact_natural_frequency"])
            .positive(&["object_density", "max_speed_after_primitive"])
            .non_negative(&["object_friction", "table_friction"]);
        if s.physics.solver_iterations == 0 {
            v.fail("sim.physics.solver_iterations", "must be at least 1");
        }
        v.numbers("sim.settle", &s.settle).positive(&[
            "linear_speed",
            "angular_speed",
            "max_seconds",
        ]);
        if s.settle.quiet_steps == 0 {
            v.fail("sim.settle.quiet_steps", "must be at least 1");
        }
        v.numbers("sim.drop", &s.drop)
            .non_negative(&["margin"])
            .positive(&["height", "max_seconds_per_object"]);
        let half_x = (s.workspace.x[1] - s.workspace.x[0]) / 2.0;
        if s.drop.margin >= half_x {
            v.fail(
                "sim.drop.margin",
                "must be smaller than half the workspace width",
            );
        }
        self.validate_camera_and_primitives(v);
    }

    /// The camera, heightmap, push and grasp rules.
    fn validate_camera_and_primitives(&self, v: &mut Validator) {
        let s = self;
        let c = &s.camera;
        if c.width == 0 || c.width > 8192 {
            v.fail("sim.camera.width", "must be in 1..=8192");
        }
        if c.height == 0 || c.height > 8192 {
            v.fail("sim.camera.height", "must be in 1..=8192");
        }
        v.numbers("sim.camera", c)
            .positive(&["fx", "fy", "max_depth"]);
        v.finite("sim.camera.cx", &[c.cx]);
        v.finite("sim.camera.cy", &[c.cy]);
        v.finite("sim.camera.eye", &c.eye);
        v.finite("sim.camera.look_at", &c.look_at);
        v.finite("sim.camera.up", &c.up);
        let view = sub(c.look_at, c.eye);
        if norm(view) < 1e-6 {
            v.fail("sim.camera.look_at", "must differ from sim.camera.eye");
        } else if norm(cross(view, c.up)) < 1e-6 * norm(view) * norm(c.up).max(1e-12) {
            v.fail(
                "sim.camera.up",
                "must not be parallel to the viewing direction",
            );
        }
        v.positive("sim.heightmap.resolution", s.heightmap.resolution);
        let cells = (s.workspace.x[1] - s.workspace.x[0]) / s.heightmap.resolution;
        if s.heightmap.resolution > 0.0 && !(1.0..=4096.0).contains(&cells) {
            v.fail(
                "sim.heightmap.resolution",
                "must give between 1 and 4096 cells across the workspace",
            );
        }
        v.numbers("sim.push", &s.push)
            .positive(&[
                "length",
                "approach_height",
                "tip_width",
                "tip_height",
                "speed",
            ])
            .non_negative(&["clearance"]);
        let g = &s.grasp;
        v.numbers("sim.grasp", g)
            .positive(&[
                "opening",
                "finger_width",
                "finger_thickness",
                "finger_length",
            ])
            .positive(&["approach_height", "max_force", "close_speed"])
            .positive(&["lift_height", "lift_speed"])
            .non_negative(&[
                "depth_below_surface",
                "min_grasp_height",
                "tip_below_grasp_point",
            ])
            .non_negative(&["finger_friction", "hold_seconds"]);
        if g.tip_below_grasp_point >= g.finger_length {
            v.fail(
                "sim.grasp.tip_below_grasp_point",
                "must be shorter than sim.grasp.finger_length",
            );
        }
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
