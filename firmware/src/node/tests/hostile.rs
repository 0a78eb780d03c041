//! Scenes no host would send, which a node must refuse rather than trust.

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
