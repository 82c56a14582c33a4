//! The fuzz targets: one function per decoder of outside bytes. Each takes any bytes, calls the
//! decoder, and returns whether the input was accepted; it must return, never panic. Where the
//! decoder accepts, a cheap round trip through the project's encoder is asserted too.
//!
//! Each target states its **allocation bound** beside it: the most Rust heap one execution may
//! hold at once, derived from the decoder's declared limits and the lengths the input itself
//! declares (checked against those limits by the decoder). [`SLACK`] covers error messages.
//!
//! Where a format carries a checksum, the target re-signs the input first (CRC-32 recomputed
//! over the mutated body), so mutations reach the checks behind it; what the checksum check
//! itself does is plain and unit-tested in its crate.

use opg_common::transition::{Heightmaps, MAX_HEIGHTMAP_SIDE};
use opg_ipc::learner_protocol::{ActionReport, ControlRecord, WeightsMessage};
use opg_ipc::replay_protocol::{Batch, BatchItem, PriorityUpdate, SampleRequest, MAX_ITEMS};
use opg_ipc::wire;

use crate::mutate::{Grammar, Seed};
use crate::seeds;

/// One fuzz target.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    /// Name on the command line and in `fuzz/crashes/<name>/`.
    pub name: &'static str,
    /// The decoder it drives.
    pub decoder: &'static str,
    /// Runs the decoder on an input; true when the input was accepted.
    pub run: fn(&[u8]) -> bool,
    /// The allocation bound for an input, bytes.
    pub bound: fn(&[u8]) -> usize,
    /// Seed inputs.
    pub seeds: fn() -> Vec<Seed>,
    /// How inputs are mutated.
    pub grammar: Grammar,
    /// Longest input the runner makes (the format's own limit, or a few seeds' worth).
    pub max_len: usize,
}

/// Heap for error messages and their formatting, on top of every bound.
pub const SLACK: usize = 64 << 10;

const BINARY: &[&str] = &[];

/// Every target of this build: [`CORE`], and with the `full` feature those that link libtorch
/// or the simulator.
pub fn all() -> Vec<&'static Target> {
    let full: &[Target] = {
        #[cfg(feature = "full")]
        {
            full::TARGETS
        }
        #[cfg(not(feature = "full"))]
        {
            &[]
        }
    };
    CORE.iter().chain(full).collect()
}

/// The targets that link neither libtorch nor the simulator (what the AFL++ build holds).
pub const CORE: &[Target] = &[
    Target {
        name: "wire-meta",
        decoder: "opg_ipc::wire::decode_meta (replay, every incoming transition)",
        run: wire_meta,
        bound: |_| SLACK,
        seeds: seeds::wire,
        grammar: WIRE_GRAMMAR,
        max_len: 1 << 16,
    },
    Target {
        name: "wire-transition",
        decoder: "opg_ipc::wire::decode_transition (learner, every sampled item), re-signed",
        run: wire_transition,
        bound: |b| SLACK + b.len() + wire_heap(b),
        seeds: seeds::wire,
        grammar: WIRE_GRAMMAR,
        max_len: 1 << 16,
    },
    Target {
        name: "sample-request",
        decoder: "opg_ipc::replay_protocol::SampleRequest::decode (replay)",
        run: sample_request,
        bound: |b| SLACK + b.len(),
        seeds: seeds::sample_requests,
        grammar: PROTOCOL_GRAMMAR,
        max_len: 256,
    },
    Target {
        name: "batch",
        decoder: "opg_ipc::replay_protocol::Batch::decode (learner)",
        run: batch,
        bound: |b| SLACK + 2 * b.len() + batch_heap(b),
        seeds: seeds::batches,
        grammar: PROTOCOL_GRAMMAR,
        max_len: 1 << 17,
    },
    Target {
        name: "priority-update",
        decoder: "opg_ipc::replay_protocol::PriorityUpdate::decode (replay)",
        run: priority_update,
        bound: |b| SLACK + b.len() + priority_heap(b),
        seeds: seeds::priority_updates,
        grammar: PROTOCOL_GRAMMAR,
        max_len: 1 << 16,
    },
    Target {
        name: "weights",
        decoder: "WeightsMessage::decode, then Policy::load_safetensors (actors), re-signed",
        run: weights,
        bound: |b| SLACK + (1 << 20) + SAFETENSORS_PER_BYTE * b.len(),
        seeds: seeds::weights,
        grammar: WEIGHTS_GRAMMAR,
        max_len: 1 << 18,
    },
    Target {
        name: "control",
        decoder: "opg_ipc::learner_protocol::ControlRecord::decode (actors)",
        run: control,
        bound: |b| SLACK + b.len(),
        seeds: seeds::controls,
        grammar: PROTOCOL_GRAMMAR,
        max_len: 256,
    },
    Target {
        name: "action-report",
        decoder: "opg_ipc::learner_protocol::ActionReport::decode (learner)",
        run: action_report,
        bound: |b| SLACK + b.len(),
        seeds: seeds::action_reports,
        grammar: PROTOCOL_GRAMMAR,
        max_len: 256,
    },
    Target {
        name: "snapshot",
        decoder: "opg_replay::snapshot::decode (replay start-up), re-signed, items too",
        run: snapshot,
        bound: |b| SLACK + snapshot_heap(b),
        seeds: seeds::snapshots,
        grammar: SNAPSHOT_GRAMMAR,
        max_len: 1 << 17,
    },
    Target {
        name: "config",
        decoder: "opg_common::config::Config::from_toml_str (every process)",
        run: config,
        bound: |b| SLACK + (4 << 20) + TOML_PER_BYTE * b.len(),
        seeds: seeds::configs,
        grammar: TOML_GRAMMAR,
        max_len: 1 << 16,
    },
    Target {
        name: "bridge-data",
        decoder: "opg_ipc::bridge_protocol::DataBatch::decode (learner host's bridge)",
        run: bridge_data,
        // The item list: at most one 24-byte entry per 5 input bytes; then the re-encoding.
        bound: |b| SLACK + 5 * b.len() + 2 * b.len(),
        seeds: seeds::bridge_data,
        grammar: BRIDGE_GRAMMAR,
        max_len: 1 << 16,
    },
    Target {
        name: "bridge-small",
        decoder: "opg_ipc::bridge_protocol::{Credit, JoinRequest, JoinReply, WeightsAnnounce}::decode (both bridges)",
        run: bridge_small,
        bound: |b| SLACK + 4 * b.len(),
        seeds: seeds::bridge_small,
        grammar: BRIDGE_GRAMMAR,
        max_len: 4096,
    },
    Target {
        name: "bridge-metrics",
        decoder: "opg_ipc::bridge_protocol::HostMetrics::decode (learner host's bridge)",
        run: bridge_metrics,
        // Names and texts copied out, their list (48 bytes a process, one per 8 input bytes
        // at most), and the re-encoding.
        bound: |b| SLACK + 2 * b.len() + 6 * b.len() + b.len(),
        seeds: seeds::bridge_metrics,
        grammar: BRIDGE_GRAMMAR,
        max_len: 1 << 16,
    },
];

const BRIDGE_GRAMMAR: Grammar = Grammar {
    limits: &[
        opg_ipc::bridge_protocol::MAX_BATCH_ITEMS as u64,
        opg_ipc::bridge_protocol::MAX_ITEM_BYTES as u64,
        opg_ipc::bridge_protocol::MAX_METRICS_BYTES as u64,
        63,
        64,
        0,
        1,
        2,
    ],
    dictionary: BINARY,
};

fn bridge_data(b: &[u8]) -> bool {
    use opg_ipc::bridge_protocol::{BatchNumber, DataBatch, DataBatchBuilder};
    match DataBatch::decode(b) {
        Ok(batch) => {
            let mut again = DataBatchBuilder::new();
            for item in &batch.items {
                assert!(
                    again.push(item.kind, item.bytes),
                    "an accepted item is accepted again"
                );
            }
            let number = BatchNumber {
                epoch: batch.epoch,
                seq: batch.seq,
                first_unacked: batch.first_unacked,
            };
            assert!(
                again.finish(number, batch.weights_version) == b,
                "a data batch re-encodes to its bytes"
            );
            true
        }
        Err(_) => false,
    }
}

fn bridge_small(b: &[u8]) -> bool {
    use opg_ipc::bridge_protocol::{Credit, JoinReply, JoinRequest, WeightsAnnounce};
    let credit = Credit::decode(b).inspect(|c| assert!(c.encode() == b, "credit re-encodes"));
    let join = JoinRequest::decode(b).inspect(|j| assert!(j.encode() == b, "a join re-encodes"));
    let reply = JoinReply::decode(b).inspect(|r| assert!(r.encode() == b, "a reply re-encodes"));
    let announce =
        WeightsAnnounce::decode(b).inspect(|a| assert!(a.encode() == b, "an announce re-encodes"));
    credit.is_ok() || join.is_ok() || reply.is_ok() || announce.is_ok()
}

fn bridge_metrics(b: &[u8]) -> bool {
    match opg_ipc::bridge_protocol::HostMetrics::decode(b) {
        Ok(m) => {
            assert!(m.encode() == b, "host metrics re-encode to their bytes");
            true
        }
        Err(_) => false,
    }
}

/// The target called `name`.
pub fn find(name: &str) -> Option<&'static Target> {
    all().into_iter().find(|t| t.name == name)
}

// ---------------------------------------------------------------------------------------------
// Grammars: the limits worth putting in fields, the tokens worth putting in text.

const WIRE_GRAMMAR: Grammar = Grammar {
    limits: &[
        wire::MAX_META_BYTES as u64,
        wire::MAX_BLOB_BYTES as u64,
        wire::HEADER_LEN as u64,
        wire::WIRE_VERSION as u64,
        MAX_HEIGHTMAP_SIDE as u64,
        (2 * 7 * MAX_HEIGHTMAP_SIDE as u64 * MAX_HEIGHTMAP_SIDE as u64),
        16,
    ],
    dictionary: BINARY,
};

const PROTOCOL_GRAMMAR: Grammar = Grammar {
    limits: &[MAX_ITEMS as u64, 1, 2, 3, 4, 16],
    dictionary: BINARY,
};

const WEIGHTS_GRAMMAR: Grammar = Grammar {
    limits: &[
        opg_ipc::learner_protocol::MAX_WEIGHTS_BYTES as u64,
        100_000_000, // safetensors' own header limit
        8,
        4,
    ],
    dictionary: BINARY,
};

const SNAPSHOT_GRAMMAR: Grammar = Grammar {
    limits: &[wire::HEADER_LEN as u64, 20, 44, 1 << 20],
    dictionary: BINARY,
};

#[cfg(feature = "full")]
const SCENE_GRAMMAR: Grammar = Grammar {
    limits: &[192, 576, 24, 1 << 24, 1 << 30],
    dictionary: BINARY,
};

#[cfg(feature = "full")]
const JSON_GRAMMAR: Grammar = Grammar {
    limits: &[],
    dictionary: &[
        "{",
        "}",
        "[",
        "]",
        ",",
        ":",
        "\"",
        "null",
        "true",
        "false",
        "\"\\u0000\"",
        "\"\\ud800\"",
        "\"a\":1,",
        "{\"a\":",
        "[[[[[[[[",
        "]]]]]]]]",
        "\"format\":1,",
        "\"files\":{}",
        "\"actors\":{\"1\":{\"incarnation\":1,\"sequence\":1}}",
        "\"scenes\":[]",
    ],
};

const TOML_GRAMMAR: Grammar = Grammar {
    limits: &[],
    dictionary: &[
        "[",
        "]",
        "[[",
        "]]",
        "=",
        "\"",
        "'''",
        "\"\"\"",
        "{",
        "}",
        ",",
        ".",
        "#",
        "\n",
        "true",
        "false",
        "inf",
        "nan",
        "-inf",
        "1979-05-27T07:32:00Z",
        "[sim]\n",
        "[sim.camera]\n",
        "[learner]\n",
        "[replay]\n",
        "[network]\n",
        "[schedule]\n",
        "[[schedule.curriculum]]\n",
        "x = [",
        "a.b.c = 1\n",
        "\"\\u0000\"",
        "\"\\uD800\"",
        "[run]\nname = \"",
    ],
};

#[cfg(feature = "full")]
const CASE_GRAMMAR: Grammar = Grammar {
    limits: &[],
    dictionary: &[
        "0.obj",
        "4.obj",
        "8.obj",
        "block",
        "red",
        "blue",
        "green",
        "yellow",
        "#",
        "\n",
        " ",
        "\t",
        "\r\n",
        "NaN",
        "inf",
        "-inf",
        "1e39",
        "-0",
        "0.5",
        "-0.5",
        "0.025",
        "\u{feff}",
        "block 4.obj -0.5 0 0.025 0 0 0\n",
        "4.obj 1 1 1 -0.5 0 0.025 0 0 0\n",
    ],
};

// ---------------------------------------------------------------------------------------------
// Bounds. Each helper reads the lengths the input declares, leniently (a field the input is too
// short to hold counts as zero), and caps them at the decoder's limit, as the decoder does
// before it allocates.

/// Rust heap one decode of a serde-JSON document may hold per input byte: the parsed tree
/// (maps, strings, vectors grown by doubling) and the round-trip's re-serialised text.
pub const JSON_PER_BYTE: usize = 32;
/// The same for a TOML document: toml's parsed items are large (a small value is some
/// hundred bytes) and the config is read through a table, per-section values and the
/// validators' serialised sections.
pub const TOML_PER_BYTE: usize = 512;
/// The same for a safetensors header (parsed twice: once to check, once for the metadata) and
/// the named tensors built from it.
pub const SAFETENSORS_PER_BYTE: usize = 64;
/// The same for a case file: per object line (at least ~20 bytes) an object of some hundred
/// bytes in a vector grown by doubling, plus the line's token list.
pub const CASE_PER_BYTE: usize = 32;

fn u32_at(b: &[u8], at: usize) -> usize {
    b.get(at..at + 4).map_or(0, |s| {
        u32::from_le_bytes(s.try_into().expect("4 bytes")) as usize
    })
}

/// Heap a transition decode holds: the raw heightmaps the header declares (at most two states
/// of the largest side, the decoder's limit) and the planes built from them (as many again).
fn wire_heap(message: &[u8]) -> usize {
    let raw_limit = 2 * Heightmaps::raw_len(MAX_HEIGHTMAP_SIDE);
    2 * u32_at(message, 16).min(raw_limit)
}

/// Offset of the first item of a batch.
const BATCH_ITEMS_AT: usize = 4 + 2 + 4 + 8 + 1 + 8 + 8 + 4;

/// Heap of the batch's item vector: the count it declares, at most [`MAX_ITEMS`], of items.
fn batch_heap(b: &[u8]) -> usize {
    u32_at(b, BATCH_ITEMS_AT - 4).min(MAX_ITEMS) * std::mem::size_of::<BatchItem>()
}

/// Heap of a priority update: the pairs it declares, at most [`MAX_ITEMS`].
fn priority_heap(b: &[u8]) -> usize {
    u32_at(b, 6).min(MAX_ITEMS) * 16
}

/// Heap of a snapshot decode: every message copied out once (at most the input), the item
/// vector (an item takes at least 20 + 24 bytes of input; vectors grow to twice their
/// length), the re-signed copy of the input, and the round trip's re-encoding.
fn snapshot_heap(b: &[u8]) -> usize {
    let item = std::mem::size_of::<<opg_replay::snapshot::RestoredItems as IntoIterator>::Item>();
    4 * b.len() + 2 * (b.len() / 44 + 4) * item
}

// ---------------------------------------------------------------------------------------------
// Checksum fix-ups.

/// Recomputes a wire message's CRC-32 over what follows its header.
pub fn resign_wire(m: &mut [u8]) {
    if m.len() >= wire::HEADER_LEN {
        let crc = crc32fast::hash(&m[wire::HEADER_LEN..]);
        m[20..24].copy_from_slice(&crc.to_le_bytes());
    }
}

#[cfg(feature = "full")]
/// Re-signs each item message of a batch where the item lengths lead.
fn resign_batch_items(b: &mut [u8]) {
    let mut at = BATCH_ITEMS_AT;
    for _ in 0..u32_at(b, BATCH_ITEMS_AT - 4).min(MAX_ITEMS) {
        let len = u32_at(b, at + 20);
        let start = at + 24;
        let Some(end) = start.checked_add(len).filter(|&e| e <= b.len()) else {
            return;
        };
        resign_wire(&mut b[start..end]);
        at = end;
    }
}

// ---------------------------------------------------------------------------------------------
// The targets.

fn wire_meta(b: &[u8]) -> bool {
    wire::decode_meta(b).is_ok()
}

fn wire_transition(b: &[u8]) -> bool {
    let mut m = b.to_vec();
    resign_wire(&mut m);
    match wire::decode_transition(&m) {
        Ok(t) => {
            let (_, meta) = wire::decode_meta(&m).expect("a decoded message's metadata decodes");
            assert!(meta == t.meta, "decode_meta and decode_transition agree");
            true
        }
        Err(_) => false,
    }
}

fn sample_request(b: &[u8]) -> bool {
    match SampleRequest::decode(b) {
        Ok(q) => {
            assert!(q.encode() == b, "a request re-encodes to its bytes");
            true
        }
        Err(_) => false,
    }
}

fn batch(b: &[u8]) -> bool {
    match Batch::decode(b) {
        Ok(batch) => {
            let mut out = Vec::new();
            opg_ipc::replay_protocol::encode_batch(
                &mut out,
                batch.sampler_id,
                batch.request_id,
                batch.status,
                batch.counts,
                batch
                    .items
                    .iter()
                    .map(|i| (i.key, i.probability, i.weight, i.message.as_slice())),
            );
            assert!(out == b, "a batch re-encodes to its bytes");
            true
        }
        Err(_) => false,
    }
}

fn priority_update(b: &[u8]) -> bool {
    match PriorityUpdate::decode(b) {
        Ok(p) => {
            assert!(p.encode() == b, "a priority update re-encodes to its bytes");
            true
        }
        Err(_) => false,
    }
}

/// Re-signs a weights message: the payload CRC sits at bytes 34..38, over what follows.
fn resign_weights(m: &mut [u8]) {
    let header = opg_ipc::learner_protocol::WEIGHTS_HEADER_LEN;
    if m.len() >= header {
        let crc = crc32fast::hash(&m[header..]);
        m[header - 4..header].copy_from_slice(&crc.to_le_bytes());
    }
}

fn weights(b: &[u8]) -> bool {
    let mut m = b.to_vec();
    resign_weights(&mut m);
    let Ok(message) = WeightsMessage::decode(&m) else {
        return false;
    };
    assert!(
        message.encode() == m,
        "a weights message re-encodes to its bytes"
    );
    load_weights(message.safetensors)
}

#[cfg(feature = "full")]
fn load_weights(safetensors: &[u8]) -> bool {
    full::POLICY.with(|p| p.load_safetensors(safetensors, "fuzz").is_ok())
}

#[cfg(not(feature = "full"))]
fn load_weights(_: &[u8]) -> bool {
    true
}

fn control(b: &[u8]) -> bool {
    match ControlRecord::decode(b) {
        Ok(c) => {
            assert!(c.encode() == b, "a control record re-encodes to its bytes");
            true
        }
        Err(_) => false,
    }
}

fn action_report(b: &[u8]) -> bool {
    match ActionReport::decode(b) {
        Ok(a) => {
            assert!(a.encode() == b, "an action report re-encodes to its bytes");
            true
        }
        Err(_) => false,
    }
}

/// Re-signs a snapshot: each item's message where the item lengths lead, then the whole.
fn resign_snapshot(s: &mut [u8]) {
    const HEADER: usize = 32;
    if s.len() < HEADER + 4 {
        return;
    }
    let body = s.len() - 4;
    let mut at = HEADER;
    while at + 20 <= body {
        let len = u32_at(s, at + 16);
        let start = at + 20;
        let Some(end) = start.checked_add(len).filter(|&e| e <= body) else {
            break;
        };
        resign_wire(&mut s[start..end]);
        at = end;
    }
    let crc = crc32fast::hash(&s[..body]);
    s[body..].copy_from_slice(&crc.to_le_bytes());
}

fn snapshot(b: &[u8]) -> bool {
    let mut s = b.to_vec();
    resign_snapshot(&mut s);
    match opg_replay::snapshot::decode(&s) {
        Ok((counts, items)) => {
            assert!(counts.items == items.len() as u64, "the item count holds");
            // Re-encoded, it decodes to the same (the reserved header field is not kept).
            let again: opg_replay::snapshot::SnapshotItems = items
                .iter()
                .map(|(k, p, _, m)| (*k, *p, m.clone()))
                .collect();
            let bytes = opg_replay::snapshot::encode(&again, counts.inserts, counts.samples);
            let back = opg_replay::snapshot::decode(&bytes);
            assert!(
                bytes.len() == s.len() && back == Ok((counts, items)),
                "a snapshot re-encodes to what it decoded to"
            );
            true
        }
        Err(_) => false,
    }
}

fn config(b: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(b) else {
        return false;
    };
    let Ok(c) = opg_common::config::Config::from_toml_str(text, "fuzz") else {
        return false;
    };
    // What `--print-config` shows and a run directory keeps must read back as the same.
    let printed = c.to_toml_string();
    let again = opg_common::config::Config::from_toml_str(&printed, "printed")
        .unwrap_or_else(|e| panic!("a printed config does not read back: {e}"));
    assert!(
        again.to_toml_string() == printed,
        "a printed config reads back as itself"
    );
    true
}

/// The targets that link libtorch or the simulator.
#[cfg(feature = "full")]
pub(crate) mod full {
    use super::*;
    use opg_amodal::dataset::{decode_scene, Manifest, SceneEntry};
    use opg_common::action::ActionSpace;
    use opg_common::config::{NetworkConfig, WorkspaceConfig};
    use opg_policy::Policy;

    /// The network the weights target loads into: the light trunk at the smallest widths, so a
    /// whole parameter file is a few kilobytes.
    pub(crate) fn tiny_network() -> NetworkConfig {
        NetworkConfig {
            light_channels: [2, 2, 2, 2],
            head_channels: 2,
            coordinator_hidden: 2,
            ..NetworkConfig::default()
        }
    }

    /// The action space of [`tiny_network`].
    pub(crate) const TINY_SPACE: ActionSpace = ActionSpace {
        side: 16,
        rotations: 16,
    };

    /// The targets that link libtorch or the simulator.
    pub const TARGETS: &[Target] = &[
        Target {
            name: "learner-batch",
            decoder:
                "Batch::decode, then opg_learner::trainer::decode_batch (learner), items re-signed",
            run: learner_batch,
            bound: |b| SLACK + 2 * b.len() + batch_heap(b) + learner_batch_heap(b),
            seeds: seeds::batches,
            grammar: PROTOCOL_GRAMMAR,
            max_len: 1 << 17,
        },
        Target {
            name: "safetensors",
            decoder: "opg_policy::params::from_safetensors + tensors_by_name (checkpoint files)",
            run: safetensors,
            bound: |b| SLACK + SAFETENSORS_PER_BYTE * b.len(),
            seeds: seeds::safetensors,
            grammar: WEIGHTS_GRAMMAR,
            max_len: 1 << 18,
        },
        Target {
            name: "checkpoint-state",
            decoder: "opg_policy::checkpoint::parse_state (state.json of a checkpoint)",
            run: checkpoint_state,
            bound: |b| SLACK + JSON_PER_BYTE * b.len(),
            seeds: seeds::checkpoint_states,
            grammar: JSON_GRAMMAR,
            max_len: 1 << 16,
        },
        Target {
            name: "amodal-manifest",
            decoder: "opg_amodal::dataset::Manifest::parse (manifest.json)",
            run: amodal_manifest,
            bound: |b| SLACK + JSON_PER_BYTE * b.len(),
            seeds: seeds::amodal_manifests,
            grammar: JSON_GRAMMAR,
            max_len: 1 << 16,
        },
        Target {
            name: "amodal-scene",
            decoder: "opg_amodal::dataset::decode_scene (scene files), size and CRC from the input",
            run: amodal_scene,
            bound: |b| SLACK + b.len() + scene_heap(),
            seeds: seeds::amodal_scenes,
            grammar: SCENE_GRAMMAR,
            max_len: 1 << 16,
        },
        Target {
            name: "case-file",
            decoder: "opg_sim::parse_case (test-case files, opg-eval's cases:DIR)",
            run: case_file,
            bound: |b| SLACK + CASE_PER_BYTE * b.len(),
            seeds: seeds::case_files,
            grammar: CASE_GRAMMAR,
            max_len: 1 << 16,
        },
    ];

    thread_local! {
        pub(crate) static POLICY: Policy =
            Policy::new(&tiny_network(), TINY_SPACE, tch::Device::Cpu);
    }

    /// Heap of the learner's decode on top of the batch's: per item declared, a training item,
    /// a rejection (key, reason) and its message; per item present, its transition's heap.
    pub(crate) fn learner_batch_heap(b: &[u8]) -> usize {
        let per_item = std::mem::size_of::<opg_learner::trainer::TrainingItem>() + 32 + 512;
        let mut heap = u32_at(b, BATCH_ITEMS_AT - 4).min(MAX_ITEMS) * per_item;
        let mut at = BATCH_ITEMS_AT;
        for _ in 0..u32_at(b, BATCH_ITEMS_AT - 4).min(MAX_ITEMS) {
            let start = at + 24;
            let Some(end) = start
                .checked_add(u32_at(b, at + 20))
                .filter(|&e| e <= b.len())
            else {
                break;
            };
            heap += wire_heap(&b[start..end]);
            at = end;
        }
        heap
    }

    pub(crate) fn learner_batch(b: &[u8]) -> bool {
        let mut m = b.to_vec();
        resign_batch_items(&mut m);
        let Ok(batch) = Batch::decode(&m) else {
            return false;
        };
        let (items, rejected) = opg_learner::trainer::decode_batch(
            &batch,
            TINY_SPACE.side as i64,
            TINY_SPACE.rotations as i64,
        );
        assert!(
            items.len() + rejected.len() == batch.items.len(),
            "every item is decoded or rejected"
        );
        !items.is_empty()
    }

    pub(crate) fn safetensors(b: &[u8]) -> bool {
        match opg_policy::params::from_safetensors(b, "fuzz") {
            Ok(file) => opg_policy::params::tensors_by_name(&file, "fuzz").is_ok(),
            Err(_) => false,
        }
    }

    pub(crate) fn checkpoint_state(b: &[u8]) -> bool {
        match opg_policy::checkpoint::parse_state(b) {
            Ok(state) => {
                let text = serde_json::to_vec(&state).expect("a state serialises");
                let again = opg_policy::checkpoint::parse_state(&text)
                    .unwrap_or_else(|e| panic!("a written state does not read back: {e}"));
                assert!(
                    serde_json::to_vec(&again).expect("serialises") == text,
                    "a written state reads back as itself"
                );
                true
            }
            Err(_) => false,
        }
    }

    pub(crate) fn amodal_manifest(b: &[u8]) -> bool {
        let Ok(text) = std::str::from_utf8(b) else {
            return false;
        };
        match Manifest::parse(text) {
            Ok(m) => {
                let again = serde_json::to_string(&m).expect("a manifest serialises");
                let back = Manifest::parse(&again)
                    .unwrap_or_else(|e| panic!("a written manifest does not read back: {e}"));
                assert!(
                    serde_json::to_string(&back).expect("serialises") == again,
                    "a written manifest reads back as itself"
                );
                true
            }
            Err(_) => false,
        }
    }

    /// The dataset the scene target decodes against: 16 × 12 frames.
    pub(crate) const SCENE_FRAME: (u32, u32) = (16, 12);

    /// The manifest entry the scene target decodes against (size and CRC come from the input).
    pub(crate) fn scene_entry() -> SceneEntry {
        SceneEntry {
            file: opg_amodal::dataset::scene_file_name(0),
            seed: 1,
            palette: "vpg".into(),
            objects: 4,
            bytes: 0,
            crc32: 0,
            targets: seeds::scene_targets(),
        }
    }

    /// Heap of a scene decode: the decompression buffer the entry and frame allow (the
    /// decoder's limit), the record's vectors (at most twice what fills that buffer, vectors
    /// growing by doubling), up to 1 MiB that serde preallocates for each of the two vectors
    /// being filled at once (a record's list and a mask), and the masks unpacked by the check.
    pub(crate) fn scene_heap() -> usize {
        let (w, h) = SCENE_FRAME;
        let n = (w * h) as usize;
        let targets = seeds::scene_targets().len();
        let limit = 5 * n + targets * (2 * n.div_ceil(8) + 64) + 4096;
        3 * limit + (2 << 20) + 2 * n + 4096
    }

    pub(crate) fn amodal_scene(b: &[u8]) -> bool {
        let entry = SceneEntry {
            bytes: b.len() as u64,
            crc32: crc32fast::hash(b),
            ..scene_entry()
        };
        let (w, h) = SCENE_FRAME;
        decode_scene(b, &entry, w, h).is_ok()
    }

    pub(crate) fn case_file(b: &[u8]) -> bool {
        let Ok(text) = std::str::from_utf8(b) else {
            return false;
        };
        thread_local! {
            static WORKSPACE: WorkspaceConfig = WorkspaceConfig::default();
        }
        WORKSPACE.with(|ws| opg_sim::parse_case("fuzz.txt", text, ws).is_ok())
    }
}
