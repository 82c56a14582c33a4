//! The push and grasp primitives, executed physically (ARCHITECTURE §4).
//!
//! Both take a heightmap cell and a rotation index k (θ = k · 360°/`sim.rotations`, measured in the
//! table plane from +x towards +y, i.e. from increasing column towards increasing row).
//! - **Push**: a closed fingertip is lowered from `approach_height` above the local surface
//!   until it meets something (found by sweeping its shape down), kept `clearance` above it,
//!   and moved `length` along θ (end clipped to the workspace) as a kinematic body; objects
//!   move by contact physics.
//! - **Grasp**: an RG2-like gripper centred on the pixel with its closing axis along θ. The
//!   open fingers are swept down from `approach_height` above the local surface until the grasp
//!   point (the middle of the pads, `tip_below_grasp_point` above the tips) reaches
//!   `local height − depth_below_surface`, not below `min_grasp_height` (VPG's rule); if they
//!   meet an object first they stop there (landed on a neighbour). Then a kinematic palm holds two dynamic
//!   fingers on motorised prismatic joints (force-limited), which close and are lifted.
//!   The grasp succeeds when an object is still held between the fingers after the lift and a
//!   short hold; that object is removed from the scene.
//!
//! The gripper has no palm collider: the fingers are what meets the scene.

use rapier3d::glamx::Quat;
use rapier3d::math::{Pose as RPose, Vector as Vec3};
use rapier3d::parry::query::ShapeCastOptions;
use rapier3d::prelude::*;
use serde::Serialize;

pub use opg_common::action::{rotation_angle, Action, Primitive};

use crate::error::SimError;
use crate::heightmap::{Heightmap, HeightmapProjector};
use crate::world::{ObjectStatus, SettleReport, Simulator, NOT_AN_OBJECT};

/// How far an object moved during a primitive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObjectMotion {
    /// Object index.
    pub index: usize,
    /// Displacement of its centre, m.
    pub distance: f32,
    /// Displacement of its centre in the table plane, m.
    pub planar: [f32; 2],
    /// Rotation angle between the old and new orientation, degrees.
    pub rotation_deg: f32,
}

/// What a primitive did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Outcome {
    /// The action executed.
    pub action: Action,
    /// World position of the pixel centre and the height used as "local surface", m.
    pub world_xy: [f32; 2],
    /// Height of the fingertips' lowest point when the motion began, m above the table.
    pub tip_height: f32,
    /// Whether the descent stopped on an object before reaching its target height.
    pub blocked_on_descent: bool,
    /// The grasped object (grasps only), removed from the scene.
    pub grasped: Option<usize>,
    /// Objects that moved more than 1 mm or turned more than 1° (the grasped one excluded).
    pub moved: Vec<ObjectMotion>,
    /// Objects that left the workspace and were removed.
    pub left_workspace: Vec<usize>,
    /// The fastest object's speed when the tool left the scene (the grasped one excluded),
    /// falling left out, m/s: above `physics.max_speed_after_primitive` the physics launched
    /// it. (A block lifted with the grasped one and slipping out falls freely from the lift
    /// height: gravity's doing, not a launch.)
    pub fastest_after: f32,
    /// Physics steps of the primitive itself and of the settle after it.
    pub physics_steps: u32,
    /// Whether the scene came to rest after the primitive.
    pub settled: bool,
}

/// Movement below these counts as not moved.
const MOVED_DISTANCE: f32 = 0.001;
const MOVED_DEGREES: f32 = 1.0;

/// Finger density, kg/m³: about 0.16 kg a finger. Very light fingers driven by a 40 N motor
/// out-muscle the contact solver and pass through the block they squeeze.
const FINGER_DENSITY: f32 = 20_000.0;
/// Extra solver iterations for the fingers' island (joint motor against contacts).
const FINGER_EXTRA_ITERATIONS: usize = 8;
/// Pads closer than this after the lift closed on nothing, m.
const MIN_HELD_GAP: f32 = 0.002;
/// A held object's centre lies within the pads' gap plus this, and at most this below the
/// fingertips, m.
const HELD_MARGIN: f32 = 0.01;
/// ... and within this of the closing axis along the pads (half the longest block, 10 cm), m.
const HELD_REACH: f32 = 0.06;

impl Simulator {
    /// Executes a primitive chosen on `heightmap` (the observation the decision was made on;
    /// its height at the pixel is the "local surface").
    pub fn execute(&mut self, action: Action, heightmap: &Heightmap) -> Result<Outcome, SimError> {
        self.execute_then(action, heightmap, true)
    }

    /// [`Simulator::execute`] for a clone that is dropped right after it (a counterfactual
    /// grasp, whose label is what it held): no settle after the primitive, and a grasp whose
    /// fingers closed onto each other ends before the lift, which could not make them hold
    /// anything. `grasped`, `tip_height` and `blocked_on_descent` are `execute`'s; `moved`,
    /// `left_workspace`, `fastest_after` and `settled` (false) describe the scene as the tool
    /// left it, not at rest.
    pub fn execute_and_discard(
        &mut self,
        action: Action,
        heightmap: &Heightmap,
    ) -> Result<Outcome, SimError> {
        self.execute_then(action, heightmap, false)
    }

    fn execute_then(
        &mut self,
        action: Action,
        heightmap: &Heightmap,
        keep_scene: bool,
    ) -> Result<Outcome, SimError> {
        let projector = HeightmapProjector::new(&self.config.workspace, &self.config.heightmap);
        let (row, col) = action.cell();
        let (x, y) = projector.cell_center(row, col)?;
        let rotations = self.config.rotations;
        if action.rotation_index() >= rotations {
            return Err(SimError::RotationOutOfRange {
                index: action.rotation_index(),
                count: rotations,
            });
        }
        if heightmap.size != projector.size() {
            return Err(SimError::Scene(format!(
                "heightmap is {}×{} but the configuration makes {}×{}",
                heightmap.size,
                heightmap.size,
                projector.size(),
                projector.size()
            )));
        }
        let local = heightmap.height_at(row, col);
        let theta = rotation_angle(action.rotation_index(), rotations);
        let before: Vec<(usize, crate::scene::Pose)> = self
            .in_scene()
            .map(|i| (i, self.pose(i).expect("in scene")))
            .collect();
        let start_steps = self.physics_steps;
        let (tip_height, blocked, grasped) = match action.primitive {
            Primitive::Push => {
                let (tip, blocked) = self.run_push(x, y, theta, local);
                (tip, blocked, None)
            }
            Primitive::Grasp => self.run_grasp(x, y, theta, local, keep_scene),
        };
        let fastest_after = self
            .in_scene()
            .filter(|&i| Some(i) != grasped)
            .map(|i| {
                let v = self.velocity(i).expect("in scene");
                Vec3::new(v.x, v.y, v.z.max(0.0)).length()
            })
            .fold(0.0, f32::max);
        if let Some(g) = grasped {
            self.remove_object(g, ObjectStatus::Grasped);
        }
        let at_rest = keep_scene && {
            let SettleReport { at_rest, .. } = self.settle();
            at_rest
        };
        let mut moved = Vec::new();
        let mut left_workspace = Vec::new();
        for (i, old) in before {
            match self.objects[i].status {
                ObjectStatus::InScene => {
                    let new = self.pose(i).expect("in scene");
                    let delta = new.position - old.position;
                    let degrees = old.rotation.angle_between(new.rotation).to_degrees();
                    if delta.length() > MOVED_DISTANCE || degrees > MOVED_DEGREES {
                        moved.push(ObjectMotion {
                            index: i,
                            distance: delta.length(),
                            planar: [delta.x, delta.y],
                            rotation_deg: degrees,
                        });
                    }
                }
                ObjectStatus::LeftWorkspace => left_workspace.push(i),
                ObjectStatus::Grasped => {}
            }
        }
        Ok(Outcome {
            action,
            world_xy: [x, y],
            tip_height,
            blocked_on_descent: blocked,
            grasped,
            moved,
            left_workspace,
            fastest_after,
            physics_steps: (self.physics_steps - start_steps) as u32,
            settled: at_rest,
        })
    }

    /// Sweeps `shape` at `pose` straight down by at most `distance`; returns the distance
    /// travelled before the first contact with anything, or `None` if the path is clear.
    fn sweep_down(&self, pose: RPose, shape: &dyn Shape, distance: f32) -> Option<f32> {
        let options = ShapeCastOptions {
            max_time_of_impact: distance,
            target_distance: 0.0,
            stop_at_penetration: true,
            compute_impact_geometry_on_penetration: false,
        };
        self.world
            .cast_shape(
                &pose,
                Vec3::new(0.0, 0.0, -1.0),
                shape,
                options,
                QueryFilter::default(),
            )
            .map(|(_, hit)| hit.time_of_impact)
    }

    fn steps_for(&self, seconds: f32) -> u32 {
        (seconds * self.config.physics.timestep_hz).ceil().max(1.0) as u32
    }

    /// Returns (tip height above the table, whether it stopped on an object).
    fn run_push(&mut self, x: f32, y: f32, theta: f32, local: f32) -> (f32, bool) {
        let cfg = self.config.push.clone();
        let table = self.config.workspace.z[0];
        let (hw, hh) = (cfg.tip_width / 2.0, cfg.tip_height / 2.0);
        let shape = Cuboid::new(Vec3::new(hw, hw, hh));
        let rotation = Quat::from_rotation_z(theta);
        let start_bottom = table + local + cfg.approach_height;
        let fall = start_bottom - table;
        let travelled = self
            .sweep_down(
                RPose::from_parts(Vec3::new(x, y, start_bottom + hh), rotation),
                &shape,
                fall,
            )
            .unwrap_or(fall);
        let blocked = travelled < fall - 1e-4;
        let bottom = (start_bottom - travelled + cfg.clearance).max(table + cfg.clearance);
        let start = Vec3::new(x, y, bottom + hh);
        let dir = Vec3::new(theta.cos(), theta.sin(), 0.0);
        let ws = &self.config.workspace;
        let end_xy = [
            (x + dir.x * cfg.length).clamp(ws.x[0], ws.x[1]),
            (y + dir.y * cfg.length).clamp(ws.y[0], ws.y[1]),
        ];
        let end = Vec3::new(end_xy[0], end_xy[1], start.z);
        let tip = self.world.insert_body(
            RigidBodyBuilder::kinematic_position_based().pose(RPose::from_parts(start, rotation)),
        );
        let collider = ColliderBuilder::new(SharedShape::new(shape))
            .friction(self.config.physics.object_friction)
            .user_data(NOT_AN_OBJECT);
        self.world
            .colliders
            .insert_with_parent(collider, tip, &mut self.world.bodies);
        let steps = self.steps_for((end - start).length() / cfg.speed);
        for s in 1..=steps {
            let t = s as f32 / steps as f32;
            self.world.bodies[tip].set_next_kinematic_translation(start.lerp(end, t));
            self.step();
        }
        self.world.remove_body(tip);
        (bottom - table, blocked)
    }

    /// Returns (tip height, whether the descent stopped on an object, the held object).
    /// Returns (tip height above the table, whether it stopped on an object, what it held).
    /// Without `keep_scene` (the scene is dropped after), fingers that closed onto each other
    /// end the grasp there: nothing can be held, so the lift is not simulated.
    fn run_grasp(
        &mut self,
        x: f32,
        y: f32,
        theta: f32,
        local: f32,
        keep_scene: bool,
    ) -> (f32, bool, Option<usize>) {
        let cfg = self.config.grasp.clone();
        let table = self.config.workspace.z[0];
        let rotation = Quat::from_rotation_z(theta);
        let finger_half = Vec3::new(
            cfg.finger_thickness / 2.0,
            cfg.finger_width / 2.0,
            cfg.finger_length / 2.0,
        );
        let offset = cfg.opening / 2.0 + cfg.finger_thickness / 2.0;
        // Descent: sweep both open fingers together.
        let pair = SharedShape::compound(vec![
            (
                RPose::from_translation(Vec3::new(offset, 0.0, 0.0)),
                SharedShape::cuboid(finger_half.x, finger_half.y, finger_half.z),
            ),
            (
                RPose::from_translation(Vec3::new(-offset, 0.0, 0.0)),
                SharedShape::cuboid(finger_half.x, finger_half.y, finger_half.z),
            ),
        ]);
        let grasp_point = (local - cfg.depth_below_surface).max(cfg.min_grasp_height);
        let target_bottom = table + grasp_point - cfg.tip_below_grasp_point;
        let start_bottom = table + local + cfg.approach_height;
        let fall = start_bottom - target_bottom;
        let travelled = self
            .sweep_down(
                RPose::from_parts(Vec3::new(x, y, start_bottom + finger_half.z), rotation),
                pair.as_ref(),
                fall,
            )
            .unwrap_or(fall);
        let blocked = travelled < fall - 1e-4;
        let bottom = start_bottom - travelled;
        // Palm origin at the fingers' top; fingers hang below it.
        let palm_start = Vec3::new(x, y, bottom + cfg.finger_length);
        let palm = self.world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .pose(RPose::from_parts(palm_start, rotation)),
        );
        let mut fingers = Vec::new();
        for side in [1.0f32, -1.0] {
            let local_centre = Vec3::new(side * offset, 0.0, -finger_half.z);
            let body = RigidBodyBuilder::dynamic()
                .pose(RPose::from_parts(
                    palm_start + rotation * local_centre,
                    rotation,
                ))
                .can_sleep(false)
                .additional_solver_iterations(FINGER_EXTRA_ITERATIONS)
                .ccd_enabled(true);
            let collider = ColliderBuilder::cuboid(finger_half.x, finger_half.y, finger_half.z)
                .density(FINGER_DENSITY)
                .friction(cfg.finger_friction)
                .friction_combine_rule(CoefficientCombineRule::Max)
                .user_data(NOT_AN_OBJECT);
            let (finger, _) = self.world.insert(body, collider);
            let joint = PrismaticJointBuilder::new(Vec3::X)
                .local_anchor1(Vec3::new(0.0, 0.0, -finger_half.z))
                .local_anchor2(Vec3::ZERO)
                .limits(if side > 0.0 {
                    [finger_half.x, offset]
                } else {
                    [-offset, -finger_half.x]
                })
                .motor_velocity(-side * cfg.close_speed, 1.0e4)
                .motor_max_force(cfg.max_force);
            self.world.insert_impulse_joint(palm, finger, joint);
            fingers.push(finger);
        }
        // Close.
        for _ in 0..self.steps_for(cfg.opening / 2.0 / cfg.close_speed + 0.1) {
            self.step();
        }
        let closed_on_nothing = || {
            let gap = self.pad_gap(&fingers, RPose::from_parts(palm_start, rotation));
            gap <= MIN_HELD_GAP
        };
        if !keep_scene && closed_on_nothing() {
            self.remove_tool(palm, &fingers);
            return (bottom - table, blocked, None);
        }
        let heights_before: Vec<(usize, f32)> = self
            .in_scene()
            .map(|i| (i, self.pose(i).expect("in scene").position.z))
            .collect();
        // Lift, then hold.
        let lift_steps = self.steps_for(cfg.lift_height / cfg.lift_speed);
        let palm_end = palm_start + Vec3::new(0.0, 0.0, cfg.lift_height);
        for s in 1..=lift_steps {
            let t = s as f32 / lift_steps as f32;
            self.world.bodies[palm].set_next_kinematic_translation(palm_start.lerp(palm_end, t));
            self.step();
        }
        for _ in 0..self.steps_for(cfg.hold_seconds) {
            self.world.bodies[palm].set_next_kinematic_translation(palm_end);
            self.step();
        }
        // Held: lifted at least half the lift height, between the finger pads. Fingers that closed
        // onto each other hold nothing, whatever rose with them.
        let palm_pose = RPose::from_parts(palm_end, rotation);
        let gap = self.pad_gap(&fingers, palm_pose);
        let mut held: Option<(usize, f32)> = None;
        if gap > MIN_HELD_GAP {
            for (i, z0) in heights_before {
                let p = self.pose(i).expect("in scene").position;
                if p.z - z0 < cfg.lift_height * 0.5 {
                    continue;
                }
                let local = palm_pose.inverse_transform_point(p);
                let between = local.x.abs() < gap / 2.0 + HELD_MARGIN
                    && local.y.abs() < HELD_REACH
                    && local.z < 0.0
                    && local.z > -cfg.finger_length - HELD_MARGIN;
                let off_axis = local.x.hypot(local.y);
                if between && held.is_none_or(|(_, best)| off_axis < best) {
                    held = Some((i, off_axis));
                }
            }
        }
        self.remove_tool(palm, &fingers);
        (bottom - table, blocked, held.map(|(i, _)| i))
    }

    /// Takes the gripper (its palm and the fingers jointed to it) out of the world.
    fn remove_tool(&mut self, palm: RigidBodyHandle, fingers: &[RigidBodyHandle]) {
        for &finger in fingers {
            self.world.remove_body(finger);
        }
        self.world.remove_body(palm);
    }

    /// The free gap between the two fingers' pads (finger bodies `fingers`, +x side first)
    /// seen from the palm at `palm_pose`, m.
    fn pad_gap(&self, fingers: &[RigidBodyHandle], palm_pose: RPose) -> f32 {
        let pads: Vec<f32> = fingers
            .iter()
            .map(|&f| {
                palm_pose
                    .inverse_transform_point(self.world.bodies[f].translation())
                    .x
            })
            .collect();
        (pads[0] - pads[1]) - self.config.grasp.finger_thickness
    }
}
