//! The links under the paper's processes: a [`Port`] per link queues what
//! goes out until the other end acknowledges it (protocol's [`Arq`]),
//! decodes what comes in, counts both, and keeps the link alive with
//! heartbeats; the node loses a neighbour gone silent and switches to its
//! spare link.

use super::{Downstream, Router};
use embedded_io::{ErrorType, Read, ReadReady, Write, WriteReady};
use protocol::{Arq, Heard, LinkCounters, Message, Passing, Patch, MAX_PAYLOAD};

/// Messages held per link until acknowledged: the largest three.
const TX_QUEUE: usize = 3 * MAX_PAYLOAD;

/// RAM of one link's ARQ state (its queue, window and the frame on its way
/// out, and the decoder of what comes in), as `raychain sizes` reports it.
pub const ARQ_BYTES: usize = core::mem::size_of::<Arq<TX_QUEUE>>();
/// Bytes taken from a UART per read call.
const RX_CHUNK: usize = 128;

/// Most frames one poll takes from one link.
pub(super) const MAX_FRAMES_PER_TAKE: usize = 64;

/// A link as the node needs it: embedded-io's byte traits, and whether a
/// whole frame has come in. The boards' interrupt-fed [`crate::irq_link::QueuedLink`]
/// looks for frames; a link that cannot say takes the default (an
/// `impl Link for L {}` in the link's own crate).
pub trait Link: Read + ReadReady + Write + WriteReady {
    /// Whether the node should route now for what came in: a frame is
    /// whole (its delimiter came), or so many bytes wait that they must be
    /// taken. A busy node renders on through part of a frame, which it could
    /// only decode so far and do nothing with: a 300-byte result takes 3 ms
    /// to come in at 1 Mbaud, and an RP2040's poll costs some 4 400 cycles.
    /// A link that does not look for frames says whether a byte waits.
    fn frame_ready(&mut self) -> bool {
        self.read_ready().unwrap_or(true)
    }
}

impl Link for NoLink {}

/// A spare link that is not wired: reads nothing, swallows writes.
pub struct NoLink;

impl ErrorType for NoLink {
    type Error = core::convert::Infallible;
}
impl ReadReady for NoLink {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(false)
    }
}
impl Read for NoLink {
    fn read(&mut self, _: &mut [u8]) -> Result<usize, Self::Error> {
        Ok(0)
    }
}
impl WriteReady for NoLink {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(true)
    }
}
impl Write for NoLink {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A node's four links: to the previous and the next node, and the spares
/// that bypass them, to the node before the previous and after the next.
pub struct Links<'a, U, D, U2, D2> {
    pub up: &'a mut U,
    pub down: &'a mut D,
    pub up_spare: &'a mut U2,
    pub down_spare: &'a mut D2,
}

/// The node's links: to the previous and next node, and the spares to the
/// node before the previous and after the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Side {
    Up = 0,
    Down = 1,
    UpSpare = 2,
    DownSpare = 3,
}

/// What a frame brought.
// The message is handed over by value, as in protocol's `Heard`.
#[allow(clippy::large_enum_variant)]
enum Received {
    Message(Message),
    /// A request from above: its patch.
    Render(Patch),
    /// A result from below, passed up as it came.
    PassedUp,
}

/// Where a link's frames come from, and for results from below, the port
/// they pass up to.
enum From<'a> {
    Above,
    Below { up: &'a mut Port },
}

pub(super) struct Port {
    pub(super) arq: Arq<TX_QUEUE>,
    chunk: [u8; RX_CHUNK],
    chunk_len: usize,
    chunk_pos: usize,
    pub(super) counters: LinkCounters,
    /// When a frame last arrived, once one has.
    pub(super) heard: Option<u64>,
    /// When a frame was last queued.
    sent: u64,
    /// Silent past the timeout; nothing more is sent here this job.
    pub(super) lost: bool,
}

impl Port {
    pub(super) const fn new() -> Self {
        Port {
            arq: Arq::new(),
            chunk: [0; RX_CHUNK],
            chunk_len: 0,
            chunk_pos: 0,
            counters: LinkCounters {
                bytes_rx: 0,
                bytes_tx: 0,
                frames_dropped: 0,
            },
            heard: None,
            sent: 0,
            lost: false,
        }
    }

    /// Whether a message of up to `bytes` postcard bytes can be queued now.
    pub(super) fn has_room_for(&self, bytes: usize) -> bool {
        self.arq.has_room_for(bytes)
    }

    fn alive(&self) -> bool {
        self.heard.is_some() && !self.lost
    }

    /// Queues `msg` as one frame. Callers check [`Port::has_room`] first, so
    /// a `false` here only means a message that could never be encoded.
    pub(super) fn send(&mut self, msg: &Message, now: u64) -> bool {
        !self.lost && self.arq.send(msg) && self.queued(now)
    }

    /// A heartbeat, unless something else is about to go. Out of line:
    /// inlined in the loop over the ports, the link layer's state made the
    /// M0+ carry a dozen field pointers through every turn of it (about a
    /// quarter of `route`'s own samples in rp2040js's profile).
    #[inline(never)]
    fn keep_alive(&mut self, now: u64) {
        if !self.arq.has_output() {
            self.send(&Message::Heartbeat, now);
        }
    }

    /// Queues a message passed on as its postcard bytes.
    fn send_payload(&mut self, payload: &[u8], now: u64) -> bool {
        !self.lost && self.arq.send_payload(payload) && self.queued(now)
    }

    fn queued(&mut self, now: u64) -> bool {
        self.sent = now;
        true
    }

    /// Marks the neighbour lost and forgets what was queued for it.
    fn lose(&mut self) {
        self.lost = true;
        self.arq.clear();
    }

    /// Next received frame, if one completes from bytes the link has ready.
    /// Of a request from above only the patch is read; a result from below
    /// is not read but passed up as it came.
    fn receive<L: Link>(&mut self, link: &mut L, now: u64, mut from: From<'_>) -> Option<Received> {
        let above = matches!(from, From::Above);
        loop {
            if self.chunk_pos == self.chunk_len {
                if !link.read_ready().unwrap_or(false) {
                    return None;
                }
                match link.read(&mut self.chunk) {
                    Ok(n) if n > 0 => {
                        self.chunk_len = n;
                        self.chunk_pos = 0;
                        self.counters.bytes_rx = self.counters.bytes_rx.wrapping_add(n as u32);
                    }
                    // A UART error (overrun, framing) has lost bytes mid-frame.
                    Err(_) => {
                        self.arq.line_error();
                        self.dropped();
                        return None;
                    }
                    Ok(_) => return None,
                }
            }
            let pass = |p: &[u8]| {
                if above {
                    Message::is_render(p)
                } else {
                    Message::is_pixels(p)
                }
            };
            let (taken, heard) = self
                .arq
                .push_run_passing(&self.chunk[self.chunk_pos..self.chunk_len], pass);
            self.chunk_pos += taken;
            match heard {
                Some(Passing::Heard(Heard::Message(m))) => {
                    self.heard = Some(now);
                    return Some(Received::Message(m));
                }
                Some(Passing::Payload(payload)) => {
                    self.heard = Some(now);
                    if let From::Below { up } = &mut from {
                        up.send_payload(payload, now);
                        return Some(Received::PassedUp);
                    }
                    match Message::render_patch(payload) {
                        Some(patch) => return Some(Received::Render(patch)),
                        None => self.dropped(),
                    }
                }
                Some(Passing::Heard(Heard::Link)) => self.heard = Some(now),
                Some(Passing::Heard(Heard::Dropped { .. })) => self.dropped(),
                None => {}
            }
        }
    }

    /// A frame lost: damaged, cut short by a UART error, or not a message.
    fn dropped(&mut self) {
        self.counters.frames_dropped = self.counters.frames_dropped.wrapping_add(1);
    }

    fn transmit<L: Link>(&mut self, link: &mut L) {
        // Most polls have nothing to send: say so before the work of sending.
        if !self.arq.has_output() {
            return;
        }
        self.send_output(link);
    }

    /// What the link layer has ready, as far as `link` takes it. Apart from
    /// [`Port::transmit`] so that a poll with nothing to send does not pay
    /// for this one's setup (on the M0+, most of an idle poll's cycles).
    #[inline(never)]
    fn send_output<L: Link>(&mut self, link: &mut L) {
        while link.write_ready().unwrap_or(false) {
            let out = self.arq.outgoing();
            if out.is_empty() {
                return;
            }
            match link.write(out) {
                Ok(n) if n > 0 => {
                    self.arq.wrote(n);
                    self.counters.bytes_tx = self.counters.bytes_tx.wrapping_add(n as u32);
                }
                _ => return,
            }
        }
    }
}

impl Router {
    pub(super) fn transmit_all<U: Link, D: Link, U2: Link, D2: Link>(&mut self, links: &mut Links<'_, U, D, U2, D2>) {
        self.ports[Side::Up as usize].transmit(links.up);
        self.ports[Side::Down as usize].transmit(links.down);
        self.ports[Side::UpSpare as usize].transmit(links.up_spare);
        self.ports[Side::DownSpare as usize].transmit(links.down_spare);
    }

    fn port(&mut self, side: Side) -> &mut Port {
        &mut self.ports[side as usize]
    }

    /// The link answers go up: to the previous node, or its spare.
    pub(super) fn up(&mut self) -> &mut Port {
        let s = self.active_up;
        self.port(s)
    }

    /// The link requests go down: to the next node, or past it.
    pub(super) fn down(&mut self) -> &mut Port {
        let s = self.active_down;
        self.port(s)
    }

    /// Passes `msg` down, unless this is the last node: nobody below would
    /// acknowledge it, so it would sit in the link's queue until that was
    /// full and the node refused the host's requests for want of room.
    pub(super) fn send_down(&mut self, msg: &Message, now: u64) {
        if self.downstream != Downstream::Absent {
            self.down().send(msg, now);
        }
    }

    /// Room for whatever one incoming frame can make the node send, and
    /// for what two can: the link layer takes a frame only with the first,
    /// and tells the peer BUSY without the second.
    fn room(&self, from: Side) -> (bool, bool) {
        let up = self.ports[self.active_up as usize].arq.room();
        match from {
            // A message from above is passed down whole, and answered up
            // with a short reply at most: results queued up must not hold
            // back the requests that keep the chain busy.
            Side::Up | Side::UpSpare => {
                let down = if self.downstream == Downstream::Absent {
                    usize::MAX
                } else {
                    self.ports[self.active_down as usize].arq.room()
                };
                let fits = |k: usize| up >= k * protocol::REPLY_ROOM && down >= k * MAX_PAYLOAD;
                (fits(1), fits(2))
            }
            Side::Down | Side::DownSpare => (up >= MAX_PAYLOAD, up >= 2 * MAX_PAYLOAD),
        }
    }

    /// Takes every frame `link` has ready, as long as what it may make the
    /// node send has room: requests from above, results from below.
    ///
    /// Every byte is read, so acknowledgements always get through; a data
    /// frame that finds no room is refused by the link layer, which holds
    /// the sender back and asks for it again once there is room.
    pub(super) fn receive_from<L: Link>(&mut self, side: Side, link: &mut L, now: u64) {
        let port = &self.ports[side as usize];
        if port.chunk_pos == port.chunk_len && !link.read_ready().unwrap_or(false) {
            // Nothing to take in: only say how much room there is, as
            // every poll must (a node that has room again stops saying BUSY).
            let (room, ample) = self.room(side);
            self.ports[side as usize].arq.set_room(room, ample);
            return;
        }
        self.take_frames(side, link, now);
    }

    /// [`Router::receive_from`] with bytes to take, apart so that the many
    /// polls with none do not pay for this one's setup: on the M0+, with
    /// everything a message can do inlined here, its prologue alone was
    /// most of an idle poll's cycles.
    #[inline(never)]
    fn take_frames<L: Link>(&mut self, side: Side, link: &mut L, now: u64) {
        // Bounded, so that a link bringing short frames as fast as they are
        // taken (a PC on the Pico's USB port) cannot keep the node from its
        // heartbeats, its other links and its patch; the rest waits for
        // the next poll, which comes at once.
        for _ in 0..MAX_FRAMES_PER_TAKE {
            let (room, ample) = self.room(side);
            self.ports[side as usize].arq.set_room(room, ample);
            let received = match side {
                Side::Up | Side::UpSpare => self.ports[side as usize].receive(link, now, From::Above),
                // Results from below go up unread: the room for them was
                // made sure of above.
                Side::Down | Side::DownSpare => {
                    let Ok([from, up]) = self.ports.get_disjoint_mut([side as usize, self.active_up as usize]) else {
                        break;
                    };
                    from.receive(link, now, From::Below { up })
                }
            };
            match (side, received) {
                (_, None) => break,
                (Side::Up | Side::UpSpare, Some(Received::Message(msg))) => self.on_upstream(side, msg, now),
                (_, Some(Received::Message(msg))) => self.feedback_from_below(side, msg, now),
                (_, Some(Received::Render(patch))) => self.on_render(side, patch, now),
                (_, Some(Received::PassedUp)) => self.heard_from_below(side),
            }
        }
    }

    /// Neighbours gone silent, and heartbeats on quiet links.
    pub(super) fn check_links(&mut self, now: u64) {
        let silent = |p: &Port, timeout: u64| p.heard.is_some_and(|t| now.saturating_sub(t) > timeout) && !p.lost;
        // The upstream neighbour: switch to the spare if that one lives.
        if silent(&self.ports[self.active_up as usize], self.timeout) {
            let s = self.active_up;
            self.port(s).lose();
            let other = if s == Side::Up { Side::UpSpare } else { Side::Up };
            if self.ports[other as usize].alive() {
                self.active_up = other;
            }
        }
        // The downstream neighbour: report it, bypass it if the spare lives.
        if self.downstream == Downstream::Present && silent(&self.ports[self.active_down as usize], self.timeout) {
            let s = self.active_down;
            self.port(s).lose();
            let lost = self.id.wrapping_add(if s == Side::Down { 1 } else { 2 });
            let bypassed = s == Side::Down && self.ports[Side::DownSpare as usize].alive();
            if bypassed {
                self.active_down = Side::DownSpare;
            } else {
                self.downstream = Downstream::Absent;
            }
            warn!("lost downstream node {}", lost);
            let reporter = self.id;
            self.up().send(
                &Message::NodeLost {
                    reporter,
                    node: lost,
                    bypassed,
                },
                now,
            );
        }
        // Keep quiet links alive.
        for p in &mut self.ports {
            if now.saturating_sub(p.sent) >= self.heartbeat {
                p.keep_alive(now);
            }
        }
    }
}
