//! The binaries as a user runs them: opg-sim render/step on every shipped case, bad input
//! exiting 2 with a message naming what is wrong, and the config flags of every binary.

use std::path::Path;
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

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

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
    let o = run(
        "opg-sim",
        &[
            "render",
            "--objects",
            "30",
            "--seed",
            "11",
            "--target",
            "most-occluded",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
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
            let o = run(
                "opg-sim",
                &[
                    "render",
                    "--case",
                    path.to_str().unwrap(),
                    "--out",
                    out.to_str().unwrap(),
                ],
            );
            assert!(o.status.success(), "{}: {}", path.display(), stderr(&o));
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
    let case = dir.path().join("one-cube.txt");
    std::fs::write(&case, "red 4.obj -0.5 0.0 0.0255 0 0 0\n").unwrap();
    let out = dir.path().join("step");
    // x = -0.5 → column 112; y = 0 → row 112.
    let o = run(
        "opg-sim",
        &[
            "step",
            "--case",
            case.to_str().unwrap(),
            "--action",
            "grasp",
            "--pixel",
            "112,112",
            "--rotation",
            "0",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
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
    let case = dir.path().join("bad-case.txt");
    std::fs::write(
        &case,
        "block 4.obj -0.5 0.0 0.0255 0 0 0\nred 4.obj -0.5 zero 0.0255 0 0 0\n",
    )
    .unwrap();
    let o = run(
        "opg-sim",
        &[
            "render",
            "--case",
            case.to_str().unwrap(),
            "--out",
            dir.path().join("o").to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    let msg = stderr(&o);
    assert!(
        msg.contains("bad-case.txt:2") && msg.contains("`y`"),
        "{msg}"
    );

    let missing = run(
        "opg-sim",
        &["render", "--case", "/nonexistent/case.txt", "--out", "x"],
    );
    assert_eq!(missing.status.code(), Some(2), "{}", stderr(&missing));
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
        let o = run("opg-sim", &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
    }
    // A pixel outside the heightmap is caught after parsing, still as bad input.
    let dir = tempfile::tempdir().unwrap();
    let o = run(
        "opg-sim",
        &[
            "step",
            "--objects",
            "3",
            "--action",
            "push",
            "--pixel",
            "224,5",
            "--rotation",
            "0",
            "--out",
            dir.path().to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("(224, 5)"), "{}", stderr(&o));
}

#[test]
fn every_binary_prints_its_config_and_rejects_a_bad_one_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[sim.camera]\nfx = -3.0\n").unwrap();
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(&unknown, "[sim]\nfriction = 1.0\n").unwrap();
    for bin in [
        "opg-sim",
        "opg-learner",
        "opg-launch",
        "opg-replay",
        "opg-amodal",
        "opg-eval",
    ] {
        let o = run(bin, &["--print-config"]);
        assert!(o.status.success(), "{bin}: {}", stderr(&o));
        let printed = String::from_utf8(o.stdout).unwrap();
        assert!(
            printed.contains("[sim.camera]") && printed.contains("fx = 618.62"),
            "{bin}: {printed}"
        );

        let o = run(bin, &["--config", bad.to_str().unwrap(), "--print-config"]);
        assert_eq!(o.status.code(), Some(2), "{bin}");
        assert!(
            stderr(&o).contains("sim.camera.fx"),
            "{bin}: {}",
            stderr(&o)
        );

        let o = run(
            bin,
            &["--config", unknown.to_str().unwrap(), "--print-config"],
        );
        assert_eq!(o.status.code(), Some(2), "{bin}");
        assert!(stderr(&o).contains("friction"), "{bin}: {}", stderr(&o));
    }
    // A printed config is a valid config.
    let printed = run("opg-sim", &["--print-config"]).stdout;
    let file = dir.path().join("printed.toml");
    std::fs::write(&file, printed).unwrap();
    let o = run(
        "opg-sim",
        &["--config", file.to_str().unwrap(), "--print-config"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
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
    let o = run(
        "opg-learner",
        &[
            "train",
            "--run-dir",
            run_dir.to_str().unwrap(),
            "--resume",
            dir.path().join("none").to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no checkpoint here"), "{}", stderr(&o));
    assert!(!run_dir.exists(), "nothing is created for a bad resume");
    // A checkpoint folder whose state.json is not JSON.
    let ckpt = dir.path().join("ckpt-0000000001");
    std::fs::create_dir_all(&ckpt).unwrap();
    std::fs::write(ckpt.join("state.json"), "{ not json").unwrap();
    let o = run(
        "opg-learner",
        &[
            "train",
            "--run-dir",
            run_dir.to_str().unwrap(),
            "--resume",
            ckpt.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("state.json") && stderr(&o).contains("unreadable"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn launch_refuses_bad_input_with_exit_2_and_touches_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let o = run("opg-launch", &["--actors", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[learner]\nbatch_size = 0\n").unwrap();
    let run_dir = dir.path().join("run");
    let o = run(
        "opg-launch",
        &[
            "--config",
            bad.to_str().unwrap(),
            "--run-dir",
            run_dir.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("learner.batch_size"), "{}", stderr(&o));
    let o = run(
        "opg-launch",
        &["--run-dir", run_dir.to_str().unwrap(), "--resume"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("no learner checkpoint"),
        "{}",
        stderr(&o)
    );
    let learned = dir.path().join("learned.toml");
    std::fs::write(
        &learned,
        "[method]\namodal = \"learned\"\namodal_checkpoint = \"no-such.safetensors\"\n",
    )
    .unwrap();
    let o = run(
        "opg-launch",
        &[
            "--config",
            learned.to_str().unwrap(),
            "--run-dir",
            run_dir.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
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
    let o = run(
        "opg-amodal",
        &[
            "generate",
            "--scenes",
            "3",
            "--objects",
            "5-6",
            "--seed",
            "2",
            "--out",
            data_s,
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let manifest = read_json(&data.join("manifest.json"));
    assert_eq!(manifest["scenes"].as_array().unwrap().len(), 3);
    // A second generation into the same directory would overwrite it: refused.
    let o = run(
        "opg-amodal",
        &["generate", "--scenes", "1", "--out", data_s],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("already holds a dataset"),
        "{}",
        stderr(&o)
    );

    let ckpt = dir.path().join("model").join("amodal.safetensors");
    std::fs::create_dir_all(ckpt.parent().unwrap()).unwrap();
    let ckpt_s = ckpt.to_str().unwrap();
    let o = run(
        "opg-amodal",
        &[
            "train",
            "--data",
            data_s,
            "--out",
            ckpt_s,
            "--epochs",
            "2",
            "--input-side",
            "16",
            "--window-px",
            "64",
            "--channels",
            "4",
            "--held-out-fraction",
            "0.34",
            "--device",
            "cpu",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("best epoch"), "{stdout}");
    // Each epoch is reported even though stdout is not a terminal (the bar is hidden).
    assert!(stdout.contains("epoch  2: train loss"), "{stdout}");
    let o = run(
        "opg-amodal",
        &[
            "eval",
            "--data",
            data_s,
            "--checkpoint",
            ckpt_s,
            "--device",
            "cpu",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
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
        let config = dir.join(format!("{mode}.toml"));
        let text = format!("[method]\namodal = \"{mode}\"\namodal_checkpoint = {checkpoint:?}\n");
        std::fs::write(&config, text).unwrap();
        let args = [
            "--config",
            config.to_str().unwrap(),
            "render",
            "--objects",
            "12",
            "--seed",
            "3",
            "--target",
            "most-occluded",
            "--out",
            out.to_str().unwrap(),
        ];
        run("opg-amodal", &args)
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
    for (args, named) in [
        (
            vec![
                "generate",
                "--scenes",
                "1",
                "--objects",
                "9-3",
                "--out",
                "x",
            ],
            "objects",
        ),
        (
            vec!["train", "--data", "no-such-dir", "--out", "y"],
            "manifest.json",
        ),
        (
            vec![
                "train",
                "--data",
                data_s,
                "--out",
                "y",
                "--input-side",
                "20",
            ],
            "input_side",
        ),
        (
            vec!["eval", "--data", data_s, "--checkpoint", data_s],
            "data",
        ),
        (vec![], "subcommand"),
    ] {
        let o = run("opg-amodal", &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(named), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn eval_writes_the_same_results_for_any_worker_count_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let eval = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "--policy",
            "heuristic",
            "--suite",
            "random-15",
            "--trials",
            "3",
            "--seed",
            "4",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        run("opg-eval", &args)
    };
    let (one, two) = (dir.path().join("w1"), dir.path().join("w2"));
    let o = eval(&one, &["--workers", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = eval(&two, &["--workers", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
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

    let o = run(
        "opg-eval",
        &["compare", one.to_str().unwrap(), two.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| random-15 | all |"), "{table}");

    // Refused, exit 2: an existing results.json, a learned method without a checkpoint, a
    // malformed case directory (file and line named), an unknown suite, no --policy.
    let o = eval(&one, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("already holds"), "{}", stderr(&o));
    let o = run(
        "opg-eval",
        &["--policy", "opg", "--suite", "random-15", "--out", "x"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--checkpoint"), "{}", stderr(&o));
    let cases = dir.path().join("cases");
    std::fs::create_dir_all(&cases).unwrap();
    std::fs::write(
        cases.join("a-good.txt"),
        "red 4.obj -0.5 0.0 0.0255 0 0 0\n",
    )
    .unwrap();
    std::fs::write(
        cases.join("b-bad.txt"),
        "red 4.obj -0.5 0.0 0.0255 0 0 0\nblock 4.obj -0.6 zero 0.0255 0 0 0\n",
    )
    .unwrap();
    let suite = format!("cases:{}", cases.display());
    let out = dir.path().join("never");
    let o = run(
        "opg-eval",
        &[
            "--policy",
            "heuristic",
            "--suite",
            &suite,
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains("b-bad.txt:2"), "{err}");
    assert!(!out.exists(), "a refused run writes nothing");
    let o = run(
        "opg-eval",
        &[
            "--policy",
            "heuristic",
            "--suite",
            "random-16",
            "--out",
            "x",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("random-16"), "{}", stderr(&o));
    let o = run("opg-eval", &["--suite", "random-15", "--out", "x"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--policy"), "{}", stderr(&o));
}

#[test]
fn planner_results_do_not_depend_on_the_worker_count_and_failures_can_be_retried() {
    let dir = tempfile::tempdir().unwrap();
    let planner = |out: &Path, workers: &str| {
        let args = [
            "--policy",
            "planner",
            "--suite",
            "random-15",
            "--trials",
            "20",
            "--workers",
            workers,
            "--out",
            out.to_str().unwrap(),
        ];
        run("opg-eval", &args)
    };
    let (one, two) = (dir.path().join("w1"), dir.path().join("w2"));
    for (out, workers) in [(&one, "1"), (&two, "2")] {
        let o = planner(out, workers);
        assert!(o.status.success(), "{}", stderr(&o));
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
    let args = [
        "--policy",
        "heuristic",
        "--suite",
        "random-30-hard",
        "--trials",
        "6",
        "--seed",
        "3",
        "--out",
        heuristic.to_str().unwrap(),
    ];
    let o = run("opg-eval", &args);
    assert!(o.status.success(), "{}", stderr(&o));
    let failed: Vec<u64> = read_json(&heuristic.join("results.json"))["suites"][0]["records"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["success"] == false)
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert!(!failed.is_empty(), "seed 3 has heuristic failures to retry");
    let big = dir.path().join("big.toml");
    std::fs::write(&big, "[planner]\nbudget_scale = 2.0\ndepth = 3\n").unwrap();
    let retried = dir.path().join("retried");
    let args = [
        "--config",
        big.to_str().unwrap(),
        "--policy",
        "planner",
        "--suite",
        "random-30-hard",
        "--retry-failed",
        heuristic.to_str().unwrap(),
        "--out",
        retried.to_str().unwrap(),
    ];
    let o = run("opg-eval", &args);
    assert!(o.status.success(), "{}", stderr(&o));
    let again: Vec<u64> = read_json(&retried.join("results.json"))["suites"][0]["records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert_eq!(again, failed, "exactly the failed trials were retried");
    assert_eq!(read_json(&retried.join("results.json"))["seed"], 3);
    let o = run(
        "opg-eval",
        &[
            "--policy",
            "planner",
            "--suite",
            "random-15",
            "--retry-failed",
            heuristic.to_str().unwrap(),
            "--out",
            dir.path().join("x").to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "a suite the earlier run lacks");
    assert!(
        stderr(&o).contains("holds no suite random-15"),
        "{}",
        stderr(&o)
    );
}
