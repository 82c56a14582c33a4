//! The binaries as a user runs them: opg-sim render/step on every shipped case, bad input
//! exiting 2 with a message naming what is wrong, and the config flags of every binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use opg_integration_tests::{binary, data_dir};
use serde_json::Value;

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(binary(bin))
        .args(args)
        .output()
        .expect("binary runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Runs a binary that must succeed; its output.
fn run_ok(bin: &str, args: &[&str]) -> Output {
    let o = run(bin, args);
    assert!(o.status.success(), "{bin} {args:?}: {}", stderr(&o));
    o
}

/// The words of `line` (split at white space), each `{}` replaced by the next of `values`
/// (paths, kept whole whatever they hold); values left over are not used.
fn argv<'a>(line: &'a str, values: &[&'a str]) -> Vec<&'a str> {
    let mut values = values.iter();
    line.split_whitespace()
        .map(|word| match word {
            "{}" => *values.next().expect("a value for every {}"),
            _ => word,
        })
        .collect()
}

/// Runs a binary that must refuse its input with exit 2; what it wrote to stderr.
fn refused(bin: &str, args: &[&str]) -> String {
    let o = run(bin, args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{bin} {args:?}: {err}");
    err
}

/// Writes `text` to the file `name` in `dir`; its path.
fn write_file(dir: &Path, name: &str, text: impl AsRef<[u8]>) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A case of one red cube standing alone at x = -0.5, y = 0.
const ONE_CUBE: &str = "red 4.obj -0.5 0.0 0.0255 0 0 0\n";

const RENDER_FILES: [&str; 8] = [
    "rgb.png",
    "depth.png",
    "visible.png",
    "amodal.png",
    "hm_color.png",
    "hm_depth.png",
    "hm_amodal.png",
    "scene.json",
];

#[test]
fn render_random_30_most_occluded_writes_every_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("render");
    let line = "render --objects 30 --seed 11 --target most-occluded --out {}";
    run_ok("opg-sim", &argv(line, &[out.to_str().unwrap()]));
    for f in RENDER_FILES {
        assert!(out.join(f).metadata().unwrap().len() > 0, "{f} missing");
    }
    let scene = read_json(&out.join("scene.json"));
    let occ = scene["occlusion_ratio"].as_f64().unwrap();
    assert!(occ > 0.0 && occ < 1.0, "occlusion {occ}");
    assert!(scene["amodal_pixels"].as_u64().unwrap() >= scene["visible_pixels"].as_u64().unwrap());
    assert!(
        scene["heightmap"]["amodal_pixels"].as_u64().unwrap()
            >= scene["heightmap"]["visible_pixels"].as_u64().unwrap()
    );
    let objects = scene["objects"].as_array().unwrap();
    assert_eq!(objects.len(), 30);
    assert!(objects[0]["mesh"].as_str().unwrap().ends_with(".obj"));
    assert_eq!(objects[0]["pose"]["position"].as_array().unwrap().len(), 3);
    // Most occluded: no other partly visible object is more occluded than the target.
    let target = scene["target"].as_u64().unwrap() as usize;
    for s in scene["occlusion"].as_array().unwrap() {
        if s["visible_pixels"].as_u64().unwrap() > 0 {
            assert!(
                s["occlusion_ratio"].as_f64().unwrap() <= occ + 1e-6,
                "object {} is more occluded than target {target}",
                s["index"]
            );
        }
    }
}

#[test]
fn render_works_on_every_shipped_case() {
    let dir = tempfile::tempdir().unwrap();
    let mut count = 0;
    for sub in ["gti/preset", "vpg/test-cases"] {
        for entry in std::fs::read_dir(data_dir().join(sub)).unwrap() {
            let path = entry.unwrap().path();
            let out = dir.path().join(path.file_stem().unwrap());
            let (case, out_s) = (path.to_str().unwrap(), out.to_str().unwrap());
            run_ok("opg-sim", &["render", "--case", case, "--out", out_s]);
            let scene = read_json(&out.join("scene.json"));
            assert!(
                scene["amodal_pixels"].as_u64().unwrap()
                    >= scene["visible_pixels"].as_u64().unwrap()
            );
            if sub == "gti/preset" {
                // A GTI preset's target is its one non-block object.
                let t = scene["target"].as_u64().unwrap() as usize;
                assert_ne!(scene["objects"][t]["label"], "block", "{}", path.display());
            }
            count += 1;
        }
    }
    assert_eq!(count, 23);
}

#[test]
fn step_grasps_an_isolated_cube_and_reports_the_outcome() {
    let dir = tempfile::tempdir().unwrap();
    let case = write_file(dir.path(), "one-cube.txt", ONE_CUBE);
    let out = dir.path().join("step");
    let (case_s, out_s) = (case.to_str().unwrap(), out.to_str().unwrap());
    // x = -0.5 → column 112; y = 0 → row 112.
    let line = "step --case {} --action grasp --pixel 112,112 --rotation 0 --out {}";
    run_ok("opg-sim", &argv(line, &[case_s, out_s]));
    let outcome = read_json(&out.join("outcome.json"));
    assert_eq!(outcome["grasped"], 0);
    assert_eq!(outcome["target_grasped"], true);
    for f in RENDER_FILES {
        assert!(out.join(f).exists(), "{f} missing after step");
    }
    let scene = read_json(&out.join("scene.json"));
    assert_eq!(scene["in_scene"], 0);
    assert_eq!(scene["objects"][0]["status"], "grasped");
}

#[test]
fn malformed_case_file_exits_2_naming_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let text = "block 4.obj -0.5 0.0 0.0255 0 0 0\nred 4.obj -0.5 zero 0.0255 0 0 0\n";
    let case = write_file(dir.path(), "bad-case.txt", text);
    let out = dir.path().join("o");
    let (case, out) = (case.to_str().unwrap(), out.to_str().unwrap());
    let err = refused("opg-sim", &["render", "--case", case, "--out", out]);
    assert!(
        err.contains("bad-case.txt:2") && err.contains("`y`"),
        "{err}"
    );

    refused(
        "opg-sim",
        &["render", "--case", "/nonexistent/case.txt", "--out", "x"],
    );
}

#[test]
fn malformed_flags_exit_2() {
    for args in [
        "render --objects 30 --case x.txt --out o", // both scene sources
        "render --out o",                           // no scene source
        "render --objects zero --out o",
        "step --objects 3 --action poke --pixel 1,1 --rotation 0 --out o",
        "step --objects 3 --action push --pixel 1;1 --rotation 0 --out o",
        "step --objects 3 --action push --pixel 1,1 --rotation 16 --out o",
        "render --objects 3 --target biggest --out o",
        "", // no subcommand
    ] {
        let args: Vec<&str> = args.split_whitespace().collect();
        refused("opg-sim", &args);
    }
    // A pixel outside the heightmap is caught after parsing, still as bad input.
    let dir = tempfile::tempdir().unwrap();
    let line = "step --objects 3 --action push --pixel 224,5 --rotation 0 --out {}";
    let err = refused("opg-sim", &argv(line, &[dir.path().to_str().unwrap()]));
    assert!(err.contains("(224, 5)"), "{err}");
}

#[test]
fn every_binary_prints_its_config_and_rejects_a_bad_one_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let bad = write_file(dir.path(), "bad.toml", "[sim.camera]\nfx = -3.0\n");
    let unknown = write_file(dir.path(), "unknown.toml", "[sim]\nfriction = 1.0\n");
    for bin in [
        "opg-sim",
        "opg-learner",
        "opg-launch",
        "opg-replay",
        "opg-amodal",
        "opg-eval",
        "opg-actor",
        "opg-ge-grasp",
    ] {
        let o = run_ok(bin, &["--print-config"]);
        let printed = String::from_utf8(o.stdout).unwrap();
        assert!(
            printed.contains("[sim.camera]") && printed.contains("fx = 618.62"),
            "{bin}: {printed}"
        );

        let err = refused(bin, &["--config", bad.to_str().unwrap(), "--print-config"]);
        assert!(err.contains("sim.camera.fx"), "{bin}: {err}");

        let err = refused(
            bin,
            &["--config", unknown.to_str().unwrap(), "--print-config"],
        );
        assert!(err.contains("friction"), "{bin}: {err}");
    }
    // A printed config is a valid config.
    let printed = run("opg-sim", &["--print-config"]).stdout;
    let file = write_file(dir.path(), "printed.toml", printed);
    run_ok(
        "opg-sim",
        &["--config", file.to_str().unwrap(), "--print-config"],
    );
}

#[test]
fn a_standalone_actor_joins_the_namespace_it_is_given() {
    let o = run_ok("opg-actor", &["--namespace", "exp7", "--print-config"]);
    let printed = String::from_utf8(o.stdout).unwrap();
    assert!(printed.contains("[ipc]\nnamespace = \"exp7\""), "{printed}");
    // Unset, a process started by hand uses the standalone namespace.
    let o = run_ok("opg-actor", &["--print-config"]);
    assert!(!String::from_utf8(o.stdout).unwrap().contains("namespace ="));
    let err = refused("opg-actor", &["--namespace", "two words", "--print-config"]);
    assert!(
        err.contains("--namespace") && err.contains("ipc.namespace"),
        "{err}"
    );
}

#[test]
fn learner_links_libtorch_without_a_library_path() {
    let o = Command::new(binary("opg-learner"))
        .arg("info")
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["check_sum"], 64.0);
}

#[test]
fn learner_names_a_missing_or_broken_checkpoint_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let run_s = run_dir.to_str().unwrap();
    let resume = |from: &Path| {
        let from = from.to_str().unwrap();
        refused(
            "opg-learner",
            &["train", "--run-dir", run_s, "--resume", from],
        )
    };
    let err = resume(&dir.path().join("none"));
    assert!(err.contains("no checkpoint here"), "{err}");
    assert!(!run_dir.exists(), "nothing is created for a bad resume");
    // A checkpoint folder whose state.json is not JSON.
    let ckpt = dir.path().join("ckpt-0000000001");
    std::fs::create_dir_all(&ckpt).unwrap();
    std::fs::write(ckpt.join("state.json"), "{ not json").unwrap();
    let err = resume(&ckpt);
    assert!(
        err.contains("state.json") && err.contains("unreadable"),
        "{err}"
    );
}

#[test]
fn launch_refuses_bad_input_with_exit_2_and_touches_nothing() {
    let dir = tempfile::tempdir().unwrap();
    refused("opg-launch", &["--actors", "0"]);
    let bad = write_file(dir.path(), "bad.toml", "[learner]\nbatch_size = 0\n");
    let run_dir = dir.path().join("run");
    let run_s = run_dir.to_str().unwrap();
    let with_config = |config: &Path| {
        let config = config.to_str().unwrap();
        refused("opg-launch", &["--config", config, "--run-dir", run_s])
    };
    let err = with_config(&bad);
    assert!(err.contains("learner.batch_size"), "{err}");
    let err = refused("opg-launch", &["--run-dir", run_s, "--resume"]);
    assert!(err.contains("no learner checkpoint"), "{err}");
    let text = "[method]\namodal = \"learned\"\namodal_checkpoint = \"no-such.safetensors\"\n";
    let learned = write_file(dir.path(), "learned.toml", text);
    let err = with_config(&learned);
    assert!(
        err.contains("method.amodal_checkpoint") && err.contains("no-such.safetensors"),
        "{err}"
    );
    assert!(!run_dir.exists(), "a refused launch creates nothing");
}

#[test]
fn amodal_generate_train_eval_run_end_to_end_and_refuse_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let data_s = data.to_str().unwrap();
    let line = "generate --scenes 3 --objects 5-6 --seed 2 --out {}";
    run_ok("opg-amodal", &argv(line, &[data_s]));
    let manifest = read_json(&data.join("manifest.json"));
    assert_eq!(manifest["scenes"].as_array().unwrap().len(), 3);
    // A second generation into the same directory would overwrite it: refused.
    let err = refused(
        "opg-amodal",
        &["generate", "--scenes", "1", "--out", data_s],
    );
    assert!(err.contains("already holds a dataset"), "{err}");

    let ckpt = dir.path().join("model").join("amodal.safetensors");
    std::fs::create_dir_all(ckpt.parent().unwrap()).unwrap();
    let ckpt_s = ckpt.to_str().unwrap();
    let line = "train --data {} --out {} --epochs 2 --input-side 16 --window-px 64 --channels 4 \
                --held-out-fraction 0.34 --device cpu";
    let o = run_ok("opg-amodal", &argv(line, &[data_s, ckpt_s]));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("best epoch"), "{stdout}");
    // Each epoch is reported even though stdout is not a terminal (the bar is hidden).
    assert!(stdout.contains("epoch  2: train loss"), "{stdout}");
    let line = "eval --data {} --checkpoint {} --device cpu";
    run_ok("opg-amodal", &argv(line, &[data_s, ckpt_s]));
    let report = read_json(&ckpt.parent().unwrap().join("eval.json"));
    assert_eq!(report["visible_baseline"]["overall"]["invisible_iou"], 0.0);
    assert!(report["samples"].as_u64().unwrap() > 0);
    assert!(ckpt.parent().unwrap().join("examples.png").exists());

    renders_what_a_policy_perceives(dir.path(), ckpt_s, data_s);
    refuses_bad_input(data_s);
}

/// `opg-amodal render` under `method.amodal` = learned and visible, and a refused checkpoint.
fn renders_what_a_policy_perceives(dir: &Path, ckpt_s: &str, data_s: &str) {
    // The policy side: opg-amodal renders what a policy under `method.amodal` perceives.
    let render = |mode: &str, checkpoint: &str, out: &Path| {
        let text = format!("[method]\namodal = \"{mode}\"\namodal_checkpoint = {checkpoint:?}\n");
        let config = write_file(dir, &format!("{mode}.toml"), text);
        let line = "--config {} render --objects 12 --seed 3 --target most-occluded --out {}";
        run(
            "opg-amodal",
            &argv(line, &[config.to_str().unwrap(), out.to_str().unwrap()]),
        )
    };
    let learned = dir.join("learned");
    let o = render("learned", ckpt_s, &learned);
    assert!(o.status.success(), "{}", stderr(&o));
    let scene = read_json(&learned.join("scene.json"));
    let perceived = &scene["perceived"];
    assert_eq!(perceived["mode"], "learned");
    assert!(
        perceived["amodal_pixels"].as_u64().unwrap() >= scene["visible_pixels"].as_u64().unwrap(),
        "the prediction holds the visible mask: {perceived}"
    );
    assert!(learned.join("hm_perceived.png").exists());
    let visible = dir.join("visible");
    let o = render("visible", "", &visible);
    assert!(o.status.success(), "{}", stderr(&o));
    let scene = read_json(&visible.join("scene.json"));
    assert_eq!(
        scene["perceived"]["heightmap_amodal_cells"],
        scene["heightmap"]["visible_pixels"]
    );
    assert_eq!(scene["perceived"]["occlusion_ratio"], 0.0);
    let o = render("learned", data_s, &dir.join("refused"));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("method.amodal_checkpoint"),
        "{}",
        stderr(&o)
    );
}

/// Bad flags and inputs of every subcommand exit 2 naming what is wrong.
fn refuses_bad_input(data_s: &str) {
    for (line, named) in [
        ("generate --scenes 1 --objects 9-3 --out x", "objects"),
        ("train --data no-such-dir --out y", "manifest.json"),
        ("train --data {} --out y --input-side 20", "input_side"),
        ("eval --data {} --checkpoint {}", "data"),
        ("", "subcommand"),
    ] {
        let args = argv(line, &[data_s, data_s]);
        let err = refused("opg-amodal", &args);
        assert!(err.contains(named), "{args:?}: {err}");
    }
}

#[test]
fn eval_writes_the_same_results_for_any_worker_count_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let eval = |out: &Path, extra: &[&str]| {
        let line = "--policy heuristic --suite random-15 --trials 3 --seed 4 --out {}";
        let mut args = argv(line, &[out.to_str().unwrap()]);
        args.extend_from_slice(extra);
        run("opg-eval", &args)
    };
    let (one, two) = (dir.path().join("w1"), dir.path().join("w2"));
    for (out, workers) in [(&one, "1"), (&two, "2")] {
        let o = eval(out, &["--workers", workers]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let a = std::fs::read(one.join("results.json")).unwrap();
    assert_eq!(
        a,
        std::fs::read(two.join("results.json")).unwrap(),
        "worker count changed results.json"
    );
    for f in ["report.md", "success.png", "attempts.png"] {
        assert!(one.join(f).exists(), "{f} missing");
    }
    let results = read_json(&one.join("results.json"));
    let suite = &results["suites"][0];
    assert_eq!(suite["suite"], "random-15");
    assert_eq!(suite["trials"], 3);
    assert_eq!(suite["records"].as_array().unwrap().len(), 3);
    assert_eq!(suite["records"][1]["seed"], 5, "trial i uses seed + i");
    let report = std::fs::read_to_string(one.join("report.md")).unwrap();
    assert!(report.contains("paper: OPG-Policy"), "{report}");

    let o = run_ok(
        "opg-eval",
        &["compare", one.to_str().unwrap(), two.to_str().unwrap()],
    );
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| random-15 | all |"), "{table}");
    // The same trials paired with themselves: no difference, none won or lost.
    assert!(
        table.contains("| +0.0 | 0.0 | +0.0 | 0 / 0 | 3 |"),
        "{table}"
    );
    let charts = dir.path().join("charts");
    let (one_s, two_s) = (one.to_str().unwrap(), two.to_str().unwrap());
    let line = "compare {} {} --charts {}";
    run_ok(
        "opg-eval",
        &argv(line, &[one_s, two_s, charts.to_str().unwrap()]),
    );
    for f in ["compare-success.png", "compare-attempts.png"] {
        let png = std::fs::read(charts.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(&png[1..4], b"PNG", "{f}");
    }

    // Refused, exit 2: an existing results.json, a learned method without a checkpoint, a
    // malformed case directory (file and line named), an unknown suite, no --policy.
    let o = eval(&one, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("already holds"), "{}", stderr(&o));
    let err = refused(
        "opg-eval",
        &["--policy", "opg", "--suite", "random-15", "--out", "x"],
    );
    assert!(err.contains("--checkpoint"), "{err}");
    // A checkpoint of the other method family: the shipped OPG policy is no GTI checkpoint.
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run the tests through cargo");
    let opg = Path::new(&manifest).join("../models/recipe-90m-v1");
    let line = "--policy gti --checkpoint {} --suite random-15 --out {}";
    let gti_out = dir.path().join("gti");
    let err = refused(
        "opg-eval",
        &argv(line, &[opg.to_str().unwrap(), gti_out.to_str().unwrap()]),
    );
    assert!(err.contains("method.family = \"gti\""), "{err}");
    assert!(!gti_out.exists(), "a refused run writes nothing");
    let cases = dir.path().join("cases");
    std::fs::create_dir_all(&cases).unwrap();
    write_file(&cases, "a-good.txt", ONE_CUBE);
    let bad = format!("{ONE_CUBE}block 4.obj -0.6 zero 0.0255 0 0 0\n");
    write_file(&cases, "b-bad.txt", bad);
    let suite = format!("cases:{}", cases.display());
    let out = dir.path().join("never");
    let line = "--policy heuristic --suite {} --out {}";
    let err = refused("opg-eval", &argv(line, &[&suite, out.to_str().unwrap()]));
    assert!(err.contains("b-bad.txt:2"), "{err}");
    assert!(!out.exists(), "a refused run writes nothing");
    let line = "--policy heuristic --suite random-16 --out x";
    let err = refused("opg-eval", &argv(line, &[]));
    assert!(err.contains("random-16"), "{err}");
    let err = refused("opg-eval", &["--suite", "random-15", "--out", "x"]);
    assert!(err.contains("--policy"), "{err}");
}

#[test]
fn eval_merge_makes_one_row_of_two_sittings_and_refuses_a_suite_twice() {
    let dir = tempfile::tempdir().unwrap();
    let heuristic = |suite: &str, trials: &str, out: &Path| {
        let line = "--policy heuristic --suite {} --trials {} --seed 4 --out {}";
        run_ok(
            "opg-eval",
            &argv(line, &[suite, trials, out.to_str().unwrap()]),
        );
    };
    let (one, two) = (dir.path().join("a"), dir.path().join("b"));
    heuristic("random-15", "2", &one);
    heuristic("random-15", "2", &two);
    let (one_s, two_s) = (one.to_str().unwrap(), two.to_str().unwrap());
    let hard = dir.path().join("hard");
    heuristic("random-30-hard", "2", &hard);
    let merged = dir.path().join("merged");
    let merged_s = merged.to_str().unwrap();
    run_ok(
        "opg-eval",
        &argv(
            "merge {} {} --out {}",
            &[one_s, hard.to_str().unwrap(), merged_s],
        ),
    );
    let results = read_json(&merged.join("results.json"));
    let suites: Vec<&str> = results["suites"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["suite"].as_str().unwrap())
        .collect();
    assert_eq!(suites, ["random-15", "random-30-hard"]);
    let report = std::fs::read_to_string(merged.join("report.md")).unwrap();
    assert!(report.contains("merged by `opg-eval merge`"), "{report}");
    let again = dir.path().join("again");
    let err = refused(
        "opg-eval",
        &argv(
            "merge {} {} --out {}",
            &[one_s, two_s, again.to_str().unwrap()],
        ),
    );
    assert!(err.contains("suite random-15"), "{err}");
    assert!(!again.exists(), "a refused merge writes nothing");
    let err = refused(
        "opg-eval",
        &argv(
            "merge {} {} --out {}",
            &[one_s, hard.to_str().unwrap(), merged_s],
        ),
    );
    assert!(err.contains("already holds"), "{err}");
}

#[test]
fn planner_results_do_not_depend_on_the_worker_count_and_failures_can_be_retried() {
    let dir = tempfile::tempdir().unwrap();
    let planner = |out: &Path, workers: &str| {
        let line = "--policy planner --suite random-15 --trials 20 --workers {} --out {}";
        run_ok("opg-eval", &argv(line, &[workers, out.to_str().unwrap()]))
    };
    let (one, two) = (dir.path().join("w1"), dir.path().join("w2"));
    for (out, workers) in [(&one, "1"), (&two, "2")] {
        planner(out, workers);
    }
    assert_eq!(
        std::fs::read(one.join("results.json")).unwrap(),
        std::fs::read(two.join("results.json")).unwrap(),
        "worker count changed the planner's results.json"
    );
    let results = read_json(&one.join("results.json"));
    assert_eq!(results["method"], "planner");
    assert_eq!(results["suite_version"], 2);
    let costs = read_json(&one.join("planner-costs.json"));
    let decisions = costs["decisions"].as_array().unwrap();
    let attempts: u64 = results["suites"][0]["records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["grasps"].as_u64().unwrap() + r["pushes"].as_u64().unwrap())
        .sum();
    assert_eq!(
        decisions.len() as u64,
        attempts,
        "one cost entry per decision"
    );
    assert!(decisions
        .iter()
        .all(|d| d["primitives"].as_u64().unwrap() >= 1));

    // The heuristic's failures on random-30-hard, retried by the planner with a larger budget:
    // only those trials run, each classed.
    let heuristic = dir.path().join("heuristic");
    let heuristic_s = heuristic.to_str().unwrap();
    let line = "--policy heuristic --suite random-30-hard --trials 6 --seed 3 --out {}";
    run_ok("opg-eval", &argv(line, &[heuristic_s]));
    let failed: Vec<u64> = read_json(&heuristic.join("results.json"))["suites"][0]["records"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["success"] == false)
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert!(!failed.is_empty(), "seed 3 has heuristic failures to retry");
    let text = "[planner]\nbudget_scale = 2.0\ndepth = 3\n";
    let big = write_file(dir.path(), "big.toml", text);
    let retried = dir.path().join("retried");
    let (big_s, retried_s) = (big.to_str().unwrap(), retried.to_str().unwrap());
    let line = "--config {} --policy planner --suite random-30-hard --retry-failed {} --out {}";
    run_ok("opg-eval", &argv(line, &[big_s, heuristic_s, retried_s]));
    let again: Vec<u64> = read_json(&retried.join("results.json"))["suites"][0]["records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert_eq!(again, failed, "exactly the failed trials were retried");
    assert_eq!(read_json(&retried.join("results.json"))["seed"], 3);
    // A suite the earlier run lacks.
    let x = dir.path().join("x");
    let line = "--policy planner --suite random-15 --retry-failed {} --out {}";
    let err = refused("opg-eval", &argv(line, &[heuristic_s, x.to_str().unwrap()]));
    assert!(err.contains("holds no suite random-15"), "{err}");
}

#[test]
fn ge_grasp_labels_trains_and_plays_a_trial_end_to_end_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let ckpt = dir.path().join("ckpt");
    let (data_s, ckpt_s) = (data.to_str().unwrap(), ckpt.to_str().unwrap());
    // Small scenes, two states: seconds of labelling on clones.
    let small = write_file(
        dir.path(),
        "small.toml",
        "[method.ge_grasp]\ndata_objects = [4, 6]\ndata_actions_per_scene = 2\n",
    );
    let small_s = small.to_str().unwrap();
    let o = run_ok(
        "opg-ge-grasp",
        &argv(
            "--config {} generate --out {} --states 2 --seed 3",
            &[small_s, data_s],
        ),
    );
    let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(summary["states"].as_u64().unwrap() >= 2, "{summary}");
    assert!(summary["grasps"].as_u64().unwrap() + summary["pushes"].as_u64().unwrap() > 0);
    let err = refused(
        "opg-ge-grasp",
        &argv(
            "--config {} generate --out {} --states 2",
            &[small_s, data_s],
        ),
    );
    assert!(err.contains("never overwritten"), "{err}");

    let line = "--config {} train --data {} --out {} --max-updates 6 --validate-every 3";
    let o = run_ok("opg-ge-grasp", &argv(line, &[small_s, data_s, ckpt_s]));
    let record: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(record["updates"], 6, "{record}");
    for f in [
        "push-evaluator.safetensors",
        "grasp-evaluator.safetensors",
        "config.toml",
        "training.json",
    ] {
        assert!(ckpt.join(f).is_file(), "{f} missing");
    }

    let out = dir.path().join("eval");
    let line = "--policy ge-grasp --checkpoint {} --suite random-15 --trials 1 --out {}";
    run_ok("opg-eval", &argv(line, &[ckpt_s, out.to_str().unwrap()]));
    let results = read_json(&out.join("results.json"));
    assert_eq!(results["method"], "ge-grasp");
    assert_eq!(results["amodal"], "visible");
    assert!(!results["suites"][0]["records"][0]["actions"]
        .as_array()
        .unwrap()
        .is_empty());

    // Refused, exit 2: a learner checkpoint given to ge-grasp, a dataset that is not one.
    let err = refused(
        "opg-eval",
        &argv(line, &[data_s, dir.path().join("e2").to_str().unwrap()]),
    );
    assert!(err.contains("GE-Grasp checkpoint"), "{err}");
    let junk = write_file(dir.path(), "junk.bin", b"not a dataset at all");
    let err = refused(
        "opg-ge-grasp",
        &argv(
            "train --data {} --out {}",
            &[junk.to_str().unwrap(), ckpt_s],
        ),
    );
    assert!(err.contains("not a GE-Grasp candidate dataset"), "{err}");
}
