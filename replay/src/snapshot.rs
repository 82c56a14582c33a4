//! Crash-consistent snapshots of the store in the run directory.
//!
//! A snapshot is written to `<dir>/replay.snapshot.tmp`, synced, renamed over
//! `<dir>/replay.snapshot` and the directory synced: a crash at any moment leaves either the old
//! snapshot or the new one, never a torn file; a failed write (a full disk) removes its
//! temporary file, and restore removes one a crash left. On start the snapshot is read back with every
//! length bounded and the CRC-32 over the whole file checked, and each message is re-validated
//! by the wire codec. A snapshot that fails any check is renamed aside
//! (`replay.snapshot.corrupt-<unix seconds>`), reported, and the service starts empty.
//!
//! ```text
//! "OPGS" | version u16 | reserved u16 | items u64 | inserts u64 | samples u64
//! then per item, oldest first: key u64 | priority f64 | length u32 | message
//! (keys are consecutive; restored items keep them, so priority updates a learner sends
//! across a replay restart still reach their items)
//! then CRC-32 (u32) of everything before it
//! ```

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use opg_common::files::{read_bounded, BoundedReadError};
use opg_common::transition::TransitionMeta;
use opg_ipc::wire::decode_meta;

use crate::store::ReplayStore;

const MAGIC: [u8; 4] = *b"OPGS";
const VERSION: u16 = 2;
const HEADER_LEN: usize = 4 + 2 + 2 + 8 + 8 + 8;
/// File name of the live snapshot inside the run directory.
pub const SNAPSHOT_FILE: &str = "replay.snapshot";

/// Why a snapshot could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SnapshotError {
    /// File system trouble.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid snapshot.
    #[error("{path}: corrupt snapshot: {reason}")]
    Corrupt {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// Counts restored with a snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RestoredCounts {
    /// Items restored.
    pub items: u64,
    /// Rate-limiter inserts at snapshot time.
    pub inserts: u64,
    /// Rate-limiter samples at snapshot time.
    pub samples: u64,
}

/// What [`restore`] found.
#[derive(Debug)]
pub enum RestoreOutcome {
    /// No snapshot in the directory: start empty.
    Missing,
    /// Restored this many items.
    Restored(RestoredCounts),
    /// The snapshot was corrupt; it was moved to `set_aside` and the store left empty.
    SetAside {
        /// What was wrong.
        error: SnapshotError,
        /// Where the bad file now is.
        set_aside: PathBuf,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SnapshotError + '_ {
    move |source| SnapshotError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// A writer that keeps the CRC of everything written through it.
struct CrcWriter<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
}

impl<W: Write> Write for CrcWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// The items a snapshot holds: (key, priority, message), oldest first. Taken by the service
/// loop (cheap: messages are shared) and written by another thread.
pub type SnapshotItems = Vec<(u64, f64, Arc<[u8]>)>;

/// Copies what a snapshot needs out of the store.
pub fn capture(store: &ReplayStore) -> SnapshotItems {
    store
        .iter()
        .map(|it| (it.key, it.priority, it.message.clone()))
        .collect()
}

/// Name of the snapshot being written, beside the live one.
const TEMPORARY_FILE: &str = "replay.snapshot.tmp";

/// Writes a snapshot atomically into `dir`; returns the bytes written. A failed write (a full
/// disk) removes its temporary file and leaves the previous snapshot as it was.
pub fn write(
    dir: &Path,
    items: &SnapshotItems,
    inserts: u64,
    samples: u64,
) -> Result<u64, SnapshotError> {
    fs::create_dir_all(dir).map_err(io_err(dir))?;
    let tmp = dir.join(TEMPORARY_FILE);
    let written = write_temporary(&tmp, items, inserts, samples).and_then(|bytes| {
        let live = dir.join(SNAPSHOT_FILE);
        fail::fail_point!("snapshot::rename", |_| Err(injected(&live)));
        fs::rename(&tmp, &live).map_err(io_err(&live))?;
        // Make the rename itself durable.
        fail::fail_point!("snapshot::sync_dir", |_| Err(injected(dir)));
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io_err(dir))?;
        Ok(bytes)
    });
    if written.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    written
}

/// The error an injected fault returns (`fail` points, in test builds only: the crash matrix
/// in replay/tests/crash_matrix.rs).
#[allow(dead_code)] // only the fail points call it, and only test builds keep them
fn injected(path: &Path) -> SnapshotError {
    SnapshotError::Io {
        path: path.display().to_string(),
        source: std::io::Error::other("injected fault"),
    }
}

/// Writes and syncs the whole snapshot into `tmp`; returns its size.
fn write_temporary(
    tmp: &Path,
    items: &SnapshotItems,
    inserts: u64,
    samples: u64,
) -> Result<u64, SnapshotError> {
    fail::fail_point!("snapshot::create", |_| Err(injected(tmp)));
    let file = File::create(tmp).map_err(io_err(tmp))?;
    let mut w = CrcWriter {
        inner: BufWriter::with_capacity(1 << 20, file),
        crc: crc32fast::Hasher::new(),
    };
    let mut header = Vec::with_capacity(HEADER_LEN);
    header.extend_from_slice(&MAGIC);
    header.extend_from_slice(&VERSION.to_le_bytes());
    header.extend_from_slice(&0u16.to_le_bytes());
    header.extend_from_slice(&(items.len() as u64).to_le_bytes());
    header.extend_from_slice(&inserts.to_le_bytes());
    header.extend_from_slice(&samples.to_le_bytes());
    w.write_all(&header).map_err(io_err(tmp))?;
    let mut written = HEADER_LEN as u64;
    for (i, (key, priority, message)) in items.iter().enumerate() {
        if i == items.len() / 2 {
            // Halfway through the items: a torn file if a crash comes here.
            w.flush().map_err(io_err(tmp))?;
            fail::fail_point!("snapshot::write_items", |_| Err(injected(tmp)));
        }
        w.write_all(&key.to_le_bytes()).map_err(io_err(tmp))?;
        w.write_all(&priority.to_le_bytes()).map_err(io_err(tmp))?;
        w.write_all(&(message.len() as u32).to_le_bytes())
            .map_err(io_err(tmp))?;
        w.write_all(message).map_err(io_err(tmp))?;
        written += 20 + message.len() as u64;
    }
    let crc = w.crc.clone().finalize();
    let mut inner = w.inner;
    inner.write_all(&crc.to_le_bytes()).map_err(io_err(tmp))?;
    let file = inner
        .into_inner()
        .map_err(|e| io_err(tmp)(e.into_error()))?;
    fail::fail_point!("snapshot::sync", |_| Err(injected(tmp)));
    file.sync_all().map_err(io_err(tmp))?;
    Ok(written + 4)
}

/// Reads the snapshot in `dir` back and checks it whole (lengths, CRC, every message) without
/// changing anything; `None` when there is none.
pub fn inspect(dir: &Path, max_bytes: u64) -> Result<Option<RestoredCounts>, SnapshotError> {
    let live = dir.join(SNAPSHOT_FILE);
    if !live.exists() {
        return Ok(None);
    }
    read(&live, max_bytes).map(|(counts, _)| Some(counts))
}

/// Reads the snapshot in `dir` (if any) into `store`, which must be empty. A corrupt snapshot
/// is set aside and reported; it never stops the service.
pub fn restore(dir: &Path, store: &mut ReplayStore, max_bytes: u64) -> RestoreOutcome {
    // A write that a crash interrupted: never the live snapshot, so nothing to read.
    let tmp = dir.join(TEMPORARY_FILE);
    if fs::remove_file(&tmp).is_ok() {
        tracing::info!("removed {}, left by an interrupted snapshot", tmp.display());
    }
    let live = dir.join(SNAPSHOT_FILE);
    if !live.exists() {
        return RestoreOutcome::Missing;
    }
    match read(&live, max_bytes) {
        Ok((counts, items)) => {
            if let Some((first, ..)) = items.first() {
                store.start_keys_at(*first);
            }
            for (_, priority, meta, message) in items {
                store.insert_with_priority(meta, message, priority);
            }
            RestoreOutcome::Restored(counts)
        }
        Err(error) => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            let set_aside = dir.join(format!("{SNAPSHOT_FILE}.corrupt-{stamp}"));
            if let Err(e) = fs::rename(&live, &set_aside) {
                return RestoreOutcome::SetAside {
                    error: SnapshotError::Corrupt {
                        path: live.display().to_string(),
                        reason: format!("{error}; and it could not be moved aside: {e}"),
                    },
                    set_aside: live,
                };
            }
            RestoreOutcome::SetAside { error, set_aside }
        }
    }
}

/// The items a snapshot held, as read back: (key, priority, metadata, message), oldest first.
pub type RestoredItems = Vec<(u64, f64, TransitionMeta, Arc<[u8]>)>;

fn read(path: &Path, max_bytes: u64) -> Result<(RestoredCounts, RestoredItems), SnapshotError> {
    let corrupt = |reason: String| SnapshotError::Corrupt {
        path: path.display().to_string(),
        reason,
    };
    let bytes = match read_bounded(path, max_bytes) {
        Ok(bytes) => bytes,
        Err(BoundedReadError::Io(e)) => return Err(io_err(path)(e)),
        Err(e @ BoundedReadError::TooLarge { .. }) => return Err(corrupt(e.to_string())),
    };
    decode(&bytes).map_err(corrupt)
}

/// Decodes the bytes of a snapshot file: every length bounded, the CRC checked, every message
/// re-validated by the wire codec. The error says what is wrong (the caller names the file).
pub fn decode(bytes: &[u8]) -> Result<(RestoredCounts, RestoredItems), String> {
    if bytes.len() < HEADER_LEN + 4 {
        return Err(format!(
            "{} bytes is shorter than a snapshot header",
            bytes.len()
        ));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let crc = u32::from_le_bytes(tail.try_into().expect("4 bytes"));
    if crc32fast::hash(body) != crc {
        return Err("CRC-32 mismatch (truncated or damaged)".into());
    }
    if body[0..4] != MAGIC {
        return Err("not a snapshot (bad magic)".into());
    }
    let version = u16::from_le_bytes([body[4], body[5]]);
    if version != VERSION {
        return Err(format!(
            "snapshot version {version}, this build reads {VERSION}"
        ));
    }
    let u64_at = |at: usize| u64::from_le_bytes(body[at..at + 8].try_into().expect("8 bytes"));
    let counts = RestoredCounts {
        items: u64_at(8),
        inserts: u64_at(16),
        samples: u64_at(24),
    };
    let mut at = HEADER_LEN;
    let mut items: RestoredItems = Vec::new();
    for i in 0..counts.items {
        if body.len() < at + 20 {
            return Err(format!("item {i} header runs past the end"));
        }
        let key = u64_at(at);
        let priority = f64::from_le_bytes(body[at + 8..at + 16].try_into().expect("8 bytes"));
        let n = u32::from_le_bytes(body[at + 16..at + 20].try_into().expect("4 bytes")) as usize;
        at += 20;
        if let Some((first, ..)) = items.first() {
            // Checked: a first key near u64::MAX has no successor to compare with.
            let expected = first.checked_add(i);
            if expected != Some(key) {
                return Err(match expected {
                    Some(e) => format!("item {i} has key {key}, expected {e}"),
                    None => format!("item {i} follows key {first}, which has no successor"),
                });
            }
        }
        if body.len() < at + n {
            return Err(format!("item {i} claims {n} bytes past the end"));
        }
        if !(priority.is_finite() && priority > 0.0) {
            return Err(format!("item {i} has priority {priority}"));
        }
        let message = &body[at..at + n];
        let (_, meta) = decode_meta(message).map_err(|e| format!("item {i}: {e}"))?;
        items.push((key, priority, meta, Arc::from(message)));
        at += n;
    }
    if at != body.len() {
        return Err(format!("{} bytes after the last item", body.len() - at));
    }
    Ok((counts, items))
}

/// Encodes a snapshot file's bytes in memory, as [`write`] writes them (tests and fuzzing).
pub fn encode(items: &SnapshotItems, inserts: u64, samples: u64) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&(items.len() as u64).to_le_bytes());
    out.extend_from_slice(&inserts.to_le_bytes());
    out.extend_from_slice(&samples.to_le_bytes());
    for (key, priority, message) in items {
        out.extend_from_slice(&key.to_le_bytes());
        out.extend_from_slice(&priority.to_le_bytes());
        out.extend_from_slice(&(message.len() as u32).to_le_bytes());
        out.extend_from_slice(message);
    }
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::config::ReplayConfig;
    use opg_ipc::wire::{encode_transition, fixtures};

    fn filled(n: u64) -> ReplayStore {
        let mut s = ReplayStore::new(&ReplayConfig {
            capacity_items: 64,
            ..ReplayConfig::default()
        });
        for i in 0..n {
            let t = fixtures::transition(16, i, i % 4 == 3);
            let key = s.insert(t.meta, encode_transition(&t).unwrap().into());
            s.update_priorities(&[(key, i as f64 * 0.5)]);
        }
        s
    }

    #[test]
    fn round_trip_keeps_contents_priorities_and_order() {
        let dir = tempfile::tempdir().unwrap();
        let store = filled(10);
        write(dir.path(), &capture(&store), 10, 77).unwrap();
        let mut back = ReplayStore::new(&ReplayConfig {
            capacity_items: 64,
            ..ReplayConfig::default()
        });
        match restore(dir.path(), &mut back, 1 << 30) {
            RestoreOutcome::Restored(c) => assert_eq!(
                c,
                RestoredCounts {
                    items: 10,
                    inserts: 10,
                    samples: 77
                }
            ),
            other => panic!("{other:?}"),
        }
        let a: Vec<_> = store
            .iter()
            .map(|i| (i.key, i.priority, i.message.clone()))
            .collect();
        let b: Vec<_> = back
            .iter()
            .map(|i| (i.key, i.priority, i.message.clone()))
            .collect();
        assert_eq!(a, b);
        assert_eq!(back.max_priority(), store.max_priority());
        assert!(!dir.path().join(format!("{SNAPSHOT_FILE}.tmp")).exists());
    }

    #[test]
    fn restored_items_keep_their_keys_for_priority_updates_across_a_restart() {
        let cfg = ReplayConfig {
            capacity_items: 4,
            ..ReplayConfig::default()
        };
        let mut store = ReplayStore::new(&cfg);
        for i in 0..10 {
            let t = fixtures::transition(16, i, false);
            store.insert(t.meta, encode_transition(&t).unwrap().into());
        }
        let keys: Vec<u64> = store.iter().map(|i| i.key).collect();
        assert_eq!(keys, vec![6, 7, 8, 9]);
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &capture(&store), 10, 0).unwrap();
        let mut back = ReplayStore::new(&cfg);
        assert!(matches!(
            restore(dir.path(), &mut back, 1 << 30),
            RestoreOutcome::Restored(_)
        ));
        assert_eq!(back.iter().map(|i| i.key).collect::<Vec<_>>(), keys);
        // An update the learner computed before the restart lands on the same transition.
        back.update_priorities(&[(7, 4.0)]);
        assert_eq!(back.get(7).unwrap().message, store.get(7).unwrap().message);
        assert!((back.get(7).unwrap().priority - 4.001).abs() < 1e-9);
        // New items continue the numbering.
        let t = fixtures::transition(16, 99, false);
        assert_eq!(
            back.insert(t.meta, encode_transition(&t).unwrap().into()),
            10
        );
    }

    #[test]
    fn the_in_memory_encoding_is_what_write_writes() {
        let dir = tempfile::tempdir().unwrap();
        let items = capture(&filled(4));
        write(dir.path(), &items, 4, 9).unwrap();
        let on_disk = fs::read(dir.path().join(SNAPSHOT_FILE)).unwrap();
        assert_eq!(encode(&items, 4, 9), on_disk);
        let (counts, back) = decode(&on_disk).unwrap();
        assert_eq!((counts.items, counts.inserts, counts.samples), (4, 4, 9));
        assert_eq!(back.len(), 4);
    }

    #[test]
    fn a_first_key_without_successor_is_corrupt_not_an_overflow() {
        // Found by fuzzing (opg-fuzz snapshot): `first + i` overflowed for a first key of
        // u64::MAX followed by a second item.
        let message: Arc<[u8]> = encode_transition(&fixtures::transition(16, 1, false))
            .unwrap()
            .into();
        let items = vec![(u64::MAX, 1.0, message.clone()), (0, 1.0, message)];
        let e = decode(&encode(&items, 2, 0)).unwrap_err();
        assert!(e.contains("has no successor"), "{e}");
    }

    #[test]
    fn missing_snapshot_starts_empty() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = filled(0);
        assert!(matches!(
            restore(dir.path(), &mut s, 1 << 30),
            RestoreOutcome::Missing
        ));
    }

    #[test]
    fn corrupt_snapshots_are_set_aside_and_the_store_starts_empty() {
        let store = filled(5);
        type Damage = fn(&mut Vec<u8>);
        let damage: [(&str, Damage); 4] = [
            ("truncated", |b| b.truncate(b.len() / 2)),
            ("bit flip", |b| b[40] ^= 1),
            ("empty", |b| b.clear()),
            ("garbage", |b| b.iter_mut().for_each(|x| *x = 0xAB)),
        ];
        for (what, f) in damage {
            let dir = tempfile::tempdir().unwrap();
            write(dir.path(), &capture(&store), 5, 0).unwrap();
            let path = dir.path().join(SNAPSHOT_FILE);
            let mut bytes = fs::read(&path).unwrap();
            f(&mut bytes);
            fs::write(&path, &bytes).unwrap();
            let mut back = filled(0);
            match restore(dir.path(), &mut back, 1 << 30) {
                RestoreOutcome::SetAside { set_aside, error } => {
                    assert!(set_aside.exists(), "{what}: {set_aside:?}");
                    assert!(
                        !path.exists(),
                        "{what}: the bad file must not be read again"
                    );
                    assert!(error.to_string().contains("corrupt"), "{what}: {error}");
                }
                other => panic!("{what}: {other:?}"),
            }
            assert!(back.is_empty(), "{what}");
        }
    }

    #[test]
    fn oversized_snapshot_is_refused_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &capture(&filled(3)), 3, 0).unwrap();
        let mut back = filled(0);
        assert!(matches!(
            restore(dir.path(), &mut back, 100),
            RestoreOutcome::SetAside { .. }
        ));
    }
}
