//! The host's end of its link to node 0.

use super::{Arq, Heard};
use crate::Message;
use std::boxed::Box;
use std::collections::VecDeque;
use std::vec::Vec;

/// Postcard bytes the host holds unacknowledged on its link to node 0.
pub const HOST_QUEUE: usize = 32 * 1024;

/// The host's end of its link to node 0: an [`Arq`] with a backlog in front
/// of the window, since the host hands out a whole chain's credit at once.
#[derive(Default)]
pub struct HostEnd {
    pub arq: Box<Arq<HOST_QUEUE>>,
    backlog: VecDeque<Message>,
}

impl HostEnd {
    /// Queues `msg` behind whatever waits for room in the window.
    pub fn send(&mut self, msg: &Message) {
        if *msg == Message::Heartbeat {
            self.arq.send(msg);
        } else {
            self.backlog.push_back(msg.clone());
        }
        self.fill();
    }

    fn fill(&mut self) {
        while let Some(m) = self.backlog.front() {
            if !self.arq.send(m) {
                break;
            }
            self.backlog.pop_front();
        }
    }

    /// Takes one received byte (see [`Arq::push`]).
    pub fn push(&mut self, byte: u8) -> Option<Heard<'_>> {
        self.arq.push(byte)
    }

    /// Everything ready for the wire now, appended to `out`.
    pub fn output(&mut self, out: &mut Vec<u8>) {
        self.fill();
        loop {
            let bytes = self.arq.outgoing();
            if bytes.is_empty() {
                return;
            }
            out.extend_from_slice(bytes);
            let n = bytes.len();
            self.arq.wrote(n);
        }
    }

    /// Messages sent and not yet acknowledged, or not yet sent.
    pub fn unacknowledged(&self) -> usize {
        self.backlog.len() + self.arq.held()
    }
}
