//! The delivery guarantee, as two small state machines with no I/O (so tests can drive them
//! through every interleaving): [`SendWindow`] on an actor host and [`ReceiveOrder`] on the
//! learner host.
//!
//! A sender numbers its batches 0, 1, 2, … within its incarnation (`epoch`, drawn at start),
//! and each batch says which was the oldest the sender still held unacknowledged. The
//! receiver hands a batch on only when it is the next one of that epoch, so every batch is
//! handed on at most once and in order (a receiver meeting an epoch for the first time — a
//! new sender, or the receiver itself restarted — starts at that oldest unacknowledged one); it answers every batch with a [`Credit`]: everything
//! below `delivered` has been handed on, and the sender may send below `granted`
//! (`delivered` + the window). The sender keeps each batch until a credit covers it and sends
//! the unacknowledged ones again after `resend_after`, so a batch lost with a broken link is
//! sent again, and one that did arrive is recognised as a repeat and only acknowledged. A
//! slow replay makes the receiver slow to hand on, so credit stops growing and the sender
//! stops reading its actors' transitions: back-pressure end to end, nothing dropped.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use bytes::Bytes;
use opg_ipc::bridge_protocol::{set_first_unacked, BatchNumber, Credit};

/// One sent, unacknowledged batch.
#[derive(Debug)]
struct InFlight {
    seq: u64,
    /// Shared with the link until it has sent them: a batch is a few MB, copied never.
    bytes: Bytes,
    items: usize,
    first_sent: Instant,
    last_sent: Instant,
}

/// What an acknowledgement released.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Released {
    /// Batches newly acknowledged.
    pub batches: u64,
    /// Items in them.
    pub items: u64,
    /// Round trip of the newest of them (first send to acknowledgement).
    pub round_trip: Option<Duration>,
}

/// An actor host's batches in flight.
#[derive(Debug)]
pub struct SendWindow {
    epoch: u64,
    next_seq: u64,
    granted: u64,
    in_flight: VecDeque<InFlight>,
    resend_after: Duration,
}

impl SendWindow {
    /// A window for incarnation `epoch` that may send `initial_credit` batches before the
    /// first credit arrives.
    pub fn new(epoch: u64, initial_credit: u64, resend_after: Duration) -> Self {
        SendWindow {
            epoch,
            next_seq: 0,
            granted: initial_credit,
            in_flight: VecDeque::new(),
            resend_after,
        }
    }

    /// This incarnation.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Whether credit allows another batch now.
    pub fn can_send(&self) -> bool {
        self.next_seq < self.granted
    }

    /// Batches sent and not yet acknowledged.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Items sent and not yet acknowledged.
    pub fn items_in_flight(&self) -> usize {
        self.in_flight.iter().map(|f| f.items).sum()
    }

    /// Numbers a new batch: returns its sequence number. `encode(number)` makes its bytes;
    /// the caller sends them. Call only when [`Self::can_send`].
    pub fn send(
        &mut self,
        now: Instant,
        items: usize,
        encode: impl FnOnce(BatchNumber) -> Vec<u8>,
    ) -> (u64, Bytes) {
        debug_assert!(self.can_send());
        let seq = self.next_seq;
        self.next_seq += 1;
        let first_unacked = self.in_flight.front().map_or(seq, |f| f.seq);
        let bytes = Bytes::from(encode(BatchNumber {
            epoch: self.epoch,
            seq,
            first_unacked,
        }));
        self.in_flight.push_back(InFlight {
            seq,
            bytes: bytes.clone(),
            items,
            first_sent: now,
            last_sent: now,
        });
        (seq, bytes)
    }

    /// Takes a credit: releases what it acknowledges and moves the grant (never backwards: a
    /// late credit of an older answer says less than one already taken). Credit of another
    /// epoch (a previous incarnation's, arriving late) is ignored.
    pub fn credit(&mut self, now: Instant, credit: &Credit) -> Released {
        let mut released = Released::default();
        if credit.epoch != self.epoch {
            return released;
        }
        self.granted = self.granted.max(credit.granted);
        while let Some(front) = self.in_flight.front() {
            if front.seq >= credit.delivered {
                break;
            }
            let done = self.in_flight.pop_front().expect("front");
            released.batches += 1;
            released.items += done.items as u64;
            released.round_trip = Some(now.saturating_duration_since(done.first_sent));
        }
        released
    }

    /// The batches due to go again (unacknowledged for `resend_after` since their last
    /// send), oldest first; each is marked sent now and carries the oldest unacknowledged
    /// batch as it is now (an older one would send a restarted receiver back to batches
    /// acknowledged and dropped since, which never come again).
    pub fn due_again(&mut self, now: Instant) -> Vec<(u64, Bytes)> {
        let first_unacked = self.in_flight.front().map(|f| f.seq);
        let mut out = Vec::new();
        for f in self.in_flight.iter_mut() {
            if now.saturating_duration_since(f.last_sent) >= self.resend_after {
                f.last_sent = now;
                if let Some(first) = first_unacked {
                    // A resend is rare: a copy with the header as it is now.
                    let mut bytes = f.bytes.to_vec();
                    set_first_unacked(&mut bytes, first);
                    f.bytes = bytes.into();
                }
                out.push((f.seq, f.bytes.clone()));
            }
        }
        out
    }
}

/// What the receiver does with an arriving batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// The next one: hand it on, then call [`ReceiveOrder::handed_on`].
    HandOn,
    /// Already handed on (a resend after a lost credit): acknowledge only.
    Repeat,
    /// Beyond the next one (an earlier one was lost): drop; the sender sends both again.
    Gap,
}

/// The learner host's view of one sending host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReceiveOrder {
    epoch: Option<u64>,
    next: u64,
    window: u64,
}

impl ReceiveOrder {
    /// A fresh view granting `window` batches beyond what was handed on.
    pub fn new(window: u64) -> Self {
        ReceiveOrder {
            epoch: None,
            next: 0,
            window,
        }
    }

    /// Classifies a batch. An epoch met for the first time (the sender restarted, or this
    /// view is new) starts at the batch's `first_unacked`: the sender holds everything from
    /// there, and everything before it was acknowledged.
    pub fn arrive(&mut self, number: BatchNumber) -> Arrival {
        let BatchNumber {
            epoch,
            seq,
            first_unacked,
        } = number;
        if self.epoch != Some(epoch) {
            self.epoch = Some(epoch);
            self.next = first_unacked;
        }
        match seq.cmp(&self.next) {
            std::cmp::Ordering::Equal => Arrival::HandOn,
            std::cmp::Ordering::Less => Arrival::Repeat,
            std::cmp::Ordering::Greater => Arrival::Gap,
        }
    }

    /// The batch classified [`Arrival::HandOn`] has been handed on.
    pub fn handed_on(&mut self) {
        self.next += 1;
    }

    /// Batches handed on in the current epoch.
    pub fn delivered(&self) -> u64 {
        self.next
    }

    /// The credit to answer with.
    pub fn credit(&self) -> Credit {
        Credit {
            epoch: self.epoch.unwrap_or(0),
            delivered: self.next,
            granted: self.next + self.window,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A stand-in message: only the field a resend rewrites, where the real header has it.
    fn fake_header(b: BatchNumber) -> Vec<u8> {
        let mut bytes = vec![0; opg_ipc::bridge_protocol::DATA_HEADER_LEN];
        set_first_unacked(&mut bytes, b.first_unacked);
        bytes
    }

    fn n(epoch: u64, seq: u64, first_unacked: u64) -> BatchNumber {
        BatchNumber {
            epoch,
            seq,
            first_unacked,
        }
    }

    #[test]
    fn credit_limits_what_is_in_flight_and_acknowledgements_release_it() {
        let t0 = Instant::now();
        let mut w = SendWindow::new(9, 2, Duration::from_secs(5));
        let mut recv = ReceiveOrder::new(2);
        assert!(w.can_send());
        let mut numbers = Vec::new();
        w.send(t0, 3, |b| {
            numbers.push(b);
            vec![]
        });
        w.send(t0, 4, |b| {
            numbers.push(b);
            vec![]
        });
        assert_eq!(numbers, [n(9, 0, 0), n(9, 1, 0)]);
        assert!(!w.can_send(), "the initial credit is spent");
        assert_eq!((w.in_flight(), w.items_in_flight()), (2, 7));
        assert_eq!(recv.arrive(numbers[0]), Arrival::HandOn);
        recv.handed_on();
        let r = w.credit(t0 + Duration::from_millis(30), &recv.credit());
        assert_eq!((r.batches, r.items), (1, 3));
        assert_eq!(r.round_trip, Some(Duration::from_millis(30)));
        assert!(w.can_send(), "granted 1 + 2");
        w.send(t0, 1, |b| {
            assert_eq!(b, n(9, 2, 1), "batch 1 is the oldest unacknowledged");
            vec![]
        });
        // Another epoch's credit is not ours.
        let stale = Credit {
            epoch: 8,
            delivered: 10,
            granted: 20,
        };
        assert_eq!(w.credit(t0, &stale), Released::default());
        assert_eq!(w.in_flight(), 2);
    }

    #[test]
    fn unacknowledged_batches_go_again_and_repeats_are_not_handed_on_twice() {
        let t0 = Instant::now();
        let resend = Duration::from_secs(1);
        let mut w = SendWindow::new(1, 4, resend);
        let mut recv = ReceiveOrder::new(4);
        w.send(t0, 1, fake_header);
        w.send(t0, 1, fake_header);
        assert!(w.due_again(t0 + Duration::from_millis(900)).is_empty());
        // Batch 0 arrived and was handed on, but its credit was lost; batch 1 was lost.
        assert_eq!(recv.arrive(n(1, 0, 0)), Arrival::HandOn);
        recv.handed_on();
        let again = w.due_again(t0 + resend);
        assert_eq!(again.iter().map(|(s, _)| *s).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(recv.arrive(n(1, 0, 0)), Arrival::Repeat);
        assert_eq!(recv.arrive(n(1, 1, 0)), Arrival::HandOn);
        recv.handed_on();
        assert_eq!(w.credit(t0 + resend, &recv.credit()).batches, 2);
        assert_eq!(w.in_flight(), 0);
        // A batch beyond the next one is a gap, and a new epoch starts over.
        assert_eq!(recv.arrive(n(1, 5, 5)), Arrival::Gap);
        assert_eq!(recv.arrive(n(2, 0, 0)), Arrival::HandOn);
        assert_eq!(recv.credit().delivered, 0);
    }

    #[test]
    fn a_restarted_receiver_resumes_at_the_senders_oldest_unacknowledged_batch() {
        // The old receiver handed on 0..=4 and acknowledged them; 5 and 6 were in flight and
        // died with it. The new one first sees 6 (sent after 5, which went to the old one).
        let mut recv = ReceiveOrder::new(4);
        assert_eq!(recv.arrive(n(3, 6, 5)), Arrival::Gap, "5 must come first");
        assert_eq!(recv.arrive(n(3, 5, 5)), Arrival::HandOn);
        recv.handed_on();
        assert_eq!(recv.arrive(n(3, 6, 5)), Arrival::HandOn);
        recv.handed_on();
        let c = recv.credit();
        assert_eq!((c.epoch, c.delivered, c.granted), (3, 7, 11));
    }

    /// A lossy, reordering, repeating link between one sender and the receiver: every batch
    /// is handed on exactly once, in order, and all are acknowledged.
    #[test]
    fn a_lossy_link_still_hands_on_every_batch_exactly_once_in_order() {
        for seed in 0..50u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let resend = Duration::from_millis(100);
            let mut now = Instant::now();
            let mut w = SendWindow::new(seed + 1, 3, resend);
            let mut recv = ReceiveOrder::new(3);
            let mut to_receiver: Vec<(BatchNumber, u64)> = Vec::new();
            let mut to_sender: Vec<Credit> = Vec::new();
            let mut handed: Vec<u64> = Vec::new();
            let (total, mut made) = (40u64, 0u64);
            for _ in 0..20_000 {
                now += Duration::from_millis(rng.random_range(1..30));
                if made < total && w.can_send() {
                    let mut number = None;
                    let (seq, _) = w.send(now, 1, |b| {
                        number = Some(b);
                        fake_header(b)
                    });
                    to_receiver.push((number.unwrap(), seq));
                    made += 1;
                }
                for (seq, bytes) in w.due_again(now) {
                    let first = w.in_flight.front().map_or(seq, |f| f.seq);
                    assert_eq!(bytes, fake_header(n(0, 0, first)), "the header says so");
                    to_receiver.push((n(w.epoch(), seq, first), seq));
                }
                // The link loses a fifth of each direction, reorders, and repeats some.
                while !to_receiver.is_empty() && rng.random_bool(0.7) {
                    let (number, seq) =
                        to_receiver.swap_remove(rng.random_range(0..to_receiver.len()));
                    if rng.random_bool(0.2) {
                        continue;
                    }
                    if rng.random_bool(0.1) {
                        to_receiver.push((number, seq));
                    }
                    if recv.arrive(number) == Arrival::HandOn {
                        handed.push(seq);
                        recv.handed_on();
                    }
                    if !rng.random_bool(0.2) {
                        to_sender.push(recv.credit());
                    }
                }
                while let Some(c) = to_sender.pop() {
                    w.credit(now, &c);
                }
                if made == total && w.in_flight() == 0 {
                    break;
                }
            }
            assert_eq!(handed, (0..total).collect::<Vec<_>>(), "seed {seed}");
            assert_eq!(w.in_flight(), 0, "seed {seed}: all acknowledged");
        }
    }
}
