//! Framing: COBS over the postcard bytes, a link trailer and a CRC, ended
//! by `0x00`.
//!
//! The trailer (three bytes: flags, sequence number, acknowledgement) is the
//! link layer's, read by [`crate::arq`]; it comes after the message so that
//! a `NodeInfo`'s version prefix stays first in every protocol version.
//!
//! The CRC is CRC-32C (Castagnoli). Frames run up to about a kilobyte and
//! links may flip or drop bytes at rates near 1e-4; a 16-bit check would let
//! one corrupted frame in 65 536 through, which a long render reaches. CRC-32C
//! keeps a Hamming distance of at least 4 over our whole frame length and
//! misses one random corruption in 4e9; it is also the polynomial that most
//! hardware CRC units offer, should a board want to offload it.

use crate::message::{Message, MAX_PIXEL_BYTES};

/// Largest postcard encoding of one [`Message`]. Fixes every frame buffer.
pub const MAX_PAYLOAD: usize = 1024;
const CRC_LEN: usize = 4;
/// Bytes of [`Trailer`] on the wire.
pub const TRAILER_LEN: usize = 3;
/// Largest encoded frame on the wire, delimiter included: COBS adds one byte
/// per 254 and one at the start.
pub const MAX_FRAME: usize = frame_len_bound(MAX_PAYLOAD);

/// Longest frame a message of `payload` postcard bytes can make.
pub const fn frame_len_bound(payload: usize) -> usize {
    let raw = payload + TRAILER_LEN + CRC_LEN;
    raw + raw / 254 + 2 + 1
}

/// What the link layer adds to every frame (see [`crate::arq`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Trailer {
    /// [`crate::arq::flag`] bits.
    pub flags: u8,
    /// A data frame's sequence number; on any other frame the sender's next.
    pub seq: u8,
    /// The next sequence number the sender of this frame expects to receive.
    pub ack: u8,
}

impl Trailer {
    fn to_bytes(self) -> [u8; TRAILER_LEN] {
        [self.flags, self.seq, self.ack]
    }

    fn from_bytes(b: &[u8]) -> Self {
        Trailer {
            flags: b[0],
            seq: b[1],
            ack: b[2],
        }
    }
}

/// Most postcard bytes of any message a node sends up in answer to one
/// from above: [`Message::NodeInfo`], [`Message::NodeStats`],
/// [`Message::Holding`] with every slot, an error or an acknowledgement.
pub const MAX_REPLY_PAYLOAD: usize = 200;

/// Room a node keeps on its link up before it reads from above: the
/// answers one message from above can make (a count ends with two).
pub const REPLY_ROOM: usize = 2 * frame_len_bound(MAX_REPLY_PAYLOAD);

/// Most postcard bytes a [`crate::Pixels`] takes besides its data: the
/// message tag, every field as its longest varint, the data's length.
pub const PIXELS_HEADER_MAX: usize = 1 + 3 + 5 + 3 + 1 + 5 + 5 + 5 + 2;

/// Longest frame of a result of `pixels` pixels: no code makes a patch
/// bigger than RGB888 (QOI falls back to it), and none carries more than
/// [`MAX_PIXEL_BYTES`], so its frame is at most this.
pub const fn pixels_frame_bound(pixels: usize) -> usize {
    let data = 3 * pixels;
    frame_len_bound(PIXELS_HEADER_MAX + if data < MAX_PIXEL_BYTES { data } else { MAX_PIXEL_BYTES })
}

const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// CRC-32C of `bytes`, also used for the scene checksum.
pub fn checksum(bytes: &[u8]) -> u32 {
    CRC32C.checksum(bytes)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// The message does not fit [`MAX_PAYLOAD`] or the output buffer.
    TooLarge,
}

/// Encodes `msg` as one complete frame into `out`; returns the frame length.
pub fn encode(msg: &Message, trailer: Trailer, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    let used = postcard::to_slice(msg, &mut payload)
        .map_err(|_| EncodeError::TooLarge)?
        .len();
    encode_payload([&payload[..used], &[]], trailer, out)
}

/// Postcard bytes of `msg` into `out`; returns how many.
pub fn serialize(msg: &Message, out: &mut [u8]) -> Result<usize, EncodeError> {
    Ok(postcard::to_slice(msg, out).map_err(|_| EncodeError::TooLarge)?.len())
}

/// Frames a message already in postcard bytes, given in two parts (as a
/// ring buffer holds it). The parts, trailer and CRC are COBS-encoded
/// straight into `out`, without first being copied together: on an M0+
/// clearing and filling that kilobyte cost a tenth of routing a frame.
pub fn encode_payload(parts: [&[u8]; 2], trailer: Trailer, out: &mut [u8]) -> Result<usize, EncodeError> {
    if parts[0].len() + parts[1].len() > MAX_PAYLOAD {
        return Err(EncodeError::TooLarge);
    }
    let trailer = trailer.to_bytes();
    let mut digest = CRC32C.digest();
    digest.update(parts[0]);
    digest.update(parts[1]);
    digest.update(&trailer);
    let crc = digest.finalize().to_le_bytes();
    let n = crate::cobs::encode(&[parts[0], parts[1], &trailer, &crc], out).ok_or(EncodeError::TooLarge)?;
    *out.get_mut(n).ok_or(EncodeError::TooLarge)? = 0;
    Ok(n + 1)
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// Longer than [`MAX_FRAME`] before its delimiter.
    Oversize,
    /// The COBS structure is broken (a code byte points past the end).
    Cobs,
    /// The CRC does not match.
    Crc,
    /// CRC good but postcard could not decode a known message; on a sound
    /// link this means the peer speaks another protocol version.
    Undecodable,
}

/// One thing the decoder found in the byte stream.
// The message is handed over by value: without alloc it cannot be boxed,
// and it is moved once, to the caller.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Event<'a> {
    Message(Message, Trailer),
    /// A frame was dropped. For [`DropReason::Undecodable`] the CRC-checked
    /// payload is given so a caller can still read a version prefix.
    Dropped {
        reason: DropReason,
        payload: &'a [u8],
    },
}

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct DecoderStats {
    pub frames: u32,
    pub dropped: u32,
    pub bytes: u32,
}

/// Streaming frame decoder: feed it bytes in chunks of any size.
///
/// It holds at most one frame. On any damage it drops what it has, counts
/// it, and resynchronises at the next `0x00`.
pub struct Decoder {
    buf: [u8; MAX_FRAME],
    len: usize,
    overflow: bool,
    /// Length of the last sound frame's payload.
    payload_len: usize,
    pub stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME],
            len: 0,
            overflow: false,
            payload_len: 0,
            stats: DecoderStats {
                frames: 0,
                dropped: 0,
                bytes: 0,
            },
        }
    }

    /// Forgets any partial frame (for instance after a link reset).
    pub fn reset(&mut self) {
        self.len = 0;
        self.overflow = false;
    }

    /// Pushes one byte. Returns an event when the byte ends a frame.
    pub fn push(&mut self, byte: u8) -> Option<Event<'_>> {
        let trailer = match self.push_frame(byte)? {
            Ok(t) => t,
            Err(reason) => return Some(Event::Dropped { reason, payload: &[] }),
        };
        match postcard::from_bytes::<Message>(self.payload()) {
            Ok(msg) => Some(Event::Message(msg, trailer)),
            Err(_) => Some(self.dropped(DropReason::Undecodable, self.payload_len)),
        }
    }

    /// Pushes one byte. When it ends a frame, gives the frame's trailer if
    /// it is sound (its payload is then [`Decoder::payload`]), or why not.
    pub fn push_frame(&mut self, byte: u8) -> Option<Result<Trailer, DropReason>> {
        self.push_run(&[byte]).1
    }

    /// Pushes `bytes` up to the first frame delimiter and it, at one copy:
    /// says how many it took and, if they ended a frame, what
    /// [`Decoder::push_frame`] says of it. On an RP2040 taking a frame a
    /// byte a call cost more than checking and decoding it.
    pub fn push_run(&mut self, bytes: &[u8]) -> (usize, Option<Result<Trailer, DropReason>>) {
        let end = bytes.iter().position(|&b| b == 0);
        let body = &bytes[..end.unwrap_or(bytes.len())];
        let kept = body.len().min(self.buf.len() - self.len);
        self.buf[self.len..self.len + kept].copy_from_slice(&body[..kept]);
        self.len += kept;
        self.overflow |= kept < body.len();
        let taken = end.map_or(bytes.len(), |i| i + 1);
        self.stats.bytes = self.stats.bytes.wrapping_add(taken as u32);
        (taken, end.and_then(|_| self.end_frame()))
    }

    /// At a delimiter: the frame that ended, if one did.
    fn end_frame(&mut self) -> Option<Result<Trailer, DropReason>> {
        let len = core::mem::replace(&mut self.len, 0);
        self.payload_len = 0;
        let broken = |d: &mut Self, reason| {
            d.dropped(reason, 0);
            Some(Err(reason))
        };
        if core::mem::replace(&mut self.overflow, false) {
            return broken(self, DropReason::Oversize);
        }
        if len == 0 {
            // Back-to-back delimiters: a sender may use them to resync.
            return None;
        }
        let Some(n) = crate::cobs::decode_in_place(&mut self.buf[..len]) else {
            return broken(self, DropReason::Cobs);
        };
        if n < TRAILER_LEN + CRC_LEN + 1 {
            return broken(self, DropReason::Cobs);
        }
        let (checked, crc) = self.buf[..n].split_at(n - CRC_LEN);
        if checksum(checked).to_le_bytes() != crc {
            return broken(self, DropReason::Crc);
        }
        self.payload_len = checked.len() - TRAILER_LEN;
        self.stats.frames = self.stats.frames.wrapping_add(1);
        Some(Ok(Trailer::from_bytes(&checked[self.payload_len..])))
    }

    /// The payload of the last sound frame, until the next byte.
    pub fn payload(&self) -> &[u8] {
        &self.buf[..self.payload_len]
    }

    fn dropped(&mut self, reason: DropReason, payload_len: usize) -> Event<'_> {
        self.stats.dropped = self.stats.dropped.wrapping_add(1);
        Event::Dropped {
            reason,
            payload: &self.buf[..payload_len],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::*;
    use heapless::Vec;

    fn frame(msg: &Message) -> heapless::Vec<u8, MAX_FRAME> {
        let mut out = [0u8; MAX_FRAME];
        let n = encode(msg, Trailer::default(), &mut out).unwrap();
        Vec::from_slice(&out[..n]).unwrap()
    }

    fn decode_all(d: &mut Decoder, bytes: &[u8]) -> (heapless::Vec<Message, 64>, u32) {
        let mut msgs = Vec::new();
        let before = d.stats.dropped;
        for &b in bytes {
            if let Some(Event::Message(m, _)) = d.push(b) {
                msgs.push(m).unwrap();
            }
        }
        (msgs, d.stats.dropped - before)
    }

    fn big_pixels() -> Message {
        let mut data = Vec::new();
        for i in 0..MAX_PIXEL_BYTES {
            data.push((i % 7) as u8).unwrap();
        }
        Message::Pixels(Pixels {
            job: 1,
            patch: 99,
            node: 3,
            encoding: PixelEncoding::Rgb888,
            idle: u32::MAX,
            elapsed: u32::MAX,
            ticks: u32::MAX,
            data,
        })
    }

    #[test]
    fn every_answer_fits_the_reply_room() {
        let counters = LinkCounters {
            bytes_rx: u32::MAX,
            bytes_tx: u32::MAX,
            frames_dropped: u32::MAX,
        };
        let answers = [
            Message::NodeInfo(NodeInfo {
                protocol: u16::MAX,
                id: NodeId::MAX,
                firmware: [u8::MAX; 3],
                board: heapless::String::try_from("x".repeat(BOARD_NAME_LEN).as_str()).unwrap(),
                capacity: SceneCapacity {
                    bytes: u32::MAX,
                    materials: u8::MAX,
                    spheres: u8::MAX,
                    planes: u8::MAX,
                    lights: u8::MAX,
                },
                formats: u8::MAX,
                slots: u8::MAX,
                hard_float: true,
                tick_hz: u32::MAX,
            }),
            Message::NodeStats(NodeStats {
                node: NodeId::MAX,
                up: counters,
                down: counters,
                patches: u32::MAX,
                busy_ticks: u64::MAX,
                elapsed_ticks: u64::MAX,
            }),
            Message::Holding {
                node: NodeId::MAX,
                seq: u16::MAX,
                patches: Vec::from_iter([u32::MAX; MAX_SLOTS]),
            },
        ];
        for m in &answers {
            let mut raw = [0u8; MAX_PAYLOAD];
            let n = postcard::to_slice(m, &mut raw).unwrap().len();
            assert!(n <= MAX_REPLY_PAYLOAD, "{n} bytes: {m:?}");
        }
    }

    #[test]
    fn a_result_frame_is_never_longer_than_its_bound() {
        for pixels in [1, 2, 4, 16, 63, 64, 85, 128, 200, 256, 257, MAX_PATCH_PIXELS] {
            // Every field at its longest varint, data that COBS cannot
            // shorten, as much as a result carries.
            let data = Vec::from_iter((0..(pixels * 3).min(MAX_PIXEL_BYTES)).map(|i| (i % 255 + 1) as u8));
            let msg = Message::Pixels(Pixels {
                job: u16::MAX,
                patch: u32::MAX,
                node: u16::MAX,
                encoding: PixelEncoding::Rgb888,
                idle: u32::MAX,
                elapsed: u32::MAX,
                ticks: u32::MAX,
                data,
            });
            let n = frame(&msg).len();
            let bound = pixels_frame_bound(pixels);
            assert!(n <= bound && bound <= n + 4, "{pixels} px: frame {n}, bound {bound}");
        }
    }

    #[test]
    fn largest_message_fits() {
        let f = frame(&big_pixels());
        assert!(f.len() <= MAX_FRAME);
        assert_eq!(f.iter().filter(|&&b| b == 0).count(), 1, "only the delimiter is zero");
        let (m, dropped) = decode_all(&mut Decoder::new(), &f);
        assert_eq!(dropped, 0);
        assert_eq!(m[0], big_pixels());
    }

    #[test]
    fn any_chunking_decodes_the_same() {
        let msgs = [
            Message::Enumerate {
                next_id: 0,
                protocol: PROTOCOL_VERSION,
                heartbeat_ms: 20,
                timeout_ms: 200,
                slots: 2,
            },
            big_pixels(),
            Message::Report,
        ];
        let mut stream: std::vec::Vec<u8> = std::vec::Vec::new();
        for m in &msgs {
            stream.extend_from_slice(&frame(m));
        }
        for chunk in [1, 2, 3, 7, 64, 1000, stream.len()] {
            let mut d = Decoder::new();
            let mut got = std::vec::Vec::new();
            for c in stream.chunks(chunk) {
                for &b in c {
                    if let Some(Event::Message(m, _)) = d.push(b) {
                        got.push(m);
                    }
                }
            }
            assert_eq!(got.as_slice(), &msgs[..], "chunk size {chunk}");
        }
    }

    #[test]
    fn truncated_frame_is_dropped_and_next_survives() {
        let a = frame(&big_pixels());
        let b = frame(&Message::Report);
        let mut stream = std::vec::Vec::new();
        stream.extend_from_slice(&a[..a.len() / 2]);
        stream.push(0); // the cut frame ends early
        stream.extend_from_slice(&b);
        let (m, dropped) = decode_all(&mut Decoder::new(), &stream);
        assert_eq!(dropped, 1);
        assert_eq!(m.as_slice(), &[Message::Report]);
    }

    #[test]
    fn every_single_byte_flip_is_caught() {
        let good = frame(&Message::Render(Patch {
            job: 7,
            patch: 1234,
            to: crate::ANY_NODE,
            x: 16,
            y: 32,
            w: 8,
            h: 8,
        }));
        for i in 0..good.len() - 1 {
            for bit in 0..8 {
                let mut bad = good.clone();
                bad[i] ^= 1 << bit;
                let mut d = Decoder::new();
                let (m, _) = decode_all(&mut d, &bad);
                // A flip may create a 0x00 and split the frame; nothing may decode.
                assert!(m.is_empty(), "byte {i} bit {bit} slipped through");
                // The decoder is ready for the next frame.
                let (m, _) = decode_all(&mut d, &[&[0u8][..], &good[..]].concat());
                assert_eq!(m.len(), 1);
            }
        }
    }

    #[test]
    fn oversize_is_dropped_and_resyncs() {
        let mut stream = std::vec![0x55u8; MAX_FRAME * 3];
        stream.push(0);
        stream.extend_from_slice(&frame(&Message::Report));
        let mut d = Decoder::new();
        let (m, dropped) = decode_all(&mut d, &stream);
        assert_eq!(dropped, 1);
        assert_eq!(m.as_slice(), &[Message::Report]);
    }

    #[test]
    fn unknown_variant_is_reported_with_payload() {
        // A valid frame (good CRC) carrying a variant this version lacks.
        let payload = [200u8, 1, 2, 3];
        let mut raw = std::vec::Vec::from(payload);
        raw.extend_from_slice(&[0; TRAILER_LEN]);
        raw.extend_from_slice(&checksum(&raw).to_le_bytes());
        let mut out = [0u8; 64];
        let n = crate::cobs::encode(&[&raw], &mut out).unwrap();
        let mut d = Decoder::new();
        let mut seen = None;
        for &b in out[..n].iter().chain([0u8].iter()) {
            if let Some(Event::Dropped { reason, payload }) = d.push(b) {
                seen = Some((reason, std::vec::Vec::from(payload)));
            }
        }
        assert_eq!(seen, Some((DropReason::Undecodable, payload.to_vec())));
    }

    extern crate std;
    proptest::proptest! {
        #[test]
        fn never_panics_and_resyncs(garbage in proptest::collection::vec(proptest::num::u8::ANY, 0..3000)) {
            let mut d = Decoder::new();
            for &b in &garbage { let _ = d.push(b); }
            let mut stream = std::vec![0u8];
            stream.extend_from_slice(&frame(&Message::Report));
            let (m, _) = decode_all(&mut d, &stream);
            proptest::prop_assert_eq!(m.as_slice(), &[Message::Report]);
        }

    }
}
