//! The receiving half: frames in order delivered once, pieces put back
//! together, repeats asked for, and the sender held back while there is
//! no room.

use super::{flag, Arq, Heard, Passing, LOSS_SPAN, WINDOW};
use crate::frame::{DropReason, Trailer, MAX_PAYLOAD};
use crate::Message;

/// Frames, or bytes, received before a bare acknowledgement goes back.
const ACK_FRAMES: usize = 4;
const ACK_BYTES: usize = 512;

impl<const BYTES: usize> Arq<BYTES> {
    /// Says whether the user takes a message now, and whether it would
    /// take one more after it. Short of the second, the peer is told BUSY,
    /// so that it holds back rather than send what would be refused; a
    /// change is told at once, and on getting room again, what was refused
    /// is asked for again.
    pub fn set_room(&mut self, ready: bool, ample: bool) {
        let ample = ready && ample;
        if ample != self.ample {
            self.ample = ample;
            self.ack_due = true;
        }
        if ready == self.ready {
            return;
        }
        self.ready = ready;
        if ready && core::mem::take(&mut self.refused) {
            self.nakked = None;
            self.want_repeat();
        }
    }

    /// Forgets a partial frame after a UART error; the sender is asked for
    /// a repeat.
    pub fn line_error(&mut self) {
        self.decoder.reset();
        self.want_repeat();
    }

    /// Takes one received byte.
    pub fn push(&mut self, byte: u8) -> Option<Heard<'_>> {
        Some(match self.push_passing(byte, |_| false)? {
            Passing::Heard(heard) => heard,
            // Nothing is passed undecoded here; were it, it is decoded now.
            Passing::Payload(payload) => decoded(payload),
        })
    }

    /// Takes one received byte, as [`Arq::push`], but hands over a whole
    /// message whose postcard bytes `pass` chooses undecoded: a node passes
    /// results up as they came, without decoding and encoding them again
    /// (on the M0+, copying the decoded message about cost more than the
    /// rest of routing it). Such a message is not read before its trailer
    /// is trusted, so `pass` should choose only kinds of message that come
    /// after the count, when the peer is known to speak this protocol.
    pub fn push_passing(&mut self, byte: u8, pass: impl Fn(&[u8]) -> bool) -> Option<Passing<'_>> {
        self.push_run_passing(&[byte], pass).1
    }

    /// As [`Arq::push_passing`], the received `bytes` up to the end of the
    /// first frame among them: says how many it took (see
    /// [`crate::Decoder::push_run`]), and what the frame they ended gave.
    pub fn push_run_passing(&mut self, bytes: &[u8], pass: impl Fn(&[u8]) -> bool) -> (usize, Option<Passing<'_>>) {
        let (taken, frame) = self.decoder.push_run(bytes);
        self.rx_bytes = self.rx_bytes.saturating_add(taken as u32);
        if self.rx_bytes > LOSS_SPAN {
            (self.rx_bytes, self.rx_losses) = (self.rx_bytes / 2, self.rx_losses / 2);
        }
        (taken, frame.and_then(|frame| self.frame_ended(frame, pass)))
    }

    /// What a frame that ended, sound or not, gives.
    fn frame_ended(&mut self, frame: Result<Trailer, DropReason>, pass: impl Fn(&[u8]) -> bool) -> Option<Passing<'_>> {
        let t = match frame {
            Ok(t) => t,
            Err(reason) => {
                self.rx_losses = self.rx_losses.saturating_add(1);
                self.want_repeat();
                return Some(Passing::Heard(Heard::Dropped { reason, payload: &[] }));
            }
        };
        let more = t.flags & flag::MORE != 0;
        // A whole message in one frame is read before its trailer is
        // trusted: a node of another protocol version has no trailer, and
        // its version must still be read.
        let single = !more && self.reasm_len == 0 && !self.skipping;
        // No message is longer than MAX_PAYLOAD (a frame may be, by a few
        // bytes): one that is goes the way of any that does not decode,
        // dropped before it is acknowledged, as it could not be sent on.
        let single_passes = single && self.decoder.payload().len() <= MAX_PAYLOAD && pass(self.decoder.payload());
        let single = if single && !single_passes {
            match postcard::from_bytes::<Message>(self.decoder.payload()) {
                Ok(m) => Some(m),
                Err(_) => {
                    return Some(Passing::Heard(Heard::Dropped {
                        reason: DropReason::Undecodable,
                        payload: self.decoder.payload(),
                    }))
                }
            }
        } else {
            None
        };
        if t.flags & flag::ACK != 0 {
            self.acknowledged(t.ack, t.flags & flag::NAK != 0);
        }
        self.peer_busy = t.flags & flag::BUSY != 0;
        let syn = t.flags & flag::SYN != 0;
        // Only a sender's first frame after a reset is SYN: rarely summed.
        let syn_sum = if syn && t.flags & flag::DATA != 0 {
            crate::checksum(self.decoder.payload())
        } else {
            0
        };
        if !self.in_order(t, syn_sum) {
            return Some(Passing::Heard(Heard::Link));
        }
        if !self.ready {
            self.refused = true;
            self.stats.refused = self.stats.refused.wrapping_add(1);
            return Some(Passing::Heard(Heard::Link));
        }
        self.expected = Some(t.seq.wrapping_add(1));
        self.last_syn = syn.then_some((t.seq, syn_sum));
        // Acknowledged at once when it matters to the sender: its window
        // holds a few long frames, or it waits on a first (SYN) one. Short
        // frames (requests) are acknowledged four at a time, or with
        // whatever goes back first, or at the next heartbeat.
        // Saturating: a link whose own sending is stuck never stages the
        // frame that would clear these.
        self.unacked = self.unacked.saturating_add(1);
        self.unacked_bytes = self.unacked_bytes.saturating_add(self.decoder.payload().len());
        if self.unacked >= ACK_FRAMES || self.unacked_bytes >= ACK_BYTES || syn {
            self.ack_due = true;
        }
        if self.skipping {
            self.skipping = more;
            return Some(Passing::Heard(Heard::Link));
        }
        if let Some(m) = single {
            return Some(Passing::Heard(Heard::Message(m)));
        }
        if single_passes {
            return Some(Passing::Payload(self.decoder.payload()));
        }
        let piece = self.decoder.payload();
        let end = self.reasm_len + piece.len();
        if end > MAX_PAYLOAD {
            self.reasm_len = 0;
            return Some(Passing::Heard(Heard::Dropped {
                reason: DropReason::Oversize,
                payload: &[],
            }));
        }
        self.reasm[self.reasm_len..end].copy_from_slice(piece);
        self.reasm_len = end;
        if more {
            return Some(Passing::Heard(Heard::Link));
        }
        let whole = &self.reasm[..core::mem::take(&mut self.reasm_len)];
        Some(if pass(whole) {
            Passing::Payload(whole)
        } else {
            Passing::Heard(decoded(whole))
        })
    }

    /// Whether frame `t` is the data frame to deliver next; keeps the
    /// numbering and asks for repeats.
    fn in_order(&mut self, t: Trailer, syn_sum: u32) -> bool {
        let syn = t.flags & flag::SYN != 0;
        let data = t.flags & flag::DATA != 0;
        let Some(e) = self.expected else {
            // Not synchronised yet: take the sender's numbering as it comes,
            // but not a message whose head went before this end was reset.
            if data && !syn && t.flags & flag::MORE != 0 {
                self.resync(t.seq.wrapping_add(1));
                self.skipping = true;
                self.ack_due = true;
                return false;
            }
            self.resync(t.seq);
            return data;
        };
        let behind = (1..=WINDOW as u8).contains(&e.wrapping_sub(t.seq));
        let ahead = (1..=WINDOW as u8).contains(&t.seq.wrapping_sub(e));
        if !data {
            // Everything before this frame was sent before it: a sender
            // further on than this end means the tail was lost.
            if syn && !behind {
                self.resync(t.seq);
            } else if !behind && t.seq != e {
                self.nakked = None;
                self.want_repeat();
            }
            return false;
        }
        if syn {
            if self.last_syn == Some((t.seq, syn_sum)) {
                // The one delivered last, sent again before its
                // acknowledgement reached the sender.
                self.stats.discarded = self.stats.discarded.wrapping_add(1);
                self.ack_due = true;
                return false;
            }
            // The sender was reset: its numbering, and a new message.
            self.resync(t.seq);
            return true;
        }
        if t.seq == e {
            return true;
        }
        self.stats.discarded = self.stats.discarded.wrapping_add(1);
        if ahead {
            self.want_repeat();
        } else {
            // A repeat of one delivered (its acknowledgement was lost), or
            // a number from elsewhere: say where this end is.
            self.ack_due = true;
        }
        false
    }

    fn resync(&mut self, seq: u8) {
        self.expected = Some(seq);
        self.reasm_len = 0;
        self.skipping = false;
    }

    fn want_repeat(&mut self) {
        // Not while refusing: what comes then is asked for once there is room.
        if self.ready && self.expected.is_some() && self.nakked != self.expected {
            self.nakked = self.expected;
            self.nak_due = true;
            self.stats.naks = self.stats.naks.wrapping_add(1);
        }
    }
}

/// A whole message's postcard bytes, read.
fn decoded(payload: &[u8]) -> Heard<'_> {
    match postcard::from_bytes::<Message>(payload) {
        Ok(m) => Heard::Message(m),
        Err(_) => Heard::Dropped {
            reason: DropReason::Undecodable,
            payload,
        },
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::frame::{checksum, TRAILER_LEN};

    /// A sound frame around `payload`, whatever it holds: a data frame,
    /// number 0, SYN.
    fn frame(payload: &[u8]) -> std::vec::Vec<u8> {
        let mut raw = payload.to_vec();
        raw.extend_from_slice(&[flag::DATA | flag::SYN, 0, 0][..TRAILER_LEN]);
        raw.extend_from_slice(&checksum(&raw).to_le_bytes());
        let mut out = std::vec![0u8; raw.len() + raw.len() / 254 + 2];
        let n = cobs::encode(&raw, &mut out);
        out.truncate(n);
        out.push(0);
        out
    }

    #[test]
    fn a_message_longer_than_any_is_dropped_not_passed() {
        for len in [MAX_PAYLOAD, MAX_PAYLOAD + 2] {
            let mut payload = std::vec![0x55u8; len];
            payload[0] = crate::PIXELS_TAG;
            let mut end: Arq<4096> = Arq::new();
            let mut passed = None;
            for b in frame(&payload) {
                match end.push_passing(b, Message::is_pixels) {
                    Some(Passing::Payload(p)) => passed = Some(p.len()),
                    Some(Passing::Heard(Heard::Dropped { reason, .. })) => {
                        assert_eq!(reason, DropReason::Undecodable)
                    }
                    _ => {}
                }
            }
            // Up to the longest message it passes, unread; past it, it is dropped.
            assert_eq!(passed, (len <= MAX_PAYLOAD).then_some(len), "{len} bytes");
        }
    }
}
