//! An end reset mid-conversation (a board that reboots): what its peer
//! had, what it sends next, and the races between them. Each message is
//! delivered once, or, cut short by the reset, not at all; never twice,
//! never spliced.

mod common;

use common::{message, number};
use protocol::arq::flag;
use protocol::{Arq, Heard, Message};

type End = Arq<3072>;

/// The next frame `from` puts on the wire, whole; empty if none.
fn frame(from: &mut End) -> Vec<u8> {
    let out = from.outgoing().to_vec();
    from.wrote(out.len());
    out
}

/// Every frame `from` has ready.
fn frames(from: &mut End) -> Vec<u8> {
    let mut all = Vec::new();
    loop {
        let f = frame(from);
        if f.is_empty() {
            return all;
        }
        all.extend(f);
    }
}

/// Feeds `bytes` to `to`; the patch numbers of what it delivers, checking
/// that a result came whole.
fn feed(to: &mut End, bytes: &[u8], got: &mut Vec<u32>) {
    for &b in bytes {
        if let Some(Heard::Message(m)) = to.push(b) {
            match number(&m) {
                Some(i) => got.push(i),
                None if m == Message::Heartbeat => {}
                None => panic!("delivered {m:?}"),
            }
        }
    }
}

/// Both ways until quiet, with heartbeats as a node sends them; what `b`
/// got.
fn settle(a: &mut End, b: &mut End) -> Vec<u32> {
    let mut got = Vec::new();
    for _ in 0..20 {
        let f = frames(a);
        feed(b, &f, &mut got);
        let f = frames(b);
        feed(a, &f, &mut Vec::new());
        a.send(&Message::Heartbeat);
        b.send(&Message::Heartbeat);
    }
    got
}

/// `a` sends `n` requests, each acknowledged: the numbering where `b` expects next.
fn warm(n: u32) -> (End, End) {
    let (mut a, mut b) = (End::new(), End::new());
    for i in 0..n {
        assert!(a.send(&message(i, false)));
        assert_eq!(settle(&mut a, &mut b), [i]);
    }
    (a, b)
}

#[test]
fn a_rebooted_sender_is_heard_once_wherever_its_peer_had_counted_to() {
    for n in [0, 1, 2, 95, 96, 97, 255, 256, 257] {
        let (_, mut b) = warm(n);
        let mut a = End::new();
        assert!(a.send(&message(1000, false)));
        assert_eq!(settle(&mut a, &mut b), [1000], "after {n} frames");
        assert!(a.send(&message(1001, false)));
        assert_eq!(settle(&mut a, &mut b), [1001], "after {n} frames");
    }
}

#[test]
fn a_rebooted_sender_racing_its_peers_old_acknowledgement_is_heard_once() {
    for n in 0..256 {
        let (_, mut b) = warm(n);
        // b's acknowledgement of the old numbering crosses a's first frame.
        b.send(&Message::Heartbeat);
        let stale = frames(&mut b);
        let mut a = End::new();
        assert!(a.send(&message(1000, false)));
        let mut got = Vec::new();
        let first = frames(&mut a);
        feed(&mut b, &first, &mut got);
        feed(&mut a, &stale, &mut Vec::new());
        got.extend(settle(&mut a, &mut b));
        assert_eq!(got, [1000], "after {n} frames");
    }
}

#[test]
fn a_reset_sender_starts_a_new_message_not_the_half_one_its_peer_holds() {
    // The old sender's last frame: the head of a result, numbered 255.
    let mut raw = [0u8; 1024];
    let n = protocol::serialize(&message(7, true), &mut raw).unwrap();
    let head = protocol::Trailer {
        flags: flag::DATA | flag::SYN | flag::MORE,
        seq: 255,
        ack: 0,
    };
    let mut f = [0u8; protocol::MAX_FRAME];
    let len = protocol::encode_payload([&raw[..n / 2], &[]], head, &mut f).unwrap();
    let mut b = End::new();
    let mut got = Vec::new();
    feed(&mut b, &f[..len], &mut got);
    assert!(got.is_empty());
    // Reset, the sender starts from 0: the very number b expects next.
    let mut a = End::new();
    assert!(a.send(&message(8, false)));
    assert_eq!(settle(&mut a, &mut b), [8]);
}

#[test]
fn a_receiver_reset_mid_message_skips_its_rest_and_takes_the_next() {
    let (mut a, mut b) = (End::new(), End::new());
    assert!(a.send(&message(7, true)));
    let mut got = Vec::new();
    for _ in 0..2 {
        let f = frame(&mut a);
        feed(&mut b, &f, &mut got);
        let f = frames(&mut b);
        feed(&mut a, &f, &mut Vec::new());
    }
    assert!(got.is_empty());
    // b reboots while a is part way through the result.
    let mut b = End::new();
    assert!(a.send(&message(8, false)));
    assert!(a.send(&message(9, true)));
    assert_eq!(settle(&mut a, &mut b), [8, 9], "the rest of result 7 went as a message");
}
