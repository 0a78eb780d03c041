//! A board that rebooted mid-render comes back: the host counts the chain
//! again (every node keeps its id and its work; the rebooted one gets its
//! id back), sends the job's scene again (nodes holding it pass it on
//! unchanged), and once the board acknowledges it, gives it credits again.

use protocol::{ErrorCode, Message};
use std::time::Duration;

/// Where bringing a board back has got to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// The count is going down the chain.
    Counting,
    /// Counted; the scene is on its way.
    Loading,
}

/// What the render loop is to do for a board coming back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejoinStep {
    /// Send the count down the chain.
    Count,
    /// Send the job's scene.
    SendScene,
}

/// The boards to bring back, one at a time.
#[derive(Debug, Default)]
pub struct Rejoin {
    wanted: Vec<u16>,
    /// The board under way, its phase, and when the phase began.
    current: Option<(u16, Phase, Duration)>,
    /// Boards that came back, and when.
    pub rejoined: Vec<(u16, Duration)>,
}

impl Rejoin {
    /// Board `node` has lost its scene (rebooted): bring it back.
    pub fn want(&mut self, node: u16) {
        if !self.wanted.contains(&node) && self.current.map(|c| c.0) != Some(node) {
            self.wanted.push(node);
        }
    }

    /// What to send now, if anything: a count for the next board, or the
    /// scene again after a phase took longer than `patience`.
    pub fn next(&mut self, now: Duration, patience: Duration) -> Option<RejoinStep> {
        match self.current {
            None if !self.wanted.is_empty() => {
                let node = self.wanted.remove(0);
                self.current = Some((node, Phase::Counting, now));
                Some(RejoinStep::Count)
            }
            // Lost on the way (the node may have been busy past its
            // neighbour's patience): try again, from the count.
            Some((node, _, since)) if now.saturating_sub(since) > patience => {
                self.current = Some((node, Phase::Counting, now));
                Some(RejoinStep::Count)
            }
            _ => None,
        }
    }

    /// Reads what concerns the board coming back. Returns the board when it
    /// holds the scene again, and what to send.
    pub fn hear(&mut self, msg: &Message, job: u16, now: Duration) -> (Option<u16>, Option<RejoinStep>) {
        let Some((node, phase, _)) = self.current else {
            return (None, None);
        };
        match msg {
            Message::NodeInfo(info) if info.id == node && phase == Phase::Counting => {
                self.current = Some((node, Phase::Loading, now));
                (None, Some(RejoinStep::SendScene))
            }
            Message::SceneAck { node: n, job: j, .. } if *n == node && *j == job && phase == Phase::Loading => {
                self.current = None;
                self.rejoined.push((node, now));
                (Some(node), None)
            }
            Message::Error {
                node: n,
                code: ErrorCode::SceneChecksum | ErrorCode::SceneInvalid,
            } if *n == node && phase == Phase::Loading => (None, Some(RejoinStep::SendScene)),
            _ => (None, None),
        }
    }
}
