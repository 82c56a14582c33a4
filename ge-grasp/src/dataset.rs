//! The on-disk dataset of labelled candidates: one append-only file.
//!
//! ```text
//! "OPGGEDS\0"  u32 header bytes  header JSON (format, map size, rotations, seed, ...)
//! then per state:  u32 payload bytes  u32 CRC-32 of the payload  payload = bincode(StateRecord)
//! ```
//!
//! The generator appends one record per labelled state and flushes it, so a run cut short
//! keeps every state it finished; reading takes every complete record and reports a cut-off
//! tail instead of failing on it. A record whose CRC or contents do not check, or a header
//! that does not, is named with its index and offset.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use opg_sim::{Action, Primitive};
use serde::{Deserialize, Serialize};

use crate::error::GeError;

/// Version of the file layout.
pub const FORMAT: u32 = 1;
/// The file's first bytes.
pub const MAGIC: &[u8; 8] = b"OPGGEDS\0";
/// The data file's name inside a dataset folder.
pub const DATA_FILE: &str = "candidates.bin";
/// Heights are stored as integers of this many metres (0.1 mm; u16 reaches 6.5 m).
pub const HEIGHT_UNIT_M: f32 = 1e-4;
/// Largest header or record read, bytes: a damaged length must not allocate gigabytes.
const MAX_RECORD_BYTES: u32 = 64 << 20;

/// What every record of a file shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// [`FORMAT`].
    pub format: u32,
    /// Heightmap cells per side.
    pub side: u32,
    /// Heightmap cell size, m.
    pub resolution: f32,
    /// The action space's rotations.
    pub rotations: u32,
    /// Master seed of the generation.
    pub seed: u64,
    /// Objects per scene, inclusive range.
    pub objects: [u32; 2],
}

/// One labelled candidate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CandidateRecord {
    /// The candidate.
    pub action: Action,
    /// Its label (`opg_play::ge_grasp::label`).
    pub label: f32,
}

/// One state and its labelled candidates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateRecord {
    /// Scene index of the generation.
    pub scene: u64,
    /// Action index within the scene.
    pub step: u32,
    /// Heights in [`HEIGHT_UNIT_M`], row-major.
    pub heights: Vec<u16>,
    /// The target's exact visible mask, packed eight cells a byte, least significant first.
    pub visible: Vec<u8>,
    /// The labelled candidates.
    pub candidates: Vec<CandidateRecord>,
}

impl StateRecord {
    /// Heights, m.
    pub fn heights_m(&self) -> Vec<f32> {
        self.heights
            .iter()
            .map(|&h| f32::from(h) * HEIGHT_UNIT_M)
            .collect()
    }

    /// The visible mask, unpacked.
    pub fn visible_mask(&self) -> Vec<bool> {
        let n = self.heights.len();
        (0..n)
            .map(|i| self.visible[i / 8] >> (i % 8) & 1 == 1)
            .collect()
    }

    /// Heights in metres → stored integers (clamped to u16).
    pub fn encode_heights(heights_m: &[f32]) -> Vec<u16> {
        heights_m
            .iter()
            .map(|&h| {
                (h.max(0.0) / HEIGHT_UNIT_M)
                    .round()
                    .min(f32::from(u16::MAX)) as u16
            })
            .collect()
    }

    /// Packs flags eight to a byte, least significant bit first.
    pub fn pack(bits: &[bool]) -> Vec<u8> {
        let mut out = vec![0u8; bits.len().div_ceil(8)];
        for (i, _) in bits.iter().enumerate().filter(|(_, &b)| b) {
            out[i / 8] |= 1 << (i % 8);
        }
        out
    }

    /// Whether this record fits `header`; the reason when not.
    fn check(&self, header: &Header) -> Result<(), String> {
        let n = header.side as usize * header.side as usize;
        if self.heights.len() != n {
            return Err(format!("{} heights, not {n}", self.heights.len()));
        }
        if self.visible.len() != n.div_ceil(8) {
            return Err(format!(
                "{} mask bytes, not {}",
                self.visible.len(),
                n.div_ceil(8)
            ));
        }
        for c in &self.candidates {
            let a = c.action;
            if a.row as u32 >= header.side || a.col as u32 >= header.side {
                return Err(format!(
                    "candidate {a:?} lies outside the {0} × {0} map",
                    header.side
                ));
            }
            if u32::from(a.rotation) >= header.rotations {
                return Err(format!(
                    "candidate {a:?} has no rotation {} of {}",
                    a.rotation, header.rotations
                ));
            }
            if !c.label.is_finite() {
                return Err(format!("candidate {a:?} has label {}", c.label));
            }
        }
        Ok(())
    }

    /// Candidates of `primitive`.
    pub fn of(&self, primitive: Primitive) -> impl Iterator<Item = &CandidateRecord> {
        self.candidates
            .iter()
            .filter(move |c| c.action.primitive == primitive)
    }
}

fn bincode_config(
) -> bincode::config::Configuration<bincode::config::LittleEndian, bincode::config::Fixint> {
    bincode::config::standard().with_fixed_int_encoding()
}

/// Appends states to a dataset file.
#[derive(Debug)]
pub struct DatasetWriter {
    path: PathBuf,
    out: BufWriter<File>,
    header: Header,
    states: usize,
}

impl DatasetWriter {
    /// Creates `dir/candidates.bin` with `header`; refuses to overwrite a dataset.
    pub fn create(dir: &Path, header: Header) -> Result<Self, GeError> {
        fs::create_dir_all(dir).map_err(|e| GeError::io(dir, e))?;
        let path = dir.join(DATA_FILE);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::AlreadyExists {
                    GeError::Settings(format!(
                        "{} exists: a dataset is never overwritten; choose another --out",
                        path.display()
                    ))
                } else {
                    GeError::io(&path, e)
                }
            })?;
        let mut out = BufWriter::new(file);
        let json = serde_json::to_vec(&header).expect("a header serialises");
        out.write_all(MAGIC)
            .and_then(|()| out.write_all(&(json.len() as u32).to_le_bytes()))
            .and_then(|()| out.write_all(&json))
            .and_then(|()| out.flush())
            .map_err(|e| GeError::io(&path, e))?;
        Ok(DatasetWriter {
            path,
            out,
            header,
            states: 0,
        })
    }

    /// Appends one state and flushes it to the file.
    pub fn append(&mut self, record: &StateRecord) -> Result<(), GeError> {
        record.check(&self.header).map_err(|d| {
            GeError::Settings(format!("a generated state does not fit the dataset: {d}"))
        })?;
        let payload = bincode::serde::encode_to_vec(record, bincode_config())
            .expect("a state record serialises");
        let crc = crc32fast::hash(&payload);
        self.out
            .write_all(&(payload.len() as u32).to_le_bytes())
            .and_then(|()| self.out.write_all(&crc.to_le_bytes()))
            .and_then(|()| self.out.write_all(&payload))
            .and_then(|()| self.out.flush())
            .map_err(|e| GeError::io(&self.path, e))?;
        self.states += 1;
        Ok(())
    }

    /// States appended.
    pub fn states(&self) -> usize {
        self.states
    }
}

/// A dataset read back.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The file's header.
    pub header: Header,
    /// Every complete state, in file order.
    pub states: Vec<StateRecord>,
    /// Bytes of a record cut off at the end (an interrupted generation), not read.
    pub cut_off_tail: u64,
}

impl Dataset {
    /// Reads `dir/candidates.bin` (or the file `path` itself).
    pub fn read(path: &Path) -> Result<Self, GeError> {
        let file = if path.is_dir() {
            path.join(DATA_FILE)
        } else {
            path.to_path_buf()
        };
        let mut bytes = Vec::new();
        File::open(&file)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|e| GeError::io(&file, e))?;
        Self::parse(&bytes).map_err(|detail| GeError::format(&file, detail))
    }

    fn parse(bytes: &[u8]) -> Result<Self, String> {
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err("not a GE-Grasp candidate dataset (its first bytes differ)".into());
        }
        let len = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if len > MAX_RECORD_BYTES || 12 + len as usize > bytes.len() {
            return Err(format!("header of {len} bytes does not fit the file"));
        }
        let header: Header = serde_json::from_slice(&bytes[12..12 + len as usize])
            .map_err(|e| format!("header: {e}"))?;
        if header.format != FORMAT {
            return Err(format!(
                "format {} (this build reads {FORMAT})",
                header.format
            ));
        }
        if header.side == 0 || header.side > 1024 || header.rotations == 0 || header.rotations > 64
        {
            return Err(format!(
                "header: side {} and rotations {} are out of range",
                header.side, header.rotations
            ));
        }
        let mut offset = 12 + len as usize;
        let mut states = Vec::new();
        while offset < bytes.len() {
            let rest = &bytes[offset..];
            if rest.len() < 8 {
                return Ok(Self::cut_off(header, states, rest.len()));
            }
            let len = u32::from_le_bytes(rest[..4].try_into().expect("4 bytes"));
            let crc = u32::from_le_bytes(rest[4..8].try_into().expect("4 bytes"));
            let at = format!("state {} (byte {offset})", states.len());
            if len > MAX_RECORD_BYTES {
                return Err(format!("{at}: length {len} is out of range"));
            }
            if rest.len() < 8 + len as usize {
                return Ok(Self::cut_off(header, states, rest.len()));
            }
            let payload = &rest[8..8 + len as usize];
            if crc32fast::hash(payload) != crc {
                return Err(format!("{at}: CRC mismatch"));
            }
            let (record, used): (StateRecord, usize) = bincode::serde::decode_from_slice(
                payload,
                bincode_config().with_limit::<{ 64 << 20 }>(),
            )
            .map_err(|e| format!("{at}: {e}"))?;
            if used != payload.len() {
                return Err(format!("{at}: {} bytes left over", payload.len() - used));
            }
            record.check(&header).map_err(|d| format!("{at}: {d}"))?;
            states.push(record);
            offset += 8 + len as usize;
        }
        Ok(Dataset {
            header,
            states,
            cut_off_tail: 0,
        })
    }

    fn cut_off(header: Header, states: Vec<StateRecord>, tail: usize) -> Self {
        Dataset {
            header,
            states,
            cut_off_tail: tail as u64,
        }
    }

    /// Labelled candidates of `primitive`.
    pub fn candidates(&self, primitive: Primitive) -> usize {
        self.states.iter().map(|s| s.of(primitive).count()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            format: FORMAT,
            side: 16,
            resolution: 0.002,
            rotations: 16,
            seed: 3,
            objects: [10, 30],
        }
    }

    fn state(scene: u64) -> StateRecord {
        let mut visible = vec![false; 256];
        visible[17] = true;
        StateRecord {
            scene,
            step: 2,
            heights: StateRecord::encode_heights(&[0.0512; 256]),
            visible: StateRecord::pack(&visible),
            candidates: vec![
                CandidateRecord {
                    action: Action::at(Primitive::Grasp, 3, 4, 5),
                    label: 2.0,
                },
                CandidateRecord {
                    action: Action::at(Primitive::Push, 1, 15, 0),
                    label: 0.0,
                },
            ],
        }
    }

    fn write(dir: &Path, n: u64) -> PathBuf {
        let mut w = DatasetWriter::create(dir, header()).unwrap();
        for i in 0..n {
            w.append(&state(i)).unwrap();
        }
        assert_eq!(w.states(), n as usize);
        dir.join(DATA_FILE)
    }

    #[test]
    fn states_round_trip_and_a_dataset_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), 3);
        let d = Dataset::read(dir.path()).unwrap();
        assert_eq!(d.header, header());
        assert_eq!(d.states, vec![state(0), state(1), state(2)]);
        assert_eq!(d.cut_off_tail, 0);
        assert_eq!(d.candidates(Primitive::Grasp), 3);
        let s = &d.states[0];
        assert!((s.heights_m()[0] - 0.0512).abs() < 1e-4);
        assert!(s.visible_mask()[17] && !s.visible_mask()[16]);
        let err = DatasetWriter::create(dir.path(), header())
            .unwrap_err()
            .to_string();
        assert!(err.contains("never overwritten"), "{err}");
    }

    #[test]
    fn a_cut_off_tail_keeps_the_complete_states() {
        let dir = tempfile::tempdir().unwrap();
        let file = write(dir.path(), 3);
        let bytes = fs::read(&file).unwrap();
        fs::write(&file, &bytes[..bytes.len() - 5]).unwrap();
        let d = Dataset::read(&file).unwrap();
        assert_eq!(d.states.len(), 2);
        assert!(d.cut_off_tail > 0);
    }

    #[test]
    fn a_damaged_record_or_header_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let file = write(dir.path(), 2);
        let bytes = fs::read(&file).unwrap();
        let mut flipped = bytes.clone();
        let last = flipped.len() - 3;
        flipped[last] ^= 0xff;
        fs::write(&file, &flipped).unwrap();
        let err = Dataset::read(&file).unwrap_err().to_string();
        assert!(err.contains("state 1") && err.contains("CRC"), "{err}");

        let mut other = bytes.clone();
        other[0] = b'X';
        fs::write(&file, &other).unwrap();
        let err = Dataset::read(&file).unwrap_err();
        assert!(
            err.is_bad_input() && err.to_string().contains("not a GE-Grasp"),
            "{err}"
        );

        // A record of another map size.
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), header()).unwrap();
        let mut wrong = state(0);
        wrong.heights.pop();
        assert!(w.append(&wrong).is_err());
    }
}
