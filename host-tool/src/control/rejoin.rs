//! A board that rebooted mid-render, or whose link came back after it was
//! given up, comes back: the host counts the chain again (every node keeps
//! its id and its work; a rebooted one gets its id back, and a node whose
//! neighbour was lost probes for it again), sends the job's scene again
//! (nodes holding it pass it on and acknowledge it again), and once the
//! board acknowledges it, gives it and the nodes beyond it that answered
//! the count credits again. A board that does not answer is tried again
//! later (its link may still be down), a few times.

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

/// Counts a board is given to answer in before it stays out.
const TRIES: u8 = 4;

/// The boards to bring back, one at a time.
#[derive(Debug, Default)]
pub struct Rejoin {
    /// Each board to bring back, the tries it has had, and when it may be
    /// tried next.
    wanted: Vec<(u16, u8, Duration)>,
    /// The board under way, its phase, and when the phase began.
    current: Option<(u16, Phase, Duration)>,
    /// Who answered the count under way, whether it has ended, and whether
    /// the board has acknowledged the scene: it is back when both are in.
    counted: Vec<u16>,
    count_ended: bool,
    acked: bool,
    /// A bypass carries the chain: a count would undo it.
    forbidden: bool,
    /// Tries the board under way has had before this one, and the wait
    /// before the next.
    tries: u8,
    last_patience: Duration,
    /// Boards that came back, and when.
    pub rejoined: Vec<(u16, Duration)>,
}

impl Rejoin {
    /// Board `node` has lost its scene (rebooted) or was lost: try to bring
    /// it back.
    pub fn want(&mut self, node: u16) {
        let queued = self.wanted.iter().any(|w| w.0 == node);
        if !self.forbidden && !queued && self.current.map(|c| c.0) != Some(node) {
            self.wanted.push((node, 0, Duration::ZERO));
        }
    }

    /// The board under way did not come back this time: again after
    /// `wait`, unless it has had its tries.
    fn retry_later(&mut self, now: Duration, wait: Duration) {
        if let Some((node, ..)) = self.current.take() {
            let tries = self.tries.saturating_add(1);
            if tries < TRIES {
                self.wanted.push((node, tries, now + wait));
            }
        }
    }

    /// A bypass carries the chain now: a count would put every node back
    /// on its own links, the dead one's too, so nobody is brought back.
    pub fn forbid(&mut self) {
        self.forbidden = true;
        self.wanted.clear();
        // And not the count under way, nor a try of it again later.
        self.current = None;
    }

    /// What to send now, if anything: the count for the next board due.
    /// One that takes longer than `patience`, or that the count ends
    /// short of, is tried again a quarter of that later.
    pub fn next(&mut self, now: Duration, patience: Duration) -> Option<RejoinStep> {
        if self.forbidden {
            return None;
        }
        if self
            .current
            .is_some_and(|(_, _, since)| now.saturating_sub(since) > patience)
        {
            self.retry_later(now, patience / 4);
        }
        if self.current.is_some() {
            return None;
        }
        let due = self.wanted.iter().position(|w| w.2 <= now)?;
        let (node, tries, _) = self.wanted.remove(due);
        self.current = Some((node, Phase::Counting, now));
        self.tries = tries;
        self.counted.clear();
        (self.count_ended, self.acked) = (false, false);
        self.last_patience = patience;
        Some(RejoinStep::Count)
    }

    /// Reads what concerns the board coming back. Returns the nodes to give
    /// credits again once it holds the scene (the board first), and what
    /// to send.
    pub fn hear(&mut self, msg: &Message, job: u16, now: Duration) -> (Vec<u16>, Option<RejoinStep>) {
        let Some((node, phase, _)) = self.current else {
            return (Vec::new(), None);
        };
        match msg {
            Message::NodeInfo(info) => {
                self.counted.push(info.id);
                if info.id == node && phase == Phase::Counting {
                    self.current = Some((node, Phase::Loading, now));
                    return (Vec::new(), Some(RejoinStep::SendScene));
                }
                (Vec::new(), None)
            }
            // The count ended short of the board: its link is down yet.
            Message::EnumerateEnd { nodes } if phase == Phase::Counting && *nodes <= node => {
                self.retry_later(now, self.last_patience / 4);
                (Vec::new(), None)
            }
            Message::EnumerateEnd { .. } => {
                self.count_ended = true;
                (self.back(now), None)
            }
            Message::SceneAck { node: n, job: j, .. } if *n == node && *j == job && phase == Phase::Loading => {
                self.acked = true;
                (self.back(now), None)
            }
            Message::Error {
                node: n,
                code: ErrorCode::SceneChecksum | ErrorCode::SceneInvalid,
            } if *n == node && phase == Phase::Loading => (Vec::new(), Some(RejoinStep::SendScene)),
            _ => (Vec::new(), None),
        }
    }

    /// Once the count has ended and the board holds the scene: the board,
    /// then every node beyond it that answered.
    fn back(&mut self, now: Duration) -> Vec<u16> {
        let Some((node, Phase::Loading, _)) = self.current else {
            return Vec::new();
        };
        if !(self.count_ended && self.acked) {
            return Vec::new();
        }
        self.current = None;
        self.rejoined.push((node, now));
        let beyond = self.counted.iter().copied().filter(|&c| c > node);
        std::iter::once(node).chain(beyond).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bypass_stops_the_count_under_way_and_its_retries() {
        let (second, patience) = (Duration::from_secs(1), Duration::from_secs(1));
        let mut r = Rejoin::default();
        r.want(1);
        assert_eq!(r.next(Duration::ZERO, patience), Some(RejoinStep::Count));
        r.forbid();
        for t in 1..10 {
            assert_eq!(r.next(second * t, patience), None, "at {t} s");
        }
        r.want(2);
        assert_eq!(r.next(second * 10, patience), None);
    }
}
