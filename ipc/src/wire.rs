//! The transition wire codec: how a [`Transition`] (`opg_common::transition`) travels from an
//! actor to replay, and from replay to the learner.
//!
//! A message is a fixed little-endian header, then the metadata (bincode), then the heightmaps
//! (one zstd frame). Replay reads the header and metadata of every message but stores the
//! compressed heightmaps as they arrived; only the learner decompresses them.
//!
//! ```text
//! offset  size  field
//!      0     4  magic "OPGW"
//!      4     2  wire version (WIRE_VERSION)
//!      6     2  message kind (1 = transition)
//!      8     4  metadata length, bytes
//!     12     4  compressed heightmap length, bytes
//!     16     4  raw heightmap length, bytes
//!     20     4  CRC-32 of everything after the header
//! ```
//!
//! Decoding never trusts a length: every one is checked against a fixed limit and against the
//! others before anything is allocated, and a bad message is a [`DecodeError`] with a
//! [`RejectReason`] for the metrics, never a panic.

use opg_common::transition::{
    Heightmaps, OutcomeFacts, Transition, TransitionMeta, MAX_HEIGHTMAP_SIDE,
};

/// First bytes of every message.
pub const MAGIC: [u8; 4] = *b"OPGW";
/// Version of the layout and of the metadata schema. Bump on any change to either.
pub const WIRE_VERSION: u16 = 9;
/// Size of the fixed header, bytes.
pub const HEADER_LEN: usize = 24;
/// Largest metadata accepted, bytes (real metadata is about 100 bytes).
pub const MAX_META_BYTES: usize = 64 * 1024;
/// Largest compressed heightmap payload accepted, bytes.
pub const MAX_BLOB_BYTES: usize = 32 << 20;
/// zstd level for heightmaps. Measured on real simulator transitions (`opg-replay bench
/// --messages`): level 3 gives 22× but costs the CPU that decoding needs on two cores (90
/// batches/s); level 1 gives 21× (≈ 85–106 batches/s); fast level −4 gives 15.5× and 110
/// batches/s with p99 2 ms. Memory is the cheaper resource here: 50,000 items stay far below 4 GB.
pub const ZSTD_LEVEL: i32 = -4;

const KIND_TRANSITION: u16 = 1;

/// Why a message was rejected; the label is what the replay metrics count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum RejectReason {
    /// Shorter than its header or than the lengths the header declares.
    Truncated,
    /// Longer than the lengths the header declares.
    TrailingBytes,
    /// Does not start with the magic bytes.
    BadMagic,
    /// A wire version this build does not speak.
    WrongVersion,
    /// A message kind this decoder does not take.
    WrongKind,
    /// A declared length above its limit.
    Oversized,
    /// The checksum does not match.
    Checksum,
    /// The metadata does not decode, or its values are out of range.
    BadMetadata,
    /// The heightmaps do not decompress to the declared size.
    BadHeightmaps,
}

impl RejectReason {
    /// Every reason, for pre-registering metric labels.
    pub const ALL: [RejectReason; 9] = [
        RejectReason::Truncated,
        RejectReason::TrailingBytes,
        RejectReason::BadMagic,
        RejectReason::WrongVersion,
        RejectReason::WrongKind,
        RejectReason::Oversized,
        RejectReason::Checksum,
        RejectReason::BadMetadata,
        RejectReason::BadHeightmaps,
    ];

    /// A short snake_case label.
    pub fn label(self) -> &'static str {
        match self {
            RejectReason::Truncated => "truncated",
            RejectReason::TrailingBytes => "trailing_bytes",
            RejectReason::BadMagic => "bad_magic",
            RejectReason::WrongVersion => "wrong_version",
            RejectReason::WrongKind => "wrong_kind",
            RejectReason::Oversized => "oversized",
            RejectReason::Checksum => "checksum",
            RejectReason::BadMetadata => "bad_metadata",
            RejectReason::BadHeightmaps => "bad_heightmaps",
        }
    }
}

/// A rejected message: the reason and what exactly was wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("rejected message ({}): {detail}", reason.label())]
pub struct DecodeError {
    /// The counted reason.
    pub reason: RejectReason,
    /// Details for the log.
    pub detail: String,
}

fn reject(reason: RejectReason, detail: impl Into<String>) -> DecodeError {
    DecodeError {
        reason,
        detail: detail.into(),
    }
}

/// The fixed header, parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireHeader {
    /// Metadata length, bytes.
    pub meta_len: u32,
    /// Compressed heightmap length, bytes.
    pub blob_len: u32,
    /// Raw heightmap length, bytes.
    pub raw_len: u32,
    /// CRC-32 of metadata and heightmaps.
    pub crc: u32,
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_META_BYTES>()
}

/// Encodes a transition into one message.
pub fn encode_transition(t: &Transition) -> Result<Vec<u8>, String> {
    encode_transition_sent_at(t, t.meta.sent_at_ns)
}

/// Encodes a transition stamped with its publish time (ns since the Unix epoch).
pub fn encode_transition_sent_at(t: &Transition, sent_at_ns: u64) -> Result<Vec<u8>, String> {
    t.state.check()?;
    if t.state.side != t.meta.side {
        return Err(format!(
            "meta says side {} but the state is {}",
            t.meta.side, t.state.side
        ));
    }
    if t.meta.has_next_state != t.next_state.is_some() {
        return Err("meta.has_next_state disagrees with next_state".into());
    }
    let mut raw = Vec::with_capacity(Heightmaps::raw_len(t.state.side) * 2);
    t.state.append_raw(&mut raw);
    if let Some(next) = &t.next_state {
        next.check()?;
        if next.side != t.state.side {
            return Err("state and next state differ in side".into());
        }
        next.append_raw(&mut raw);
    }
    let meta = TransitionMeta {
        sent_at_ns,
        ..t.meta
    };
    let meta = bincode::serde::encode_to_vec(meta, bincode_config()).map_err(|e| e.to_string())?;
    let blob = zstd::bulk::compress(&raw, ZSTD_LEVEL).map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(HEADER_LEN + meta.len() + blob.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    out.extend_from_slice(&KIND_TRANSITION.to_le_bytes());
    out.extend_from_slice(&(meta.len() as u32).to_le_bytes());
    out.extend_from_slice(&(blob.len() as u32).to_le_bytes());
    out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
    let mut crc = crc32fast::Hasher::new();
    crc.update(&meta);
    crc.update(&blob);
    out.extend_from_slice(&crc.finalize().to_le_bytes());
    out.extend_from_slice(&meta);
    out.extend_from_slice(&blob);
    Ok(out)
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"))
}

/// Checks the header, lengths and checksum and decodes the metadata, without decompressing the
/// heightmaps: what replay does with every incoming message.
pub fn decode_meta(bytes: &[u8]) -> Result<(WireHeader, TransitionMeta), DecodeError> {
    if bytes.len() < HEADER_LEN {
        return Err(reject(
            RejectReason::Truncated,
            format!("{} bytes is shorter than the header", bytes.len()),
        ));
    }
    if bytes[0..4] != MAGIC {
        return Err(reject(
            RejectReason::BadMagic,
            format!("starts with {:02x?}", &bytes[0..4]),
        ));
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != WIRE_VERSION {
        return Err(reject(
            RejectReason::WrongVersion,
            format!("version {version}, this build speaks {WIRE_VERSION}"),
        ));
    }
    let kind = u16::from_le_bytes([bytes[6], bytes[7]]);
    if kind != KIND_TRANSITION {
        return Err(reject(RejectReason::WrongKind, format!("kind {kind}")));
    }
    let header = WireHeader {
        meta_len: u32_at(bytes, 8),
        blob_len: u32_at(bytes, 12),
        raw_len: u32_at(bytes, 16),
        crc: u32_at(bytes, 20),
    };
    let raw_limit = 2 * Heightmaps::raw_len(MAX_HEIGHTMAP_SIDE);
    if header.meta_len as usize > MAX_META_BYTES
        || header.blob_len as usize > MAX_BLOB_BYTES
        || header.raw_len as usize > raw_limit
    {
        return Err(reject(
            RejectReason::Oversized,
            format!("declared lengths {header:?}"),
        ));
    }
    let declared = HEADER_LEN + header.meta_len as usize + header.blob_len as usize;
    if bytes.len() < declared {
        return Err(reject(
            RejectReason::Truncated,
            format!("{} bytes, header declares {declared}", bytes.len()),
        ));
    }
    if bytes.len() > declared {
        return Err(reject(
            RejectReason::TrailingBytes,
            format!("{} bytes, header declares {declared}", bytes.len()),
        ));
    }
    let body = &bytes[HEADER_LEN..];
    if crc32fast::hash(body) != header.crc {
        return Err(reject(RejectReason::Checksum, "CRC-32 mismatch"));
    }
    let meta_bytes = &body[..header.meta_len as usize];
    let (meta, used): (TransitionMeta, usize) =
        bincode::serde::decode_from_slice(meta_bytes, bincode_config())
            .map_err(|e| reject(RejectReason::BadMetadata, e.to_string()))?;
    if used != meta_bytes.len() {
        return Err(reject(
            RejectReason::BadMetadata,
            "metadata has trailing bytes",
        ));
    }
    validate_meta(&meta, &header)?;
    Ok((header, meta))
}

fn validate_meta(meta: &TransitionMeta, header: &WireHeader) -> Result<(), DecodeError> {
    let bad = |what: String| Err(reject(RejectReason::BadMetadata, what));
    if meta.side == 0 || meta.side > MAX_HEIGHTMAP_SIDE {
        return bad(format!("heightmap side {}", meta.side));
    }
    if meta.action.row >= meta.side || meta.action.col >= meta.side {
        return bad(format!(
            "action pixel ({}, {}) outside side {}",
            meta.action.row, meta.action.col, meta.side
        ));
    }
    if meta.action.rotation >= 16 {
        return bad(format!("rotation {}", meta.action.rotation));
    }
    let n = &meta.next_argmax;
    if n.row >= meta.side || n.col >= meta.side || n.rotation >= 16 {
        return bad(format!(
            "next-state argmax (rotation {}, pixel {}, {}) outside 16 rotations and side {}",
            n.rotation, n.row, n.col, meta.side
        ));
    }
    if let Some(b) = &meta.student_best {
        if meta.teacher.is_none() || b.primitive != meta.action.primitive {
            return bad(
                "a student's best action goes only with a demonstration, of its primitive".into(),
            );
        }
        if b.row >= meta.side || b.col >= meta.side || b.rotation >= 16 {
            return bad(format!(
                "student's best action (rotation {}, pixel {}, {}) outside 16 rotations and side {}",
                b.rotation, b.row, b.col, meta.side
            ));
        }
    }
    if meta.relabelled
        && !(meta.terminal
            && matches!(
                meta.outcome,
                OutcomeFacts::Grasp {
                    target_grasped: true,
                    ..
                }
            ))
    {
        return bad("a relabelled transition is a terminal grasp of its object".into());
    }
    if meta.terminal == meta.has_next_state {
        return bad("a transition carries a next state exactly when it is not terminal".into());
    }
    let c = &meta.coordinator;
    let floats = [
        meta.predicted_q,
        meta.next_best_push_q,
        meta.next_best_grasp_q,
        c.best_push_q,
        c.best_grasp_q,
        c.occlusion,
        c.boundary_occupancy,
        c.boundary_to_mask,
    ];
    if floats.iter().any(|x| !x.is_finite()) {
        return bad("non-finite Q value or feature".into());
    }
    let g = meta.outcome.gti();
    if !(0.0..=1.0).contains(&g.margin_before) || !(0.0..=1.0).contains(&g.margin_after) {
        return bad(format!(
            "margin occupancy {}, {} outside [0, 1]",
            g.margin_before, g.margin_after
        ));
    }
    if let OutcomeFacts::Push {
        occlusion_before,
        occlusion_after,
        ..
    } = meta.outcome
    {
        if !(0.0..=1.0).contains(&occlusion_before) || !(0.0..=1.0).contains(&occlusion_after) {
            return bad(format!(
                "occlusion ratios {occlusion_before}, {occlusion_after} outside [0, 1]"
            ));
        }
    }
    let states = 1 + meta.has_next_state as usize;
    let expect = states * Heightmaps::raw_len(meta.side);
    if header.raw_len as usize != expect {
        return bad(format!(
            "raw heightmap length {} but side {} needs {expect}",
            header.raw_len, meta.side
        ));
    }
    Ok(())
}

/// Fully decodes a message (what the learner does with a sampled one).
pub fn decode_transition(bytes: &[u8]) -> Result<Transition, DecodeError> {
    let (header, meta) = decode_meta(bytes)?;
    let blob = &bytes[HEADER_LEN + header.meta_len as usize..];
    // The capacity bound is the validated raw length: zstd fails rather than allocate more.
    let raw = zstd::bulk::decompress(blob, header.raw_len as usize)
        .map_err(|e| reject(RejectReason::BadHeightmaps, e.to_string()))?;
    if raw.len() != header.raw_len as usize {
        return Err(reject(
            RejectReason::BadHeightmaps,
            format!("{} raw bytes, declared {}", raw.len(), header.raw_len),
        ));
    }
    let one = Heightmaps::raw_len(meta.side);
    let state = Heightmaps::from_raw(meta.side, &raw[..one])
        .map_err(|e| reject(RejectReason::BadHeightmaps, e))?;
    let next_state = if meta.has_next_state {
        Some(
            Heightmaps::from_raw(meta.side, &raw[one..])
                .map_err(|e| reject(RejectReason::BadHeightmaps, e))?,
        )
    } else {
        None
    };
    Ok(Transition {
        meta,
        state,
        next_state,
    })
}

/// Test and benchmark fixtures: synthetic transitions with heightmap statistics like the
/// simulator's (a gray table, flat-coloured blocks, sparse masks).
pub mod fixtures {
    use super::*;
    use opg_common::transition::{Action, CoordinatorFeatures, GtiFacts, Primitive, Teacher};

    /// A deterministic synthetic transition.
    pub fn transition(side: u16, seed: u64, terminal: bool) -> Transition {
        let state = heightmaps(side, seed);
        let next_state = (!terminal).then(|| heightmaps(side, seed.wrapping_add(1)));
        let action = Action {
            primitive: if seed % 2 == 0 {
                Primitive::Push
            } else {
                Primitive::Grasp
            },
            rotation: (seed % 16) as u8,
            row: (seed % side as u64) as u16,
            col: ((seed / 3) % side as u64) as u16,
        };
        let meta = TransitionMeta {
            actor_id: (seed % 7) as u32,
            scene_id: seed / 10,
            episode_id: seed / 3,
            step: (seed % 5) as u32,
            global_iteration: seed,
            policy_version: seed / 50,
            sent_at_ns: 0,
            action,
            explored: seed % 3 == 0,
            predicted_q: 0.3,
            next_best_push_q: 0.2,
            next_best_grasp_q: 0.6,
            next_argmax: Action {
                primitive: Primitive::Grasp,
                rotation: ((seed + 5) % 16) as u8,
                row: ((seed + 1) % side as u64) as u16,
                col: ((seed + 2) % side as u64) as u16,
            },
            outcome: if seed % 2 == 0 {
                OutcomeFacts::Push {
                    occlusion_before: 0.6,
                    occlusion_after: 0.4,
                    grasp_before: (seed % 6 == 0).then_some(seed % 12 == 0),
                    grasp_after: (seed % 4 == 0).then_some(seed % 8 == 0),
                    gti: GtiFacts {
                        cells_on_target: (seed % 13) as u32,
                        margin_before: 0.5,
                        margin_after: 0.3,
                        changed_cells: (seed % 700) as u32,
                    },
                }
            } else {
                OutcomeFacts::Grasp {
                    target_grasped: terminal,
                    inside_amodal: true,
                    gti: GtiFacts {
                        cells_on_target: (seed % 2) as u32,
                        margin_before: 0.25,
                        margin_after: 0.25,
                        changed_cells: 0,
                    },
                }
            },
            coordinator: CoordinatorFeatures {
                best_push_q: 0.2,
                best_grasp_q: 0.5,
                occlusion: 0.6,
                boundary_occupancy: 0.4,
                boundary_to_mask: 0.3,
                grasp_failures: 1,
            },
            terminal,
            side,
            has_next_state: !terminal,
            teacher: match seed % 5 {
                1 => Some(Teacher::Planner),
                2 => Some(Teacher::Heuristic),
                _ => None,
            },
            student_best: (seed % 5 == 1 || seed % 5 == 2).then(|| Action {
                rotation: ((seed + 3) % 16) as u8,
                row: ((seed + 7) % side as u64) as u16,
                col: ((seed + 9) % side as u64) as u16,
                ..action
            }),
            counterfactual: seed % 4 == 3,
            relabelled: false,
        };
        Transition {
            meta,
            state,
            next_state,
        }
    }

    /// Synthetic heightmaps: axis-aligned blocks of flat colour and height on a gray table.
    pub fn heightmaps(side: u16, seed: u64) -> Heightmaps {
        let n = side as usize;
        let mut color = vec![96u8; 3 * n * n];
        let mut height = vec![0f32; n * n];
        let mut amodal = vec![false; n * n];
        let mut visible = vec![false; n * n];
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as usize
        };
        for block in 0..20 {
            let (w, h) = (12 + next() % 14, 12 + next() % 14);
            let (r0, c0) = (
                next() % n.saturating_sub(h).max(1),
                next() % n.saturating_sub(w).max(1),
            );
            let top = 0.025 + (next() % 50) as f32 * 0.001;
            let rgb = [
                (next() % 200) as u8 + 40,
                (next() % 200) as u8 + 40,
                (next() % 200) as u8 + 40,
            ];
            for r in r0..(r0 + h).min(n) {
                for c in c0..(c0 + w).min(n) {
                    let k = r * n + c;
                    // Slightly sloped tops, as real heightmaps of tilted blocks are.
                    let z = top + 0.0004 * (r - r0) as f32;
                    if z >= height[k] {
                        height[k] = z;
                        color[3 * k..3 * k + 3].copy_from_slice(&rgb);
                        visible[k] = block == 0;
                    }
                    if block == 0 {
                        amodal[k] = true;
                    }
                }
            }
        }
        Heightmaps::from_parts(side, color, &height, &amodal, &visible)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::transition::Teacher;

    #[test]
    fn round_trip_is_exact() {
        for terminal in [false, true] {
            let t = fixtures::transition(224, 9, terminal);
            let bytes = encode_transition(&t).unwrap();
            assert_eq!(decode_transition(&bytes).unwrap(), t);
            let (_, meta) = decode_meta(&bytes).unwrap();
            assert_eq!(meta, t.meta);
        }
    }

    #[test]
    fn a_demonstration_keeps_its_teacher_on_the_wire() {
        for (seed, teacher) in [
            (10, None),
            (11, Some(Teacher::Planner)),
            (12, Some(Teacher::Heuristic)),
        ] {
            let t = fixtures::transition(32, seed, false);
            assert_eq!(t.meta.teacher, teacher, "fixture seed {seed}");
            let (_, meta) = decode_meta(&encode_transition(&t).unwrap()).unwrap();
            assert_eq!(meta.teacher, teacher);
            assert_eq!(meta.student_best, t.meta.student_best);
            assert_eq!(meta.student_best.is_some(), teacher.is_some());
        }
    }

    #[test]
    fn heights_quantise_to_a_tenth_of_a_millimetre() {
        let hm = Heightmaps::from_parts(1, vec![0; 3], &[0.05004], &[true], &[false]);
        assert_eq!(hm.height, vec![500]);
        assert!((hm.height_m(0) - 0.05).abs() < 1e-7);
        let clamped = Heightmaps::from_parts(1, vec![0; 3], &[-0.01], &[false], &[false]);
        assert_eq!(clamped.height, vec![0]);
    }

    #[test]
    fn compresses_simulator_like_heightmaps() {
        let t = fixtures::transition(224, 3, false);
        let bytes = encode_transition(&t).unwrap();
        let raw = 2 * Heightmaps::raw_len(224);
        assert!(
            raw as f64 / bytes.len() as f64 > 3.0,
            "ratio {}",
            raw as f64 / bytes.len() as f64
        );
    }

    fn reason(bytes: &[u8]) -> RejectReason {
        decode_transition(bytes).unwrap_err().reason
    }

    #[test]
    fn malformed_messages_are_rejected_by_reason() {
        let good = encode_transition(&fixtures::transition(64, 4, false)).unwrap();
        assert_eq!(reason(&good[..10]), RejectReason::Truncated);
        assert_eq!(reason(&good[..good.len() - 1]), RejectReason::Truncated);
        let mut long = good.clone();
        long.push(0);
        assert_eq!(reason(&long), RejectReason::TrailingBytes);
        let mut magic = good.clone();
        magic[0] = b'X';
        assert_eq!(reason(&magic), RejectReason::BadMagic);
        let mut version = good.clone();
        version[4..6].copy_from_slice(&(WIRE_VERSION + 1).to_le_bytes());
        assert_eq!(reason(&version), RejectReason::WrongVersion);
        let mut kind = good.clone();
        kind[6] = 9;
        assert_eq!(reason(&kind), RejectReason::WrongKind);
        // Huge declared lengths are refused before any allocation.
        for field in [8usize, 12, 16] {
            let mut huge = good.clone();
            huge[field..field + 4].copy_from_slice(&u32::MAX.to_le_bytes());
            assert_eq!(reason(&huge), RejectReason::Oversized, "field at {field}");
        }
        let mut flipped = good.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 0xff;
        assert_eq!(reason(&flipped), RejectReason::Checksum);
        assert_eq!(reason(&[]), RejectReason::Truncated);
    }

    /// Re-signs a message after editing its body, so the checks behind the checksum are reached.
    fn resign(bytes: &mut [u8]) {
        let crc = crc32fast::hash(&bytes[HEADER_LEN..]);
        bytes[20..24].copy_from_slice(&crc.to_le_bytes());
    }

    #[test]
    fn checks_behind_the_checksum_hold_too() {
        // Metadata that decodes but lies about the heightmap size.
        let mut t = fixtures::transition(64, 4, false);
        let bytes = encode_transition(&t).unwrap();
        let mut wrong_raw = bytes.clone();
        wrong_raw[16..20].copy_from_slice(&1000u32.to_le_bytes());
        resign(&mut wrong_raw);
        assert_eq!(reason(&wrong_raw), RejectReason::BadMetadata);
        // Garbage where the zstd frame should be.
        let mut garbage = bytes.clone();
        let meta_len = u32_at(&garbage, 8) as usize;
        for b in &mut garbage[HEADER_LEN + meta_len..] {
            *b = 0x55;
        }
        resign(&mut garbage);
        assert_eq!(reason(&garbage), RejectReason::BadHeightmaps);
        // Out-of-range values in otherwise well-formed metadata.
        t.meta.action.rotation = 16;
        let bytes = encode_transition(&t).unwrap();
        assert_eq!(reason(&bytes), RejectReason::BadMetadata);
        let mut t = fixtures::transition(64, 4, false);
        t.meta.next_argmax.col = 64;
        assert_eq!(
            reason(&encode_transition(&t).unwrap()),
            RejectReason::BadMetadata,
            "the next-state argmax is checked like the action"
        );
        let mut t = fixtures::transition(64, 11, false);
        t.meta.student_best.as_mut().expect("a demonstration").row = 64;
        assert_eq!(
            reason(&encode_transition(&t).unwrap()),
            RejectReason::BadMetadata,
            "the student's best action is checked like the action"
        );
        let mut t = fixtures::transition(64, 10, false);
        t.meta.student_best = Some(t.meta.action);
        assert_eq!(
            reason(&encode_transition(&t).unwrap()),
            RejectReason::BadMetadata,
            "a student's best action without a demonstration"
        );
        let mut t = fixtures::transition(64, 4, false);
        t.meta.predicted_q = f32::NAN;
        assert_eq!(
            reason(&encode_transition(&t).unwrap()),
            RejectReason::BadMetadata
        );
        // Terminal transitions carry no next state, others must.
        let mut t = fixtures::transition(64, 4, true);
        t.meta.terminal = false;
        assert_eq!(
            reason(&encode_transition(&t).unwrap()),
            RejectReason::BadMetadata
        );
    }

    #[test]
    fn encoder_refuses_inconsistent_transitions() {
        let mut t = fixtures::transition(32, 1, false);
        t.state.color.pop();
        assert!(encode_transition(&t).is_err());
        let mut t = fixtures::transition(32, 1, false);
        t.next_state = None;
        assert!(encode_transition(&t).is_err());
    }
}
