//! The learner ↔ replay messages: sample requests, sampled batches and priority updates.
//! Each is a small fixed header plus items, little-endian, decoded with every count and length
//! bounded before allocation (the transitions inside a batch are [`crate::wire`] messages).

use opg_common::action::Primitive;

const REQUEST_MAGIC: [u8; 4] = *b"OPGQ";
const BATCH_MAGIC: [u8; 4] = *b"OPGB";
const PRIORITY_MAGIC: [u8; 4] = *b"OPGP";
/// Version of these three layouts.
pub const PROTOCOL_VERSION: u16 = 2;
/// Most items in one batch or priority update.
pub const MAX_ITEMS: usize = 4096;

/// Why a protocol message was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed {kind} message: {detail}")]
pub struct ProtocolError {
    /// request, batch or priorities.
    pub kind: &'static str,
    /// What was wrong.
    pub detail: String,
}

/// A bounded little-endian reader over one message (shared with [`crate::learner_protocol`]).
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    kind: &'static str,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], kind: &'static str, magic: [u8; 4]) -> Result<Self, ProtocolError> {
        Self::versioned(bytes, kind, magic, PROTOCOL_VERSION)
    }
    /// Checks the magic and the layout version, then reads on from there.
    pub(crate) fn versioned(
        bytes: &'a [u8],
        kind: &'static str,
        magic: [u8; 4],
        version: u16,
    ) -> Result<Self, ProtocolError> {
        let mut r = Reader { bytes, at: 0, kind };
        if r.take(4)? != magic {
            return Err(r.err("bad magic"));
        }
        let v = r.u16()?;
        if v != version {
            return Err(r.err(&format!("version {v}, this build speaks {version}")));
        }
        Ok(r)
    }
    /// Bytes left.
    pub(crate) fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }
    pub(crate) fn err(&self, detail: &str) -> ProtocolError {
        ProtocolError {
            kind: self.kind,
            detail: detail.to_string(),
        }
    }
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], ProtocolError> {
        if self.bytes.len() - self.at < n {
            return Err(self.err(&format!("truncated at byte {}", self.at)));
        }
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    pub(crate) fn u8(&mut self) -> Result<u8, ProtocolError> {
        Ok(self.take(1)?[0])
    }
    pub(crate) fn u16(&mut self) -> Result<u16, ProtocolError> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().expect("2")))
    }
    pub(crate) fn u32(&mut self) -> Result<u32, ProtocolError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    pub(crate) fn u64(&mut self) -> Result<u64, ProtocolError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8")))
    }
    pub(crate) fn f32(&mut self) -> Result<f32, ProtocolError> {
        Ok(f32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    pub(crate) fn f64(&mut self) -> Result<f64, ProtocolError> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8")))
    }
    fn count(&mut self) -> Result<usize, ProtocolError> {
        let n = self.u32()? as usize;
        if n > MAX_ITEMS {
            return Err(self.err(&format!("{n} items is more than {MAX_ITEMS}")));
        }
        Ok(n)
    }
    pub(crate) fn finish(self) -> Result<(), ProtocolError> {
        if self.at != self.bytes.len() {
            return Err(self.err(&format!("{} trailing bytes", self.bytes.len() - self.at)));
        }
        Ok(())
    }
}

fn primitive_code(p: Option<Primitive>) -> u8 {
    match p {
        None => 0,
        Some(Primitive::Push) => 1,
        Some(Primitive::Grasp) => 2,
    }
}

/// A learner asks for a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleRequest {
    /// Which sampler (learner) asks; batches carry it back.
    pub sampler_id: u32,
    /// Request counter of that sampler.
    pub request_id: u64,
    /// Items wanted.
    pub batch_size: u32,
    /// Only this primitive, or both.
    pub primitive: Option<Primitive>,
    /// How long replay may hold the request while the rate limiter says wait, ms.
    pub timeout_ms: u32,
}

impl SampleRequest {
    /// Encodes the request.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(32);
        out.extend_from_slice(&REQUEST_MAGIC);
        out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        out.extend_from_slice(&self.sampler_id.to_le_bytes());
        out.extend_from_slice(&self.request_id.to_le_bytes());
        out.extend_from_slice(&self.batch_size.to_le_bytes());
        out.push(primitive_code(self.primitive));
        out.extend_from_slice(&self.timeout_ms.to_le_bytes());
        out
    }

    /// Decodes and checks a request.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::new(bytes, "sample request", REQUEST_MAGIC)?;
        let sampler_id = r.u32()?;
        let request_id = r.u64()?;
        let batch_size = r.u32()?;
        let primitive = match r.u8()? {
            0 => None,
            1 => Some(Primitive::Push),
            2 => Some(Primitive::Grasp),
            k => return Err(r.err(&format!("primitive code {k}"))),
        };
        let timeout_ms = r.u32()?;
        if batch_size == 0 || batch_size as usize > MAX_ITEMS {
            return Err(r.err(&format!("batch size {batch_size} outside 1..={MAX_ITEMS}")));
        }
        let max_hold = opg_common::config::MAX_SAMPLE_HOLD_MS;
        if u64::from(timeout_ms) > max_hold {
            return Err(r.err(&format!("timeout {timeout_ms} ms over {max_hold}")));
        }
        r.finish()?;
        Ok(SampleRequest {
            sampler_id,
            request_id,
            batch_size,
            primitive,
            timeout_ms,
        })
    }
}

/// Whether a batch holds items.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchStatus {
    /// Items follow.
    Ok,
    /// Fewer items stored than `min_size_to_sample` within the request's timeout.
    NotEnoughData,
    /// The samples-per-insert ratio held the request for its whole timeout.
    RateLimited,
    /// No stored item of the requested primitive.
    Empty,
}

/// Replay's rate-limiter counts when it answered: the actions it stored (transitions that are
/// not counterfactual labels) and the items it has handed out. Every batch carries them, and
/// the learner passes them on in its control record, so that the actors pace themselves on the
/// very counts replay's limiter holds the learner with: no restart of any process can make the
/// two disagree (a learner resumed from its checkpoint has fewer updates than replay has
/// served, which once left actors waiting for updates while the learner waited for inserts).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ReplayCounts {
    /// Actions stored.
    pub inserts: u64,
    /// Items sampled.
    pub samples: u64,
}

/// One sampled transition inside a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchItem {
    /// Key for the priority update.
    pub key: u64,
    /// Sampling probability.
    pub probability: f64,
    /// Importance weight.
    pub weight: f32,
    /// The transition message ([`crate::wire`]).
    pub message: Vec<u8>,
}

/// The replay's answer to a request.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The requesting sampler.
    pub sampler_id: u32,
    /// The request answered.
    pub request_id: u64,
    /// Whether items follow.
    pub status: BatchStatus,
    /// Replay's limiter counts at the answer.
    pub counts: ReplayCounts,
    /// The items.
    pub items: Vec<BatchItem>,
}

/// Size of an encoded batch holding messages of these lengths.
pub fn batch_len(message_lens: impl Iterator<Item = usize>) -> usize {
    4 + 2 + 4 + 8 + 1 + 8 + 8 + 4 + message_lens.map(|n| 8 + 8 + 4 + 4 + n).sum::<usize>()
}

/// Encodes a batch into `out` (cleared first), item by item, so the caller can write it
/// straight into a loaned shared-memory slice.
pub fn encode_batch<'a>(
    out: &mut Vec<u8>,
    sampler_id: u32,
    request_id: u64,
    status: BatchStatus,
    counts: ReplayCounts,
    items: impl ExactSizeIterator<Item = (u64, f64, f32, &'a [u8])>,
) {
    out.clear();
    out.extend_from_slice(&BATCH_MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&sampler_id.to_le_bytes());
    out.extend_from_slice(&request_id.to_le_bytes());
    out.push(match status {
        BatchStatus::Ok => 0,
        BatchStatus::NotEnoughData => 1,
        BatchStatus::RateLimited => 2,
        BatchStatus::Empty => 3,
    });
    out.extend_from_slice(&counts.inserts.to_le_bytes());
    out.extend_from_slice(&counts.samples.to_le_bytes());
    out.extend_from_slice(&(items.len() as u32).to_le_bytes());
    for (key, probability, weight, message) in items {
        out.extend_from_slice(&key.to_le_bytes());
        out.extend_from_slice(&probability.to_le_bytes());
        out.extend_from_slice(&weight.to_le_bytes());
        out.extend_from_slice(&(message.len() as u32).to_le_bytes());
        out.extend_from_slice(message);
    }
}

impl Batch {
    /// Decodes and checks a batch; each transition message is copied out (and decoded later
    /// by [`crate::wire::decode_transition`]).
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::new(bytes, "batch", BATCH_MAGIC)?;
        let sampler_id = r.u32()?;
        let request_id = r.u64()?;
        let status = match r.u8()? {
            0 => BatchStatus::Ok,
            1 => BatchStatus::NotEnoughData,
            2 => BatchStatus::RateLimited,
            3 => BatchStatus::Empty,
            k => return Err(r.err(&format!("status code {k}"))),
        };
        let counts = ReplayCounts {
            inserts: r.u64()?,
            samples: r.u64()?,
        };
        let n = r.count()?;
        let mut items = Vec::with_capacity(n);
        for _ in 0..n {
            let key = r.u64()?;
            let probability = r.f64()?;
            let weight = r.f32()?;
            let len = r.u32()? as usize;
            let message = r.take(len)?.to_vec();
            if !(probability.is_finite()
                && probability > 0.0
                && weight.is_finite()
                && weight >= 0.0)
            {
                return Err(r.err(&format!(
                    "item {key}: probability {probability}, weight {weight}"
                )));
            }
            items.push(BatchItem {
                key,
                probability,
                weight,
                message,
            });
        }
        r.finish()?;
        if status != BatchStatus::Ok && !items.is_empty() {
            return Err(ProtocolError {
                kind: "batch",
                detail: "a refused batch carries items".into(),
            });
        }
        Ok(Batch {
            sampler_id,
            request_id,
            status,
            counts,
            items,
        })
    }
}

/// New priorities from the learner: (key, |δ|) pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct PriorityUpdate {
    /// (item key, absolute TD error).
    pub updates: Vec<(u64, f64)>,
}

impl PriorityUpdate {
    /// Encodes the update.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(10 + 16 * self.updates.len());
        out.extend_from_slice(&PRIORITY_MAGIC);
        out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        out.extend_from_slice(&(self.updates.len() as u32).to_le_bytes());
        for (key, td) in &self.updates {
            out.extend_from_slice(&key.to_le_bytes());
            out.extend_from_slice(&td.to_le_bytes());
        }
        out
    }

    /// Decodes and checks an update.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::new(bytes, "priority update", PRIORITY_MAGIC)?;
        let n = r.count()?;
        let mut updates = Vec::with_capacity(n);
        for _ in 0..n {
            updates.push((r.u64()?, r.f64()?));
        }
        r.finish()?;
        Ok(PriorityUpdate { updates })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_round_trip() {
        let q = SampleRequest {
            sampler_id: 3,
            request_id: 99,
            batch_size: 16,
            primitive: Some(Primitive::Grasp),
            timeout_ms: 500,
        };
        assert_eq!(SampleRequest::decode(&q.encode()).unwrap(), q);
        let p = PriorityUpdate {
            updates: vec![(1, 0.5), (7, 2.0)],
        };
        assert_eq!(PriorityUpdate::decode(&p.encode()).unwrap(), p);
        let messages = [vec![1u8, 2, 3], vec![9u8; 40]];
        let mut out = Vec::new();
        encode_batch(
            &mut out,
            3,
            99,
            BatchStatus::Ok,
            Default::default(),
            messages
                .iter()
                .enumerate()
                .map(|(i, m)| (i as u64, 0.25, 0.5, m.as_slice())),
        );
        assert_eq!(out.len(), batch_len(messages.iter().map(|m| m.len())));
        let b = Batch::decode(&out).unwrap();
        assert_eq!(b.items.len(), 2);
        assert_eq!(b.items[1].message, messages[1]);
        assert_eq!(
            (b.sampler_id, b.request_id, b.status),
            (3, 99, BatchStatus::Ok)
        );
    }

    #[test]
    fn malformed_messages_are_refused() {
        let q = SampleRequest {
            sampler_id: 1,
            request_id: 1,
            batch_size: 4,
            primitive: None,
            timeout_ms: 0,
        }
        .encode();
        assert!(SampleRequest::decode(&q[..q.len() - 1]).is_err());
        let mut bad = q.clone();
        bad[0] = b'X';
        assert!(SampleRequest::decode(&bad).is_err());
        let mut zero = SampleRequest {
            sampler_id: 1,
            request_id: 1,
            batch_size: 1,
            primitive: None,
            timeout_ms: 0,
        }
        .encode();
        zero[18..22].copy_from_slice(&0u32.to_le_bytes());
        assert!(SampleRequest::decode(&zero).is_err(), "batch size 0");
        let held = |timeout_ms| {
            SampleRequest::decode(
                &SampleRequest {
                    sampler_id: 1,
                    request_id: 1,
                    batch_size: 1,
                    primitive: None,
                    timeout_ms,
                }
                .encode(),
            )
        };
        assert!(held(60_000).is_ok());
        assert!(held(60_001).unwrap_err().detail.contains("over 60000"));
        let mut huge = PriorityUpdate { updates: vec![] }.encode();
        huge[6..10].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(PriorityUpdate::decode(&huge)
            .unwrap_err()
            .detail
            .contains("more than"));
        let mut out = Vec::new();
        encode_batch(
            &mut out,
            1,
            1,
            BatchStatus::Ok,
            Default::default(),
            [(1u64, 0.5, 1.0f32, &[1u8, 2][..])].into_iter(),
        );
        // An item length pointing past the end.
        let n = out.len();
        out[n - 6..n - 2].copy_from_slice(&1000u32.to_le_bytes());
        assert!(Batch::decode(&out).is_err());
    }
}
