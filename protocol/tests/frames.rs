//! The wire, pinned: frames recorded from the framing code in `frames.hex`
//! must come out of `encode` byte for byte, and decode back to the messages
//! they were made from.
//!
//! The file was first written by the hand-written COBS encoder that came
//! before the `cobs` crate, and rewritten for protocol versions since (the
//! framing's COBS is checked against the COBS paper's encoder in frame.rs),
//! so any change of framing shows here. Rewrite it only
//! for a deliberate change of the wire (and bump `PROTOCOL_VERSION`):
//! `RAYCHAIN_RECORD_FRAMES=1 cargo test -p protocol --test frames encoder_reproduces`
//! (that test alone, so no other reads the file while it is written).

use heapless::{String, Vec};
use protocol::*;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/frames.hex");

/// The link trailer of every recorded frame: a data frame, acknowledged.
const TRAILER: Trailer = Trailer {
    flags: protocol::arq::flag::DATA | protocol::arq::flag::ACK,
    seq: 7,
    ack: 9,
};

fn frame(msg: &Message) -> std::vec::Vec<u8> {
    let mut out = [0u8; MAX_FRAME];
    let n = encode(msg, TRAILER, &mut out).unwrap();
    out[..n].to_vec()
}

fn raw_len_and_tail(msg: &Message) -> (usize, usize) {
    // postcard bytes, trailer and CRC, and the run of non-zero bytes that
    // ends them: what decides how COBS closes the frame.
    let mut buf = [0u8; MAX_PAYLOAD];
    let used = postcard::to_slice(msg, &mut buf).unwrap();
    let mut raw = used.to_vec();
    raw.extend_from_slice(&[TRAILER.flags, TRAILER.seq, TRAILER.ack]);
    let crc = checksum(&raw).to_le_bytes();
    raw.extend_from_slice(&crc);
    let tail = raw.iter().rev().take_while(|&&b| b != 0).count();
    (raw.len(), tail)
}

fn pixels(patch: u32, encoding: PixelEncoding, data: &[u8]) -> Message {
    Message::Pixels(Pixels {
        job: 3,
        patch,
        node: 2,
        encoding,
        idle: 0,
        elapsed: 70_000,
        ticks: 65_000,
        data: Vec::from_slice(data).unwrap(),
    })
}

/// A Pixels frame whose last zero is followed by exactly `tail` non-zero
/// bytes (trailer and CRC included): found by trying patch numbers until the CRC has no
/// zero byte. `tail` a multiple of 254 is where COBS encoders differ on
/// whether to close the frame with an empty block.
fn pixels_with_tail(tail: usize) -> Message {
    let after_zero = tail - 4 - 3;
    let mut data = std::vec![0x5Au8; after_zero + 9];
    data[8] = 0;
    for patch in 1..10_000 {
        let m = pixels(patch, PixelEncoding::Rgb888, &data);
        if raw_len_and_tail(&m).1 == tail {
            return m;
        }
    }
    panic!("no patch number gives a tail of {tail}");
}

fn segment(data: &[u8]) -> Message {
    Message::SceneSegment {
        job: 1,
        offset: 192 * 3,
        data: Vec::from_slice(data).unwrap(),
    }
}

/// Every message kind, empty and full payloads, payloads of zeros, and runs
/// around COBS's 254-byte block.
fn messages() -> std::vec::Vec<Message> {
    let mut board = String::new();
    board.push_str("rp2040-pico").unwrap();
    let info = NodeInfo {
        protocol: PROTOCOL_VERSION,
        id: 5,
        firmware: [0, 1, 0],
        board,
        capacity: SceneCapacity {
            bytes: MAX_WORLD_BYTES as u32,
            materials: MAX_MATERIALS as u8,
            spheres: MAX_SPHERES as u8,
            planes: MAX_PLANES as u8,
            lights: MAX_LIGHTS as u8,
        },
        formats: 3,
        slots: 2,
        hard_float: false,
        tick_hz: 1_000_000,
    };
    let counters = LinkCounters {
        bytes_rx: 123_456,
        bytes_tx: u32::MAX,
        frames_dropped: 0,
    };
    let ramp: std::vec::Vec<u8> = (0..MAX_PIXEL_BYTES).map(|i| (i % 255 + 1) as u8).collect();
    let mut sparse = std::vec![0u8; MAX_PIXEL_BYTES];
    for (i, b) in sparse.iter_mut().enumerate().step_by(7) {
        *b = i as u8 | 1;
    }
    let mut out = std::vec![
        Message::Enumerate {
            next_id: 0,
            protocol: PROTOCOL_VERSION,
            heartbeat_ms: 25,
            timeout_ms: 250,
            slots: 2,
        },
        Message::Enumerate {
            next_id: u16::MAX - 1,
            protocol: u16::MAX,
            heartbeat_ms: u16::MAX,
            timeout_ms: 1,
            slots: MAX_SLOTS as u8,
        },
        Message::NodeInfo(info.clone()),
        Message::NodeInfo(NodeInfo {
            board: String::new(),
            hard_float: true,
            tick_hz: 25_000_000,
            ..info
        }),
        Message::EnumerateEnd { nodes: 0 },
        Message::EnumerateEnd { nodes: 300 },
        Message::SceneBegin {
            job: 1,
            len: 1234,
            checksum: 0xDEAD_BEEF,
            encoding: PixelEncoding::Rgb888,
        },
        Message::SceneBegin {
            job: u16::MAX,
            len: 0,
            checksum: 0,
            encoding: PixelEncoding::Rgb565Rle,
        },
        segment(&[]),
        segment(&[0; SEGMENT_BYTES]),
        segment(&ramp[..SEGMENT_BYTES]),
        segment(&sparse[..SEGMENT_BYTES]),
        Message::SceneAck {
            node: 0,
            job: 1,
            checksum: 0x0102_0304,
        },
        Message::Render(Patch {
            job: 1,
            patch: 0,
            to: ANY_NODE,
            x: 0,
            y: 0,
            w: 8,
            h: 8,
        }),
        Message::Render(Patch {
            job: 2,
            patch: 123_456,
            to: 7,
            x: 1000,
            y: 65_535,
            w: FRAME_PATCH_EDGE,
            h: 1,
        }),
        Message::Render(Patch {
            job: 2,
            patch: 9,
            to: 7,
            x: 32,
            y: 64,
            w: MAX_PATCH_EDGE,
            h: MAX_PATCH_EDGE,
        }),
        pixels(0, PixelEncoding::Rgb888, &[]),
        pixels(1, PixelEncoding::Rgb888, &ramp),
        pixels(2, PixelEncoding::Rgb888, &[0; MAX_PIXEL_BYTES]),
        pixels(3, PixelEncoding::Rgb888, &sparse),
        pixels(4, PixelEncoding::Rgb888, &[0xFF; MAX_PIXEL_BYTES]),
        pixels(5, PixelEncoding::Rgb565, &ramp[..MAX_PIXEL_BYTES / 3 * 2]),
        pixels(
            6,
            PixelEncoding::Rgb565Rle,
            &[0x81, 0x00, 0xF8, 0x01, 0x1F, 0x00, 0xE0, 0x07]
        ),
        Message::Report,
        Message::NodeStats(NodeStats {
            node: 4,
            up: counters,
            down: LinkCounters::default(),
            patches: 77,
            busy_ticks: u64::MAX,
            elapsed_ticks: 1 << 40,
        }),
        Message::Heartbeat,
        Message::NodeLost {
            reporter: 2,
            node: 3,
            bypassed: true,
        },
        Message::NodeLost {
            reporter: 0,
            node: 1,
            bypassed: false,
        },
        Message::Audit { seq: 0 },
        Message::Audit { seq: 999 },
        Message::Holding {
            node: 1,
            seq: 2,
            patches: Vec::new(),
        },
        Message::Holding {
            node: 9,
            seq: 3,
            patches: (0..MAX_SLOTS as u32).map(|i| i * 1000).collect(),
        },
    ];
    for code in [
        ErrorCode::ProtocolMismatch,
        ErrorCode::NoScene,
        ErrorCode::BadPatch,
        ErrorCode::NoRoom { patch: 0 },
        ErrorCode::NoRoom { patch: u32::MAX },
        ErrorCode::SceneChecksum,
        ErrorCode::SceneInvalid,
        ErrorCode::FormatUnsupported,
        ErrorCode::TooBig { job: 3, patch: 70_000 },
    ] {
        out.push(Message::Error { node: UNCOUNTED, code });
    }
    // Runs of non-zero bytes around a block, mid-frame and at its end.
    for run in [253, 254, 255, 508] {
        let mut data = std::vec![0x11u8; run + 2];
        data[0] = 0;
        data[run + 1] = 0;
        out.push(pixels(run as u32, PixelEncoding::Rgb888, &data));
    }
    for tail in [253, 254, 255, 508] {
        out.push(pixels_with_tail(tail));
    }
    out
}

fn to_hex(bytes: &[u8]) -> std::string::String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn from_hex(line: &str) -> std::vec::Vec<u8> {
    (0..line.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&line[i..i + 2], 16).unwrap())
        .collect()
}

fn recorded() -> std::vec::Vec<std::vec::Vec<u8>> {
    let text = std::fs::read_to_string(FIXTURE).unwrap();
    text.lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(from_hex)
        .collect()
}

#[test]
fn the_edge_cases_are_what_they_claim() {
    for tail in [253, 254, 255, 508] {
        assert_eq!(raw_len_and_tail(&pixels_with_tail(tail)).1, tail);
    }
}

#[test]
fn encoder_reproduces_the_recorded_frames() {
    let msgs = messages();
    if std::env::var_os("RAYCHAIN_RECORD_FRAMES").is_some() {
        let mut text = std::string::String::from(
            "# Frames as the framing code wrote them, one a line in hex, each after its message.\n\
             # Checked by tests/frames.rs; see there before rewriting.\n",
        );
        for m in &msgs {
            let line = format!("{m:?}");
            text += &format!("# {}\n{}\n", &line[..line.len().min(100)], to_hex(&frame(m)));
        }
        std::fs::write(FIXTURE, text).unwrap();
    }
    let frames = recorded();
    assert_eq!(frames.len(), msgs.len(), "one recorded frame per message");
    for (i, (m, f)) in msgs.iter().zip(&frames).enumerate() {
        assert_eq!(to_hex(&frame(m)), to_hex(f), "frame {i}: {m:?}");
    }
}

#[test]
fn decoder_reads_the_recorded_frames_back() {
    let msgs = messages();
    let mut d = Decoder::new();
    let mut got = std::vec::Vec::new();
    for f in recorded() {
        for &b in &f {
            match d.push(b) {
                Some(Event::Message(m, t)) => {
                    assert_eq!(t, TRAILER);
                    got.push(m)
                }
                Some(Event::Dropped { reason, .. }) => panic!("frame {} dropped: {reason:?}", got.len()),
                None => {}
            }
        }
    }
    assert_eq!(got, msgs);
    assert_eq!(d.stats.dropped, 0);
}

#[test]
fn results_and_requests_are_known_by_their_first_byte() {
    // A node passes results up by their first byte alone, and reads only
    // the patch of a request.
    let mut buf = [0u8; MAX_PAYLOAD];
    for m in messages() {
        let bytes = postcard::to_slice(&m, &mut buf).unwrap();
        assert_eq!(Message::is_pixels(bytes), matches!(m, Message::Pixels(_)), "{m:?}");
        assert_eq!(Message::is_render(bytes), matches!(m, Message::Render(_)), "{m:?}");
        let patch = match &m {
            Message::Render(p) => Some(*p),
            _ => None,
        };
        assert_eq!(Message::render_patch(bytes), patch, "{m:?}");
    }
    assert!(!Message::is_pixels(&[]) && !Message::is_render(&[]));
}

/// A frame as the decoder read it: its trailer and payload, or why it was dropped.
type Read = Result<(Trailer, std::vec::Vec<u8>), DropReason>;

/// What a decoder made of a stream, taken in runs of `run(at)` bytes:
/// every frame, and its counters.
fn decoded(stream: &[u8], mut run: impl FnMut(usize) -> usize) -> (std::vec::Vec<Read>, DecoderStats) {
    let mut d = Decoder::new();
    let mut out = std::vec::Vec::new();
    let mut at = 0;
    while at < stream.len() {
        let end = (at + run(at)).min(stream.len());
        let (taken, frame) = d.push_run(&stream[at..end]);
        assert!(taken > 0 && taken <= end - at, "took {taken} of {}", end - at);
        at += taken;
        if let Some(frame) = frame {
            out.push(frame.map(|t| (t, d.payload().to_vec())));
        }
    }
    (out, d.stats)
}

proptest::proptest! {
    /// A node takes its bytes in runs up to each delimiter; the host byte
    /// by byte. Both read the same frames from any stream, damaged or not.
    #[test]
    fn runs_decode_as_bytes_do(
        cuts in proptest::collection::vec(1usize..80, 1..64),
        hits in proptest::collection::vec((0usize..1 << 16, 1u8..=255), 0..12),
        long in proptest::bool::ANY,
    ) {
        let mut stream: std::vec::Vec<u8> = recorded().concat();
        for (at, x) in hits {
            let at = at % stream.len();
            stream[at] ^= x;
        }
        if long {
            // A frame too long for the decoder, then sound ones.
            let at = stream.len() / 2;
            stream.splice(at..at, std::iter::repeat_n(0x55, MAX_FRAME + 10));
        }
        let bytes = decoded(&stream, |_| 1);
        let runs = decoded(&stream, |at| cuts[at % cuts.len()]);
        proptest::prop_assert_eq!(&runs, &bytes);
        proptest::prop_assert_eq!(bytes.1.bytes as usize, stream.len());
    }
}
