//! The on-disk amodal dataset: one zstd-compressed bincode file per scene (the camera's RGB-D
//! frame and, for every candidate target, its visible and exact amodal masks) and a
//! `manifest.json` that lists every scene file with its size, CRC-32 and targets.
//!
//! ```text
//! DIR/manifest.json                 format, generator settings, per-scene entries
//! DIR/scenes/scene-000042.bin.zst   bincode(SceneRecord), zstd
//! ```
//!
//! Every file is written to a temporary name and renamed, and the manifest goes last, so a
//! directory with a manifest is complete. Nothing in either file depends on the clock or the
//! worker count: the same seed gives the same bytes. Reading checks the format, the file's size
//! and CRC against the manifest, and every length against the frame size, and names the file
//! that is wrong.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use opg_policy::amodal::FrameView;
use serde::{Deserialize, Serialize};

use crate::error::AmodalError;

/// Version of the manifest and scene-file layout.
pub const FORMAT: u32 = 1;
/// The manifest's file name inside a dataset directory.
pub const MANIFEST: &str = "manifest.json";
/// Scene files live here inside a dataset directory.
pub const SCENES_DIR: &str = "scenes";
/// Depth is stored as integers of this many metres (0.1 mm; u16 reaches 6.5 m).
pub const DEPTH_UNIT_M: f32 = 1e-4;
/// Largest manifest read, bytes: a bad path must not load a huge file.
pub const MAX_MANIFEST_BYTES: u64 = 256 << 20;
/// zstd level of the scene files (flat-shaded renders compress well even at low levels).
const ZSTD_LEVEL: i32 = 6;

/// The dataset's table of contents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: u32,
    /// Master seed of the generation.
    pub seed: u64,
    /// Object count range of the scenes, inclusive.
    pub objects: [u32; 2],
    /// Targets were kept with occlusion in [0, this].
    pub max_occlusion: f32,
    /// Camera frame width, pixels.
    pub width: u32,
    /// Camera frame height, pixels.
    pub height: u32,
    /// Metres per stored depth unit ([`DEPTH_UNIT_M`]).
    pub depth_unit_m: f32,
    /// Every scene, in generation order.
    pub scenes: Vec<SceneEntry>,
}

/// One scene file as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneEntry {
    /// Path relative to the dataset directory.
    pub file: String,
    /// The simulator seed of the scene.
    pub seed: u64,
    /// `vpg` or `gti`.
    pub palette: String,
    /// Objects dropped.
    pub objects: u32,
    /// File size, bytes.
    pub bytes: u64,
    /// CRC-32 of the file.
    pub crc32: u32,
    /// The scene's targets, in the file's order.
    pub targets: Vec<TargetEntry>,
}

/// One target of a scene, as the manifest lists it (enough to split and band without opening
/// the scene file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetEntry {
    /// Object index in the scene.
    pub object: u16,
    /// o = 1 − |visible| / |amodal| in the camera image.
    pub occlusion: f32,
    /// Visible camera pixels.
    pub visible_pixels: u32,
    /// Amodal camera pixels.
    pub amodal_pixels: u32,
}

/// The content of one scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Colour, row-major RGB.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis in [`DEPTH_UNIT_M`]; 0 where the sensor has no return.
    pub depth: Vec<u16>,
    /// Every kept target.
    pub targets: Vec<TargetRecord>,
}

/// One target's masks, bit-packed row-major (bit i of the frame is byte i / 8, bit i % 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetRecord {
    /// Object index in the scene.
    pub object: u16,
    /// o = 1 − |visible| / |amodal|.
    pub occlusion: f32,
    /// Where the target is the first surface the camera sees.
    pub visible: Vec<u8>,
    /// Where the target lies when rendered alone in the same pose: its whole shape.
    pub amodal: Vec<u8>,
}

/// One training example, unpacked.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Colour, row-major RGB.
    pub rgb: Vec<u8>,
    /// Depth, m; 0 where no return.
    pub depth_m: Vec<f32>,
    /// The target's visible mask.
    pub visible: Vec<bool>,
    /// The target's exact amodal mask.
    pub amodal: Vec<bool>,
    /// Its occlusion ratio.
    pub occlusion: f32,
}

/// Packs flags eight to a byte, least significant bit first.
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    let mut out = vec![0u8; bits.len().div_ceil(8)];
    for (i, _) in bits.iter().enumerate().filter(|(_, &b)| b) {
        out[i / 8] |= 1 << (i % 8);
    }
    out
}

/// Unpacks `n` flags; `None` when `bytes` is not exactly `n` flags long.
pub fn unpack_bits(bytes: &[u8], n: usize) -> Option<Vec<bool>> {
    if bytes.len() != n.div_ceil(8) {
        return None;
    }
    Some((0..n).map(|i| bytes[i / 8] >> (i % 8) & 1 == 1).collect())
}

impl Sample {
    /// The frame as the network's window reads it.
    pub fn frame(&self) -> FrameView<'_> {
        FrameView {
            width: self.width,
            height: self.height,
            rgb: &self.rgb,
            depth_m: &self.depth_m,
        }
    }
}

impl SceneRecord {
    /// Target `k` of this scene as a training example.
    pub fn sample(&self, k: usize) -> Option<Sample> {
        let t = self.targets.get(k)?;
        let n = (self.width * self.height) as usize;
        Some(Sample {
            width: self.width as usize,
            height: self.height as usize,
            rgb: self.rgb.clone(),
            depth_m: self
                .depth
                .iter()
                .map(|&d| d as f32 * DEPTH_UNIT_M)
                .collect(),
            visible: unpack_bits(&t.visible, n)?,
            amodal: unpack_bits(&t.amodal, n)?,
            occlusion: t.occlusion,
        })
    }

    /// Checks every length against the frame size and that each amodal mask holds its
    /// visible mask; the reason when not.
    fn check(&self) -> Result<(), String> {
        let n = (self.width as usize) * (self.height as usize);
        if self.rgb.len() != 3 * n {
            return Err(format!("rgb holds {} bytes, not 3 × {n}", self.rgb.len()));
        }
        if self.depth.len() != n {
            return Err(format!("depth holds {} values, not {n}", self.depth.len()));
        }
        for (k, t) in self.targets.iter().enumerate() {
            let (Some(visible), Some(amodal)) =
                (unpack_bits(&t.visible, n), unpack_bits(&t.amodal, n))
            else {
                return Err(format!("target {k}: a mask is not {n} bits long"));
            };
            if visible.iter().zip(&amodal).any(|(&v, &a)| v && !a) {
                return Err(format!(
                    "target {k}: the visible mask is not inside the amodal mask"
                ));
            }
        }
        Ok(())
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AmodalError> {
    let io = |source| AmodalError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = path.with_extension("tmp");
    let mut f = fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    fs::rename(&tmp, path).map_err(io)
}

/// Fixed-width integers: a depth plane is exactly 2 bytes a pixel, whatever the depths, so the
/// reader can bound a scene's size before decompressing it.
fn bincode_config(
) -> bincode::config::Configuration<bincode::config::LittleEndian, bincode::config::Fixint> {
    bincode::config::standard().with_fixed_int_encoding()
}

/// Encodes a scene file: its bytes.
pub fn encode_scene(record: &SceneRecord) -> Result<Vec<u8>, AmodalError> {
    let raw = bincode::serde::encode_to_vec(record, bincode_config())
        .map_err(|e| AmodalError::Encode(e.to_string()))?;
    zstd::bulk::compress(&raw, ZSTD_LEVEL).map_err(|e| AmodalError::Encode(e.to_string()))
}

/// The scene-file name of scene `index`.
pub fn scene_file_name(index: usize) -> String {
    format!("{SCENES_DIR}/scene-{index:06}.bin.zst")
}

/// A dataset directory opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The directory.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
}

/// A sample's address: scene and target index within it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SampleId {
    /// Scene index in the manifest.
    pub scene: usize,
    /// Target index within the scene.
    pub target: usize,
}

impl Dataset {
    /// Opens `dir`: reads and checks its manifest (the scene files are checked as they load).
    pub fn open(dir: &Path) -> Result<Self, AmodalError> {
        let path = dir.join(MANIFEST);
        let bad = |reason: String| AmodalError::Format {
            path: path.clone(),
            reason,
        };
        let meta = fs::metadata(&path).map_err(|e| {
            bad(format!(
                "{e}: not a dataset directory (`opg-amodal generate` writes one)"
            ))
        })?;
        if meta.len() > MAX_MANIFEST_BYTES {
            return Err(bad(format!(
                "{} bytes, more than the {MAX_MANIFEST_BYTES} a manifest may hold",
                meta.len()
            )));
        }
        let text = fs::read_to_string(&path).map_err(|source| AmodalError::Io {
            path: path.clone(),
            source,
        })?;
        let manifest = Manifest::parse(&text).map_err(bad)?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// Every sample's address, in manifest order.
    pub fn sample_ids(&self) -> Vec<SampleId> {
        self.manifest
            .scenes
            .iter()
            .enumerate()
            .flat_map(|(scene, s)| {
                (0..s.targets.len()).map(move |target| SampleId { scene, target })
            })
            .collect()
    }

    /// The manifest's entry of a sample.
    pub fn target_entry(&self, id: SampleId) -> Option<&TargetEntry> {
        self.manifest.scenes.get(id.scene)?.targets.get(id.target)
    }

    /// Loads and checks scene `index`.
    pub fn load_scene(&self, index: usize) -> Result<SceneRecord, AmodalError> {
        let entry = self
            .manifest
            .scenes
            .get(index)
            .ok_or_else(|| AmodalError::Format {
                path: self.dir.join(MANIFEST),
                reason: format!(
                    "no scene {index} (the dataset has {})",
                    self.manifest.scenes.len()
                ),
            })?;
        let path = self.dir.join(&entry.file);
        let meta = fs::metadata(&path).map_err(|source| AmodalError::Io {
            path: path.clone(),
            source,
        })?;
        // The size is checked before reading, so a wrong file is never loaded whole.
        if meta.len() != entry.bytes {
            return Err(AmodalError::Format {
                path,
                reason: format!("{} bytes, the manifest says {}", meta.len(), entry.bytes),
            });
        }
        let bytes = fs::read(&path).map_err(|source| AmodalError::Io {
            path: path.clone(),
            source,
        })?;
        decode_scene(&bytes, entry, self.manifest.width, self.manifest.height)
            .map_err(|reason| AmodalError::Format { path, reason })
    }
}

impl Manifest {
    /// Parses and checks the text of a `manifest.json`: its format, frame size, depth unit and
    /// scene file names. The error says what is wrong (the caller names the file).
    pub fn parse(text: &str) -> Result<Manifest, String> {
        let manifest: Manifest = serde_json::from_str(text).map_err(|e| e.to_string())?;
        if manifest.format != FORMAT {
            return Err(format!(
                "format {} (this build reads format {FORMAT})",
                manifest.format
            ));
        }
        // In u64: a width and height near u32::MAX must be refused, not overflow.
        let pixels = u64::from(manifest.width) * u64::from(manifest.height);
        if pixels == 0 || pixels > 1 << 24 {
            return Err(format!(
                "frame {} × {} is empty or larger than 16 M pixels",
                manifest.width, manifest.height
            ));
        }
        if manifest.depth_unit_m != DEPTH_UNIT_M {
            return Err(format!(
                "depth_unit_m {} (this build stores {DEPTH_UNIT_M})",
                manifest.depth_unit_m
            ));
        }
        // JSON has no infinity: 1e39 reads as an f32 infinity, which would be written back as
        // null and split and band nothing sensibly.
        if !manifest.max_occlusion.is_finite() {
            return Err(format!(
                "max_occlusion {} is not finite",
                manifest.max_occlusion
            ));
        }
        for (i, s) in manifest.scenes.iter().enumerate() {
            if s.file != scene_file_name(i) {
                return Err(format!(
                    "scene {i} is `{}`, expected `{}`",
                    s.file,
                    scene_file_name(i)
                ));
            }
            if let Some(t) = s
                .targets
                .iter()
                .find(|t| !(0.0..=1.0).contains(&t.occlusion))
            {
                return Err(format!(
                    "scene {i}: target object {} has occlusion {}, outside [0, 1]",
                    t.object, t.occlusion
                ));
            }
        }
        Ok(manifest)
    }
}

/// Decodes and checks the bytes of a scene file against its manifest entry and the dataset's
/// frame size (a manifest [`Manifest::parse`] accepted): size and CRC first, then zstd into a
/// buffer bounded by what the frame and the entry's targets need, then bincode, then every
/// length and the targets against the entry. The error says what is wrong.
pub fn decode_scene(
    bytes: &[u8],
    entry: &SceneEntry,
    width: u32,
    height: u32,
) -> Result<SceneRecord, String> {
    if bytes.len() as u64 != entry.bytes {
        return Err(format!(
            "{} bytes, the manifest says {}",
            bytes.len(),
            entry.bytes
        ));
    }
    let crc = crc32fast::hash(bytes);
    if crc != entry.crc32 {
        return Err(format!(
            "CRC-32 {crc:08x}, the manifest says {:08x}",
            entry.crc32
        ));
    }
    let n = (width * height) as usize;
    // Frame planes plus two packed masks per target, with room for bincode's lengths.
    let limit = 5 * n + entry.targets.len() * (2 * n.div_ceil(8) + 64) + 4096;
    let raw = zstd::bulk::decompress(bytes, limit)
        .map_err(|e| format!("zstd: {e} (at most {limit} bytes expected)"))?;
    let (record, used): (SceneRecord, usize) =
        bincode::serde::decode_from_slice(&raw, bincode_config().with_limit::<{ 1 << 30 }>())
            .map_err(|e| format!("bincode: {e}"))?;
    if used != raw.len() {
        return Err(format!(
            "{} trailing bytes after the record",
            raw.len() - used
        ));
    }
    if (record.width, record.height) != (width, height) {
        return Err(format!(
            "frame {} × {}, the manifest says {width} × {height}",
            record.width, record.height
        ));
    }
    record.check()?;
    if record.targets.len() != entry.targets.len()
        || record
            .targets
            .iter()
            .zip(&entry.targets)
            .any(|(r, e)| r.object != e.object || r.occlusion != e.occlusion)
    {
        return Err("its targets differ from the manifest's".into());
    }
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest_json(width: u64, height: u64, max_occlusion: &str, occlusion: &str) -> String {
        format!(
            r#"{{"format":1,"seed":1,"objects":[4,12],"max_occlusion":{max_occlusion},
            "width":{width},"height":{height},"depth_unit_m":0.0001,"scenes":[{{
            "file":"scenes/scene-000000.bin.zst","seed":5,"palette":"vpg","objects":4,
            "bytes":10,"crc32":0,"targets":[{{"object":1,"occlusion":{occlusion},
            "visible_pixels":3,"amodal_pixels":4}}]}}]}}"#
        )
    }

    #[test]
    fn a_manifest_whose_frame_size_overflows_u32_is_refused_not_a_panic() {
        // Found by fuzzing (opg-fuzz amodal-manifest): width × height overflowed in u32.
        let e = Manifest::parse(&manifest_json(2147483647, 12, "0.9", "0.5")).unwrap_err();
        assert!(e.contains("larger than 16 M pixels"), "{e}");
        let e = Manifest::parse(&manifest_json(65536, 65536, "0.9", "0.5")).unwrap_err();
        assert!(e.contains("larger than 16 M pixels"), "{e}");
        assert!(Manifest::parse(&manifest_json(640, 480, "0.9", "0.5")).is_ok());
    }

    #[test]
    fn a_manifest_with_an_infinite_or_out_of_range_occlusion_is_refused() {
        // Found by fuzzing: 1e39 reads as an f32 infinity, which serde_json writes as null.
        let e = Manifest::parse(&manifest_json(64, 48, "1e39", "0.5")).unwrap_err();
        assert!(e.contains("max_occlusion inf is not finite"), "{e}");
        let e = Manifest::parse(&manifest_json(64, 48, "0.9", "1e39")).unwrap_err();
        assert!(e.contains("occlusion inf, outside [0, 1]"), "{e}");
        let e = Manifest::parse(&manifest_json(64, 48, "0.9", "1.5")).unwrap_err();
        assert!(e.contains("outside [0, 1]"), "{e}");
    }

    #[test]
    fn bits_round_trip_and_lengths_are_checked() {
        let bits: Vec<bool> = (0..21).map(|i| i % 3 == 0 || i == 20).collect();
        let packed = pack_bits(&bits);
        assert_eq!(packed.len(), 3);
        assert_eq!(packed[0], 0b0100_1001);
        assert_eq!(unpack_bits(&packed, 21).unwrap(), bits);
        assert!(unpack_bits(&packed, 25).is_none(), "25 bits need 4 bytes");
        assert!(unpack_bits(&packed, 16).is_none(), "16 bits need 2 bytes");
    }

    #[test]
    fn a_record_whose_visible_mask_leaves_its_amodal_mask_is_rejected() {
        let n = 4 * 3;
        let mut visible = vec![false; n];
        let mut amodal = vec![false; n];
        visible[5] = true;
        amodal[5] = true;
        amodal[6] = true;
        let mut record = SceneRecord {
            width: 4,
            height: 3,
            rgb: vec![0; 3 * n],
            depth: vec![0; n],
            targets: vec![TargetRecord {
                object: 0,
                occlusion: 0.5,
                visible: pack_bits(&visible),
                amodal: pack_bits(&amodal),
            }],
        };
        assert!(record.check().is_ok());
        visible[7] = true;
        record.targets[0].visible = pack_bits(&visible);
        let e = record.check().unwrap_err();
        assert!(e.contains("not inside the amodal mask"), "{e}");
        record.depth.pop();
        assert!(record.check().unwrap_err().contains("depth holds 11"));
    }
}
