//! The simulator over many random primitives on cluttered scenes (issue #16): a clone is the
//! same simulation as its original, bit for bit, and grasps and pushes behave physically —
//! nothing ends below the table, nothing is launched, and an object leaves the workspace only
//! over one of its edges.

use opg_common::config::SimConfig;
use opg_sim::mesh::{MeshId, MeshLibrary};
use opg_sim::scene::Pose;
use opg_sim::{
    load_case, Action, ObjectSpec, ObjectStatus, Observation, Outcome, Palette, Perception,
    Primitive, Simulator, NO_OBJECT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::Vector as Vec3;

fn config() -> SimConfig {
    opg_common::Config::embedded_default().sim
}

/// A random primitive: on an object's cell four times in five (so fingers and tips land on
/// blocks, the case where bugs hide), anywhere otherwise; any rotation.
fn random_action(rng: &mut ChaCha8Rng, obs: &Observation, primitive: Option<Primitive>) -> Action {
    let side = obs.heightmap.size;
    let occupied: Vec<usize> = (0..side * side)
        .filter(|&k| obs.heightmap.ids[k] != NO_OBJECT)
        .collect();
    let cell = if !occupied.is_empty() && rng.random_bool(0.8) {
        occupied[rng.random_range(0..occupied.len())]
    } else {
        rng.random_range(0..side * side)
    };
    let primitive = primitive.unwrap_or(if rng.random_bool(0.5) {
        Primitive::Push
    } else {
        Primitive::Grasp
    });
    Action::at(primitive, cell / side, cell % side, rng.random_range(0..16))
}

#[test]
fn a_clone_repeats_its_original_bit_for_bit() {
    let cfg = config();
    let perception = Perception::new(&cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let mut states = 0;
    // 10 random-30 scenes; three states of each (the settled scene, then the scene after each
    // round of 10 primitives), each cloned and both copies given the same 10 primitives.
    for seed in 0..10 {
        let mut original = Simulator::random(&cfg, 30, Palette::Vpg, 500 + seed).unwrap();
        for _round in 0..3 {
            let mut clone = original.clone();
            states += 1;
            for step in 0..10 {
                let obs = perception.observe(&original);
                let action = random_action(&mut rng, &obs, None);
                let a = original.execute(action, &obs.heightmap).unwrap();
                let b = clone.execute(action, &obs.heightmap).unwrap();
                let at = format!("scene {seed}, state {states}, step {step}, {action:?}");
                assert_eq!(a, b, "outcomes differ: {at}");
                assert_eq!(
                    original.pose_bits(),
                    clone.pose_bits(),
                    "poses differ: {at}"
                );
                assert_eq!(original.physics_steps(), clone.physics_steps(), "{at}");
            }
        }
    }
    assert_eq!(states, 30);
}

#[test]
fn a_grasp_left_unsettled_holds_what_the_settled_one_holds() {
    let cfg = config();
    let perception = Perception::new(&cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let (mut held, mut saved, mut cut_short) = (0, 0u64, 0);
    for seed in 0..6 {
        let scene = Simulator::random(&cfg, 30, Palette::Vpg, 700 + seed).unwrap();
        let obs = perception.observe(&scene);
        for step in 0..10 {
            let action = random_action(&mut rng, &obs, Some(Primitive::Grasp));
            let (mut settled, mut discarded) = (scene.clone(), scene.clone());
            let a = settled.execute(action, &obs.heightmap).unwrap();
            let b = discarded
                .execute_and_discard(action, &obs.heightmap)
                .unwrap();
            let at = format!("scene {seed}, grasp {step}, {action:?}");
            assert_eq!(
                (a.grasped, a.tip_height, a.blocked_on_descent),
                (b.grasped, b.tip_height, b.blocked_on_descent),
                "{at}"
            );
            assert!(!b.settled, "{at}");
            assert!(
                b.physics_steps < a.physics_steps,
                "{at}: the settle is skipped"
            );
            held += a.grasped.is_some() as u32;
            saved += u64::from(a.physics_steps - b.physics_steps);
            // Closed on nothing: the lift and hold (96 steps at 240 Hz) are not simulated.
            cut_short += (a.physics_steps - b.physics_steps > 90) as u32;
        }
    }
    assert!(held > 0, "some grasps held something");
    assert!(cut_short > 0 && saved > 0, "{cut_short} grasps cut short");
    eprintln!("{held} of 60 grasps held something, {cut_short} cut short, {saved} steps saved");
}

#[test]
fn a_clone_taken_while_objects_move_keeps_their_velocities() {
    let cfg = config();
    let mut original = Simulator::random(&cfg, 15, Palette::Vpg, 7).unwrap();
    // A block dropped from 15 cm: clone it mid-fall, 0.1 s after release.
    let spec = ObjectSpec {
        mesh: MeshId(3),
        color: [200, 50, 50],
        label: None,
        pose: Pose {
            position: Vec3::new(-0.5, 0.0, 0.15),
            rotation: rapier3d::glamx::Quat::from_rotation_x(0.3),
        },
    };
    original.add_object(spec).unwrap();
    original.advance(24);
    let mut clone = original.clone();
    assert_eq!(original.pose_bits(), clone.pose_bits());
    let a = original.settle();
    let b = clone.settle();
    assert_eq!(a, b);
    assert_eq!(original.pose_bits(), clone.pose_bits(), "the fall diverged");
    // Rebuilding from the poses alone is not a clone: the falling block has lost its speed.
    let mut rebuilt = Simulator::new(&cfg);
    let mut moving = Simulator::random(&cfg, 15, Palette::Vpg, 7).unwrap();
    moving
        .add_object(original.objects()[15].spec.clone())
        .unwrap();
    moving.advance(24);
    for i in moving.in_scene().collect::<Vec<_>>() {
        let mut spec = moving.objects()[i].spec.clone();
        spec.pose = moving.pose(i).unwrap();
        rebuilt.add_object(spec).unwrap();
    }
    rebuilt.settle();
    assert_ne!(
        rebuilt.pose_bits().last().map(|p| p.1),
        original.pose_bits().last().map(|p| p.1),
        "a rebuilt world should not match (the test would prove nothing)"
    );
}

/// A settled GTI coordination preset with two blocks dropped onto its target, as the
/// challenging suite builds them.
fn challenging_scene(cfg: &SimConfig, preset: usize, seed: u64) -> Simulator {
    let data = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/gti/preset");
    let case = load_case(
        &data.join(format!("coordination-{preset:02}.txt")),
        &cfg.workspace,
    )
    .unwrap();
    let target = case.target.unwrap();
    let mut sim = Simulator::from_case(cfg, &case).unwrap();
    sim.settle();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..2 {
        let mut position = sim.pose(target).unwrap().position;
        position.x += rng.random_range(-0.015..=0.015);
        position.y += rng.random_range(-0.015..=0.015);
        position.z = sim.top_height(target).unwrap() + 0.05;
        sim.drop_object(ObjectSpec {
            mesh: MeshId(rng.random_range(0..MeshLibrary::get().len()) as u8),
            color: [184, 179, 168],
            label: Some("block".into()),
            pose: Pose {
                position,
                rotation: Simulator::random_orientation(&mut rng),
            },
        })
        .unwrap();
    }
    sim.settle();
    sim
}

/// Contact is soft: a resting block's lowest vertex may sink this far into the table, m.
const TABLE_TOLERANCE_M: f32 = 0.003;

/// Checks the scene after a primitive; returns a description of each violation.
fn physical_violations(sim: &Simulator, cfg: &SimConfig, out: &Outcome) -> Vec<String> {
    let mut bad = Vec::new();
    let ws = &cfg.workspace;
    for i in sim.in_scene() {
        let p = sim.pose(i).unwrap().position;
        let lowest = sim.bottom_height(i).unwrap();
        if lowest < ws.z[0] - TABLE_TOLERANCE_M {
            bad.push(format!(
                "object {i} reaches {lowest:.4} m, below the table (centre {p:?})"
            ));
        }
    }
    if out.fastest_after > cfg.physics.max_speed_after_primitive {
        bad.push(format!(
            "an object moved at {:.3} m/s when the tool left",
            out.fastest_after
        ));
    }
    for &i in &out.left_workspace {
        let p = sim.objects()[i]
            .last_position
            .expect("a removed object keeps its last position");
        let beyond = p.x < ws.x[0] || p.x > ws.x[1] || p.y < ws.y[0] || p.y > ws.y[1];
        if !beyond {
            bad.push(format!(
                "object {i} left the workspace at {p:?}, inside its edges"
            ));
        }
        if sim.objects()[i].status != ObjectStatus::LeftWorkspace {
            bad.push(format!(
                "object {i} is listed as left but is {:?}",
                sim.objects()[i].status
            ));
        }
    }
    bad
}

/// Plays `count` primitives of one kind on fresh scenes from `scene`, 10 per scene; returns
/// (primitives, descents that landed on an object, violations).
fn run_primitives(
    primitive: Primitive,
    count: usize,
    scene: &dyn Fn(u64) -> Simulator,
    seed: u64,
) -> (usize, usize, Vec<String>) {
    let cfg = config();
    let perception = Perception::new(&cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut done, mut landed, mut violations) = (0, 0, Vec::new());
    let mut k = 0;
    while done < count {
        let mut sim = scene(k);
        k += 1;
        for _ in 0..10 {
            let obs = perception.observe(&sim);
            let action = random_action(&mut rng, &obs, Some(primitive));
            let out = sim.execute(action, &obs.heightmap).unwrap();
            landed += out.blocked_on_descent as usize;
            for v in physical_violations(&sim, &cfg, &out) {
                violations.push(format!("scene {}, {action:?}: {v}", k - 1));
            }
            done += 1;
        }
    }
    (done, landed, violations)
}

/// Plays `count` primitives as [`run_primitives`] does, on the scenes named `scenes`; asserts
/// that none broke physics and that more than one descent in ten landed on an object.
fn assert_physical(
    primitive: Primitive,
    count: usize,
    scenes: &str,
    scene: &dyn Fn(u64) -> Simulator,
    seed: u64,
) {
    let (done, landed, violations) = run_primitives(primitive, count, scene, seed);
    assert!(
        violations.is_empty(),
        "{} of {done} {primitive:?} primitives on {scenes} scenes ({landed} landed on an object) broke \
         physics:\n{}",
        violations.len(),
        violations.join("\n")
    );
    assert!(
        landed > done / 10,
        "only {landed} of {done} descents landed on an object"
    );
}

#[test]
fn grasps_on_random_30_scenes_behave_physically() {
    let cfg = config();
    let scene = |k: u64| Simulator::random(&cfg, 30, Palette::Vpg, 9000 + k).unwrap();
    assert_physical(Primitive::Grasp, 300, "random-30", &scene, 1);
}

#[test]
fn pushes_on_random_30_scenes_behave_physically() {
    let cfg = config();
    let scene = |k: u64| Simulator::random(&cfg, 30, Palette::Vpg, 9100 + k).unwrap();
    assert_physical(Primitive::Push, 300, "random-30", &scene, 2);
}

#[test]
fn grasps_and_pushes_on_challenging_scenes_behave_physically() {
    let cfg = config();
    let scene = |k: u64| challenging_scene(&cfg, (k % 8) as usize, k);
    assert_physical(Primitive::Grasp, 200, "challenging", &scene, 3);
    assert_physical(Primitive::Push, 200, "challenging", &scene, 4);
}

/// Issue #16's reproduction: the fingers land on coordination-07's target (a 2.5 cm slab) and
/// pressed it into the table, where it was removed as having left the workspace.
#[test]
fn a_grasp_that_lands_on_a_slab_leaves_it_on_the_table() {
    let cfg = config();
    let data = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/gti/preset");
    let case = load_case(&data.join("coordination-07.txt"), &cfg.workspace).unwrap();
    let mut sim = Simulator::from_case(&cfg, &case).unwrap();
    sim.settle();
    let perception = Perception::new(&cfg);
    let obs = perception.observe(&sim);
    let before = sim.in_scene().count();
    let action = Action {
        primitive: Primitive::Grasp,
        row: 87,
        col: 140,
        rotation: 15,
    };
    let out = sim.execute(action, &obs.heightmap).unwrap();
    assert!(out.left_workspace.is_empty(), "{out:?}");
    assert_eq!(
        sim.in_scene().count() + out.grasped.is_some() as usize,
        before
    );
    let violations = physical_violations(&sim, &cfg, &out);
    assert!(violations.is_empty(), "{violations:?}");
}
