//! The networks against the properties the method depends on: the rotation convention, the
//! DenseNet-121 layout and numerics of torchvision, strict parameter files, and the weights
//! broadcast's latest-value guarantee.

use std::collections::BTreeMap;

use opg_common::action::ActionSpace;
use opg_common::action::Primitive;
use opg_common::config::{NetworkConfig, TrunkKind};
use opg_policy::densenet::{load_imagenet, DenseNetFeatures};
use opg_policy::net::best_action;
use opg_policy::params::to_safetensors;
use opg_policy::restrict::{
    dilate, grasps_inside_mask, grasps_that_clear, pushes_near_mask, pushes_that_meet,
    GraspClearance, PushReach, Restrictions,
};
use opg_policy::rotation::rotate_world_90;
use opg_policy::Policy;
use tch::{nn, Device, Kind, Tensor};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");

const SPACE: ActionSpace = ActionSpace {
    side: 224,
    rotations: 16,
};

fn light() -> NetworkConfig {
    NetworkConfig::default()
}

/// A smooth random state: colour-like, depth-like and mask-like planes.
fn random_state(side: i64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let x = Tensor::rand([1, 5, side, side], (Kind::Float, Device::Cpu));
    x.avg_pool2d([9, 9], [1, 1], [4, 4], false, true, None::<i64>) * 4.0 - 2.0
}

fn max_abs(t: &Tensor) -> f64 {
    t.abs().max().double_value(&[])
}

#[test]
fn rotation_consistency_a_quarter_turn_shifts_the_rotation_index_by_a_quarter() {
    // The networks honour `sim.rotations`: at 16 a quarter turn is 4 indices, at 8 it is 2.
    for rotations in [16, 8] {
        tch::manual_seed(1);
        let space = ActionSpace {
            side: 224,
            rotations,
        };
        let policy = Policy::new(&light(), space, Device::Cpu);
        let x = random_state(224, 2);
        let turned = rotate_world_90(&x);
        let q = policy.dqn().infer(&x); // [R, 2, S, S]
        assert_eq!(q.size()[0], rotations as i64);
        let q_turned = policy.dqn().infer(&turned);
        let scale = max_abs(&q).max(1e-6);
        let (r, quarter) = (rotations as i64, rotations as i64 / 4);
        let mut worst_right = 0.0f64;
        let mut best_wrong = f64::INFINITY;
        for k in 0..r {
            let expected = rotate_world_90(&q.get(k));
            // Rotating the world by +90° turns the action at θ_k into the action at θ_k + 90°.
            worst_right = worst_right.max(max_abs(&(q_turned.get((k + quarter) % r) - &expected)));
            // The opposite convention would match k − a quarter: it must not.
            best_wrong =
                best_wrong.min(max_abs(&(q_turned.get((k + r - quarter) % r) - &expected)));
        }
        assert!(
            worst_right < 1e-3 * scale,
            "{rotations} rotations: Q at k + {quarter} differs from rotated Q at k by \
             {worst_right} (scale {scale})"
        );
        assert!(
            best_wrong > 20.0 * worst_right.max(1e-7 * scale),
            "{rotations} rotations: the test cannot tell k + {quarter} from k − {quarter} \
             ({best_wrong} vs {worst_right})"
        );
    }
}

#[test]
fn inference_batches_all_rotations_and_finds_the_argmax() {
    tch::manual_seed(3);
    let policy = Policy::new(&light(), SPACE, Device::Cpu);
    let q = policy.dqn().infer(&random_state(224, 4));
    assert_eq!(q.size(), vec![16, 2, 224, 224]);
    let best = best_action(&q, Primitive::Grasp);
    let (a, value) = (best.action, best.q);
    let grasp = q.select(1, 1);
    assert_eq!(value as f64, grasp.max().double_value(&[]));
    let at = [a.rotation as i64, a.row as i64, a.col as i64];
    assert_eq!(grasp.double_value(&at) as f32, value);
    // One item at one rotation is the same map as that rotation of the batched inference.
    let single = tch::no_grad(|| {
        policy
            .dqn()
            .q_maps(&random_state(224, 4), &[5], false)
            .get(0)
    });
    assert!(max_abs(&(single - q.get(5))) < 1e-4 * max_abs(&q).max(1e-6));
}

fn layout() -> Vec<(String, Vec<i64>)> {
    std::fs::read_to_string(format!("{DATA}/densenet121-torchvision-features.txt"))
        .expect("layout file")
        .lines()
        .map(|l| {
            let (name, shape) = l.split_once(' ').expect("name shape");
            let shape = shape.split('x').map(|d| d.parse().expect("dim")).collect();
            (name.to_string(), shape)
        })
        .collect()
}

#[test]
fn densenet_trunk_has_torchvision_layout() {
    let mut cfg = light();
    cfg.trunk = TrunkKind::Densenet121;
    let policy = Policy::new(&cfg, SPACE, Device::Cpu);
    let ours: BTreeMap<String, Vec<i64>> = policy
        .dqn_vars()
        .variables()
        .into_iter()
        .filter_map(|(n, t)| n.strip_prefix("trunk.").map(|n| (n.to_string(), t.size())))
        .collect();
    let theirs: BTreeMap<String, Vec<i64>> = layout().into_iter().collect();
    assert_eq!(ours.len(), 604);
    assert_eq!(ours, theirs);
}

/// The weight formula of `tests/data/make_densenet_parity.py`.
fn formula_value(name: &str, index: usize, i: usize, fan_in: i64) -> f32 {
    let s = (0.37 * i as f64 + 0.11 * index as f64).sin();
    let v = if name.ends_with("running_var") {
        1.0 + 0.5 * s.abs()
    } else if name.ends_with("running_mean") || name.ends_with("bias") {
        0.1 * s
    } else if name.contains(".norm") {
        1.0 + 0.1 * s
    } else {
        s * (3.0 / fan_in as f64).sqrt()
    };
    v as f32
}

/// Named tensors of a parameter file under construction.
type Named = Vec<(String, Tensor)>;

fn formula_file(dir: &std::path::Path, edit: impl Fn(&mut Named)) -> std::path::PathBuf {
    let mut tensors: Vec<(String, Tensor)> = layout()
        .into_iter()
        .enumerate()
        .map(|(index, (name, shape))| {
            let numel: i64 = shape.iter().product();
            let fan_in = if shape.len() > 1 { numel / shape[0] } else { 1 };
            let values: Vec<f32> = (0..numel as usize)
                .map(|i| formula_value(&name, index, i, fan_in))
                .collect();
            let t = Tensor::from_slice(&values).view(shape.as_slice());
            (name, t)
        })
        .collect();
    // What torchvision's own state dict also holds: the loader must skip these.
    tensors.push((
        "classifier.weight".into(),
        Tensor::zeros([1000, 1024], (Kind::Float, Device::Cpu)),
    ));
    tensors.push((
        "classifier.bias".into(),
        Tensor::zeros([1000], (Kind::Float, Device::Cpu)),
    ));
    tensors.push((
        "features.norm0.num_batches_tracked".into(),
        Tensor::from_slice(&[7i64]).view([] as [i64; 0]),
    ));
    edit(&mut tensors);
    let path = dir.join("imagenet.safetensors");
    std::fs::write(&path, to_safetensors(&tensors, BTreeMap::new()).unwrap()).unwrap();
    path
}

#[test]
fn densenet_trunk_matches_torchvision_numerically() {
    let dir = tempfile::tempdir().unwrap();
    let path = formula_file(dir.path(), |_| {});
    let vs = nn::VarStore::new(Device::Cpu);
    let features = DenseNetFeatures::new(&(vs.root() / "trunk" / "features"));
    let report = load_imagenet(&vs, "trunk.", &path).unwrap();
    assert_eq!(report.loaded, 604);
    assert_eq!(report.skipped.len(), 3);
    assert!(report.not_loaded.is_empty());
    let x: Vec<f32> = (0..3 * 64 * 64)
        .map(|i| (0.013 * i as f64).sin() as f32)
        .collect();
    let x = Tensor::from_slice(&x).view([1, 3, 64, 64]);
    let y = tch::no_grad(|| features.forward_t(&x, false)).flatten(0, -1);
    let expected: Vec<f32> = std::fs::read(format!("{DATA}/densenet121-parity-output.f32"))
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(y.size(), vec![expected.len() as i64]);
    let expected = Tensor::from_slice(&expected);
    let err = max_abs(&(&y - &expected));
    let scale = max_abs(&expected);
    assert!(
        err < 1e-4 * scale.max(1.0),
        "max |ours − torchvision| = {err} (scale {scale})"
    );
}

#[test]
fn imagenet_loader_names_what_does_not_match() {
    let dir = tempfile::tempdir().unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let _features = DenseNetFeatures::new(&(vs.root() / "trunk" / "features"));
    let check = |edit: &dyn Fn(&mut Named), needle: &str| {
        let path = formula_file(dir.path(), edit);
        let err = load_imagenet(&vs, "trunk.", &path).unwrap_err().to_string();
        assert!(err.contains(needle), "expected `{needle}` in: {err}");
    };
    check(
        &|t| t.retain(|(n, _)| n != "features.norm5.bias"),
        "features.norm5.bias",
    );
    check(
        &|t| {
            for (n, x) in t.iter_mut() {
                if n == "features.conv0.weight" {
                    *x = Tensor::zeros([64, 4, 7, 7], (Kind::Float, Device::Cpu));
                }
            }
        },
        "features.conv0.weight",
    );
    check(
        &|t| {
            t.push((
                "features.extra.weight".into(),
                Tensor::zeros([1], (Kind::Float, Device::Cpu)),
            ))
        },
        "features.extra.weight",
    );
    std::fs::write(dir.path().join("cut.safetensors"), b"\x10\x00\x00\x00").unwrap();
    let err = load_imagenet(&vs, "trunk.", &dir.path().join("cut.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a safetensors file"), "{err}");
}

#[test]
fn policy_file_round_trip_is_strict() {
    tch::manual_seed(5);
    let a = Policy::new(&light(), SPACE, Device::Cpu);
    tch::manual_seed(6);
    let b = Policy::new(&light(), SPACE, Device::Cpu);
    let bytes = a.to_safetensors().unwrap();
    b.load_safetensors(&bytes, "a.safetensors").unwrap();
    for ((na, ta), (nb, tb)) in a.named_tensors().iter().zip(b.named_tensors().iter()) {
        assert_eq!(na, nb);
        assert_eq!(max_abs(&(ta - tb)), 0.0, "{na}");
    }
    // Another architecture is refused by name.
    let mut other = light();
    other.head_channels = 32;
    let err = Policy::new(&other, SPACE, Device::Cpu)
        .load_safetensors(&bytes, "a.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("head_channels = 64") && err.contains("head_channels = 32"),
        "{err}"
    );
    // Truncated.
    let err = b
        .load_safetensors(&bytes[..bytes.len() / 2], "cut.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("cut.safetensors") && err.contains("not a safetensors file"),
        "{err}"
    );
    // A tensor missing (same architecture metadata).
    let mut tensors: Vec<(String, Tensor)> = a.named_tensors().into_iter().collect();
    tensors.retain(|(n, _)| n != "coordinator.fc2.bias");
    let file = opg_policy::params::from_safetensors(&bytes, "a").unwrap();
    let stripped = to_safetensors(&tensors, file.metadata.clone()).unwrap();
    let err = b
        .load_safetensors(&stripped, "stripped.safetensors")
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing 1: coordinator.fc2.bias"), "{err}");
}

#[test]
fn pushes_kept_near_the_mask_take_their_argmax_within_reach_and_leave_grasps_alone() {
    let side = 16;
    // Q rises towards the bottom-right corner; the mask is a 3 × 3 block at rows 2–4, cols 5–7.
    let ramp = Tensor::arange(side * side, (Kind::Float, Device::Cpu)).view([1, 1, side, side]);
    let q = Tensor::cat(&[ramp.shallow_clone(), &ramp * 0.5], 1).repeat([4, 1, 1, 1]);
    let state = Tensor::zeros([1, 5, side, side], (Kind::Float, Device::Cpu));
    fill_mask(&state, 2..5, 5..8);
    let near = pushes_near_mask(&q, &state, 2);
    let best = best_action(&near, Primitive::Push);
    // Within 2 cells of the block in either axis: rows 0–6, cols 3–9.
    assert_eq!(
        best.action.cell(),
        (6, 9),
        "the reachable cell with the highest Q"
    );
    assert_eq!(best.q, (6 * side + 9) as f32);
    let beyond = near.get(0).get(0).get(7).get(9).double_value(&[]);
    assert_eq!(beyond, f64::NEG_INFINITY, "one row too far");
    assert_eq!(
        best_action(&near, Primitive::Grasp),
        best_action(&q, Primitive::Grasp)
    );
    // A target the policy does not perceive restricts nothing.
    let empty = Tensor::zeros([5, side, side], (Kind::Float, Device::Cpu));
    let same = pushes_near_mask(&q, &empty, 2);
    assert_eq!(
        best_action(&same, Primitive::Push),
        best_action(&q, Primitive::Push)
    );
}

#[test]
fn the_separable_dilation_equals_one_square_window() {
    // Sparse random masks (isolated cells, clusters, the border) and the reach sizes in use.
    for (seed, density, cells) in [(1, 0.002, 20), (2, 0.02, 5), (3, 0.2, 1), (4, 0.001, 33)] {
        tch::manual_seed(seed);
        let mask = Tensor::rand([224, 224], (Kind::Float, Device::Cpu)).lt(density);
        let _ = mask.get(0).get(223).fill_(1); // a corner cell: padding at two edges
        let k = 2 * cells + 1;
        let square = mask
            .to_kind(Kind::Float)
            .view([1, 1, 224, 224])
            .max_pool2d([k, k], [1, 1], [cells, cells], [1, 1], false)
            .view([224, 224])
            .gt(0.5);
        let separable = dilate(&mask, cells);
        let differ = separable
            .logical_xor(&square)
            .sum(Kind::Int64)
            .int64_value(&[]);
        assert_eq!(differ, 0, "seed {seed}, {cells} cells");
        assert!(square.sum(Kind::Int64).int64_value(&[]) > mask.sum(Kind::Int64).int64_value(&[]));
    }
}

#[test]
fn restrictions_applied_together_equal_each_in_turn_and_leave_the_input_alone() {
    // A mask block with blocks around it, so that every restriction cuts something.
    let state = state_with_blocks(&[
        (100..120, 100..120, 0.03),
        (95..135, 124..132, 0.05),
        (60..70, 60..90, 0.02),
    ]);
    fill_mask(&state, 100..120, 100..120);
    tch::manual_seed(7);
    let q = Tensor::rand([16, 2, 224, 224], (Kind::Float, Device::Cpu));
    let before = q.copy();
    let sim = opg_common::config::SimConfig::default();
    let reach = PushReach::new(&sim, 0.01, 0.1);
    let clearance = GraspClearance::new(&sim, 0.004, 0.1);
    let all = Restrictions {
        grasp_inside_mask: true,
        push_near_mask_cells: 20,
        push_reach: Some(reach.clone()),
        grasp_clearance: Some(clearance.clone()),
    }
    .apply(&q, &state);
    let in_turn = grasps_that_clear(
        &pushes_that_meet(
            &pushes_near_mask(&grasps_inside_mask(&q, &state), &state, 20),
            &state,
            &reach,
        ),
        &state,
        &clearance,
    );
    let cut = |t: &Tensor, head: i64| t.select(1, head).isinf().sum(Kind::Int64).int64_value(&[]);
    assert!(
        all.equal(&in_turn),
        "the same cells cut, the same values kept"
    );
    assert!(q.equal(&before), "the input maps are not written");
    let open = 16 * 224 * 224;
    let (pushes_cut, grasps_cut) = (cut(&all, 0), cut(&all, 1));
    assert!(
        pushes_cut > 0 && pushes_cut < open,
        "{pushes_cut} pushes cut"
    );
    assert!(
        grasps_cut > 0 && grasps_cut < open,
        "{grasps_cut} grasps cut"
    );
}

#[test]
fn inference_within_the_decision_region_gives_the_whole_maps_values_there() {
    // A random state whose mask plane is a block near an edge, so the region (the mask
    // dilated by the push reach) is cut by the border at some rotations' crops.
    let state = random_state(224, 31);
    let _ = state.get(0).get(4).fill_(0.0);
    fill_mask(&state, 150..174, 190..208);
    let restrictions = Restrictions {
        grasp_inside_mask: true,
        push_near_mask_cells: 20,
        push_reach: None,
        grasp_clearance: None,
    };
    let region = restrictions.region(&state).expect("a perceived mask");
    let inside = region.sum(Kind::Int64).int64_value(&[]);
    // Rows 130–193; cols 170–227 clipped by the border to 170–223.
    assert_eq!(inside, 64 * 54, "the dilated block, clipped");
    tch::manual_seed(5);
    let policy = Policy::new(&light(), SPACE, Device::Cpu);
    assert!(policy.dqn().crop_exact(), "the default trunk crops");
    let whole = policy.dqn().infer(&state);
    let within = policy.dqn().infer_within(&state, Some(&region));
    assert_eq!(within.size(), whole.size());
    let region4 = region.view([1, 1, 224, 224]).expand_as(&whole);
    let outside = within.masked_select(&region4.logical_not());
    assert!(outside.isinf().all().int64_value(&[]) != 0 && outside.max().double_value(&[]) < 0.0);
    let (a, b) = (
        whole.masked_select(&region4),
        within.masked_select(&region4),
    );
    let worst = max_abs(&(&a - &b)) / max_abs(&a).max(1e-3);
    assert!(worst < 1e-4, "values inside the region differ by {worst}");
    // The decision reads the same argmax either way.
    let full = restrictions.apply(&whole, &state);
    let fast = policy.dqn().restricted_maps(&state, &restrictions);
    for head in [Primitive::Push, Primitive::Grasp] {
        assert_eq!(
            best_action(&fast, head).action,
            best_action(&full, head).action
        );
    }
    // No region (a target not perceived): the whole map.
    let empty = Tensor::zeros([1, 5, 224, 224], (Kind::Float, Device::Cpu));
    assert!(restrictions.region(&empty).is_none());
    assert!(policy.dqn().infer_within(&state, None).equal(&whole));
}

/// Sets the mask plane of the first state of `state` (`[N, 5, S, S]`) to 1 on `rows` × `cols`.
fn fill_mask(state: &Tensor, rows: std::ops::Range<i64>, cols: std::ops::Range<i64>) {
    let _ = state
        .get(0)
        .get(4)
        .narrow(0, rows.start, rows.end - rows.start)
        .narrow(1, cols.start, cols.end - cols.start)
        .fill_(1.0);
}

/// A 224² state whose height plane holds `blocks` (rows, cols, height in m; plane = height /
/// 0.1 m, the default `network.depth_scale_m`).
fn state_with_blocks(blocks: &[(std::ops::Range<i64>, std::ops::Range<i64>, f64)]) -> Tensor {
    let state = Tensor::zeros([1, 5, 224, 224], (Kind::Float, Device::Cpu));
    for (rows, cols, height) in blocks {
        let _ = state
            .get(0)
            .get(3)
            .narrow(0, rows.start, rows.end - rows.start)
            .narrow(1, cols.start, cols.end - cols.start)
            .fill_(height / 0.1);
    }
    state
}

/// The height plane of a `[1, 5, S, S]` state, row-major, in the plane's units.
fn height_plane(state: &Tensor) -> Vec<f32> {
    Vec::try_from(state.get(0).get(3).flatten(0, -1)).unwrap()
}

#[test]
fn a_push_meets_what_stands_above_its_start_on_its_path_at_its_rotation() {
    // Default push: 2 cm tip (10 cells), 10 cm long (50 cells), 16 rotations, θ from +col
    // towards +row. A 2.5 cm block at rows 100–111, cols 130–141; a 5 cm one at cols 160–169.
    let sim = opg_common::config::SimConfig::default();
    let reach = PushReach::new(&sim, 0.01, 0.1);
    let state = state_with_blocks(&[(100..112, 130..142, 0.025), (100..112, 160..170, 0.05)]);
    let height = height_plane(&state);
    let meets = |k, row, col| reach.meets(&height, 224, k, row, col);
    assert!(
        meets(0, 106, 110),
        "towards +col, from the table into the block"
    );
    assert!(!meets(8, 106, 110), "towards −col: free ground all the way");
    assert!(
        meets(4, 85, 136),
        "towards +row, into the block from above it"
    );
    assert!(!meets(12, 85, 136), "towards −row: free ground");
    assert!(
        !meets(0, 106, 50),
        "the block lies 80 cells on, beyond the push's 50"
    );
    // From the block's top the tip moves at 2.5 cm: it meets only the taller block.
    assert!(
        meets(0, 106, 136),
        "from the top of the low block into the tall one"
    );
    assert!(
        !meets(8, 106, 136),
        "from the top of the low block back over the table"
    );
    // Something lower than the margin above the start is not met.
    let low = state_with_blocks(&[(100..112, 130..142, 0.008)]);
    let low = height_plane(&low);
    assert!(!reach.meets(&low, 224, 0, 106, 110));
}

#[test]
fn pushes_that_meet_nothing_are_cut_and_grasps_stay() {
    let sim = opg_common::config::SimConfig::default();
    let reach = PushReach::new(&sim, 0.01, 0.1);
    let state = state_with_blocks(&[(100..112, 130..142, 0.025)]);
    // Two open pushes (the rest already cut, as after `pushes_near_mask`): at (106, 110)
    // away from the block (Q 1.0) and towards it (Q 0.5).
    let q = Tensor::zeros([16, 2, 224, 224], (Kind::Float, Device::Cpu));
    let _ = q.select(1, 0).fill_(f64::NEG_INFINITY);
    let _ = q.get(8).get(0).get(106).get(110).fill_(1.0);
    let _ = q.get(0).get(0).get(106).get(110).fill_(0.5);
    let _ = q.get(8).get(1).get(106).get(110).fill_(0.7);
    let cut = pushes_that_meet(&q, &state, &reach);
    let best = best_action(&cut, Primitive::Push);
    assert_eq!(
        (best.action.rotation, best.action.cell()),
        (0, (106, 110)),
        "the best push that meets the block"
    );
    assert_eq!(
        cut.get(8).get(0).get(106).get(110).double_value(&[]),
        f64::NEG_INFINITY,
        "the push away from it"
    );
    assert_eq!(
        best_action(&cut, Primitive::Grasp),
        best_action(&q, Primitive::Grasp)
    );
    // A flat table: no push meets anything, so nothing is cut.
    let flat = state_with_blocks(&[]);
    let same = pushes_that_meet(&q, &flat, &reach);
    assert_eq!(
        best_action(&same, Primitive::Push),
        best_action(&q, Primitive::Push)
    );
}

#[test]
fn a_grasp_clears_when_neither_finger_lands_on_a_neighbour() {
    // Default gripper: 8.5 cm opening, fingers 2 cm wide and 8 mm thick, so the fingers stand
    // about 23 cells either side of the cell. The target, 2.5 cm, at rows 100–119, cols
    // 100–111; a neighbour as tall at cols 125–135, where the +col finger comes down.
    let sim = opg_common::config::SimConfig::default();
    let clearance = GraspClearance::new(&sim, 0.004, 0.1);
    let state = state_with_blocks(&[(100..120, 100..112, 0.025), (100..120, 125..136, 0.025)]);
    let height = height_plane(&state);
    let clears = |k, row, col| clearance.clears(&height, 224, k, row, col);
    assert!(
        !clears(0, 110, 105),
        "closing along the columns: a finger on the neighbour"
    );
    assert!(!clears(8, 110, 105), "the same grasp turned 180°");
    assert!(
        clears(4, 110, 105),
        "closing along the rows: both fingers on the table"
    );
    let q = Tensor::zeros([16, 2, 224, 224], (Kind::Float, Device::Cpu));
    let _ = q.select(1, 1).fill_(f64::NEG_INFINITY);
    let _ = q.get(0).get(1).get(110).get(105).fill_(0.9);
    let _ = q.get(4).get(1).get(110).get(105).fill_(0.6);
    let _ = q.get(3).get(0).get(10).get(10).fill_(0.3);
    let cut = grasps_that_clear(&q, &state, &clearance);
    let best = best_action(&cut, Primitive::Grasp);
    assert_eq!((best.action.rotation, best.action.cell()), (4, (110, 105)));
    assert_eq!(
        best_action(&cut, Primitive::Push),
        best_action(&q, Primitive::Push)
    );
    // No open grasp clears: nothing is cut.
    let _ = q.get(4).get(1).get(110).get(105).fill_(f64::NEG_INFINITY);
    let same = grasps_that_clear(&q, &state, &clearance);
    assert_eq!(
        best_action(&same, Primitive::Grasp),
        best_action(&q, Primitive::Grasp)
    );
}

#[test]
fn grasps_restricted_to_the_mask_take_their_argmax_inside_it_and_leave_pushes_alone() {
    let side = 16;
    // Q rises towards the bottom-right corner; the mask is a 3 × 3 block far from it.
    let ramp = Tensor::arange(side * side, (Kind::Float, Device::Cpu)).view([1, 1, side, side]);
    let q = Tensor::cat(&[&ramp * 0.5, ramp.shallow_clone()], 1).repeat([4, 1, 1, 1]);
    let state = Tensor::zeros([1, 5, side, side], (Kind::Float, Device::Cpu));
    fill_mask(&state, 2..5, 5..8);
    let restricted = grasps_inside_mask(&q, &state);
    let best = best_action(&restricted, Primitive::Grasp);
    let value = best.q;
    assert_eq!(
        best.action.cell(),
        (4, 7),
        "the mask cell with the highest Q"
    );
    assert_eq!(value, (4 * side + 7) as f32);
    let outside = restricted.get(0).get(1).get(0).get(0).double_value(&[]);
    assert_eq!(outside, f64::NEG_INFINITY);
    assert_eq!(
        best_action(&restricted, Primitive::Push),
        best_action(&q, Primitive::Push)
    );
    // An empty mask restricts nothing.
    let empty = Tensor::zeros([5, side, side], (Kind::Float, Device::Cpu));
    let same = grasps_inside_mask(&q, &empty);
    assert_eq!(
        best_action(&same, Primitive::Grasp),
        best_action(&q, Primitive::Grasp)
    );
}

/// Grads of every Q-network variable after `loss.backward()`, by name; zeroed afterwards.
fn take_grads(policy: &Policy, loss: Tensor) -> BTreeMap<String, Tensor> {
    loss.backward();
    let mut grads = BTreeMap::new();
    for (name, var) in policy.dqn_vars().variables() {
        let mut g = var.grad();
        grads.insert(name, g.copy());
        let _ = g.zero_();
    }
    grads
}

#[test]
fn a_cropped_q_equals_the_whole_map_in_value_and_gradient() {
    use opg_common::action::Action;
    use opg_common::config::Normalisation;
    // Cells at the centre, near every edge and corner, and a cluster as the learner asks for
    // them (an executed grasp and cells within 12 of it), at rotations on and off the quarter
    // turns; the light trunk with and without its decoder.
    let rows: [(u8, &[(u16, u16)]); 6] = [
        (0, &[(112, 112)]),
        (3, &[(0, 0), (5, 9), (11, 2)]),
        (5, &[(223, 223), (215, 220)]),
        (8, &[(0, 223), (100, 50)]),
        (13, &[(223, 0), (220, 11), (211, 3)]),
        (7, &[(60, 170), (72, 158), (49, 181), (60, 182)]),
    ];
    for decoder in [true, false] {
        tch::manual_seed(7);
        let cfg = NetworkConfig {
            light_decoder: decoder,
            normalisation: Normalisation::Affine,
            ..light()
        };
        let policy = Policy::new(&cfg, SPACE, Device::Cpu);
        assert!(policy.dqn().crop_exact());
        // Scales and shifts away from their initial 1 and 0, so each layer's own matter.
        tch::no_grad(|| {
            for (name, mut var) in policy.dqn_vars().variables() {
                if name.contains("affine") {
                    var.copy_(&(var.rand_like() + 0.5));
                }
            }
        });
        let states = Tensor::cat(
            &(0..rows.len() as i64)
                .map(|i| random_state(224, 20 + i))
                .collect::<Vec<_>>(),
            0,
        );
        let cells: Vec<Vec<Action>> = rows
            .iter()
            .map(|(k, at)| {
                at.iter()
                    .enumerate()
                    .map(|(j, &(r, c))| Action {
                        primitive: if j % 2 == 0 {
                            Primitive::Grasp
                        } else {
                            Primitive::Push
                        },
                        row: r,
                        col: c,
                        rotation: *k,
                    })
                    .collect()
            })
            .collect();
        let n: i64 = cells.iter().map(|c| c.len() as i64).sum();
        let weights = Tensor::rand([n], (Kind::Float, Device::Cpu)) + 0.5;
        let full = policy.dqn().q_at_cells(&states, &cells, true, false);
        let cropped = policy.dqn().q_at_cells(&states, &cells, true, true);
        let scale = max_abs(&full).max(1e-3);
        let worst = max_abs(&(&full - &cropped)) / scale;
        assert!(
            worst < 1e-4,
            "decoder {decoder}: values differ by {worst} of {scale}"
        );
        let g_full = take_grads(&policy, (&full * &weights).sum(Kind::Float));
        let g_crop = take_grads(&policy, (&cropped * &weights).sum(Kind::Float));
        assert_eq!(g_full.len(), g_crop.len());
        for (name, a) in &g_full {
            let b = &g_crop[name];
            let scale = max_abs(a).max(1e-6);
            let worst = max_abs(&(a - b)) / scale;
            assert!(
                worst < 1e-3,
                "decoder {decoder}: grad of {name} differs by {worst}"
            );
        }
    }
    // Batch norm in training reads the whole map: no exact crop.
    let batch = NetworkConfig {
        normalisation: Normalisation::Batch,
        ..light()
    };
    assert!(!Policy::new(&batch, SPACE, Device::Cpu).dqn().crop_exact());
}
