//! The physical scene: a rapier3d world with the table and the blocks, settle detection, and
//! the bookkeeping of which objects are still in the scene.
//!
//! Objects keep the index they were created with for the whole episode (a grasped object's
//! index is not reused), so a target index stays meaningful across primitives.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Quat;
use rapier3d::math::{Pose as RPose, Vector as Vec3};
use rapier3d::prelude::*;

use opg_common::config::SimConfig;

use crate::case_file::CaseFile;
use crate::error::SimError;
use crate::mesh::{MeshId, MeshLibrary};
use crate::scene::{palette, ObjectSpec, Palette, Pose};

/// Collider user data of everything that is not a block (table, gripper parts).
pub(crate) const NOT_AN_OBJECT: u128 = u128::MAX;

/// Most objects one scene may hold (object ids are `u16` in images; far above any protocol).
pub const MAX_OBJECTS: usize = 1024;

/// Where an object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectStatus {
    /// On the table, inside the workspace.
    InScene,
    /// Removed by a successful grasp.
    Grasped,
    /// Left the workspace (pushed out or fell) and was removed.
    LeftWorkspace,
}

/// One object of the scene.
#[derive(Debug, Clone)]
pub struct SceneObject {
    /// What it is and where it started.
    pub spec: ObjectSpec,
    /// Its status now.
    pub status: ObjectStatus,
    /// Where its centre was when it was removed (grasped or left the workspace).
    pub last_position: Option<Vec3>,
    body: Option<RigidBodyHandle>,
}

/// How a settle ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SettleReport {
    /// Physics steps taken.
    pub steps: u32,
    /// True when the scene came to rest; false when `max_seconds` ran out first.
    pub at_rest: bool,
}

/// The clutter simulator: physics world, objects, and (in sibling modules) rendering,
/// heightmaps, masks and primitives.
pub struct Simulator {
    pub(crate) config: SimConfig,
    pub(crate) world: PhysicsWorld,
    pub(crate) objects: Vec<SceneObject>,
    pub(crate) physics_steps: u64,
}

impl std::fmt::Debug for Simulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator")
            .field("objects", &self.objects.len())
            .field("in_scene", &self.in_scene().count())
            .field("physics_steps", &self.physics_steps)
            .finish()
    }
}

/// A clone is the same simulation, not a rebuilt one: every piece of rapier state that a step
/// reads (bodies with their velocities and sleep flags, colliders, islands, the broad phase's
/// tree, the narrow phase's contact pairs and their cached impulses, joints, the CCD solver)
/// is copied, so the clone's future is bit for bit the original's. Only rapier's pipelines are
/// made anew: they hold scratch buffers that every step overwrites before reading.
impl Clone for Simulator {
    fn clone(&self) -> Self {
        let w = &self.world;
        Simulator {
            config: self.config.clone(),
            world: PhysicsWorld {
                gravity: w.gravity,
                integration_parameters: w.integration_parameters,
                physics_pipeline: PhysicsPipeline::new(),
                collision_pipeline: CollisionPipeline::new(),
                islands: w.islands.clone(),
                broad_phase: w.broad_phase.clone(),
                narrow_phase: w.narrow_phase.clone(),
                bodies: w.bodies.clone(),
                colliders: w.colliders.clone(),
                impulse_joints: w.impulse_joints.clone(),
                multibody_joints: w.multibody_joints.clone(),
                soft_bodies: w.soft_bodies.clone(),
                ccd_solver: w.ccd_solver.clone(),
            },
            objects: self.objects.clone(),
            physics_steps: self.physics_steps,
        }
    }
}

/// Drop height of a block's centre above the target's top in [`BlockDrop::onto_target`], m.
pub const DROP_ABOVE_M: f32 = 0.05;
/// Largest offset of a block from the target's centre in [`BlockDrop::onto_target`], m.
pub const DROP_SPREAD_M: f32 = 0.015;

/// Blocks dropped onto an object ([`Simulator::drop_blocks_onto`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockDrop {
    /// How many, one after the other.
    pub count: usize,
    /// Drop height of a block's centre above the object's top, m.
    pub above_m: f32,
    /// Largest offset of a block from the object's centre in x and in y, m.
    pub spread_m: f32,
}

impl BlockDrop {
    /// `count` blocks placed as the challenging suite places its extra ones: 5 cm above the
    /// object's top, within 1.5 cm of its centre.
    pub fn onto_target(count: usize) -> Self {
        BlockDrop {
            count,
            above_m: DROP_ABOVE_M,
            spread_m: DROP_SPREAD_M,
        }
    }
}

impl Simulator {
    /// An empty table.
    pub fn new(config: &SimConfig) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vec3::new(0.0, 0.0, -9.81);
        let params = &mut world.integration_parameters;
        params.dt = 1.0 / config.physics.timestep_hz;
        params.length_unit = config.physics.length_unit;
        params.num_solver_iterations = config.physics.solver_iterations as usize;
        params.contact_softness.natural_frequency = config.physics.contact_natural_frequency;
        let ws = &config.workspace;
        // A table far larger than the workspace: objects pushed out stay on it until removed.
        let table = ColliderBuilder::cuboid(1.0, 1.0, 0.05)
            .translation(Vec3::new(
                (ws.x[0] + ws.x[1]) / 2.0,
                (ws.y[0] + ws.y[1]) / 2.0,
                ws.z[0] - 0.05,
            ))
            .friction(config.physics.table_friction)
            .user_data(NOT_AN_OBJECT);
        world.colliders.insert(table);
        Simulator {
            config: config.clone(),
            world,
            objects: Vec::new(),
            physics_steps: 0,
        }
    }

    /// Places objects at the given poses without settling.
    pub fn from_specs(config: &SimConfig, specs: &[ObjectSpec]) -> Result<Self, SimError> {
        let mut sim = Self::new(config);
        for spec in specs {
            sim.add_object(spec.clone())?;
        }
        Ok(sim)
    }

    /// A scene from a case file (objects at the file's poses, not yet settled).
    pub fn from_case(config: &SimConfig, case: &CaseFile) -> Result<Self, SimError> {
        Self::from_specs(config, &case.objects)
    }

    /// A random scene: `count` objects dropped one by one at random x, y inside the workspace
    /// shrunk by `drop.margin`, at `drop.height`, with uniformly random orientation, each let
    /// come to rest before the next; then the whole scene settles and objects that rolled out
    /// of the workspace are removed. Deterministic for a seed.
    pub fn random(
        config: &SimConfig,
        count: usize,
        palette: Palette,
        seed: u64,
    ) -> Result<Self, SimError> {
        if count == 0 || count > MAX_OBJECTS {
            return Err(SimError::Scene(format!(
                "object count {count} is outside 1..={MAX_OBJECTS}"
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sim = Self::new(config);
        let lib = MeshLibrary::get();
        let colors = scene_colors(&mut rng, palette, count);
        let (ws, drop) = (&config.workspace, &config.drop);
        for (color, label) in colors {
            let mesh = MeshId(rng.random_range(0..lib.len()) as u8);
            let x = rng.random_range(ws.x[0] + drop.margin..ws.x[1] - drop.margin);
            let y = rng.random_range(ws.y[0] + drop.margin..ws.y[1] - drop.margin);
            let rotation = random_rotation(&mut rng);
            let pose = Pose {
                position: Vec3::new(x, y, ws.z[0] + drop.height),
                rotation,
            };
            sim.drop_object(ObjectSpec {
                mesh,
                color,
                label,
                pose,
            })?;
        }
        sim.settle();
        Ok(sim)
    }

    /// Adds one object at its spec pose and lets it fall and come to rest (at most
    /// `drop.max_seconds_per_object`), as random scenes are built; returns its index.
    pub fn drop_object(&mut self, spec: ObjectSpec) -> Result<usize, SimError> {
        let index = self.add_object(spec)?;
        let steps =
            (self.config.drop.max_seconds_per_object * self.config.physics.timestep_hz).ceil();
        self.run_until_still(steps as u32, Some(index));
        Ok(index)
    }

    /// Drops `drop.count` blocks onto object `target`, one after the other: each from
    /// `drop.above_m` over the target's top at up to `drop.spread_m` from its centre in x and y,
    /// a random mesh and orientation, let come to rest; then the scene settles and objects that
    /// left the workspace are removed. Deterministic for a seed. (The challenging suite's extra
    /// blocks and the training curriculum's buried targets.)
    pub fn drop_blocks_onto(
        &mut self,
        target: usize,
        drop: BlockDrop,
        seed: u64,
        color: [u8; 3],
        label: Option<&str>,
    ) -> Result<(), SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let lib = MeshLibrary::get();
        for _ in 0..drop.count {
            let centre = self.pose(target)?.position;
            let top = self.top_height(target)?;
            let (dx, dy) = (
                rng.random_range(-drop.spread_m..=drop.spread_m),
                rng.random_range(-drop.spread_m..=drop.spread_m),
            );
            let mesh = MeshId(rng.random_range(0..lib.len()) as u8);
            let rotation = random_rotation(&mut rng);
            let mut position = centre;
            position.x += dx;
            position.y += dy;
            position.z = top + drop.above_m;
            self.drop_object(ObjectSpec {
                mesh,
                color,
                label: label.map(str::to_owned),
                pose: Pose { position, rotation },
            })?;
        }
        self.settle();
        self.remove_outside_workspace();
        Ok(())
    }

    /// A uniformly random orientation (for dropped objects).
    pub fn random_orientation(rng: &mut ChaCha8Rng) -> Quat {
        random_rotation(rng)
    }

    /// Adds one object (awake, at its spec pose) and returns its index.
    pub fn add_object(&mut self, spec: ObjectSpec) -> Result<usize, SimError> {
        if self.objects.len() >= MAX_OBJECTS {
            return Err(SimError::Scene(format!(
                "a scene holds at most {MAX_OBJECTS} objects"
            )));
        }
        let index = self.objects.len();
        let mesh = MeshLibrary::get().mesh(spec.mesh);
        let body = RigidBodyBuilder::dynamic()
            .pose(RPose::from_parts(spec.pose.position, spec.pose.rotation))
            .can_sleep(true);
        let collider = ColliderBuilder::new(mesh.shape.clone())
            .density(self.config.physics.object_density)
            .friction(self.config.physics.object_friction)
            .restitution(0.0)
            .user_data(index as u128);
        let (handle, _) = self.world.insert(body, collider);
        self.objects.push(SceneObject {
            spec,
            status: ObjectStatus::InScene,
            last_position: None,
            body: Some(handle),
        });
        Ok(index)
    }

    /// The simulator's configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Every object ever placed, by index, with its status.
    pub fn objects(&self) -> &[SceneObject] {
        &self.objects
    }

    /// Indices of the objects still in the scene.
    pub fn in_scene(&self) -> impl Iterator<Item = usize> + '_ {
        self.objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.status == ObjectStatus::InScene)
            .map(|(i, _)| i)
    }

    /// The height of an object's highest vertex in its current pose, m.
    pub fn top_height(&self, index: usize) -> Result<f32, SimError> {
        Ok(self.height_extent(index)?.1)
    }

    /// The height of an object's lowest vertex in its current pose, m.
    pub fn bottom_height(&self, index: usize) -> Result<f32, SimError> {
        Ok(self.height_extent(index)?.0)
    }

    /// The heights of an object's lowest and highest vertex in its current pose, m.
    fn height_extent(&self, index: usize) -> Result<(f32, f32), SimError> {
        let pose = self.pose(index)?;
        let mesh = MeshLibrary::get().mesh(self.objects[index].spec.mesh);
        Ok(mesh
            .vertices
            .iter()
            .map(|&v| pose.transform_point(v).z)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), z| {
                (lo.min(z), hi.max(z))
            }))
    }

    /// The velocity of an object's centre, m/s.
    pub fn velocity(&self, index: usize) -> Result<Vec3, SimError> {
        Ok(self.world.bodies[self.body(index)?].linvel())
    }

    /// Runs `steps` physics steps as they come, without waiting for rest or removing anything
    /// (to look at a scene in motion; primitives and `settle` are the ordinary way on).
    pub fn advance(&mut self, steps: u32) {
        for _ in 0..steps {
            self.step();
        }
    }

    /// The current pose of an object in the scene.
    pub fn pose(&self, index: usize) -> Result<Pose, SimError> {
        let handle = self.body(index)?;
        let p = self.world.bodies[handle].position();
        Ok(Pose {
            position: p.translation,
            rotation: p.rotation,
        })
    }

    /// Physics steps taken since the scene was created.
    pub fn physics_steps(&self) -> u64 {
        self.physics_steps
    }

    /// The raw bits of every in-scene pose (translation, rotation), for determinism checks.
    pub fn pose_bits(&self) -> Vec<(usize, [u32; 7])> {
        self.in_scene()
            .map(|i| {
                let p = self.pose(i).expect("in-scene objects have bodies");
                let (t, q) = (p.position, p.rotation);
                (i, [t.x, t.y, t.z, q.x, q.y, q.z, q.w].map(f32::to_bits))
            })
            .collect()
    }

    pub(crate) fn body(&self, index: usize) -> Result<RigidBodyHandle, SimError> {
        let object = self
            .objects
            .get(index)
            .ok_or_else(|| SimError::NoSuchObject {
                index,
                reason: format!("the scene has {} objects", self.objects.len()),
            })?;
        object.body.ok_or_else(|| SimError::NoSuchObject {
            index,
            reason: format!("{:?}", object.status),
        })
    }

    /// One physics step.
    pub(crate) fn step(&mut self) {
        self.world.step();
        self.physics_steps += 1;
    }

    /// Steps until the scene is at rest (ARCHITECTURE §4 settle detection) or `settle.max_seconds`
    /// runs out, then removes objects that left the workspace and puts the rest to sleep so
    /// that later work only simulates what a primitive disturbs.
    pub fn settle(&mut self) -> SettleReport {
        let max_steps =
            (self.config.settle.max_seconds * self.config.physics.timestep_hz).ceil() as u32;
        let report = self.run_until_still(max_steps, None);
        self.remove_outside_workspace();
        if report.at_rest {
            // Rest for rapier too: make every object eligible for sleep so that rapier's
            // island manager puts the still islands to sleep on one more step, and later
            // primitives only simulate what they disturb. Not `RigidBody::sleep()`: a body
            // put to sleep by hand (rapier 0.36) lost its table contact when fingers woke it
            // and fell through the table (issue #16: coordination-07's slab).
            for i in self.in_scene().collect::<Vec<_>>() {
                let handle = self.objects[i].body.expect("in-scene objects have bodies");
                let activation = self.world.bodies[handle].activation_mut();
                activation.time_since_can_sleep = activation.time_until_sleep;
            }
            self.step();
        }
        report
    }

    /// Steps until every object (or just `only`) has been still for `quiet_steps` steps.
    fn run_until_still(&mut self, max_steps: u32, only: Option<usize>) -> SettleReport {
        let quiet_needed = self.config.settle.quiet_steps;
        let mut quiet = 0;
        let mut steps = 0;
        while steps < max_steps {
            self.step();
            steps += 1;
            let still = match only {
                Some(i) => self.is_still(i),
                None => self.in_scene().all(|i| self.is_still(i)),
            };
            quiet = if still { quiet + 1 } else { 0 };
            if quiet >= quiet_needed {
                return SettleReport {
                    steps,
                    at_rest: true,
                };
            }
        }
        SettleReport {
            steps,
            at_rest: false,
        }
    }

    fn is_still(&self, index: usize) -> bool {
        let Some(handle) = self.objects[index].body else {
            return true;
        };
        let body = &self.world.bodies[handle];
        body.is_sleeping()
            || (body.linvel().length() < self.config.settle.linear_speed
                && body.angvel().length() < self.config.settle.angular_speed)
    }

    /// Removes every object whose centre left the workspace box; returns their indices.
    pub fn remove_outside_workspace(&mut self) -> Vec<usize> {
        let ws = self.config.workspace.clone();
        let outside: Vec<usize> = self
            .in_scene()
            .filter(|&i| {
                let p = self.pose(i).expect("in-scene").position;
                !(ws.x[0]..=ws.x[1]).contains(&p.x)
                    || !(ws.y[0]..=ws.y[1]).contains(&p.y)
                    || p.z < ws.z[0] - 0.02
                    || p.z > ws.z[1]
            })
            .collect();
        for &i in &outside {
            self.remove_object(i, ObjectStatus::LeftWorkspace);
        }
        outside
    }

    pub(crate) fn remove_object(&mut self, index: usize, status: ObjectStatus) {
        if let Some(handle) = self.objects[index].body.take() {
            let last = self.world.bodies[handle].translation();
            self.objects[index].last_position = Some(last);
            self.world.remove_body(handle);
        }
        self.objects[index].status = status;
    }
}

/// Colours (and GTI labels) for a random scene of `count` objects.
fn scene_colors(
    rng: &mut ChaCha8Rng,
    palette: Palette,
    count: usize,
) -> Vec<([u8; 3], Option<String>)> {
    match palette {
        Palette::Vpg => {
            // VPG cycles through its palette; the cycle starts at a random colour.
            let start = rng.random_range(0..palette::VPG.len());
            (0..count)
                .map(|i| (palette::VPG[(start + i) % palette::VPG.len()].1, None))
                .collect()
        }
        Palette::Gti => {
            let targets = &palette::GTI_LABELS[1..];
            let start = rng.random_range(0..targets.len());
            (0..count)
                .map(|i| {
                    let label = if i % 2 == 0 {
                        targets[(start + i / 2) % targets.len()]
                    } else {
                        "block"
                    };
                    (
                        palette::gti_label_color(label).expect("known label"),
                        Some(label.to_string()),
                    )
                })
                .collect()
        }
    }
}

/// A uniformly distributed rotation (Shoemake's method).
fn random_rotation(rng: &mut ChaCha8Rng) -> Quat {
    let (u1, u2, u3): (f32, f32, f32) = (rng.random(), rng.random(), rng.random());
    let tau = std::f32::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    Quat::from_xyzw(
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
        b * (tau * u3).cos(),
    )
    .normalize()
}
