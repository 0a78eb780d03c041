//! The messages the link tests send, and how they read them back.

use protocol::{Message, Patch};

/// Message `i`: a request, or with `big` a result of 600 bytes, which a
/// lossy link cuts into pieces.
pub fn message(i: u32, big: bool) -> Message {
    if big {
        return Message::Pixels(protocol::Pixels {
            job: 1,
            patch: i,
            node: 0,
            encoding: protocol::PixelEncoding::Rgb888,
            idle: 0,
            elapsed: 0,
            ticks: 0,
            data: heapless::Vec::from_iter((0..600).map(|k| (k + i) as u8)),
        });
    }
    Message::Render(Patch {
        job: 1,
        patch: i,
        to: 0,
        x: (i % 50) as u16,
        y: 0,
        w: 8,
        h: 8,
    })
}

/// Which message `m` is, checking a big one arrived whole.
pub fn number(m: &Message) -> Option<u32> {
    match m {
        Message::Render(p) => Some(p.patch),
        Message::Pixels(p) => {
            assert!(
                p.data.iter().enumerate().all(|(k, &b)| b == (k as u32 + p.patch) as u8),
                "result {} spliced",
                p.patch
            );
            Some(p.patch)
        }
        _ => None,
    }
}
