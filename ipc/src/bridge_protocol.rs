//! The messages between hosts (`opg-bridge`, ARCHITECTURE §8). Zenoh carries them; iceoryx2
//! messages travel inside them unchanged:
//! - **data batch** (actor host → learner host): the host's transitions ([`crate::wire`]) and
//!   action reports, in order, under a sequence number of the sender's incarnation (`epoch`);
//! - **credit** (learner host → actor host): how far the receiver has handed batches on to
//!   replay and the learner, and how far the sender may go;
//! - **join request / reply**: an actor host asks for its host index (its actors' ids are
//!   `host_index << 16 | local id`, so two hosts never collide) and proves it runs the same
//!   configuration;
//! - **weights announce**: the learner host has a new weights version (the weights themselves
//!   are fetched once per host, as a [`crate::learner_protocol::WeightsMessage`]);
//! - **host metrics**: an actor host's processes' Prometheus text, for the learner host's
//!   Prometheus to read through the learner host's bridge.
//!
//! Every layout is little-endian: magic, [`BRIDGE_PROTOCOL_VERSION`], then fields; every
//! count and length is bounded before anything is allocated.

use crate::replay_protocol::{ProtocolError, Reader};

const DATA_MAGIC: [u8; 4] = *b"OPGX";
const CREDIT_MAGIC: [u8; 4] = *b"OPGK";
const JOIN_MAGIC: [u8; 4] = *b"OPGJ";
const JOIN_REPLY_MAGIC: [u8; 4] = *b"OPGY";
const ANNOUNCE_MAGIC: [u8; 4] = *b"OPGV";
const METRICS_MAGIC: [u8; 4] = *b"OPGM";
/// Version of these layouts.
pub const BRIDGE_PROTOCOL_VERSION: u16 = 1;
/// Most items in one data batch.
pub const MAX_BATCH_ITEMS: usize = 1 << 16;
/// Largest item in a data batch, bytes: a transition as [`crate::wire`] bounds it.
pub const MAX_ITEM_BYTES: usize = crate::wire::MAX_BLOB_BYTES + crate::wire::MAX_META_BYTES + 64;
/// Largest data batch, bytes: the configurable limit plus one item beyond it (a batch is sent
/// once it reaches the limit).
pub const MAX_BATCH_BYTES: usize =
    opg_common::config::MAX_BRIDGE_BATCH_BYTES as usize + MAX_ITEM_BYTES + DATA_HEADER_LEN;
/// Longest host name, bytes.
pub const MAX_HOST_NAME: usize = 63;
/// Longest refusal reason, bytes.
pub const MAX_REASON_BYTES: usize = 1024;
/// Largest metrics text, bytes.
pub const MAX_METRICS_BYTES: usize = 4 << 20;
/// Size of a data batch's header, bytes.
pub const DATA_HEADER_LEN: usize = 4 + 2 + 8 + 8 + 8 + 8 + 4;
/// Most actors on one host: the low 16 bits of an actor id.
pub const ACTORS_PER_HOST: u32 = 1 << 16;

/// What a data item is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ItemKind {
    /// A transition, as the actor published it to the host's transitions service.
    Transition,
    /// An action report.
    ActionReport,
}

impl ItemKind {
    fn code(self) -> u8 {
        match self {
            ItemKind::Transition => 1,
            ItemKind::ActionReport => 2,
        }
    }
}

/// One item of a received batch, borrowed from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataItem<'a> {
    /// What it is.
    pub kind: ItemKind,
    /// Its iceoryx2 message bytes.
    pub bytes: &'a [u8],
}

/// A received data batch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataBatch<'a> {
    /// The sender's incarnation: a restarted bridge draws a new one and counts from 0 again.
    pub epoch: u64,
    /// Position of this batch in the epoch, from 0.
    pub seq: u64,
    /// The sender's oldest unacknowledged batch when it sent this one: everything below was
    /// acknowledged, so a receiver that starts afresh (or meets a new epoch) resumes there.
    pub first_unacked: u64,
    /// Weights version the sending host's actors are served (the learner host's policy lag).
    pub weights_version: u64,
    /// The items, in the order the host produced them.
    pub items: Vec<DataItem<'a>>,
}

/// Where a batch stands in its sender's stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchNumber {
    /// The sender's incarnation.
    pub epoch: u64,
    /// The batch's position in it.
    pub seq: u64,
    /// The sender's oldest unacknowledged batch (≤ `seq`).
    pub first_unacked: u64,
}

/// Builds data batches: items are appended straight into the message buffer.
#[derive(Debug, Default)]
pub struct DataBatchBuilder {
    buf: Vec<u8>,
    items: u32,
}

impl DataBatchBuilder {
    /// An empty batch.
    pub fn new() -> Self {
        let mut b = DataBatchBuilder::default();
        b.clear();
        b
    }

    fn clear(&mut self) {
        self.buf.clear();
        self.buf.resize(DATA_HEADER_LEN, 0);
        self.items = 0;
    }

    /// Whether another item of `len` bytes is accepted (count and size limits).
    pub fn accepts(&self, len: usize) -> bool {
        (self.items as usize) < MAX_BATCH_ITEMS
            && len <= MAX_ITEM_BYTES
            && self.buf.len() + 5 + len <= MAX_BATCH_BYTES
    }

    /// Appends an item; false (and nothing appended) when [`Self::accepts`] says no.
    pub fn push(&mut self, kind: ItemKind, bytes: &[u8]) -> bool {
        if !self.accepts(bytes.len()) {
            return false;
        }
        self.buf.push(kind.code());
        self.buf
            .extend_from_slice(&(bytes.len() as u32).to_le_bytes());
        self.buf.extend_from_slice(bytes);
        self.items += 1;
        true
    }

    /// Items so far.
    pub fn len(&self) -> usize {
        self.items as usize
    }

    /// Whether no item was added.
    pub fn is_empty(&self) -> bool {
        self.items == 0
    }

    /// Encoded size so far, bytes.
    pub fn bytes(&self) -> usize {
        self.buf.len()
    }

    /// The finished message, numbered; the builder starts empty again.
    pub fn finish(&mut self, number: BatchNumber, weights_version: u64) -> Vec<u8> {
        let mut header = Vec::with_capacity(DATA_HEADER_LEN);
        header.extend_from_slice(&DATA_MAGIC);
        header.extend_from_slice(&BRIDGE_PROTOCOL_VERSION.to_le_bytes());
        header.extend_from_slice(&number.epoch.to_le_bytes());
        header.extend_from_slice(&number.seq.to_le_bytes());
        header.extend_from_slice(&number.first_unacked.to_le_bytes());
        header.extend_from_slice(&weights_version.to_le_bytes());
        header.extend_from_slice(&self.items.to_le_bytes());
        self.buf[..DATA_HEADER_LEN].copy_from_slice(&header);
        let out = std::mem::take(&mut self.buf);
        self.clear();
        out
    }
}

/// Where a data batch's header holds `first_unacked`.
const FIRST_UNACKED_AT: usize = 4 + 2 + 8 + 8;

/// Rewrites the `first_unacked` of an encoded data batch (a resend tells where the sender
/// stands now). Bytes too short to be a batch are left alone.
pub fn set_first_unacked(batch: &mut [u8], first_unacked: u64) {
    if let Some(field) = batch.get_mut(FIRST_UNACKED_AT..FIRST_UNACKED_AT + 8) {
        field.copy_from_slice(&first_unacked.to_le_bytes());
    }
}

impl<'a> DataBatch<'a> {
    /// Decodes and checks a batch.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(bytes, "bridge data", DATA_MAGIC, BRIDGE_PROTOCOL_VERSION)?;
        if bytes.len() > MAX_BATCH_BYTES {
            return Err(r.err(&format!(
                "{} bytes is more than {MAX_BATCH_BYTES}",
                bytes.len()
            )));
        }
        let epoch = r.u64()?;
        let seq = r.u64()?;
        let first_unacked = r.u64()?;
        if first_unacked > seq {
            return Err(r.err(&format!(
                "oldest unacknowledged batch {first_unacked} is after this one, {seq}"
            )));
        }
        let weights_version = r.u64()?;
        let n = r.u32()? as usize;
        if n > MAX_BATCH_ITEMS {
            return Err(r.err(&format!("{n} items is more than {MAX_BATCH_ITEMS}")));
        }
        // Each item takes at least 5 bytes: a count beyond that is a lie, refused before the
        // list is allocated.
        if n > r.remaining() / 5 {
            return Err(r.err(&format!("{n} items cannot fit in {} bytes", r.remaining())));
        }
        let mut items = Vec::with_capacity(n);
        for i in 0..n {
            let kind = match r.u8()? {
                1 => ItemKind::Transition,
                2 => ItemKind::ActionReport,
                other => return Err(r.err(&format!("item {i}: kind code {other}"))),
            };
            let len = r.u32()? as usize;
            if len > MAX_ITEM_BYTES {
                return Err(r.err(&format!(
                    "item {i}: {len} bytes is more than {MAX_ITEM_BYTES}"
                )));
            }
            items.push(DataItem {
                kind,
                bytes: r.take(len)?,
            });
        }
        r.finish()?;
        Ok(DataBatch {
            epoch,
            seq,
            first_unacked,
            weights_version,
            items,
        })
    }
}

/// The receiver's answer to the batches of one sender incarnation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Credit {
    /// The incarnation this concerns (a sender ignores credit for another).
    pub epoch: u64,
    /// Every batch with `seq < delivered` has been handed on, exactly once.
    pub delivered: u64,
    /// The sender may send batches with `seq < granted`.
    pub granted: u64,
}

/// Size of an encoded credit, bytes.
pub const CREDIT_LEN: usize = 4 + 2 + 8 + 8 + 8;

impl Credit {
    /// Encodes the credit.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(CREDIT_LEN);
        out.extend_from_slice(&CREDIT_MAGIC);
        out.extend_from_slice(&BRIDGE_PROTOCOL_VERSION.to_le_bytes());
        out.extend_from_slice(&self.epoch.to_le_bytes());
        out.extend_from_slice(&self.delivered.to_le_bytes());
        out.extend_from_slice(&self.granted.to_le_bytes());
        out
    }

    /// Decodes and checks a credit.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(
            bytes,
            "bridge credit",
            CREDIT_MAGIC,
            BRIDGE_PROTOCOL_VERSION,
        )?;
        let c = Credit {
            epoch: r.u64()?,
            delivered: r.u64()?,
            granted: r.u64()?,
        };
        if c.granted < c.delivered {
            return Err(r.err(&format!(
                "granted {} is below delivered {}",
                c.granted, c.delivered
            )));
        }
        r.finish()?;
        Ok(c)
    }
}

/// Whether `name` can name a host: 1 to [`MAX_HOST_NAME`] ASCII letters, digits, `.`, `_`
/// or `-`, not starting with `.` or `-` (it becomes part of Zenoh key expressions).
pub fn valid_host_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_HOST_NAME
        && !name.starts_with(['.', '-'])
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

/// The endpoint a learner host listens on when given none: loopback only.
pub const DEFAULT_LISTEN: &str = "quic/127.0.0.1:7447";

/// The files of a host's `--tls-dir`: the run's CA, the host's certificate and its key
/// (`ops/tls/make-certs.sh` makes them).
pub const TLS_FILES: [&str; 3] = ["ca.pem", "host.pem", "host.key"];

/// Checks that folder `dir` holds every one of [`TLS_FILES`]; the error names the first missing.
pub fn check_tls_dir(dir: &std::path::Path) -> Result<(), String> {
    match TLS_FILES.iter().find(|f| !dir.join(f).is_file()) {
        None => Ok(()),
        Some(f) => Err(format!(
            "--tls-dir {}: {f} is missing (ops/tls/make-certs.sh makes the files a host needs)",
            dir.display()
        )),
    }
}

/// Checks an endpoint between hosts: `quic/<address>:<port>` — QUIC, that is TLS 1.3 with
/// both ends authenticated by the run's CA. Not `tls/`: Zenoh 1.10's TLS-over-TCP link reads
/// and writes one rustls connection from two tasks at once (eclipse-zenoh/zenoh#2557), and
/// under load in both directions its links break ("handshake not complete") and reconnect.
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    if let Some(address) = endpoint.strip_prefix("tls/") {
        return Err(format!(
            "endpoint `{endpoint}`: links between hosts are QUIC (TLS 1.3, the same \
             certificates); write quic/{address} (Zenoh's tls/ link breaks under load: \
             eclipse-zenoh/zenoh#2557)"
        ));
    }
    let rest = endpoint.strip_prefix("quic/").ok_or_else(|| {
        format!(
            "endpoint `{endpoint}`: links between hosts are QUIC (TLS 1.3) only; write \
             quic/<address>:<port>"
        )
    })?;
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| format!("endpoint `{endpoint}` has no :<port>"))?;
    if host.is_empty() {
        return Err(format!("endpoint `{endpoint}` has no address"));
    }
    port.parse::<u16>()
        .map_err(|_| format!("endpoint `{endpoint}`: `{port}` is not a port"))?;
    Ok(())
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn read_str(r: &mut Reader<'_>, max: usize, what: &str) -> Result<String, ProtocolError> {
    let len = r.u32()? as usize;
    if len > max {
        return Err(r.err(&format!("{what}: {len} bytes is more than {max}")));
    }
    let bytes = r.take(len)?;
    String::from_utf8(bytes.to_vec()).map_err(|_| r.err(&format!("{what} is not UTF-8")))
}

/// An actor host asks to join.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JoinRequest {
    /// The host's name ([`valid_host_name`]).
    pub host: String,
    /// [`crate::bridge_protocol`]'s fingerprint of the host's configuration: hosts must train
    /// the same thing.
    pub config_fingerprint: u64,
    /// Actors the host runs.
    pub actors: u32,
}

impl JoinRequest {
    /// Encodes the request.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        out.extend_from_slice(&JOIN_MAGIC);
        out.extend_from_slice(&BRIDGE_PROTOCOL_VERSION.to_le_bytes());
        put_str(&mut out, &self.host);
        out.extend_from_slice(&self.config_fingerprint.to_le_bytes());
        out.extend_from_slice(&self.actors.to_le_bytes());
        out
    }

    /// Decodes and checks a request.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(bytes, "bridge join", JOIN_MAGIC, BRIDGE_PROTOCOL_VERSION)?;
        let host = read_str(&mut r, MAX_HOST_NAME, "host name")?;
        if !valid_host_name(&host) {
            return Err(r.err(&format!("`{host}` is not a host name")));
        }
        let config_fingerprint = r.u64()?;
        let actors = r.u32()?;
        if actors > ACTORS_PER_HOST {
            return Err(r.err(&format!("{actors} actors is more than {ACTORS_PER_HOST}")));
        }
        r.finish()?;
        Ok(JoinRequest {
            host,
            config_fingerprint,
            actors,
        })
    }
}

/// The learner host's answer to a join.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JoinReply {
    /// Welcome: the host's index (1 and up; the learner host's own actors are host 0).
    Accepted {
        /// Host index, kept for the host's name for the whole run.
        host_index: u16,
    },
    /// Refused, and why (a different configuration, too many hosts).
    Refused {
        /// Why.
        reason: String,
    },
}

impl JoinReply {
    /// Encodes the reply (a reason is cut to [`MAX_REASON_BYTES`]).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        out.extend_from_slice(&JOIN_REPLY_MAGIC);
        out.extend_from_slice(&BRIDGE_PROTOCOL_VERSION.to_le_bytes());
        match self {
            JoinReply::Accepted { host_index } => {
                out.push(0);
                out.extend_from_slice(&host_index.to_le_bytes());
            }
            JoinReply::Refused { reason } => {
                out.push(1);
                let mut end = reason.len().min(MAX_REASON_BYTES);
                while !reason.is_char_boundary(end) {
                    end -= 1;
                }
                put_str(&mut out, &reason[..end]);
            }
        }
        out
    }

    /// Decodes and checks a reply.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(
            bytes,
            "bridge join reply",
            JOIN_REPLY_MAGIC,
            BRIDGE_PROTOCOL_VERSION,
        )?;
        let reply = match r.u8()? {
            0 => {
                let host_index = r.u16()?;
                if host_index == 0 {
                    return Err(r.err("host index 0 is the learner host's"));
                }
                JoinReply::Accepted { host_index }
            }
            1 => JoinReply::Refused {
                reason: read_str(&mut r, MAX_REASON_BYTES, "reason")?,
            },
            other => return Err(r.err(&format!("reply code {other}"))),
        };
        r.finish()?;
        Ok(reply)
    }
}

/// The learner host has weights `version` of `bytes` bytes for the asking.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsAnnounce {
    /// The weights version.
    pub version: u64,
    /// Size of its weights message, bytes.
    pub bytes: u64,
}

impl WeightsAnnounce {
    /// Encodes the announcement.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(22);
        out.extend_from_slice(&ANNOUNCE_MAGIC);
        out.extend_from_slice(&BRIDGE_PROTOCOL_VERSION.to_le_bytes());
        out.extend_from_slice(&self.version.to_le_bytes());
        out.extend_from_slice(&self.bytes.to_le_bytes());
        out
    }

    /// Decodes and checks an announcement.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(
            bytes,
            "bridge weights announce",
            ANNOUNCE_MAGIC,
            BRIDGE_PROTOCOL_VERSION,
        )?;
        let a = WeightsAnnounce {
            version: r.u64()?,
            bytes: r.u64()?,
        };
        let max = crate::learner_protocol::MAX_WEIGHTS_BYTES as u64
            + crate::learner_protocol::WEIGHTS_HEADER_LEN as u64;
        if a.bytes > max {
            return Err(r.err(&format!("{} bytes is more than {max}", a.bytes)));
        }
        r.finish()?;
        Ok(a)
    }
}

/// An actor host's processes' metrics, as Prometheus text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostMetrics {
    /// The host.
    pub host: String,
    /// Each process's exposition: (process name, text).
    pub processes: Vec<(String, String)>,
}

/// Most processes in one metrics message.
pub const MAX_METRICS_PROCESSES: usize = ACTORS_PER_HOST as usize + 8;

impl HostMetrics {
    /// Encodes the metrics.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&METRICS_MAGIC);
        out.extend_from_slice(&BRIDGE_PROTOCOL_VERSION.to_le_bytes());
        put_str(&mut out, &self.host);
        out.extend_from_slice(&(self.processes.len() as u32).to_le_bytes());
        for (name, text) in &self.processes {
            put_str(&mut out, name);
            put_str(&mut out, text);
        }
        out
    }

    /// Decodes and checks metrics (at most [`MAX_METRICS_BYTES`] of text in all).
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(
            bytes,
            "bridge metrics",
            METRICS_MAGIC,
            BRIDGE_PROTOCOL_VERSION,
        )?;
        if bytes.len() > MAX_METRICS_BYTES + 1024 {
            return Err(r.err(&format!("{} bytes is too large", bytes.len())));
        }
        let host = read_str(&mut r, MAX_HOST_NAME, "host name")?;
        if !valid_host_name(&host) {
            return Err(r.err(&format!("`{host}` is not a host name")));
        }
        let n = r.u32()? as usize;
        if n > MAX_METRICS_PROCESSES || n > r.remaining() / 8 {
            return Err(r.err(&format!("{n} processes cannot fit")));
        }
        let mut processes = Vec::with_capacity(n);
        for _ in 0..n {
            let name = read_str(&mut r, MAX_HOST_NAME, "process name")?;
            if !valid_host_name(&name) {
                return Err(r.err(&format!("`{name}` is not a process name")));
            }
            let text = read_str(&mut r, MAX_METRICS_BYTES, "metrics text")?;
            processes.push((name, text));
        }
        r.finish()?;
        Ok(HostMetrics { host, processes })
    }
}

/// The actor id of local actor `local` on host `host_index`.
pub fn actor_id(host_index: u16, local: u32) -> Option<u32> {
    (local < ACTORS_PER_HOST).then(|| (u32::from(host_index) << 16) | local)
}

/// The host index an actor id belongs to.
pub fn host_of_actor(actor_id: u32) -> u16 {
    (actor_id >> 16) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch_of(items: &[(ItemKind, &[u8])]) -> Vec<u8> {
        let mut b = DataBatchBuilder::new();
        for (kind, bytes) in items {
            assert!(b.push(*kind, bytes));
        }
        let number = BatchNumber {
            epoch: 7,
            seq: 3,
            first_unacked: 2,
        };
        b.finish(number, 11)
    }

    #[test]
    fn a_data_batch_round_trips_in_order() {
        let bytes = batch_of(&[
            (ItemKind::Transition, b"first"),
            (ItemKind::ActionReport, b""),
            (ItemKind::Transition, b"third item"),
        ]);
        let batch = DataBatch::decode(&bytes).unwrap();
        assert_eq!(
            (
                batch.epoch,
                batch.seq,
                batch.first_unacked,
                batch.weights_version
            ),
            (7, 3, 2, 11)
        );
        let items: Vec<_> = batch.items.iter().map(|i| (i.kind, i.bytes)).collect();
        assert_eq!(
            items,
            vec![
                (ItemKind::Transition, &b"first"[..]),
                (ItemKind::ActionReport, &b""[..]),
                (ItemKind::Transition, &b"third item"[..]),
            ]
        );
        // The builder starts over, and an empty batch is a valid one.
        let mut b = DataBatchBuilder::new();
        let number = BatchNumber {
            epoch: 1,
            seq: 0,
            first_unacked: 0,
        };
        let empty = b.finish(number, 0);
        assert!(DataBatch::decode(&empty).unwrap().items.is_empty());
        // The oldest unacknowledged batch cannot come after this one.
        let ahead = b.finish(
            BatchNumber {
                first_unacked: 1,
                ..number
            },
            0,
        );
        assert!(DataBatch::decode(&ahead)
            .unwrap_err()
            .detail
            .contains("after"));
        // A resend rewrites where the sender stands.
        let mut resent = batch_of(&[(ItemKind::Transition, b"x")]);
        set_first_unacked(&mut resent, 3);
        assert_eq!(DataBatch::decode(&resent).unwrap().first_unacked, 3);
    }

    #[test]
    fn malformed_batches_are_refused_not_trusted() {
        let good = batch_of(&[(ItemKind::Transition, b"abc")]);
        // Every truncation.
        for cut in 0..good.len() {
            assert!(DataBatch::decode(&good[..cut]).is_err(), "cut at {cut}");
        }
        // Trailing bytes.
        let mut long = good.clone();
        long.push(0);
        assert!(DataBatch::decode(&long)
            .unwrap_err()
            .detail
            .contains("trailing"));
        // A count the bytes cannot hold is refused before allocating.
        let mut lie = good.clone();
        lie[DATA_HEADER_LEN - 4..DATA_HEADER_LEN].copy_from_slice(&60_000u32.to_le_bytes());
        assert!(DataBatch::decode(&lie)
            .unwrap_err()
            .detail
            .contains("cannot fit"));
        // An unknown item kind, another version.
        let mut kind = good.clone();
        kind[DATA_HEADER_LEN] = 9;
        assert!(DataBatch::decode(&kind)
            .unwrap_err()
            .detail
            .contains("kind code 9"));
        let mut version = good;
        version[4] = 99;
        assert!(DataBatch::decode(&version)
            .unwrap_err()
            .detail
            .contains("version"));
    }

    #[test]
    fn the_builder_refuses_what_the_decoder_would() {
        let mut b = DataBatchBuilder::new();
        assert!(!b.push(ItemKind::Transition, &vec![0u8; MAX_ITEM_BYTES + 1]));
        assert!(b.is_empty(), "nothing half-written");
        assert!(b.push(ItemKind::Transition, &[1, 2, 3]));
        assert_eq!((b.len(), b.bytes()), (1, DATA_HEADER_LEN + 8));
    }

    #[test]
    fn credit_join_announce_and_metrics_round_trip() {
        let c = Credit {
            epoch: 5,
            delivered: 10,
            granted: 18,
        };
        assert_eq!(Credit::decode(&c.encode()).unwrap(), c);
        let bad = Credit { granted: 9, ..c };
        assert!(Credit::decode(&bad.encode())
            .unwrap_err()
            .detail
            .contains("below"));

        let j = JoinRequest {
            host: "node-7.cluster".into(),
            config_fingerprint: 0xdead_beef,
            actors: 4,
        };
        assert_eq!(JoinRequest::decode(&j.encode()).unwrap(), j);
        for bad in ["", "a/b", "*", "-x", "é", &"x".repeat(64)] {
            let j = JoinRequest {
                host: bad.into(),
                ..j.clone()
            };
            assert!(JoinRequest::decode(&j.encode()).is_err(), "{bad:?}");
        }

        let ok = JoinReply::Accepted { host_index: 3 };
        assert_eq!(JoinReply::decode(&ok.encode()).unwrap(), ok);
        let no = JoinReply::Refused {
            reason: "ü".repeat(600),
        };
        match JoinReply::decode(&no.encode()).unwrap() {
            JoinReply::Refused { reason } => {
                assert!(reason.len() <= MAX_REASON_BYTES && reason.starts_with('ü'))
            }
            other => panic!("{other:?}"),
        }
        assert!(JoinReply::decode(&JoinReply::Accepted { host_index: 0 }.encode()).is_err());

        let a = WeightsAnnounce {
            version: 42,
            bytes: 1 << 20,
        };
        assert_eq!(WeightsAnnounce::decode(&a.encode()).unwrap(), a);

        let m = HostMetrics {
            host: "h1".into(),
            processes: vec![("actor-0".into(), "opg_x 1\n".into())],
        };
        assert_eq!(HostMetrics::decode(&m.encode()).unwrap(), m);
    }

    #[test]
    fn actor_ids_carry_their_host() {
        assert_eq!(
            actor_id(0, 5),
            Some(5),
            "the learner host's own actors keep their ids"
        );
        let id = actor_id(3, 1).unwrap();
        assert_eq!((host_of_actor(id), id & 0xffff), (3, 1));
        assert_eq!(actor_id(1, ACTORS_PER_HOST), None);
    }
}
