//! The sending half: messages queued, cut into pieces as they go, kept
//! until acknowledged, and sent again from where the peer asks.

use super::{flag, isqrt, Arq, LOSS_SPAN, MIN_FRAGMENT, MORE_BIT};
use crate::frame::{encode_payload, serialize, Trailer, MAX_PAYLOAD, TRAILER_LEN};
use crate::ring::ByteRing;
use crate::Message;

/// Bytes a frame adds to its piece of message: trailer, CRC, COBS, delimiter.
const FRAME_OVERHEAD: usize = TRAILER_LEN + 4 + 2 + 1;

/// Frames acknowledged after a loss before the link counts as clean again.
const LOSSY_FRAMES: u8 = 32;

/// Bytes a link carries without a loss before messages go in one frame.
const CLEAN_BYTES: u32 = 512;

/// Pieces ahead of the last acknowledged one on a lossy link.
const LOSSY_IN_FLIGHT: usize = 4;

/// postcard's output straight into the queue, at most `left` bytes: a
/// message is not first encoded into a kilobyte on the stack, cleared and
/// copied, for each one sent (postcard's flavors write to a slice or a Vec).
struct IntoRing<'a, const N: usize> {
    ring: &'a mut ByteRing<N>,
    left: usize,
}

impl<const N: usize> postcard::ser_flavors::Flavor for IntoRing<'_, N> {
    type Output = ();

    fn try_push(&mut self, byte: u8) -> postcard::Result<()> {
        self.left = self.left.checked_sub(1).ok_or(postcard::Error::SerializeBufferFull)?;
        if !self.ring.push(byte) {
            return Err(postcard::Error::SerializeBufferFull);
        }
        Ok(())
    }

    fn try_extend(&mut self, bytes: &[u8]) -> postcard::Result<()> {
        self.left = (self.left.checked_sub(bytes.len())).ok_or(postcard::Error::SerializeBufferFull)?;
        if self.ring.extend(bytes) < bytes.len() {
            return Err(postcard::Error::SerializeBufferFull);
        }
        Ok(())
    }

    fn finalize(self) -> postcard::Result<()> {
        Ok(())
    }
}

impl<const BYTES: usize> Arq<BYTES> {
    /// Whether a message of up to `bytes` postcard bytes can be queued now.
    pub fn has_room_for(&self, bytes: usize) -> bool {
        !self.ends.is_full() && BYTES - self.ring.len() >= bytes
    }

    /// Postcard bytes of messages that can be queued now: none once the
    /// queue holds as many messages as it can count.
    pub fn room(&self) -> usize {
        if self.ends.is_full() {
            0
        } else {
            BYTES - self.ring.len()
        }
    }

    /// Queues `msg`; a heartbeat is not queued but sent once nothing else
    /// is. False if there is no room or `msg` cannot be encoded.
    pub fn send(&mut self, msg: &Message) -> bool {
        if *msg == Message::Heartbeat {
            self.heartbeat_due = true;
            return true;
        }
        if self.ends.is_full() {
            return false;
        }
        let start = self.ring.len();
        let into_ring = IntoRing {
            ring: &mut self.ring,
            left: MAX_PAYLOAD,
        };
        if postcard::serialize_with_flavor::<_, _, ()>(msg, into_ring).is_err() {
            // No room, or too long: what was written goes again.
            self.ring.truncate(start);
            return false;
        }
        self.message_ends();
        true
    }

    /// Queues a message already in postcard bytes (one passed on as it
    /// came, see [`Arq::push_passing`]). False if there is no room.
    pub fn send_payload(&mut self, payload: &[u8]) -> bool {
        if payload.len() > MAX_PAYLOAD || !self.has_room_for(payload.len()) {
            return false;
        }
        self.ring.extend(payload);
        self.message_ends();
        true
    }

    /// The message just queued ends where the ring does.
    fn message_ends(&mut self) {
        let end = self.ring_start.wrapping_add(self.ring.len() as u32);
        let _ = self.ends.push_back(end);
    }

    /// The piece size that loses least link time at the loss rate seen:
    /// a frame of `L` bytes gets through a line that hits each byte with
    /// probability `p` with probability `(1 - p)^L` and carries `L - h`
    /// bytes of message (`h` the frame's own); the best `L` is near
    /// `sqrt(h / p)`. Either direction's loss counts: noise hits both, and
    /// a node hears the scene come down before its results go up.
    pub fn fragment(&self) -> usize {
        let best = |bytes: u32, losses: u32| {
            let frame = isqrt(FRAME_OVERHEAD as u64 * bytes as u64 / losses.max(1) as u64) as usize;
            frame.saturating_sub(FRAME_OVERHEAD).clamp(MIN_FRAGMENT, MAX_PAYLOAD)
        };
        // Until a link has shown it is clean (a scene coming down does), it
        // is taken to lose a frame in what it has carried.
        if self.tx_losses == 0 && self.rx_losses == 0 {
            let seen = self.tx_bytes.max(self.rx_bytes);
            return if seen >= CLEAN_BYTES {
                MAX_PAYLOAD
            } else {
                best(seen, 1)
            };
        }
        let lossy = |bytes, losses| if losses == 0 { MAX_PAYLOAD } else { best(bytes, losses) };
        lossy(self.tx_bytes, self.tx_losses).min(lossy(self.rx_bytes, self.rx_losses))
    }

    /// Pieces that may be on their way unacknowledged: on a lossy link a
    /// loss throws away every piece sent after it, so only a few go ahead.
    fn in_flight_limit(&self) -> usize {
        if self.lossy > 0 {
            LOSSY_IN_FLIGHT
        } else {
            super::WINDOW
        }
    }

    /// Whether a data frame can go now: a piece to send again, or bytes to
    /// cut a new one from.
    fn data_ready(&self) -> bool {
        let more = self.sent < self.pieces.len() || (self.cut < self.ring.len() && !self.pieces.is_full());
        more && self.sent < self.in_flight_limit() && !self.peer_busy && !(self.syn && self.sent > 0)
    }

    /// Whether anything waits to go on the wire.
    pub fn has_output(&self) -> bool {
        // The flags before the queue's arithmetic: a node asks this of
        // every link several times a poll.
        self.out_pos < self.out_len
            || self.go_back
            || self.ack_due
            || self.nak_due
            || self.heartbeat_due
            || self.probe_due
            || self.data_ready()
    }

    /// Forgets everything queued (the link is given up); what is sent next
    /// starts the sequence afresh.
    pub fn clear(&mut self) {
        self.base = self.base.wrapping_add(self.pieces.len() as u8);
        self.ring_start = self.ring_start.wrapping_add(self.ring.len() as u32);
        self.ring.clear();
        self.ends.clear();
        self.pieces.clear();
        self.cut = 0;
        (self.sent, self.sent_ever, self.go_back) = (0, 0, false);
        self.out_pos = self.out_len;
        self.syn = true;
        self.heartbeat_due = false;
    }

    /// The bytes to put on the wire next, empty when there are none; say
    /// with [`Arq::wrote`] how many went.
    pub fn outgoing(&mut self) -> &[u8] {
        if self.out_pos == self.out_len {
            self.stage();
        }
        &self.out[self.out_pos..self.out_len]
    }

    pub fn wrote(&mut self, n: usize) {
        self.out_pos = (self.out_pos + n).min(self.out_len);
    }

    /// The peer expects `ack` next; with `nak`, it asks for everything from
    /// there again.
    pub(super) fn acknowledged(&mut self, ack: u8, nak: bool) {
        let k = ack.wrapping_sub(self.base) as usize;
        if k > self.sent_ever {
            // Not a frame this end has sent: the peer was reset, or this end
            // was. Number what is held from where the peer is; no piece is
            // cut yet but the first, which is sent again. Not once this
            // end's first SYN frame is out, unless the peer asks: the
            // acknowledgement may be older than that frame, which the peer
            // took as a new start, and would then take again.
            if (self.syn && self.sent_ever == 0) || nak {
                self.base = ack;
                (self.sent, self.sent_ever, self.syn) = (0, 0, true);
            }
            return;
        }
        self.syn = false;
        self.lossy = self.lossy.saturating_sub(k as u8);
        for _ in 0..k {
            let len = self.pieces.pop_front().unwrap_or(0) & !MORE_BIT;
            self.cut -= len as usize;
            self.ring.consume(len as usize);
            self.ring_start = self.ring_start.wrapping_add(len as u32);
        }
        while self
            .ends
            .front()
            .is_some_and(|&e| e.wrapping_sub(self.ring_start) as i32 <= 0)
        {
            self.ends.pop_front();
        }
        self.base = ack;
        self.sent = self.sent.saturating_sub(k);
        self.sent_ever -= k;
        if nak && !self.pieces.is_empty() {
            self.go_back = true;
            self.lossy = LOSSY_FRAMES;
            self.tx_losses = self.tx_losses.saturating_add(1);
        }
    }

    fn trailer(&mut self, data: bool, seq: u8) -> Trailer {
        let mut flags = if data { flag::DATA } else { 0 };
        if self.syn {
            flags |= flag::SYN;
        }
        if !self.ample {
            flags |= flag::BUSY;
        }
        let ack = match self.expected {
            Some(e) => {
                flags |= flag::ACK;
                if core::mem::take(&mut self.nak_due) {
                    flags |= flag::NAK;
                }
                e
            }
            None => 0,
        };
        (self.ack_due, self.unacked, self.unacked_bytes) = (false, 0, 0);
        Trailer { flags, seq, ack }
    }

    /// Cuts the next piece from the bytes not yet cut: up to the piece
    /// size, and never past its message's end.
    fn cut_piece(&mut self) {
        let at = self.ring_start.wrapping_add(self.cut as u32);
        let Some(&end) = self.ends.iter().find(|&&e| e.wrapping_sub(at) as i32 > 0) else {
            return;
        };
        let left = end.wrapping_sub(at) as usize;
        let len = left.min(self.fragment());
        if self
            .pieces
            .push_back(len as u16 | if len < left { MORE_BIT } else { 0 })
            .is_ok()
        {
            self.cut += len;
        }
    }

    /// Puts the next frame in `out`: data first, else a bare acknowledgement
    /// or heartbeat.
    fn stage(&mut self) {
        (self.out_pos, self.out_len) = (0, 0);
        if core::mem::take(&mut self.go_back) {
            self.stats.resent = self.stats.resent.wrapping_add(self.sent as u32);
            self.sent = 0;
        }
        // Until the peer answers, one frame at a time, sent again in place
        // of each heartbeat: the peer takes its number as the start.
        if self.syn && self.sent > 0 && !self.peer_busy && core::mem::take(&mut self.heartbeat_due) {
            self.stats.resent = self.stats.resent.wrapping_add(1);
            self.sent = 0;
        }
        let data = self.data_ready();
        if data && self.sent == self.pieces.len() {
            self.cut_piece();
        }
        let mut heartbeat = [0u8; 4];
        let (trailer, skip, len) = if data && self.sent < self.pieces.len() {
            let skip: usize = self
                .pieces
                .iter()
                .take(self.sent)
                .map(|&l| (l & !MORE_BIT) as usize)
                .sum();
            let entry = self.pieces.iter().nth(self.sent).copied().unwrap_or(0);
            let len = (entry & !MORE_BIT) as usize;
            let seq = self.base.wrapping_add(self.sent as u8);
            self.sent += 1;
            self.sent_ever = self.sent_ever.max(self.sent);
            self.probe_due = self.lossy > 0;
            self.tx_bytes = self.tx_bytes.saturating_add((len + FRAME_OVERHEAD) as u32);
            if self.tx_bytes > LOSS_SPAN {
                (self.tx_bytes, self.tx_losses) = (self.tx_bytes / 2, self.tx_losses / 2);
            }
            let mut t = self.trailer(true, seq);
            if entry & MORE_BIT != 0 {
                t.flags |= flag::MORE;
            }
            (t, skip, len)
        } else if self.ack_due || self.nak_due || self.heartbeat_due || self.probe_due {
            self.heartbeat_due = false;
            self.probe_due = false;
            // Every frame before `next` is on the wire already.
            let next = self.base.wrapping_add(if self.syn { 0 } else { self.sent as u8 });
            (self.trailer(false, next), 0, 0)
        } else {
            return;
        };
        let parts = if trailer.flags & flag::DATA != 0 {
            let (a, b) = self.ring.as_slices();
            let cut = |s: &[u8], from: usize, to: usize| (from.min(s.len()), to.min(s.len()));
            let (a0, a1) = cut(a, skip, skip + len);
            let (b0, b1) = cut(b, skip.saturating_sub(a.len()), (skip + len).saturating_sub(a.len()));
            [&a[a0..a1], &b[b0..b1]]
        } else {
            let n = serialize(&Message::Heartbeat, &mut heartbeat).unwrap_or(0);
            [&heartbeat[..n], &[][..]]
        };
        // Only messages that were encoded once are framed here: they fit.
        self.out_len = encode_payload(parts, trailer, &mut self.out).unwrap_or(0);
    }
}
