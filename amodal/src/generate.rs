//! Dataset generation (`opg-amodal generate`): random clutter scenes from the actors'
//! simulator, and for every candidate target with occlusion in [0, `max_occlusion`] its
//! visible mask (where the camera sees it first) and exact amodal mask (the object rendered
//! alone in the same pose, ARCHITECTURE §6).
//!
//! Scene i is fully determined by the master seed and i (its seed, object count and palette
//! derive from them), so scenes can be built in any order on any number of threads and the
//! directory is the same byte for byte.

use std::fs;
use std::path::Path;

use opg_common::config::SimConfig;
use opg_sim::masks::occlusion_ratio;
use opg_sim::{Camera, Palette, Simulator};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::dataset::{
    encode_scene, pack_bits, scene_file_name, write_atomic, Manifest, SceneEntry, SceneRecord,
    TargetEntry, TargetRecord, DEPTH_UNIT_M, FORMAT, MANIFEST, SCENES_DIR,
};
use crate::error::AmodalError;

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenerateOptions {
    /// Number of scenes.
    pub scenes: usize,
    /// Master seed.
    pub seed: u64,
    /// Objects per scene, inclusive range (the 15–30 by default).
    pub objects: [u32; 2],
    /// Keep targets with occlusion up to this (0.9: a target must show a tenth of itself).
    pub max_occlusion: f32,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        GenerateOptions {
            scenes: 100,
            seed: 0,
            objects: [15, 30],
            max_occlusion: 0.9,
        }
    }
}

/// Scene i's simulator seed, object count and palette.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScenePlan {
    /// Simulator seed.
    pub seed: u64,
    /// Objects dropped.
    pub objects: u32,
    /// Colours: even scenes VPG's, odd scenes GTI's.
    pub palette: Palette,
}

/// SplitMix64 of `x`: decorrelates nearby seeds.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The plan of scene `index`.
pub fn scene_plan(options: &GenerateOptions, index: usize) -> ScenePlan {
    let seed = mix(options.seed ^ mix(index as u64));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    ScenePlan {
        seed,
        objects: rng.random_range(options.objects[0]..=options.objects[1]),
        palette: if index % 2 == 0 {
            Palette::Vpg
        } else {
            Palette::Gti
        },
    }
}

fn check(options: &GenerateOptions) -> Result<(), AmodalError> {
    let [lo, hi] = options.objects;
    let max = opg_sim::world::MAX_OBJECTS as u32;
    if lo == 0 || lo > hi || hi > max {
        return Err(AmodalError::Settings {
            field: "objects",
            reason: format!("{lo}-{hi} is not a range within 1..={max}"),
        });
    }
    if options.scenes == 0 || options.scenes > 1_000_000 {
        return Err(AmodalError::Settings {
            field: "scenes",
            reason: format!("{} is outside 1..=1000000", options.scenes),
        });
    }
    if !(0.0..1.0).contains(&options.max_occlusion) {
        return Err(AmodalError::Settings {
            field: "max_occlusion",
            reason: format!("{} is outside [0, 1)", options.max_occlusion),
        });
    }
    Ok(())
}

/// Builds scene `index` and its record; the manifest entry without file facts.
pub fn build_scene(
    sim_config: &SimConfig,
    camera: &Camera,
    options: &GenerateOptions,
    index: usize,
) -> Result<(SceneRecord, Vec<TargetEntry>), AmodalError> {
    let plan = scene_plan(options, index);
    let sim = Simulator::random(sim_config, plan.objects as usize, plan.palette, plan.seed)
        .map_err(|source| AmodalError::Sim {
            scene: index,
            source,
        })?;
    let frame = camera.render(&sim);
    let mut targets = Vec::new();
    let mut entries = Vec::new();
    for object in sim.in_scene() {
        let id = object as u16;
        let visible: Vec<bool> = frame.ids.iter().map(|&i| i == id).collect();
        let alone = camera.render_alone(&sim, object);
        let amodal: Vec<bool> = alone.ids.iter().map(|&i| i == id).collect();
        let visible_pixels = visible.iter().filter(|&&b| b).count();
        let amodal_pixels = amodal.iter().filter(|&&b| b).count();
        let occlusion = occlusion_ratio(visible_pixels, amodal_pixels);
        if visible_pixels == 0 || occlusion > options.max_occlusion {
            continue;
        }
        targets.push(TargetRecord {
            object: id,
            occlusion,
            visible: pack_bits(&visible),
            amodal: pack_bits(&amodal),
        });
        entries.push(TargetEntry {
            object: id,
            occlusion,
            visible_pixels: visible_pixels as u32,
            amodal_pixels: amodal_pixels as u32,
        });
    }
    let record = SceneRecord {
        width: frame.width as u32,
        height: frame.height as u32,
        rgb: frame.rgb.iter().flatten().copied().collect(),
        depth: frame
            .depth
            .iter()
            .map(|&d| (d / DEPTH_UNIT_M).round().clamp(0.0, u16::MAX as f32) as u16)
            .collect(),
        targets,
    };
    Ok((record, entries))
}

/// Generates the dataset into `out` (created if missing; refused if it already holds one).
/// `progress` is called with the number of scenes done so far.
pub fn generate(
    sim_config: &SimConfig,
    options: &GenerateOptions,
    out: &Path,
    progress: impl Fn(usize) + Sync,
) -> Result<Manifest, AmodalError> {
    check(options)?;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| AmodalError::Io { path, source }
    };
    let scenes_dir = out.join(SCENES_DIR);
    if out.join(MANIFEST).exists()
        || fs::read_dir(&scenes_dir).is_ok_and(|mut d| d.next().is_some())
    {
        return Err(AmodalError::Settings {
            field: "out",
            reason: format!(
                "{} already holds a dataset; choose another directory",
                out.display()
            ),
        });
    }
    fs::create_dir_all(&scenes_dir).map_err(io(&scenes_dir))?;
    let camera = Camera::new(&sim_config.camera);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let entries = (0..options.scenes)
        .into_par_iter()
        .map(|index| {
            let (record, targets) = build_scene(sim_config, &camera, options, index)?;
            let bytes = encode_scene(&record)?;
            let file = scene_file_name(index);
            write_atomic(&out.join(&file), &bytes)?;
            let plan = scene_plan(options, index);
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok(SceneEntry {
                file,
                seed: plan.seed,
                palette: match plan.palette {
                    Palette::Vpg => "vpg",
                    Palette::Gti => "gti",
                }
                .into(),
                objects: plan.objects,
                bytes: bytes.len() as u64,
                crc32: crc32fast::hash(&bytes),
                targets,
            })
        })
        .collect::<Result<Vec<_>, AmodalError>>()?;
    let manifest = Manifest {
        format: FORMAT,
        seed: options.seed,
        objects: options.objects,
        max_occlusion: options.max_occlusion,
        width: sim_config.camera.width,
        height: sim_config.camera.height,
        depth_unit_m: DEPTH_UNIT_M,
        scenes: entries,
    };
    let json =
        serde_json::to_vec_pretty(&manifest).map_err(|e| AmodalError::Encode(e.to_string()))?;
    write_atomic(&out.join(MANIFEST), &json)?;
    Ok(manifest)
}

/// Tests' dataset: generated with `options` into a fresh temporary folder (kept while the
/// returned guard lives).
#[cfg(test)]
pub(crate) fn dataset_for_tests(
    options: &GenerateOptions,
) -> (tempfile::TempDir, std::path::PathBuf) {
    let tmp = tempfile::tempdir().expect("temporary folder");
    let dir = tmp.path().join("data");
    generate(&opg_common::Config::default().sim, options, &dir, |_| {}).expect("generate");
    (tmp, dir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Dataset;
    use opg_common::Config;

    fn small(seed: u64) -> GenerateOptions {
        GenerateOptions {
            scenes: 3,
            seed,
            objects: [5, 7],
            max_occlusion: 0.9,
        }
    }

    fn generate_with_threads(threads: usize, options: &GenerateOptions, out: &Path) -> Manifest {
        let config = Config::default();
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| generate(&config.sim, options, out, |_| {}))
            .expect("generate")
    }

    fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = vec![(MANIFEST.to_string(), fs::read(dir.join(MANIFEST)).unwrap())];
        let mut names: Vec<_> = fs::read_dir(dir.join(SCENES_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        for n in names {
            let bytes = fs::read(dir.join(SCENES_DIR).join(&n)).unwrap();
            out.push((n, bytes));
        }
        out
    }

    #[test]
    fn a_dataset_round_trips_is_deterministic_and_refuses_to_be_overwritten() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let options = small(11);
        let manifest = generate_with_threads(2, &options, &a);
        generate_with_threads(1, &options, &b);
        assert_eq!(
            files(&a),
            files(&b),
            "same seed, same bytes, whatever the threads"
        );
        assert_eq!(
            files(&a).len(),
            1 + options.scenes,
            "manifest and one file per scene"
        );

        let dataset = Dataset::open(&a).expect("open");
        assert_eq!(dataset.manifest, manifest);
        let palettes: Vec<_> = manifest.scenes.iter().map(|s| s.palette.as_str()).collect();
        assert_eq!(palettes, ["vpg", "gti", "vpg"]);
        let ids = dataset.sample_ids();
        assert!(ids.len() >= 6, "several targets per scene: {}", ids.len());
        let mut occluded = 0;
        for (i, entry) in manifest.scenes.iter().enumerate() {
            assert!((5..=7).contains(&entry.objects));
            let record = dataset.load_scene(i).expect("load");
            for (k, t) in entry.targets.iter().enumerate() {
                let s = record.sample(k).unwrap();
                let visible = s.visible.iter().filter(|&&v| v).count();
                let amodal = s.amodal.iter().filter(|&&v| v).count();
                assert_eq!(
                    (visible as u32, amodal as u32),
                    (t.visible_pixels, t.amodal_pixels)
                );
                assert!(visible > 0 && t.occlusion <= 0.9);
                assert!(
                    s.visible.iter().zip(&s.amodal).all(|(&v, &a)| a || !v),
                    "the exact amodal mask contains the visible mask"
                );
                assert_eq!(t.occlusion, occlusion_ratio(visible, amodal));
                occluded += (t.occlusion > 0.05) as usize;
                // Depth survives at 0.1 mm: the target's pixels are on the camera's far side
                // of 0.4 m and nearer than the table (0.65 m below the camera).
                let d = s.depth_m[s.visible.iter().position(|&v| v).unwrap()];
                assert!((0.4..0.651).contains(&d), "depth {d}");
            }
        }
        assert!(occluded > 0, "some targets are partly hidden");

        let e = generate(&Config::default().sim, &options, &a, |_| {}).unwrap_err();
        assert!(
            matches!(e, AmodalError::Settings { field: "out", .. }),
            "{e}"
        );
    }

    /// Writes `bytes` over scene 0 of the dataset in `dir`; the error loading it then gives.
    fn load_error_with_scene_bytes(dir: &Path, bytes: &[u8]) -> String {
        fs::write(dir.join(scene_file_name(0)), bytes).unwrap();
        Dataset::open(dir)
            .unwrap()
            .load_scene(0)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_damaged_scene_file_or_manifest_is_named_when_read() {
        let (_tmp, dir) = dataset_for_tests(&GenerateOptions {
            scenes: 1,
            ..small(3)
        });
        let mut bytes = fs::read(dir.join(scene_file_name(0))).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x40;
        let e = load_error_with_scene_bytes(&dir, &bytes);
        assert!(
            e.contains("scene-000000.bin.zst") && e.contains("CRC-32"),
            "{e}"
        );
        bytes.truncate(10);
        let e = load_error_with_scene_bytes(&dir, &bytes);
        assert!(e.contains("10 bytes, the manifest says"), "{e}");

        let manifest = dir.join(MANIFEST);
        let text = fs::read_to_string(&manifest).unwrap();
        fs::write(
            &manifest,
            text.replacen("\"format\": 1", "\"format\": 9", 1),
        )
        .unwrap();
        let e = Dataset::open(&dir).unwrap_err().to_string();
        assert!(e.contains("manifest.json") && e.contains("format 9"), "{e}");
        fs::write(&manifest, "{ not json").unwrap();
        assert!(Dataset::open(&dir)
            .unwrap_err()
            .to_string()
            .contains("manifest.json"));
    }

    #[test]
    fn bad_options_are_named() {
        let config = Config::default();
        let tmp = tempfile::tempdir().unwrap();
        for (options, field) in [
            (
                GenerateOptions {
                    objects: [9, 4],
                    ..small(0)
                },
                "objects",
            ),
            (
                GenerateOptions {
                    objects: [0, 4],
                    ..small(0)
                },
                "objects",
            ),
            (
                GenerateOptions {
                    scenes: 0,
                    ..small(0)
                },
                "scenes",
            ),
            (
                GenerateOptions {
                    max_occlusion: 1.5,
                    ..small(0)
                },
                "max_occlusion",
            ),
        ] {
            let e = generate(&config.sim, &options, tmp.path(), |_| {}).unwrap_err();
            assert!(
                matches!(e, AmodalError::Settings { field: f, .. } if f == field),
                "{e}"
            );
        }
    }
}
