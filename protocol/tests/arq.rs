//! Two ends of a link over a wire that flips and loses bytes: every message
//! arrives once and in order, and an end that is reset is heard again.

mod common;

use common::{message, number};
use protocol::{Arq, Heard, Message, Passing};

type End = Arq<3072>;

/// How the test's link is used.
#[derive(Clone, Copy, Default)]
struct Use {
    /// Per-byte loss and flip probability.
    p: f64,
    reset_b_at: Option<u32>,
    big: bool,
    /// b has no room for a message now and then.
    b_busy: bool,
    /// Both ends take results undecoded ([`Arq::push_passing`]).
    passing: bool,
}

/// A wire: a byte per step moves, and each is hit with probability `p`
/// (flipped or lost), from a fixed xorshift so runs repeat.
struct Wire {
    rng: u64,
    p: f64,
    bytes: u64,
    /// The receiver passes results on undecoded, as a node does: how many.
    passing: bool,
    passed: u32,
}

impl Wire {
    fn carry(&mut self, from: &mut End, to: &mut End, got: &mut Vec<u32>, per_step: usize) {
        for _ in 0..per_step {
            let Some(&b) = from.outgoing().first() else { return };
            from.wrote(1);
            self.bytes += 1;
            self.rng ^= self.rng << 13;
            self.rng ^= self.rng >> 7;
            self.rng ^= self.rng << 17;
            let r = (self.rng >> 11) as f64 / (1u64 << 53) as f64;
            let b = if r < self.p / 2.0 {
                continue;
            } else if r < self.p {
                b ^ (1 << (self.rng % 8))
            } else {
                b
            };
            if !self.passing {
                if let Some(Heard::Message(m)) = to.push(b) {
                    got.extend(number(&m));
                }
                continue;
            }
            // As a node passes results up: unread, then read here to check.
            match to.push_passing(b, Message::is_pixels) {
                Some(Passing::Payload(bytes)) => {
                    let m: Message = postcard::from_bytes(bytes).expect("passed whole");
                    assert!(matches!(m, Message::Pixels(_)));
                    got.extend(number(&m));
                    self.passed += 1;
                }
                Some(Passing::Heard(Heard::Message(m))) => got.extend(number(&m)),
                _ => {}
            }
        }
    }
}

/// Sends `n` messages each way; returns what each end got and the wire's
/// bytes.
fn exchange(n: u32, u: Use) -> (Vec<u32>, Vec<u32>, u64) {
    let (to_a, to_b, bytes, _) = exchange_counting(n, u);
    (to_a, to_b, bytes)
}

/// [`exchange`], and how many messages were passed undecoded.
fn exchange_counting(n: u32, u: Use) -> (Vec<u32>, Vec<u32>, u64, u32) {
    let Use {
        p,
        reset_b_at,
        big,
        b_busy,
        passing,
    } = u;
    let (mut a, mut b) = (Box::new(End::new()), Box::new(End::new()));
    let (mut to_a, mut to_b) = (Vec::new(), Vec::new());
    let (mut next_a, mut next_b) = (0, 0);
    let mut ab = Wire {
        rng: 0x9E37_79B9_7F4A_7C15,
        p,
        bytes: 0,
        passing,
        passed: 0,
    };
    let mut ba = Wire {
        rng: 0x2545_F491_4F6C_DD1D,
        p,
        bytes: 0,
        passing,
        passed: 0,
    };
    for step in 0..20_000_000u32 {
        while next_a < n && a.send(&message(next_a, big)) {
            next_a += 1;
        }
        while next_b < n && b.send(&message(next_b, big)) {
            next_b += 1;
        }
        if b_busy {
            let room = step % 5000 < 3000;
            b.set_room(room, room);
        }
        if reset_b_at == Some(step) {
            *b = End::new();
            next_b = 0;
        }
        // Heartbeats on quiet links, as the nodes send them.
        if step % 200 == 0 {
            for end in [&mut a, &mut b] {
                if !end.has_output() {
                    end.send(&Message::Heartbeat);
                }
            }
        }
        if std::env::var_os("ARQ_DEBUG").is_some() && step % 20000 == 0 {
            eprintln!(
                "step {step} frag {} {} got {} {} stats {:?} {:?} held {} {}",
                a.fragment(),
                b.fragment(),
                to_a.len(),
                to_b.len(),
                a.stats,
                b.stats,
                a.held(),
                b.held()
            );
        }
        ab.carry(&mut a, &mut b, &mut to_b, 4);
        ba.carry(&mut b, &mut a, &mut to_a, 4);
        let b_done = to_a.last() == Some(&(n - 1)) && (reset_b_at.is_none() || step > reset_b_at.unwrap());
        if b_done && to_b.last() == Some(&(n - 1)) && a.held() == 0 && b.held() == 0 {
            return (to_a, to_b, ab.bytes + ba.bytes, ab.passed + ba.passed);
        }
    }
    panic!("stuck: a got {}, b got {}", to_a.len(), to_b.len());
}

#[test]
fn a_clean_link_delivers_everything_once_in_order() {
    let (to_a, to_b, bytes) = exchange(500, Use::default());
    assert_eq!(to_a, (0..500).collect::<Vec<_>>());
    assert_eq!(to_b, (0..500).collect::<Vec<_>>());
    let (_, _, noisy) = exchange(
        500,
        Use {
            p: 1e-3,
            ..Use::default()
        },
    );
    assert!(noisy > bytes, "repeats cost bytes: {noisy} against {bytes}");
}

#[test]
fn a_noisy_link_delivers_everything_once_in_order() {
    for p in [1e-4, 1e-3, 1e-2, 5e-2] {
        for big in [false, true] {
            let (to_a, to_b, _) = exchange(
                200,
                Use {
                    p,
                    big,
                    ..Use::default()
                },
            );
            assert_eq!(to_a, (0..200).collect::<Vec<_>>(), "p = {p}, big {big}");
            assert_eq!(to_b, (0..200).collect::<Vec<_>>(), "p = {p}, big {big}");
        }
    }
}

#[test]
fn a_lossy_link_cuts_messages_small_and_a_clean_one_does_not() {
    // A link not yet known to be clean cuts small; on a clean one, past its
    // first half kilobyte, a message goes in one frame: the bytes are the
    // messages' own and little more.
    assert_eq!(End::new().fragment(), protocol::arq::MIN_FRAGMENT);
    let (_, _, clean_bytes) = exchange(
        100,
        Use {
            big: true,
            ..Use::default()
        },
    );
    let own = 2 * 100 * (protocol::frame_len_bound(612) as u64);
    assert!(clean_bytes < own * 105 / 100, "{clean_bytes} bytes for {own} of frames");
    // At 1e-2 a 600-byte frame gets through once in 400 tries; in pieces
    // it gets through at about a third of the clean rate.
    let (_, _, lossy_bytes) = exchange(
        100,
        Use {
            p: 1e-2,
            big: true,
            ..Use::default()
        },
    );
    assert!(
        lossy_bytes < 5 * clean_bytes,
        "{lossy_bytes} bytes against {clean_bytes}"
    );
}

#[test]
fn a_receiver_without_room_holds_the_sender_back_and_loses_nothing() {
    for p in [0.0, 1e-3] {
        for big in [false, true] {
            let (to_a, to_b, _) = exchange(
                300,
                Use {
                    p,
                    big,
                    b_busy: true,
                    ..Use::default()
                },
            );
            assert_eq!(to_a, (0..300).collect::<Vec<_>>(), "p = {p}, big {big}");
            assert_eq!(to_b, (0..300).collect::<Vec<_>>(), "p = {p}, big {big}");
        }
    }
}

#[test]
fn an_end_that_was_reset_is_heard_again() {
    let (to_a, to_b, _) = exchange(
        500,
        Use {
            p: 1e-3,
            reset_b_at: Some(3000),
            ..Use::default()
        },
    );
    // What b had before its reset is gone with it; b's messages after the
    // reset start again from 0 and reach a, in order, once.
    let restart = to_a.iter().rposition(|&i| i == 0).unwrap();
    assert!(restart > 0, "a heard b before and after the reset: {to_a:?}");
    assert_eq!(to_a[restart..], (0..500).collect::<Vec<_>>()[..]);
    // a's messages after the reset reach the new b, in order, without repeats.
    assert!(to_b.windows(2).all(|w| w[1] == w[0] + 1), "{to_b:?}");
    assert_eq!(to_b.last(), Some(&499));
}

#[test]
fn results_passed_undecoded_arrive_whole_once_in_order() {
    // Clean, the results go in one frame each; lossy, in pieces put back
    // together before they are passed on.
    for p in [0.0, 1e-3, 1e-2] {
        let (to_a, to_b, _, passed) = exchange_counting(
            150,
            Use {
                p,
                big: true,
                passing: true,
                ..Use::default()
            },
        );
        assert_eq!(to_a, (0..150).collect::<Vec<_>>(), "p = {p}");
        assert_eq!(to_b, (0..150).collect::<Vec<_>>(), "p = {p}");
        assert!(passed >= 300, "p = {p}: {passed} passed undecoded");
    }
}

#[test]
fn a_message_without_room_is_refused_and_leaves_the_queue_as_it_was() {
    // Encoded straight into the queue: one that does not fit is taken out
    // again, and what was queued before goes out alone.
    let mut a: Arq<200> = Arq::new();
    assert!(a.send(&message(1, false)));
    let held = a.held();
    assert!(!a.send(&message(2, true)), "600 bytes in a 200-byte queue");
    assert_eq!(a.held(), held);
    let mut b: Arq<200> = Arq::new();
    let mut got = Vec::new();
    for _ in 0..10 {
        while let Some(&byte) = a.outgoing().first() {
            a.wrote(1);
            if let Some(Heard::Message(m)) = b.push(byte) {
                got.extend(number(&m));
            }
        }
    }
    assert_eq!(got, [1]);
}
