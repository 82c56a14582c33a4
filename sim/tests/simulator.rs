//! Physics and geometry of the simulator, pinned where bugs hide (issue #2 §5).

use std::path::PathBuf;

use opg_common::config::SimConfig;
use opg_sim::mesh::MeshLibrary;
use opg_sim::scene::Pose;
use opg_sim::{
    load_case, Action, ObjectSpec, Observation, Palette, Perception, Primitive, Simulator,
};
use rapier3d::glamx::Quat;
use rapier3d::math::Vector as Vec3;

fn config() -> SimConfig {
    opg_common::Config::embedded_default().sim
}

/// Read at run time so the test never carries the path of the checkout that compiled it.
fn data_dir() -> PathBuf {
    PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("run the tests through cargo"))
        .join("../data")
}

fn spec(mesh: &str, position: [f32; 3], rotation: Quat) -> ObjectSpec {
    ObjectSpec {
        mesh: MeshLibrary::get().find(mesh).unwrap(),
        color: [200, 50, 50],
        label: None,
        pose: Pose {
            position: Vec3::from_array(position),
            rotation,
        },
    }
}

/// A 5 cm cube resting at the workspace centre.
fn cube_at_centre() -> ObjectSpec {
    spec("4.obj", [-0.5, 0.0, 0.0251], Quat::IDENTITY)
}

fn settled_scene(specs: &[ObjectSpec]) -> (Simulator, Perception, Observation) {
    let cfg = config();
    let mut sim = Simulator::from_specs(&cfg, specs).unwrap();
    assert!(sim.settle().at_rest, "scene did not come to rest");
    let perception = Perception::new(&cfg);
    let obs = perception.observe(&sim);
    (sim, perception, obs)
}

/// The heightmap cell under a world point.
fn cell(perception: &Perception, x: f32, y: f32) -> (usize, usize) {
    perception.projector.cell_of(x, y).unwrap()
}

fn act(
    sim: &mut Simulator,
    perception: &Perception,
    obs: &Observation,
    primitive: Primitive,
    xy: [f32; 2],
    rotation: usize,
) -> opg_sim::Outcome {
    let (row, col) = cell(perception, xy[0], xy[1]);
    sim.execute(Action::at(primitive, row, col, rotation), &obs.heightmap)
        .unwrap()
}

/// Settles `specs` and executes one primitive at a world point: the scene after it and the
/// outcome.
fn act_on_settled(
    specs: &[ObjectSpec],
    primitive: Primitive,
    xy: [f32; 2],
    rotation: usize,
) -> (Simulator, opg_sim::Outcome) {
    let (mut sim, perception, obs) = settled_scene(specs);
    let out = act(&mut sim, &perception, &obs, primitive, xy, rotation);
    (sim, out)
}

#[test]
fn grasp_centred_on_an_isolated_cube_across_it_succeeds() {
    let (sim, out) = act_on_settled(&[cube_at_centre()], Primitive::Grasp, [-0.5, 0.0], 0);
    assert_eq!(out.grasped, Some(0), "{out:?}");
    assert_eq!(sim.in_scene().count(), 0);
}

/// The arch standing in its mesh axes: 10 cm long along x, 5 cm tall along z, 5 cm deep along
/// y, the tunnel running along y under the middle of the bridge.
fn arch_standing() -> ObjectSpec {
    spec("1.obj", [-0.5, 0.0, 0.0251], Quat::IDENTITY)
}

/// The rotation index whose angle is closest to the direction of `v` in the table plane.
fn rotation_along(v: Vec3) -> usize {
    let angle = v.y.atan2(v.x).rem_euclid(std::f32::consts::TAU);
    ((angle / (std::f32::consts::TAU / 16.0)).round() as usize) % 16
}

#[test]
fn grasp_on_empty_table_fails() {
    let (sim, out) = act_on_settled(&[cube_at_centre()], Primitive::Grasp, [-0.65, 0.15], 0);
    assert_eq!(out.grasped, None);
    assert_eq!(sim.in_scene().count(), 1);
    assert!(out.moved.is_empty(), "{:?}", out.moved);
}

#[test]
fn arch_grasp_fails_along_its_length_and_succeeds_across_it() {
    let (sim, _, _) = settled_scene(&[arch_standing()]);
    let long_axis = sim.pose(0).unwrap().rotation * Vec3::X;
    assert!(
        long_axis.z.abs() < 0.05,
        "the arch should stand with its long axis flat: {long_axis:?}"
    );
    let along = rotation_along(long_axis);
    let across = (along + 4) % 16;
    let centre = sim.pose(0).unwrap().position;

    let at_centre = [centre.x, centre.y];
    let (_, out) = act_on_settled(&[arch_standing()], Primitive::Grasp, at_centre, along);
    assert_eq!(
        out.grasped, None,
        "closing along the 10 cm side must fail: {out:?}"
    );

    let (_, out) = act_on_settled(&[arch_standing()], Primitive::Grasp, at_centre, across);
    assert_eq!(
        out.grasped,
        Some(0),
        "closing across the 5 cm side must succeed: {out:?}"
    );
}

#[test]
fn push_into_a_cube_moves_it_along_the_push() {
    for rotation in [0usize, 4, 6] {
        let (mut sim, perception, obs) = settled_scene(&[cube_at_centre()]);
        let theta = opg_sim::rotation_angle(rotation, 16);
        let dir = Vec3::new(theta.cos(), theta.sin(), 0.0);
        let before = sim.pose(0).unwrap().position;
        // Start 6 cm before the cube centre (2.5 cm before its face when square on, 1.5 cm
        // before its edge on the diagonal), push 10 cm through it.
        let start = before - dir * 0.06;
        let out = act(
            &mut sim,
            &perception,
            &obs,
            Primitive::Push,
            [start.x, start.y],
            rotation,
        );
        let after = sim.pose(0).unwrap().position;
        let delta = after - before;
        let along = delta.dot(dir);
        let across = (delta - dir * along).length();
        assert!(
            (0.03..=0.10).contains(&along),
            "rotation {rotation}: moved {along} m along the push ({out:?})"
        );
        assert!(
            across < 0.5 * along,
            "rotation {rotation}: moved {across} m sideways for {along} m along"
        );
        assert_eq!(out.moved.len(), 1);
    }
}

#[test]
fn the_simulator_turns_by_the_configured_rotation_count() {
    // θ = k · 360°/`sim.rotations`: rotation 2 of 8 is rotation 4 of 16 (90°), bit for bit;
    // rotation 8 of 8 does not exist.
    let mut outcomes = Vec::new();
    for (rotations, k) in [(16, 4usize), (8, 2)] {
        let mut cfg = config();
        cfg.rotations = rotations;
        let mut sim = Simulator::from_specs(&cfg, &[cube_at_centre()]).unwrap();
        assert!(sim.settle().at_rest);
        let perception = Perception::new(&cfg);
        let obs = perception.observe(&sim);
        let before = sim.pose(0).unwrap().position;
        let (row, col) = cell(&perception, before.x, before.y - 0.06);
        let out = sim
            .execute(Action::at(Primitive::Push, row, col, k), &obs.heightmap)
            .unwrap();
        let moved = sim.pose(0).unwrap().position - before;
        assert!(
            moved.y > 0.03,
            "{rotations} rotations, k = {k}: pushed along +y: {moved:?}"
        );
        outcomes.push((out.moved, sim.pose(0).unwrap().position.to_array()));
        if rotations == 8 {
            let e = sim
                .execute(Action::at(Primitive::Push, row, col, 8), &obs.heightmap)
                .unwrap_err();
            assert!(
                matches!(
                    e,
                    opg_sim::SimError::RotationOutOfRange { index: 8, count: 8 }
                ),
                "{e}"
            );
        }
    }
    assert_eq!(outcomes[0], outcomes[1]);
}

#[test]
fn push_through_empty_space_moves_nothing() {
    let (_, out) = act_on_settled(&[cube_at_centre()], Primitive::Push, [-0.65, 0.15], 0);
    assert!(out.moved.is_empty(), "{:?}", out.moved);
    assert!(
        out.tip_height < 0.01,
        "the tip should have gone down to the table: {}",
        out.tip_height
    );
}

#[test]
fn one_cube_heightmap_has_the_right_footprint_and_height() {
    let (_, _, obs) = settled_scene(&[cube_at_centre()]);
    let hm = &obs.heightmap;
    let n = hm.size;
    assert_eq!(n, 224);
    // Cells whose height is near the cube top.
    let (mut rows, mut cols, mut top) = ((usize::MAX, 0), (usize::MAX, 0), 0f32);
    for r in 0..n {
        for c in 0..n {
            let h = hm.height_at(r, c);
            if h > 0.045 {
                rows = (rows.0.min(r), rows.1.max(r));
                cols = (cols.0.min(c), cols.1.max(c));
            }
            top = top.max(h);
        }
    }
    assert!((top - 0.05).abs() <= 0.002, "top height {top}");
    // The cube spans x ∈ [-0.525, -0.475], y ∈ [-0.025, 0.025]. Column 0 starts at x = -0.724,
    // row 0 at y = -0.224, 2 mm cells: the first covered cell starts at the edge, the last ends
    // at the other edge.
    let col_lo = (-0.525f32 + 0.724) / 0.002;
    let col_hi = (-0.475f32 + 0.724) / 0.002 - 1.0;
    let row_lo = (-0.025f32 + 0.224) / 0.002;
    let row_hi = (0.025f32 + 0.224) / 0.002 - 1.0;
    for (got, want, what) in [
        (cols.0 as f32, col_lo, "first column"),
        (cols.1 as f32, col_hi, "last column"),
        (rows.0 as f32, row_lo, "first row"),
        (rows.1 as f32, row_hi, "last row"),
    ] {
        // ±1 px, plus the half cell by which the edge falls inside a cell.
        assert!((got - want).abs() <= 1.5, "{what}: {got} vs {want}");
    }
    // Empty table cells around it are at 0.
    assert!(hm.height_at(10, 10).abs() < 1e-5);
}

#[test]
fn isolated_object_is_not_occluded_and_amodal_contains_visible() {
    let (sim, perception, obs) = settled_scene(&[cube_at_centre()]);
    let m = perception.masks(&sim, &obs, 0).unwrap();
    assert!(m.occlusion_ratio < 0.01, "{}", m.occlusion_ratio);
    assert!(m.visible_camera.count() > 1000);
    assert!(m.amodal_heightmap.contains(&m.visible_heightmap));

    let cfg = config();
    let sim = Simulator::random(&cfg, 20, Palette::Vpg, 5).unwrap();
    let obs = perception.observe(&sim);
    let mut occluded = 0;
    for i in sim.in_scene() {
        let m = perception.masks(&sim, &obs, i).unwrap();
        assert!(
            m.amodal_camera.contains(&m.visible_camera),
            "object {i}: camera amodal ⊉ visible"
        );
        assert!(
            m.amodal_heightmap.contains(&m.visible_heightmap),
            "object {i}: heightmap amodal ⊉ visible"
        );
        assert!((0.0..=1.0).contains(&m.occlusion_ratio));
        occluded += (m.occlusion_ratio > 0.05) as usize;
    }
    assert!(occluded > 0, "a 20-object pile has occluded objects");
}

#[test]
fn cube_half_covered_by_a_plank_is_partly_occluded() {
    // Two cubes 10 cm apart (centres); a 10 cm plank lying flat across the gap rests on the
    // inner half of each.
    let (sim, perception, obs) = settled_scene(&[
        spec("4.obj", [-0.55, 0.0, 0.0251], Quat::IDENTITY),
        spec("4.obj", [-0.45, 0.0, 0.0251], Quat::IDENTITY),
        spec("3.obj", [-0.5, 0.0, 0.0626], Quat::IDENTITY),
    ]);
    let plank = sim.pose(2).unwrap().position;
    assert!(
        plank.z > 0.055,
        "the plank should rest on the cubes: z = {}",
        plank.z
    );
    for cube in [0, 1] {
        let m = perception.masks(&sim, &obs, cube).unwrap();
        assert!(
            (0.3..=0.7).contains(&m.occlusion_ratio),
            "cube {cube}: occlusion {}",
            m.occlusion_ratio
        );
        assert!(m.amodal_camera.contains(&m.visible_camera));
    }
}

#[test]
fn every_shipped_case_loads_and_rests_in_place() {
    let cfg = config();
    // ARCHITECTURE §4: the source data of these is itself not quite at rest.
    let loose = [
        "coordination-07.txt",
        "exploration-00.txt",
        "exploration-02.txt",
        "exploration-03.txt",
    ];
    let mut files: Vec<PathBuf> = ["vpg/test-cases", "gti/preset"]
        .iter()
        .flat_map(|d| {
            std::fs::read_dir(data_dir().join(d))
                .unwrap()
                .map(|e| e.unwrap().path())
        })
        .collect();
    files.sort();
    assert_eq!(files.len(), 23);
    let mut report = Vec::new();
    let mut failures = Vec::new();
    for path in &files {
        let case = load_case(path, &cfg.workspace).unwrap();
        let mut sim = Simulator::from_case(&cfg, &case).unwrap();
        let before: Vec<Vec3> = sim
            .in_scene()
            .map(|i| sim.pose(i).unwrap().position)
            .collect();
        sim.settle();
        assert_eq!(
            sim.in_scene().count(),
            before.len(),
            "{}: an object left the workspace",
            path.display()
        );
        let name = path.file_name().unwrap().to_str().unwrap();
        let base = if loose.contains(&name) { 0.015 } else { 0.005 };
        let mut worst = 0f32;
        for (i, p) in before.iter().enumerate() {
            let moved = (sim.pose(i).unwrap().position - *p).length();
            // A source pose that sinks into the table is not at rest: the object must first be
            // pushed out by that much. Measured from the mesh, not assumed.
            let spec = &case.objects[i];
            let lowest = MeshLibrary::get()
                .mesh(spec.mesh)
                .vertices
                .iter()
                .map(|v| spec.pose.transform_point(*v).z)
                .fold(f32::INFINITY, f32::min);
            let sunk = (-lowest).max(0.0);
            let limit = base + sunk;
            if sunk > 0.001 {
                report.push(format!(
                    "{name} line {}: source pose sinks {:.1} mm into the table",
                    case.object_lines[i],
                    sunk * 1e3
                ));
            }
            if moved > limit {
                failures.push(format!(
                    "{name} line {}: moved {:.1} mm while settling (limit {:.1} mm)",
                    case.object_lines[i],
                    moved * 1e3,
                    limit * 1e3
                ));
            }
            worst = worst.max(moved);
        }
        report.push(format!("{name}: {:.1} mm", worst * 1e3));
    }
    eprintln!("settle displacement per case: {}", report.join(", "));
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn same_seed_and_actions_give_bit_identical_poses() {
    let run = || {
        let cfg = config();
        let mut sim = Simulator::random(&cfg, 15, Palette::Vpg, 42).unwrap();
        let perception = Perception::new(&cfg);
        let actions = [
            (Primitive::Push, 112, 90, 0),
            (Primitive::Grasp, 100, 112, 3),
            (Primitive::Push, 130, 120, 9),
        ];
        let mut trace = vec![sim.pose_bits()];
        for (primitive, row, col, rotation) in actions {
            let obs = perception.observe(&sim);
            sim.execute(
                Action {
                    primitive,
                    row,
                    col,
                    rotation,
                },
                &obs.heightmap,
            )
            .unwrap();
            trace.push(sim.pose_bits());
        }
        let obs = perception.observe(&sim);
        (
            trace,
            obs.heightmap
                .height
                .iter()
                .map(|h| h.to_bits())
                .collect::<Vec<_>>(),
        )
    };
    let (a, ha) = run();
    let (b, hb) = run();
    assert_eq!(a, b, "poses diverged between identical runs");
    assert_eq!(ha, hb, "heightmaps diverged between identical runs");
}

#[test]
fn objects_pushed_out_of_the_workspace_leave_the_scene() {
    // A cube 2 cm inside the +x edge, pushed towards +x: the push end is clipped to the edge,
    // which still carries the cube's centre past it.
    let cube_at_the_edge = spec("4.obj", [-0.30, 0.0, 0.0251], Quat::IDENTITY);
    let (sim, out) = act_on_settled(&[cube_at_the_edge], Primitive::Push, [-0.36, 0.0], 0);
    assert_eq!(out.left_workspace, vec![0], "{out:?}");
    assert_eq!(sim.in_scene().count(), 0);
    assert!(sim.pose(0).is_err());
}

/// Centroid (world x, y) and the rotation index across the narrow side of an object's
/// footprint in the heightmap (principal axes of its visible cells).
fn footprint_grasp(perception: &Perception, obs: &Observation, index: usize) -> ([f32; 2], usize) {
    let hm = &obs.heightmap;
    let cells: Vec<(f32, f32)> = (0..hm.size * hm.size)
        .filter(|&k| hm.ids[k] == index as u16)
        .map(|k| {
            let (x, y) = perception
                .projector
                .cell_center(k / hm.size, k % hm.size)
                .unwrap();
            (x, y)
        })
        .collect();
    assert!(!cells.is_empty(), "object {index} is not visible");
    let n = cells.len() as f32;
    let (mx, my) = cells
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
    let (mut sxx, mut syy, mut sxy) = (0f32, 0f32, 0f32);
    for (x, y) in &cells {
        sxx += (x - mx) * (x - mx);
        syy += (y - my) * (y - my);
        sxy += (x - mx) * (y - my);
    }
    // Major axis angle; the grasp closes across it.
    let major = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let minor = major + std::f32::consts::FRAC_PI_2;
    (
        [mx, my],
        rotation_along(Vec3::new(minor.cos(), minor.sin(), 0.0)),
    )
}

#[test]
fn every_block_lying_alone_can_be_grasped_across_its_narrow_side() {
    let cfg = config();
    let lib = MeshLibrary::get();
    let mut failures = Vec::new();
    for m in 0..lib.len() {
        for seed in 0..3u64 {
            // Drop the block alone with a seeded orientation and let it come to rest.
            let mut sim = Simulator::random(&cfg, 1, Palette::Vpg, seed).unwrap();
            let mut spec = sim.objects()[0].spec.clone();
            spec.mesh = opg_sim::mesh::MeshId(m as u8);
            spec.pose.position = Vec3::new(-0.5, 0.0, 0.1);
            sim = Simulator::from_specs(&cfg, &[spec]).unwrap();
            sim.settle();
            let perception = Perception::new(&cfg);
            let obs = perception.observe(&sim);
            let (xy, rotation) = footprint_grasp(&perception, &obs, 0);
            let out = act(&mut sim, &perception, &obs, Primitive::Grasp, xy, rotation);
            if out.grasped != Some(0) {
                failures.push(format!(
                    "{} seed {seed}: {out:?}",
                    lib.mesh(opg_sim::mesh::MeshId(m as u8)).name
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn grasp_whose_finger_lands_on_a_neighbour_fails() {
    // A second cube 6 cm along the closing axis sits where the +x finger comes down
    // (fingers open to ±4.65 cm from the centre); across the other axis (rotation 4) the
    // fingers clear the neighbour and the grasp works.
    for (rotation, blocked, grasped) in [(0, true, None), (4, false, Some(0))] {
        let neighbour = spec("4.obj", [-0.44, 0.0, 0.0251], Quat::IDENTITY);
        let scene = [cube_at_centre(), neighbour];
        let (_, out) = act_on_settled(&scene, Primitive::Grasp, [-0.5, 0.0], rotation);
        assert_eq!(
            out.blocked_on_descent, blocked,
            "rotation {rotation}: {out:?}"
        );
        assert_eq!(out.grasped, grasped, "rotation {rotation}: {out:?}");
    }
}
