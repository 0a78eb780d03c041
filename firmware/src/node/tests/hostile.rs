//! What bad input does to a node: requests, scenes and bytes no host
//! would send, which it must refuse rather than trust, and never wedge on.

use super::*;

#[test]
fn a_scene_deeper_or_finer_than_a_node_traces_is_refused() {
    let (depth, samples) = (protocol::MAX_DEPTH, protocol::MAX_SAMPLES);
    for (max_depth, samples, ok) in [
        (depth, samples, true),
        (depth + 1, 1, false),
        (u8::MAX, 1, false),
        (0, samples + 1, false),
        (0, 0, false),
    ] {
        let mut w = world();
        (w.max_depth, w.samples) = (max_depth, samples);
        let mut r = Rig::new();
        for m in scene_of(&w, 1, false) {
            r.up.push(&m);
        }
        r.poll();
        let answer = r.up.take();
        let refused = answer.iter().any(|m| {
            matches!(
                m,
                Message::Error {
                    code: ErrorCode::SceneInvalid,
                    ..
                }
            )
        });
        assert_eq!(!refused, ok, "depth {max_depth}, samples {samples}: {answer:?}");
    }
}

#[test]
fn a_segment_past_the_end_of_memory_is_refused() {
    let mut r = Rig::new();
    let mut msgs = scene(1, false);
    if let Some(Message::SceneSegment { offset, .. }) = msgs.get_mut(1) {
        *offset = u32::MAX;
    }
    for m in &msgs[..2] {
        r.up.push(m);
    }
    r.poll();
    assert!(
        r.up.take().iter().any(|m| matches!(
            m,
            Message::Error {
                code: ErrorCode::SceneInvalid,
                ..
            }
        )),
        "no SceneInvalid"
    );
}

#[test]
fn bad_requests_get_errors_not_panics() {
    let mut r = Rig::new();
    r.up.push(&render(1, 0));
    r.up.push(&render(1, 1));
    r.poll();
    // Said once, and the requests go on to nodes that may hold the scene.
    assert_eq!(r.up.take(), [no_scene()]);
    assert_eq!(r.down.take(), [render(1, 0), render(1, 1)]);
    r.load(1);
    r.up.take();
    let good = corner(1, 0);
    for bad in [
        Patch { x: 30, ..good },
        Patch { w: 0, ..good },
        Patch {
            w: protocol::MAX_PATCH_EDGE + 1,
            h: 1,
            ..good
        },
    ] {
        r.up.push(&Message::Render(bad));
        r.poll();
        assert_eq!(
            r.up.take(),
            [Message::Error {
                node: protocol::UNCOUNTED,
                code: ErrorCode::BadPatch
            }],
            "{bad:?}"
        );
    }
}

#[test]
fn wrong_checksum_is_reported() {
    let mut r = Rig::new();
    for m in scene(1, true) {
        r.up.push(&m);
    }
    r.poll();
    assert_eq!(
        r.up.take(),
        [Message::Error {
            node: protocol::UNCOUNTED,
            code: ErrorCode::SceneChecksum
        }]
    );
}

/// Random messages that decode: random bytes postcard happens to accept,
/// so every variant and field value gets tried, not only garbage.
fn random_messages(seeds: &[StdVec<u8>]) -> StdVec<Message> {
    seeds
        .iter()
        .filter_map(|bytes| postcard::from_bytes::<Message>(bytes).ok())
        .collect()
}

#[test]
fn random_messages_cover_most_kinds() {
    let mut s = 12345u64;
    let seeds: StdVec<StdVec<u8>> = (0..2000)
        .map(|_| {
            (0..24)
                .map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    ((s >> 33) % 16) as u8
                })
                .collect()
        })
        .collect();
    let kinds: std::collections::HashSet<_> = random_messages(&seeds).iter().map(core::mem::discriminant).collect();
    assert!(kinds.len() >= 10, "only {} kinds of message generated", kinds.len());
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    #[test]
    fn any_valid_message_sequence_never_wedges(
        up in proptest::collection::vec(proptest::collection::vec(0u8..16, 1..40), 0..200),
        down in proptest::collection::vec(proptest::collection::vec(0u8..20, 1..40), 0..200),
        ticks in proptest::collection::vec(0u64..400_000, 1..20),
    ) {
        let mut r = Rig::new();
        r.load(1);
        for m in random_messages(&up) {
            r.up.push(&m);
        }
        for m in random_messages(&down) {
            r.down.push(&m);
        }
        for t in ticks {
            r.clock.0.set(r.clock.0.get() + t);
            r.poll();
            r.up.take();
            r.down.take();
        }
        r.up.push(&enumerate(7, 2));
        r.poll();
        let answered = r.up.take().iter().any(|m| matches!(m, Message::NodeInfo(i) if i.id == 7));
        proptest::prop_assert!(answered);
    }

    #[test]
    fn garbage_on_either_link_never_wedges(up in proptest::collection::vec(proptest::num::u8::ANY, 0..4000),
                                            down in proptest::collection::vec(proptest::num::u8::ANY, 0..4000)) {
        let mut r = Rig::new();
        r.load(1);
        r.up.rx.extend(&up);
        r.down.rx.extend(&down);
        r.poll();
        r.up.take();
        // A delimiter ends whatever partial frame the garbage left.
        r.up.rx.push_back(0);
        r.up.push(&enumerate(0, 2));
        r.poll();
        let answered = r.up.take().iter().any(|m| matches!(m, Message::NodeInfo(_)));
        proptest::prop_assert!(answered);
    }
}

#[test]
fn a_flood_of_frames_on_one_link_is_taken_a_bounded_share_a_poll() {
    let mut r = Rig::with_slots(2).loaded(1);
    let n = 100u32;
    for i in 0..n {
        r.up.push(&Message::Render(Patch { to: 1, ..corner(1, i) }));
    }
    // One poll takes at most its share, so the node also gets to its
    // other links, its heartbeats and its patch; the rest comes next poll.
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    r.down.exchange();
    let first = patches(&r.down.take(), false).len();
    let most = crate::node::port::MAX_FRAMES_PER_TAKE;
    assert!(first > 0 && first <= most, "{first} of {n} passed on in one poll");
    let mut all = first;
    for _ in 0..8 {
        r.poll();
        all += patches(&r.down.take(), false).len();
    }
    assert_eq!(all, n as usize, "every request passed on");
}
