//! Seed inputs: real messages and files made by the project's own encoders (the wire codec,
//! the protocol encoders, the snapshot encoder, a policy's safetensors, the amodal scene
//! encoder, serde for the JSON files), the configs and case files the repository ships, and
//! the case files in `../shared/data/` beside the clone where there is one. Each binary seed
//! lists its header, length and count fields, for the structured mutations.
//!
//! Compressed payloads also come as zstd frames of raw (stored) blocks holding the same bytes,
//! so that mutations land on the decompressed layout rather than only on the entropy coder.

use std::path::{Path, PathBuf};

use opg_common::action::Primitive;
use opg_common::schedule::{Stage, TargetSelection};
use opg_ipc::learner_protocol::{ActionReport, ControlRecord, WeightsMessage};
use opg_ipc::replay_protocol::{encode_batch, BatchStatus, PriorityUpdate, SampleRequest};
use opg_ipc::wire::{self, fixtures};

use crate::mutate::{Field, Seed};

fn f(at: usize, width: u8) -> Field {
    Field { at, width }
}

/// The repository this crate sits in.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the crate sits in the workspace")
        .to_path_buf()
}

/// A zstd frame holding `raw` in stored blocks (RFC 8878 §3.1.1: single segment, 4-byte
/// content size, raw blocks of at most 128 KiB).
pub fn stored_zstd(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0x28, 0xb5, 0x2f, 0xfd, 0xa0];
    out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
    let mut chunks: Vec<&[u8]> = raw.chunks(128 << 10).collect();
    if chunks.is_empty() {
        chunks.push(&[]);
    }
    let last = chunks.len() - 1;
    for (i, chunk) in chunks.into_iter().enumerate() {
        let header = (chunk.len() as u32) << 3 | (i == last) as u32;
        out.extend_from_slice(&header.to_le_bytes()[..3]);
        out.extend_from_slice(chunk);
    }
    out
}

/// The fields of a wire message's header starting at `at`.
fn wire_fields(at: usize) -> Vec<Field> {
    [(4, 2), (6, 2), (8, 4), (12, 4), (16, 4), (20, 4)]
        .into_iter()
        .map(|(o, w)| f(at + o, w))
        .collect()
}

/// Encoded transitions: small sides, terminal and not, demonstrations and not.
fn wire_messages() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for (side, seed, terminal) in [(4, 0, false), (8, 1, true), (8, 11, false), (16, 2, false)] {
        let t = fixtures::transition(side, seed, terminal);
        let m = wire::encode_transition(&t).expect("a fixture encodes");
        out.push(with_stored_heightmaps(&m));
        out.push(m);
    }
    out
}

/// The same message with its heightmaps in a stored zstd frame, re-signed.
fn with_stored_heightmaps(m: &[u8]) -> Vec<u8> {
    let meta_len = u32::from_le_bytes(m[8..12].try_into().expect("4")) as usize;
    let raw_len = u32::from_le_bytes(m[16..20].try_into().expect("4")) as usize;
    let blob = &m[wire::HEADER_LEN + meta_len..];
    let raw = zstd::bulk::decompress(blob, raw_len).expect("a fixture decompresses");
    let stored = stored_zstd(&raw);
    let mut out = m[..wire::HEADER_LEN + meta_len].to_vec();
    out[12..16].copy_from_slice(&(stored.len() as u32).to_le_bytes());
    out.extend_from_slice(&stored);
    crate::targets::resign_wire(&mut out);
    out
}

/// Transition wire records.
pub fn wire() -> Vec<Seed> {
    wire_messages()
        .into_iter()
        .map(|bytes| Seed {
            bytes,
            fields: wire_fields(0),
        })
        .collect()
}

/// Sample requests.
pub fn sample_requests() -> Vec<Seed> {
    let fields = vec![f(4, 2), f(6, 4), f(10, 8), f(18, 4), f(22, 1), f(23, 4)];
    [None, Some(Primitive::Push), Some(Primitive::Grasp)]
        .into_iter()
        .enumerate()
        .map(|(i, primitive)| Seed {
            bytes: SampleRequest {
                sampler_id: i as u32,
                request_id: 40 + i as u64,
                batch_size: 16 << i,
                primitive,
                timeout_ms: 500,
            }
            .encode(),
            fields: fields.clone(),
        })
        .collect()
}

/// Batches of the wire seeds (and refusals with no items).
pub fn batches() -> Vec<Seed> {
    let messages = wire_messages();
    let mut seeds = Vec::new();
    for (status, items) in [
        (BatchStatus::Ok, &messages[..]),
        (BatchStatus::Ok, &messages[..2]),
        (BatchStatus::Ok, &messages[5..6]),
        (BatchStatus::NotEnoughData, &messages[..0]),
        (BatchStatus::RateLimited, &messages[..0]),
        (BatchStatus::Empty, &messages[..0]),
    ] {
        let mut bytes = Vec::new();
        encode_batch(
            &mut bytes,
            1,
            7,
            status,
            opg_ipc::replay_protocol::ReplayCounts {
                inserts: 900,
                samples: 3600,
            },
            items
                .iter()
                .enumerate()
                .map(|(k, m)| (k as u64 + 100, 0.25, 0.75, m.as_slice())),
        );
        let mut fields = vec![
            f(4, 2),
            f(6, 4),
            f(10, 8),
            f(18, 1),
            f(19, 8),
            f(27, 8),
            f(35, 4),
        ];
        let mut at = 39;
        for m in items {
            fields.extend([f(at, 8), f(at + 8, 8), f(at + 16, 4), f(at + 20, 4)]);
            fields.extend(wire_fields(at + 24));
            at += 24 + m.len();
        }
        seeds.push(Seed { bytes, fields });
    }
    seeds
}

/// Priority updates.
pub fn priority_updates() -> Vec<Seed> {
    [0usize, 1, 5]
        .into_iter()
        .map(|n| {
            let updates: Vec<(u64, f64)> = (0..n).map(|k| (k as u64 * 3, 0.5 + k as f64)).collect();
            let mut fields = vec![f(4, 2), f(6, 4)];
            fields.extend((0..n).flat_map(|k| [f(10 + 16 * k, 8), f(18 + 16 * k, 8)]));
            Seed {
                bytes: PriorityUpdate { updates }.encode(),
                fields,
            }
        })
        .collect()
}

/// Control records.
pub fn controls() -> Vec<Seed> {
    let fields = [
        (4, 2),
        (6, 8),
        (14, 8),
        (22, 8),
        (30, 1),
        (31, 4),
        (35, 4),
        (39, 4),
        (43, 1),
        (44, 4),
        (48, 1),
        (49, 8),
        (57, 8),
    ]
    .into_iter()
    .map(|(a, w)| f(a, w))
    .collect::<Vec<_>>();
    [
        (Stage::EpsilonGreedy, TargetSelection::Random, false),
        (Stage::Coordinator, TargetSelection::MostOccluded, true),
    ]
    .into_iter()
    .map(|(stage, target_selection, coordinator_ready)| Seed {
        bytes: ControlRecord {
            global_iteration: 3001,
            updates: 77,
            weights_version: 8,
            stage,
            epsilon: 0.3,
            target_candidates: 7,
            obstacles: 13,
            target_selection,
            t_g: 0.61,
            coordinator_ready,
            replay: opg_ipc::replay_protocol::ReplayCounts {
                inserts: 2990,
                samples: 47_000,
            },
        }
        .encode(),
        fields: fields.clone(),
    })
    .collect()
}

/// Action reports.
pub fn action_reports() -> Vec<Seed> {
    let fields = vec![f(4, 2), f(6, 4), f(10, 8), f(18, 8), f(26, 1), f(27, 4)];
    [Primitive::Push, Primitive::Grasp]
        .into_iter()
        .map(|primitive| Seed {
            bytes: ActionReport {
                actor_id: 2,
                incarnation: 0xdead_beef,
                sequence: 9,
                primitive,
                next_best_grasp_q: 0.4,
            }
            .encode(),
            fields: fields.clone(),
        })
        .collect()
}

/// Snapshots of the wire seeds.
pub fn snapshots() -> Vec<Seed> {
    let messages = wire_messages();
    [0usize, 1, 3, messages.len()]
        .into_iter()
        .map(|n| {
            let items: opg_replay::snapshot::SnapshotItems = messages[..n]
                .iter()
                .enumerate()
                .map(|(k, m)| (500 + k as u64, 1.0 + k as f64, m.as_slice().into()))
                .collect();
            let mut fields = vec![f(4, 2), f(6, 2), f(8, 8), f(16, 8), f(24, 8)];
            let mut at = 32;
            for (_, _, m) in &items {
                fields.extend([f(at, 8), f(at + 8, 8), f(at + 16, 4)]);
                fields.extend(wire_fields(at + 20));
                at += 20 + m.len();
            }
            Seed {
                bytes: opg_replay::snapshot::encode(&items, n as u64 + 2, 9),
                fields,
            }
        })
        .collect()
}

/// Configs: the shipped profiles, the embedded default, and small partial documents.
pub fn configs() -> Vec<Seed> {
    let mut seeds: Vec<Seed> = text_files(&repo_root().join("configs"), "toml");
    seeds.push(Seed::raw(
        opg_common::config::DEFAULT_CONFIG_TOML.as_bytes().to_vec(),
    ));
    for text in [
        "",
        "[run]\nseed = 7\n",
        "[sim]\nrotations = 8\n",
        "[sim.workspace]\nx = [-0.724, -0.276]\n",
        "[[schedule.curriculum]]\n",
    ] {
        seeds.push(Seed::raw(text.as_bytes().to_vec()));
    }
    seeds
}

/// The `*.{ext}` files of `dir`, sorted by name (none when it is missing).
fn text_files(dir: &Path, ext: &str) -> Vec<Seed> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == ext))
        .collect();
    paths.sort();
    paths
        .iter()
        .filter_map(|p| std::fs::read(p).ok())
        .map(Seed::raw)
        .collect()
}

/// Weights messages around the tiny policy's parameters (and a mismatched network's).
#[cfg(feature = "full")]
pub fn weights() -> Vec<Seed> {
    safetensors()
        .into_iter()
        .enumerate()
        .map(|(k, st)| {
            let bytes = WeightsMessage {
                version: 3 + k as u64,
                updates: 30,
                global_iteration: 900,
                safetensors: &st.bytes,
            }
            .encode();
            let mut fields = vec![f(4, 2), f(6, 8), f(14, 8), f(22, 8), f(30, 4), f(34, 4)];
            fields.extend(st.fields.iter().map(|x| f(x.at + 38, x.width)));
            Seed { bytes, fields }
        })
        .collect()
}

/// Weights messages around small opaque payloads (the AFL++ build has no policy to load).
#[cfg(not(feature = "full"))]
pub fn weights() -> Vec<Seed> {
    [&b""[..], b"{}", &[7u8; 100]]
        .into_iter()
        .map(|p| Seed {
            bytes: WeightsMessage {
                version: 1,
                updates: 2,
                global_iteration: 3,
                safetensors: p,
            }
            .encode(),
            fields: vec![f(4, 2), f(6, 8), f(14, 8), f(22, 8), f(30, 4), f(34, 4)],
        })
        .collect()
}

/// Parameter files: the tiny policy's, and one of a slightly wider network (which the tiny
/// policy refuses by its architecture).
#[cfg(feature = "full")]
pub fn safetensors() -> Vec<Seed> {
    use crate::targets::full::{tiny_network, TINY_SPACE};
    let wider = opg_common::config::NetworkConfig {
        light_channels: [2, 2, 4, 4],
        ..tiny_network()
    };
    let mut out: Vec<Vec<u8>> = Vec::new();
    crate::targets::full::POLICY.with(|p| out.push(p.to_safetensors().expect("serialises")));
    let other = opg_policy::Policy::new(&wider, TINY_SPACE, tch::Device::Cpu);
    out.push(other.to_safetensors().expect("serialises"));
    out.into_iter()
        .map(|bytes| Seed {
            bytes,
            fields: vec![f(0, 8)],
        })
        .collect()
}

/// `state.json` files: the shipped models' and one written here.
#[cfg(feature = "full")]
pub fn checkpoint_states() -> Vec<Seed> {
    use opg_policy::checkpoint::{ActorCursor, CheckpointState, FileRecord, CHECKPOINT_FORMAT};
    let mut seeds = Vec::new();
    let models = repo_root().join("models");
    for model in std::fs::read_dir(&models).into_iter().flatten().flatten() {
        let checkpoints = model.path().join("learner").join("checkpoints");
        for ckpt in std::fs::read_dir(&checkpoints)
            .into_iter()
            .flatten()
            .flatten()
        {
            if let Ok(bytes) = std::fs::read(ckpt.path().join("state.json")) {
                seeds.push((ckpt.path(), bytes));
            }
        }
    }
    seeds.sort();
    let mut seeds: Vec<Seed> = seeds.into_iter().map(|(_, b)| Seed::raw(b)).collect();
    if let Some(shipped) = seeds.first() {
        // The shipped file names the real architecture; one written here adds actors and files.
        let mut state: CheckpointState =
            opg_policy::checkpoint::parse_state(&shipped.bytes).expect("a shipped state parses");
        state.format = CHECKPOINT_FORMAT;
        state.actors.insert(
            3,
            ActorCursor {
                incarnation: 11,
                sequence: 12,
            },
        );
        state.files.insert(
            "policy.safetensors".into(),
            FileRecord {
                bytes: 1234,
                crc32: 99,
            },
        );
        seeds.push(Seed::raw(
            serde_json::to_vec_pretty(&state).expect("serialises"),
        ));
    }
    seeds
}

/// The targets of the scene target's manifest entry: (object, occlusion).
#[cfg(feature = "full")]
pub fn scene_targets() -> Vec<opg_amodal::dataset::TargetEntry> {
    [(3u16, 0.25f32), (7, 0.5)]
        .into_iter()
        .map(|(object, occlusion)| opg_amodal::dataset::TargetEntry {
            object,
            occlusion,
            visible_pixels: 10,
            amodal_pixels: 20,
        })
        .collect()
}

/// A scene record matching [`scene_targets`], or with `targets` of them.
#[cfg(feature = "full")]
fn scene_record(targets: usize) -> opg_amodal::dataset::SceneRecord {
    use opg_amodal::dataset::{pack_bits, SceneRecord, TargetRecord};
    let (w, h) = crate::targets::full::SCENE_FRAME;
    let n = (w * h) as usize;
    let entries = scene_targets();
    SceneRecord {
        width: w,
        height: h,
        rgb: (0..3 * n).map(|i| (i * 7) as u8).collect(),
        depth: (0..n).map(|i| 5000 + i as u16).collect(),
        targets: (0..targets)
            .map(|k| {
                let e = entries[k % entries.len()];
                let amodal: Vec<bool> = (0..n).map(|i| (i + k) % 5 < 3).collect();
                let visible: Vec<bool> = amodal
                    .iter()
                    .enumerate()
                    .map(|(i, &a)| a && i % 2 == 0)
                    .collect();
                TargetRecord {
                    object: e.object,
                    occlusion: e.occlusion,
                    visible: pack_bits(&visible),
                    amodal: pack_bits(&amodal),
                }
            })
            .collect(),
    }
}

/// Scene files: the project's encoding, and the same record in a stored zstd frame with the
/// record's length fields listed.
#[cfg(feature = "full")]
pub fn amodal_scenes() -> Vec<Seed> {
    let mut seeds = Vec::new();
    for targets in [2, 0, 1, 3] {
        let record = scene_record(targets);
        seeds.push(Seed::raw(
            opg_amodal::dataset::encode_scene(&record).expect("a scene encodes"),
        ));
        // The dataset's bincode layout: fixed-width integers, u64 lengths.
        let raw = bincode::serde::encode_to_vec(
            &record,
            bincode::config::standard().with_fixed_int_encoding(),
        )
        .expect("a scene record encodes");
        let n = record.rgb.len() / 3;
        let at = 12; // frame header (9) and the one block's header (3)
        let mut fields = vec![f(5, 4), f(9, 3), f(at, 4), f(at + 4, 4), f(at + 8, 8)];
        let depth = at + 16 + 3 * n;
        fields.push(f(depth, 8));
        let list = depth + 8 + 2 * n;
        fields.push(f(list, 8));
        let mut t = list + 8;
        for r in &record.targets {
            fields.extend([f(t, 2), f(t + 2, 4), f(t + 6, 8)]);
            let amodal = t + 14 + r.visible.len();
            fields.push(f(amodal, 8));
            t = amodal + 8 + r.amodal.len();
        }
        seeds.push(Seed {
            bytes: stored_zstd(&raw),
            fields,
        });
    }
    seeds
}

/// Manifests: a dataset of a few scenes, as serde writes it, pretty and compact.
#[cfg(feature = "full")]
pub fn amodal_manifests() -> Vec<Seed> {
    use opg_amodal::dataset::{scene_file_name, Manifest, SceneEntry, DEPTH_UNIT_M, FORMAT};
    let (width, height) = crate::targets::full::SCENE_FRAME;
    let manifest = |scenes: usize| Manifest {
        format: FORMAT,
        seed: 42,
        objects: [4, 12],
        max_occlusion: 0.9,
        width,
        height,
        depth_unit_m: DEPTH_UNIT_M,
        scenes: (0..scenes)
            .map(|i| SceneEntry {
                file: scene_file_name(i),
                seed: 1000 + i as u64,
                palette: if i % 2 == 0 { "vpg" } else { "gti" }.into(),
                objects: 4 + i as u32,
                bytes: 3000 + i as u64,
                crc32: 0xdead_0000 + i as u32,
                targets: scene_targets(),
            })
            .collect(),
    };
    vec![
        Seed::raw(serde_json::to_vec_pretty(&manifest(3)).expect("serialises")),
        Seed::raw(serde_json::to_vec(&manifest(1)).expect("serialises")),
        Seed::raw(serde_json::to_vec(&manifest(0)).expect("serialises")),
    ]
}

/// Case files: the repository's VPG and GTI files, and those in `../shared/data/`.
#[cfg(feature = "full")]
pub fn case_files() -> Vec<Seed> {
    let root = repo_root();
    let mut dirs = vec![
        root.join("data/vpg/test-cases"),
        root.join("data/gti/preset"),
    ];
    let shared = root.join("../shared/data");
    for sub in std::fs::read_dir(&shared).into_iter().flatten().flatten() {
        for d in std::fs::read_dir(sub.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            dirs.push(d.path());
        }
    }
    dirs.sort();
    let mut seeds: Vec<Seed> = dirs.iter().flat_map(|d| text_files(d, "txt")).collect();
    seeds.push(Seed::raw(
        b"# comment\n\nblock 4.obj -0.5 0 0.025 0 0 0\nred 8.obj -0.55 0 0.025 0 0 0\n".to_vec(),
    ));
    seeds
}

/// Bridge data batches: empty, one of each item kind, and real transitions.
pub fn bridge_data() -> Vec<Seed> {
    use opg_ipc::bridge_protocol::{BatchNumber, DataBatchBuilder, ItemKind};
    let header = vec![f(4, 2), f(6, 8), f(14, 8), f(22, 8), f(30, 8), f(38, 4)];
    let number = BatchNumber {
        epoch: 0x0123_4567_89ab_cdef,
        seq: 12,
        first_unacked: 10,
    };
    let report = ActionReport {
        actor_id: (1 << 16) | 2,
        incarnation: 7,
        sequence: 3,
        primitive: Primitive::Grasp,
        next_best_grasp_q: 0.5,
    }
    .encode();
    let transition = wire::encode_transition(&fixtures::transition(16, 3, false)).unwrap();
    let mut seeds = Vec::new();
    for items in [
        vec![],
        vec![(ItemKind::ActionReport, report.clone())],
        vec![
            (ItemKind::ActionReport, report),
            (ItemKind::Transition, transition),
        ],
    ] {
        let mut b = DataBatchBuilder::new();
        let mut fields = header.clone();
        let mut at = opg_ipc::bridge_protocol::DATA_HEADER_LEN;
        for (kind, bytes) in &items {
            fields.push(f(at, 1));
            fields.push(f(at + 1, 4));
            at += 5 + bytes.len();
            b.push(*kind, bytes);
        }
        seeds.push(Seed {
            bytes: b.finish(number, 41),
            fields,
        });
    }
    seeds
}

/// Credit, join requests and replies, weights announcements.
pub fn bridge_small() -> Vec<Seed> {
    use opg_ipc::bridge_protocol::{Credit, JoinReply, JoinRequest, WeightsAnnounce};
    let versioned = |rest: &[(usize, u8)]| {
        let mut v = vec![f(4, 2)];
        v.extend(rest.iter().map(|&(a, w)| f(a, w)));
        v
    };
    vec![
        Seed {
            bytes: Credit {
                epoch: 5,
                delivered: 10,
                granted: 18,
            }
            .encode(),
            fields: versioned(&[(6, 8), (14, 8), (22, 8)]),
        },
        Seed {
            bytes: JoinRequest {
                host: "node-1".into(),
                config_fingerprint: 0xfeed,
                actors: 4,
            }
            .encode(),
            fields: versioned(&[(6, 4), (16, 8), (24, 4)]),
        },
        Seed {
            bytes: JoinReply::Accepted { host_index: 3 }.encode(),
            fields: versioned(&[(6, 1), (7, 2)]),
        },
        Seed {
            bytes: JoinReply::Refused {
                reason: "another configuration".into(),
            }
            .encode(),
            fields: versioned(&[(6, 1), (7, 4)]),
        },
        Seed {
            bytes: WeightsAnnounce {
                version: 9,
                bytes: 1 << 20,
            }
            .encode(),
            fields: versioned(&[(6, 8), (14, 8)]),
        },
    ]
}

/// An actor host's metrics.
pub fn bridge_metrics() -> Vec<Seed> {
    let m = opg_ipc::bridge_protocol::HostMetrics {
        host: "h1".into(),
        processes: vec![
            (
                "bridge".into(),
                "# TYPE opg_bridge_up gauge\nopg_bridge_up 1\n".into(),
            ),
            ("actor-0".into(), "opg_actor_actions_total 3\n".into()),
        ],
    };
    vec![Seed {
        bytes: m.encode(),
        fields: vec![f(4, 2), f(6, 4), f(12, 4), f(16, 4)],
    }]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stored_zstd_frame_decompresses_to_its_content() {
        for n in [0usize, 1, 1000, (128 << 10) + 5] {
            let raw: Vec<u8> = (0..n).map(|i| (i * 31) as u8).collect();
            let back = zstd::bulk::decompress(&stored_zstd(&raw), n).unwrap();
            assert_eq!(back, raw, "{n} bytes");
        }
    }

    #[test]
    fn stored_heightmaps_decode_like_the_compressed_ones() {
        let t = fixtures::transition(8, 3, false);
        let m = wire::encode_transition(&t).unwrap();
        assert_eq!(
            wire::decode_transition(&with_stored_heightmaps(&m)).unwrap(),
            t
        );
    }
}
