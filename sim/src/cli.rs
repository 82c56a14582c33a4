//! The `opg-sim` command line: render a scene, execute one primitive, or benchmark.
//!
//! ```text
//! opg-sim render (--objects N --seed S | --case FILE) [--target random|most-occluded|INDEX] --out DIR
//! opg-sim step   <scene options> --action push|grasp --pixel ROW,COL --rotation K --out DIR
//! opg-sim bench  [--objects 30] [--steps N] [--seed S]
//! ```
//!
//! Exact masks only: what a policy perceives under a learned or visible mask needs the networks
//! and is `opg-amodal render`, which reuses the scene pieces here.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{ArgGroup, Args, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

use opg_common::cli::{exit_code, EXIT_BAD_INPUT};
use opg_common::Config;

use crate::images;
use crate::masks::{occlusion_stats, select_target};
use crate::mesh::MeshLibrary;
use crate::{
    load_case, rotation_angle, Action, Observation, Palette, Perception, Primitive, SimError,
    Simulator, TargetSelection,
};

/// `opg-sim`: the OPG clutter simulator from the command line.
pub type Cli = opg_common::cli::Tool<Command>;

/// What `--help` says the binary does.
pub const ABOUT: &str = "OPG clutter simulator: render scenes, run primitives, benchmark";

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Build a scene and write its camera images, heightmaps, masks and scene.json.
    Render(RenderArgs),
    /// Build a scene, execute one primitive, and write the same files after it plus outcome.json.
    Step(StepArgs),
    /// Time scene building, rendering, heightmaps, masks (and the perceived mask under
    /// `method.amodal` = learned or visible) and primitives; print one JSON object.
    Bench(BenchArgs),
}

/// Where the scene comes from: a random drop or a case file, and which object is the target.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("source").required(true).args(["objects", "case"])))]
pub struct SceneArgs {
    /// Random scene with this many objects.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=1024))]
    objects: Option<u16>,
    /// Seed of the random scene (and of a random target choice).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Colour palette of random scenes.
    #[arg(long, value_enum, default_value_t = Palette::Vpg)]
    palette: Palette,
    /// Scene from a test-case file (VPG or GTI format).
    #[arg(long, value_name = "FILE")]
    case: Option<PathBuf>,
    /// Target: random, most-occluded, or an object index. Default: the case file's own target
    /// (GTI presets), otherwise random.
    #[arg(long, value_parser = parse_target)]
    target: Option<TargetArg>,
}

#[derive(Debug, Clone, Copy)]
pub enum TargetArg {
    Random,
    MostOccluded,
    Index(usize),
}

fn parse_target(s: &str) -> Result<TargetArg, String> {
    match s {
        "random" => Ok(TargetArg::Random),
        "most-occluded" => Ok(TargetArg::MostOccluded),
        other => other
            .parse::<usize>()
            .map(TargetArg::Index)
            .map_err(|_| format!("`{other}` is not random, most-occluded or an object index")),
    }
}

fn parse_pixel(s: &str) -> Result<(usize, usize), String> {
    let (r, c) = s
        .split_once(',')
        .ok_or_else(|| format!("`{s}` is not ROW,COL"))?;
    let row = r
        .trim()
        .parse::<u16>()
        .map_err(|_| format!("row `{r}` is not an integer in 0..=65535"))?;
    let col = c
        .trim()
        .parse::<u16>()
        .map_err(|_| format!("column `{c}` is not an integer in 0..=65535"))?;
    Ok((row.into(), col.into()))
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub struct StepArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// The primitive.
    #[arg(long, value_enum)]
    action: Primitive,
    /// Heightmap pixel ROW,COL (row = y, column = x).
    #[arg(long, value_parser = parse_pixel)]
    pixel: (usize, usize),
    /// Rotation index: θ = K · 360°/`sim.rotations` (22.5° at the default 16), from +x
    /// towards +y.
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..64))]
    rotation: u8,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Objects per scene.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u16).range(1..=1024))]
    objects: u16,
    /// Primitives to time.
    #[arg(long, default_value_t = 40)]
    steps: usize,
    /// Seed of the first scene and of the action choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Runs the command line; returns the process exit code.
pub fn main_with_args(cli: Cli) -> i32 {
    let config = cli.config.load_or_exit("opg-sim");
    let Some(command) = cli.command else {
        eprintln!("opg-sim: a subcommand is required: render, step or bench (see --help)");
        return EXIT_BAD_INPUT;
    };
    exit_code("opg-sim", run(command, &config), |e| {
        e.chain().any(|c| {
            c.downcast_ref::<SimError>()
                .is_some_and(SimError::is_bad_input)
        })
    })
}

fn run(command: Command, config: &Config) -> Result<()> {
    match command {
        Command::Render(args) => {
            let built = build_scene(&args.scene, config)?;
            let perception = Perception::new(&config.sim);
            let obs = perception.observe(&built.sim);
            let target = choose_target(&built, &args.scene, &perception, &obs)?;
            write_scene(&args.out, &built, &perception, &obs, target)?;
            println!("{}", args.out.join("scene.json").display());
        }
        Command::Step(args) => {
            let mut built = build_scene(&args.scene, config)?;
            let perception = Perception::new(&config.sim);
            let obs = perception.observe(&built.sim);
            let target = choose_target(&built, &args.scene, &perception, &obs)?;
            let action = Action::at(
                args.action,
                args.pixel.0,
                args.pixel.1,
                args.rotation as usize,
            );
            let outcome = built.sim.execute(action, &obs.heightmap)?;
            let after = perception.observe(&built.sim);
            write_scene(&args.out, &built, &perception, &after, target)?;
            let outcome_json = json!({
                "action": outcome.action,
                "rotation_deg": rotation_angle(action.rotation_index(), config.sim.rotations).to_degrees(),
                "world_xy": outcome.world_xy,
                "tip_height": outcome.tip_height,
                "blocked_on_descent": outcome.blocked_on_descent,
                "grasped": outcome.grasped,
                "target_grasped": outcome.grasped == Some(target),
                "moved": outcome.moved,
                "left_workspace": outcome.left_workspace,
                "physics_steps": outcome.physics_steps,
                "settled": outcome.settled,
            });
            write_json(&args.out.join("outcome.json"), &outcome_json)?;
            println!("{}", serde_json::to_string(&outcome_json)?);
        }
        Command::Bench(args) => {
            let report = bench(config, args.objects as usize, args.steps, args.seed)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
    }
    Ok(())
}

/// A scene built from the command line, with what it came from.
#[derive(Debug)]
pub struct BuiltScene {
    /// The settled scene.
    pub sim: Simulator,
    source: Value,
    case_target: Option<usize>,
    settled: bool,
}

/// Builds the scene the flags name: a case file, settled, or a random drop.
pub fn build_scene(args: &SceneArgs, config: &Config) -> Result<BuiltScene> {
    if let Some(path) = &args.case {
        let case = load_case(path, &config.sim.workspace)?;
        let mut sim = Simulator::from_case(&config.sim, &case)?;
        let settled = sim.settle().at_rest;
        let source = json!({
            "kind": "case",
            "path": path.display().to_string(),
            "format": case.format,
            "object_lines": case.object_lines,
            "skipped_lines": case.skipped_lines,
        });
        return Ok(BuiltScene {
            sim,
            source,
            case_target: case.target,
            settled,
        });
    }
    let n = args.objects.expect("clap requires --objects or --case") as usize;
    let sim = Simulator::random(&config.sim, n, args.palette, args.seed)?;
    let source =
        json!({"kind": "random", "objects": n, "seed": args.seed, "palette": args.palette});
    Ok(BuiltScene {
        sim,
        source,
        case_target: None,
        settled: true,
    })
}

/// The target the flags name, else the case file's own, else a random visible object.
pub fn choose_target(
    built: &BuiltScene,
    args: &SceneArgs,
    perception: &Perception,
    obs: &Observation,
) -> Result<usize> {
    let selection = match (args.target, built.case_target) {
        (Some(TargetArg::Index(i)), _) => TargetSelection::Index(i),
        (Some(TargetArg::MostOccluded), _) => TargetSelection::MostOccluded,
        (Some(TargetArg::Random), _) | (None, None) => {
            TargetSelection::Random(args.seed ^ 0x7a67_6574)
        }
        (None, Some(t)) => TargetSelection::Index(t),
    };
    Ok(select_target(
        &built.sim,
        &perception.camera,
        &obs.frame,
        selection,
    )?)
}

/// Writes `value` as pretty JSON with a trailing newline.
pub fn write_json(path: &Path, value: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

/// Writes the images and scene.json of an observation and returns the scene's JSON (so a
/// caller, such as `opg-amodal render`, can add what it perceives and write it again).
pub fn write_scene(
    out: &Path,
    built: &BuiltScene,
    perception: &Perception,
    obs: &Observation,
    target: usize,
) -> Result<Value> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let sim = &built.sim;
    let (f, hm) = (&obs.frame, &obs.heightmap);
    images::write_rgb(&out.join("rgb.png"), f.width, f.height, &f.rgb)?;
    let depths: Vec<Option<f32>> = f.depth.iter().map(|&d| (d > 0.0).then_some(d)).collect();
    let (lo, hi) = depths
        .iter()
        .flatten()
        .fold((f32::INFINITY, 0f32), |(lo, hi), &d| (lo.min(d), hi.max(d)));
    images::write_colormapped(&out.join("depth.png"), f.width, f.height, &depths, lo, hi)?;
    let n = hm.size;
    images::write_rgb(&out.join("hm_color.png"), n, n, &hm.color)?;
    let heights: Vec<Option<f32>> = hm
        .height
        .iter()
        .zip(&hm.filled)
        .map(|(&h, &f)| f.then_some(h))
        .collect();
    images::write_colormapped(&out.join("hm_depth.png"), n, n, &heights, 0.0, 0.15)?;
    let lib = MeshLibrary::get();
    let stats = occlusion_stats(sim, &perception.camera, f);
    let objects: Vec<Value> = sim
        .objects()
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let mesh = lib.mesh(o.spec.mesh);
            let pose = sim.pose(i).ok().map(|p| {
                json!({
                    "position": p.position.to_array(),
                    "quaternion_xyzw": p.rotation.to_array(),
                    "case_euler_xyz": p.case_euler(mesh.case_frame),
                })
            });
            json!({
                "index": i,
                "mesh": mesh.name,
                "color": o.spec.color,
                "label": o.spec.label,
                "status": o.status,
                "pose": pose,
            })
        })
        .collect();
    let mut scene = json!({
        "source": built.source,
        "settled": built.settled,
        "objects": objects,
        "in_scene": sim.in_scene().count(),
        "target": target,
        "target_status": sim.objects()[target].status,
        "occlusion": stats,
        "camera": perception_camera_json(sim),
        "heightmap": {"size": n, "resolution": hm.resolution, "origin_xy": hm.origin},
        "physics_steps": sim.physics_steps(),
    });
    let (w, h) = (f.width, f.height);
    match perception.masks(sim, obs, target) {
        Ok(m) => {
            images::write_mask(&out.join("visible.png"), w, h, &m.visible_camera.bits)?;
            images::write_mask(&out.join("amodal.png"), w, h, &m.amodal_camera.bits)?;
            images::write_mask(&out.join("hm_amodal.png"), n, n, &m.amodal_heightmap.bits)?;
            images::write_mask(&out.join("hm_visible.png"), n, n, &m.visible_heightmap.bits)?;
            let vh = m.visible_heightmap.count();
            let ah = m.amodal_heightmap.count();
            scene["occlusion_ratio"] = json!(m.occlusion_ratio);
            scene["visible_pixels"] = json!(m.visible_camera.count());
            scene["amodal_pixels"] = json!(m.amodal_camera.count());
            scene["heightmap"]["visible_pixels"] = json!(vh);
            scene["heightmap"]["amodal_pixels"] = json!(ah);
            scene["heightmap"]["occlusion_ratio"] = json!(crate::masks::occlusion_ratio(vh, ah));
        }
        Err(SimError::NoSuchObject { .. }) => {
            // The target left the scene (grasped or pushed out): its masks are empty.
            images::write_mask(&out.join("visible.png"), w, h, &vec![false; w * h])?;
            images::write_mask(&out.join("amodal.png"), w, h, &vec![false; w * h])?;
            images::write_mask(&out.join("hm_amodal.png"), n, n, &vec![false; n * n])?;
            images::write_mask(&out.join("hm_visible.png"), n, n, &vec![false; n * n])?;
            scene["occlusion_ratio"] = Value::Null;
            scene["visible_pixels"] = json!(0);
            scene["amodal_pixels"] = json!(0);
            scene["heightmap"]["visible_pixels"] = json!(0);
            scene["heightmap"]["amodal_pixels"] = json!(0);
        }
        Err(e) => return Err(e.into()),
    }
    write_json(&out.join("scene.json"), &scene)?;
    Ok(scene)
}

fn perception_camera_json(sim: &Simulator) -> Value {
    let c = &sim.config().camera;
    json!({"width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
           "eye": c.eye, "look_at": c.look_at, "up": c.up})
}

/// Median and 90th percentile of samples in milliseconds.
fn summary(samples: &[f64]) -> Value {
    if samples.is_empty() {
        return json!({"samples": 0});
    }
    let mut s = samples.to_vec();
    s.sort_by(f64::total_cmp);
    let pick = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
    json!({"median_ms": round3(pick(0.5)), "p90_ms": round3(pick(0.9)), "mean_ms": round3(s.iter().sum::<f64>() / s.len() as f64), "samples": s.len()})
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The benchmark: scenes of `objects` objects; `steps` primitives alternating push and grasp,
/// each aimed at a random visible object (a push starts 4 cm before its centre and runs through
/// it; a grasp is centred on it), so every primitive meets the clutter. A primitive's time is
/// execute + settle + render + heightmap. A new scene is built when half the objects are gone.
fn bench(config: &Config, objects: usize, steps: usize, seed: u64) -> Result<Value> {
    let perception = Perception::new(&config.sim);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut build, mut render, mut heightmap, mut masks, mut push, mut grasp, mut primitive) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut scene_seed = seed;
    let new_scene = |build: &mut Vec<f64>, scene_seed: &mut u64| -> Result<Simulator> {
        let t = Instant::now();
        let sim = Simulator::random(&config.sim, objects, Palette::Vpg, *scene_seed)?;
        build.push(ms_since(t));
        *scene_seed += 1;
        Ok(sim)
    };
    let mut sim = new_scene(&mut build, &mut scene_seed)?;
    let mut obs = perception.observe(&sim);
    let (mut grasps, mut grasp_successes) = (0usize, 0usize);
    let projector = &perception.projector;
    for step in 0..steps {
        if sim.in_scene().count() * 2 < objects.max(2) {
            sim = new_scene(&mut build, &mut scene_seed)?;
            obs = perception.observe(&sim);
        }
        let visible: Vec<usize> = sim
            .in_scene()
            .filter(|&i| obs.heightmap.ids.contains(&(i as u16)))
            .collect();
        if visible.is_empty() {
            sim = new_scene(&mut build, &mut scene_seed)?;
            obs = perception.observe(&sim);
            continue;
        }
        let target = visible[rng.random_range(0..visible.len())];
        let t = Instant::now();
        perception.masks(&sim, &obs, target)?;
        masks.push(ms_since(t));
        let p = sim.pose(target)?.position;
        let rotation = rng.random_range(0..config.sim.rotations);
        let primitive_kind = if step % 2 == 0 {
            Primitive::Push
        } else {
            Primitive::Grasp
        };
        let (x, y) = match primitive_kind {
            Primitive::Push => {
                let th = rotation_angle(rotation, config.sim.rotations);
                (p.x - 0.04 * th.cos(), p.y - 0.04 * th.sin())
            }
            Primitive::Grasp => (p.x, p.y),
        };
        let ws = &config.sim.workspace;
        let eps = 1e-4;
        let (row, col) = projector
            .cell_of(
                x.clamp(ws.x[0] + eps, ws.x[1] - eps),
                y.clamp(ws.y[0] + eps, ws.y[1] - eps),
            )
            .expect("clamped into the workspace");
        let action = Action::at(primitive_kind, row, col, rotation);
        let t = Instant::now();
        let outcome = sim.execute(action, &obs.heightmap)?;
        let exec_ms = ms_since(t);
        match primitive_kind {
            Primitive::Push => push.push(exec_ms),
            Primitive::Grasp => {
                grasp.push(exec_ms);
                grasps += 1;
                grasp_successes += outcome.grasped.is_some() as usize;
            }
        }
        let t = Instant::now();
        let frame = perception.camera.render(&sim);
        let render_ms = ms_since(t);
        let t = Instant::now();
        let hm = projector.project(&perception.camera, &frame);
        let hm_ms = ms_since(t);
        render.push(render_ms);
        heightmap.push(hm_ms);
        primitive.push(exec_ms + render_ms + hm_ms);
        obs = Observation {
            frame,
            heightmap: hm,
        };
    }
    let total_s: f64 = primitive.iter().sum::<f64>() / 1e3;
    Ok(json!({
        "objects": objects,
        "steps": primitive.len(),
        "seed": seed,
        "threads": rayon::current_num_threads(),
        "build_settle": summary(&build),
        "render": summary(&render),
        "heightmap": summary(&heightmap),
        "masks": summary(&masks),
        "push": summary(&push),
        "grasp": summary(&grasp),
        "primitive": summary(&primitive),
        "primitives_per_s": if total_s > 0.0 { round3(primitive.len() as f64 / total_s) } else { 0.0 },
        "grasp_success_rate": if grasps > 0 { round3(grasp_successes as f64 / grasps as f64) } else { 0.0 },
        "peak_rss_mb": opg_common::memory::peak_rss_mb().map(|m| (m * 10.0).round() / 10.0),
    }))
}
