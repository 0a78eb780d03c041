//! The paper's `feedback`: everything bound for the host goes up, whether it
//! comes from the nodes below or from this node's own `render`.

use super::{Clock, Downstream, Router, Side};
use protocol::{ErrorCode, Message, Pixels};

impl Router {
    /// Results and answers from further down: pass them up.
    pub(super) fn feedback_from_below(&mut self, side: Side, mut msg: Message, now: u64) {
        self.heard_from_below(side);
        // A neighbour that has forgotten its id is still the one below.
        if let Message::Error { node, .. } = &mut msg {
            if *node == protocol::UNCOUNTED {
                *node = self.id.wrapping_add(if side == Side::Down { 1 } else { 2 });
            }
        }
        match msg {
            Message::NodeInfo(_)
            | Message::EnumerateEnd { .. }
            | Message::SceneAck { .. }
            | Message::Pixels(_)
            | Message::Error { .. }
            | Message::NodeStats(_)
            | Message::NodeLost { .. }
            | Message::Holding { .. } => {
                self.up().send(&msg, now);
            }
            // Heartbeats end here; requests never travel up.
            _ => {}
        }
    }

    /// A message from below, read or passed up unread, says the link down
    /// is there.
    pub(super) fn heard_from_below(&mut self, side: Side) {
        if side == Side::Down && self.downstream != Downstream::Absent {
            self.downstream = Downstream::Present;
        }
    }

    /// This node's finished patch, once the link up has room for it; then
    /// the next waiting patch goes to `render`. Room for this result's own
    /// frame, not the largest: on a busy link a small result would
    /// otherwise wait for as long as results from below keep coming.
    pub(super) fn feedback_local<C: Clock>(&mut self, clock: &C) {
        let Some(work) = self.rendering.as_ref().filter(|w| w.done()) else {
            return;
        };
        let room = protocol::pixels_frame_bound(work.patch.pixels());
        if !self.ports[self.active_up as usize].has_room_for(room) || !clock.render_ready() {
            return;
        }
        let now = clock.now();
        let elapsed = now.wrapping_sub(work.start);
        let msg = match protocol::pixels::encode(&work.pixels, self.encoding) {
            Some((encoding, data)) => Message::Pixels(Pixels {
                job: work.patch.job,
                patch: work.patch.patch,
                node: self.id,
                encoding,
                idle: work.idle.min(u32::MAX as u64) as u32,
                elapsed: elapsed.min(u32::MAX as u64) as u32,
                ticks: work.ticks.min(u32::MAX as u64) as u32,
                data,
            }),
            None => Message::Error {
                node: self.id,
                code: ErrorCode::TooBig {
                    job: work.patch.job,
                    patch: work.patch.patch,
                },
            },
        };
        let ticks = work.ticks;
        self.up().send(&msg, now);
        self.last_result = Some(now);
        self.patches = self.patches.wrapping_add(1);
        self.busy_ticks = self.busy_ticks.wrapping_add(ticks);
        // The next patch in the same buffer: not a patch's worth of pixels
        // moved about for each.
        match (self.waiting.pop_front(), &mut self.rendering) {
            (Some(next), Some(work)) => work.restart(next),
            _ => self.rendering = None,
        }
    }
}
