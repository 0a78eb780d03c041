//! Link-level ARQ, the same state machine at both ends of every link (node
//! to node, host to node 0): go-back-N over a bounded window.
//!
//! The transputer links of the paper acknowledged every byte in hardware;
//! a UART does not, so a damaged frame would otherwise wait out a patch
//! deadline. Here every data frame carries a sequence number in its
//! [`crate::Trailer`], and every frame, data or not, carries the sender's
//! acknowledgement: the next sequence number it expects. A receiver that
//! sees a gap or a damaged frame asks once for a repeat (NAK); the sender
//! goes back to the first frame not acknowledged and sends from there.
//!
//! A UART link delivers in order, which makes loss easy to see: a frame that
//! is not data (a heartbeat or a bare acknowledgement) is only sent once
//! every data frame before it has gone, so it carries the sender's next
//! sequence number, and a receiver that expected another knows the tail was
//! lost. No retransmission timer is needed: heartbeats bound the wait, and
//! on a link that has lately lost frames the sender follows each burst of
//! data with such a frame at once (a probe), so a lost tail costs a frame
//! time, not a heartbeat period.
//!
//! Go-back-N rather than selective repeat: the window is a few frames (the
//! bytes a node can hold for a link), so going back repeats at most those,
//! and the receiver needs no reorder buffer, which on a node would be one
//! more kilobyte-sized frame a link.
//!
//! On a lossy link a long frame rarely gets through whole, so messages are
//! cut into pieces, each a data frame of its own, sized from the loss rate
//! the link has shown (see [`Arq::fragment`]); a clean link sends every
//! message in one frame. A piece is cut when it is first sent and keeps its
//! cut until acknowledged, since the receiver may already hold it.
//!
//! A receiver takes a data frame only when its user has room for what the
//! message will make it send; until then it says BUSY in every frame (as
//! HDLC's receiver-not-ready), refuses what still arrives, and asks for it
//! again once it has room. So a node reads every byte its links bring,
//! and an acknowledgement never waits behind a message that cannot be taken.
//!
//! After a reset (a reboot, a new host, a link lost and given up) a sender
//! marks its frames SYN until it is acknowledged, and the receiver takes a
//! SYN frame's number as its new start unless it is the very frame it has
//! just had (the same number and payload: sent again, its acknowledgement
//! lost). A receiver reset mid-message takes in the rest of that message
//! without delivering it.

#[cfg(feature = "std")]
mod host;
mod receive;
mod send;

use crate::frame::{Decoder, DropReason, MAX_FRAME, MAX_PAYLOAD};
use crate::ring::ByteRing;
use crate::Message;
use heapless::Deque;
#[cfg(feature = "std")]
pub use host::{HostEnd, HOST_QUEUE};

/// Most frames sent and not yet acknowledged on one link: under half the
/// 8-bit sequence space, so an old frame is never taken for a new one.
pub const WINDOW: usize = 96;

/// Smallest piece a message is cut into on a lossy link.
pub const MIN_FRAGMENT: usize = 48;

/// [`crate::Trailer::flags`] bits.
pub mod flag {
    /// A data frame: `seq` is its number and the receiver delivers it once.
    pub const DATA: u8 = 1;
    /// The sender was reset: take this frame's number as the start.
    pub const SYN: u8 = 2;
    /// `ack` is valid (the sender has heard from this link).
    pub const ACK: u8 = 4;
    /// Send again from `ack` on.
    pub const NAK: u8 = 8;
    /// The sender of this frame takes no data now: hold it back.
    pub const BUSY: u8 = 16;
    /// A piece of a message that goes on in the next data frame.
    pub const MORE: u8 = 32;
}

/// What one received byte completed.
#[derive(Debug)]
// The message is handed over by value, as in [`crate::Event`].
#[allow(clippy::large_enum_variant)]
pub enum Heard<'a> {
    /// A message, whole and in order: deliver it.
    Message(Message),
    /// A valid frame with nothing to deliver: a heartbeat, an
    /// acknowledgement, a piece of a message, a repeat or a frame after a gap.
    Link,
    /// A damaged frame (see [`crate::Event::Dropped`]).
    Dropped { reason: DropReason, payload: &'a [u8] },
}

/// What one received byte completed, where some messages are passed on
/// undecoded (see [`Arq::push_passing`]).
#[derive(Debug)]
// As in [`Heard`]: the message is handed over by value.
#[allow(clippy::large_enum_variant)]
pub enum Passing<'a> {
    /// A message chosen to pass, whole and in order: its postcard bytes.
    Payload(&'a [u8]),
    Heard(Heard<'a>),
}

/// What the link layer did, for `raychain`'s figures.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ArqStats {
    /// Data frames sent again after a NAK.
    pub resent: u32,
    /// Data frames received twice or out of order, and not delivered.
    pub discarded: u32,
    /// Repeats asked for.
    pub naks: u32,
    /// Data frames refused for want of room, to come again.
    pub refused: u32,
}

/// One end of a link: a queue of messages to send, kept until the other end
/// acknowledges them, and the decoder of what comes back. `BYTES` bounds
/// the postcard bytes of the messages queued and unacknowledged.
pub struct Arq<const BYTES: usize> {
    decoder: Decoder,
    // Sending.
    /// Postcard bytes of every message not yet acknowledged, oldest first.
    ring: ByteRing<BYTES>,
    /// Where in the byte stream the ring starts, and where each message in
    /// it ends (wrapping counts).
    ring_start: u32,
    ends: Deque<u32, WINDOW>,
    /// The pieces cut so far and not acknowledged, in sequence order, each
    /// with [`MORE_BIT`]; the first is number `base`. `cut` is their bytes:
    /// the ring from its start, cut.
    pieces: Deque<u16, WINDOW>,
    cut: usize,
    base: u8,
    /// Pieces sent since the last go-back, and sent at least once.
    sent: usize,
    sent_ever: usize,
    go_back: bool,
    syn: bool,
    heartbeat_due: bool,
    /// The peer said BUSY: no data frames until it says otherwise.
    peer_busy: bool,
    /// Frames to go before a link that lost one counts as clean again;
    /// while above zero, bursts of data end with a probe.
    lossy: u8,
    probe_due: bool,
    /// Bytes sent and repeats asked for, and bytes received and frames
    /// damaged, lately: the loss rates that size the pieces.
    tx_bytes: u32,
    tx_losses: u32,
    rx_bytes: u32,
    rx_losses: u32,
    /// The frame on its way to the wire.
    out: [u8; MAX_FRAME],
    out_len: usize,
    out_pos: usize,
    // Receiving.
    /// The next sequence number to deliver, once synchronised.
    expected: Option<u8>,
    /// The pieces of a message received so far.
    reasm: [u8; MAX_PAYLOAD],
    reasm_len: usize,
    ack_due: bool,
    /// Frames and bytes delivered since the last acknowledgement went.
    unacked: usize,
    unacked_bytes: usize,
    nak_due: bool,
    /// The number a NAK was last sent for: one NAK per gap.
    nakked: Option<u8>,
    /// Whether this end's user takes a message now, and one more.
    ready: bool,
    ample: bool,
    /// A data frame was refused while not ready.
    refused: bool,
    /// The number and payload checksum of the SYN frame delivered last,
    /// while its sender stays in SYN: a SYN frame is taken again only if it
    /// is another. Its number alone cannot tell: a sender reset after `n`
    /// frames starts from 0, which is `n - 1` for a peer that was at `n`.
    last_syn: Option<(u8, u32)>,
    /// Synchronised on a piece that was not its message's first: the rest
    /// of that message is taken in and not delivered.
    skipping: bool,
    pub stats: ArqStats,
}

/// Bytes over which a loss rate is taken: older ones count half.
const LOSS_SPAN: u32 = 64 * 1024;

/// Marks a piece that is not its message's last.
const MORE_BIT: u16 = 0x8000;

impl<const BYTES: usize> Default for Arq<BYTES> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const BYTES: usize> Arq<BYTES> {
    pub const fn new() -> Self {
        Arq {
            decoder: Decoder::new(),
            ring: ByteRing::new(),
            ring_start: 0,
            ends: Deque::new(),
            pieces: Deque::new(),
            cut: 0,
            base: 0,
            sent: 0,
            sent_ever: 0,
            go_back: false,
            syn: true,
            heartbeat_due: false,
            peer_busy: false,
            lossy: 0,
            probe_due: false,
            tx_bytes: 0,
            tx_losses: 0,
            rx_bytes: 0,
            rx_losses: 0,
            out: [0; MAX_FRAME],
            out_len: 0,
            out_pos: 0,
            expected: None,
            reasm: [0; MAX_PAYLOAD],
            reasm_len: 0,
            ack_due: false,
            unacked: 0,
            unacked_bytes: 0,
            nak_due: false,
            nakked: None,
            ready: true,
            ample: true,
            refused: false,
            last_syn: None,
            skipping: false,
            stats: ArqStats {
                resent: 0,
                discarded: 0,
                naks: 0,
                refused: 0,
            },
        }
    }

    /// Postcard bytes queued or waiting for acknowledgement.
    pub fn held(&self) -> usize {
        self.ring.len()
    }
}

/// The integer square root, rounded down.
fn isqrt(n: u64) -> u64 {
    let mut x = n;
    let mut y = x.div_ceil(2);
    while y < x {
        x = y;
        y = (x + n / x) / 2;
    }
    x
}
