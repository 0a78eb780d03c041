//! What each node has queued, by the host's estimates: when it will have
//! computed every patch sent to it.
//!
//! Round-trip credits cover a far node's results on their way back as well
//! as its queue, so that it is never left waiting. Where the render is
//! link-bound they also put, at the very start, most of the picture into
//! the far nodes' queues: on whitted at 128 boards 430 of 522 patches went
//! out at once, and the nearest forty boards stood idle for the last 0.45 s
//! while the far ones worked through theirs. So there, beyond the paper's
//! two, a node is sent a patch only when its queue is about to run out,
//! and what is left stays with the host for whichever node runs short
//! first.

use super::credits::{NodeCredits, REQUEST_FRAME_BYTES};
use std::collections::BTreeMap;

/// Work left in a node's queue, as a share of a mean patch, when the
/// request for its next patch should reach it: the estimates err, and
/// a node that runs dry waits a request's way. Chosen by measurement
/// (`bench scaling`): 0, 0.25, 0.5 and 1 give whitted at 128 boards
/// 55.44, 56.46, 55.82 and 55.78, sparse at 64 35.00, 35.91, 35.86 and
/// 35.71, and sparse at 128 36.14, 35.94, 34.90 and 33.20.
const FEED_SHARE: f64 = 0.25;

/// How much sooner than due the host may feed a node: what it would do at
/// the due time it does now, and so never waits again for the same moment.
const LOOK_S: f64 = 1e-4;

/// Per node, when (seconds since the render started) it ends the patches
/// sent to it; per patch out, which node that was and when it was due to
/// end it.
#[derive(Default)]
pub(super) struct NodeQueues {
    until: Vec<f64>,
    due: BTreeMap<usize, (usize, f64)>,
}

impl NodeQueues {
    pub fn new(nodes: usize) -> Self {
        NodeQueues {
            until: vec![0.0; nodes],
            due: BTreeMap::new(),
        }
    }

    /// Patch `i`, of `seconds`, sent to node `j` at `now`, reaching it
    /// `way` seconds later.
    pub fn sent(&mut self, j: usize, i: usize, now: f64, way: f64, seconds: f64) {
        if let Some(until) = self.until.get_mut(j) {
            *until = until.max(now + way) + seconds;
            self.due.insert(i, (j, *until));
        }
    }

    /// Patch `i`'s result in from node `j` at `now`, `way` seconds after
    /// the node ended it: the node's queue ends as much later (or sooner)
    /// as this patch did.
    pub fn returned(&mut self, j: usize, i: usize, now: f64, way: f64) {
        if let Some((to, due)) = self.due.remove(&i).filter(|&(to, _)| to == j) {
            if let Some(until) = self.until.get_mut(to) {
                *until += now - way - due;
            }
        }
    }

    /// When node `j` has `lead` seconds of work left.
    pub fn short_at(&self, j: usize, lead: f64) -> f64 {
        self.until.get(j).map_or(0.0, |&u| u - lead)
    }

    /// Whether node `j`, holding `held` patches, is given another at `now`:
    /// up to the paper's two always, and beyond them, where the render is
    /// link-bound, only as its queue runs short.
    pub fn wants_work(&self, credits: &NodeCredits, j: usize, held: usize, now: f64) -> bool {
        held < 2 || !link_bound(credits) || self.short_at(j, lead_s(credits, j)) <= now + LOOK_S
    }

    /// When next a node, of those `open` to requests, runs short where
    /// it is given only what it needs: the host looks then, as no result
    /// may come in meanwhile.
    pub fn next_due(&self, credits: &NodeCredits, open: impl Fn(usize) -> bool, now: f64) -> Option<f64> {
        if !link_bound(credits) {
            return None;
        }
        (0..credits.nodes())
            .filter(|&j| open(j) && credits.of(j) > 2)
            .map(|j| self.short_at(j, lead_s(credits, j)))
            .filter(|&t| t > now + LOOK_S)
            .min_by(f64::total_cmp)
    }

    /// Node `j` came back after a reboot with nothing queued.
    pub fn clear(&mut self, j: usize) {
        if let Some(until) = self.until.get_mut(j) {
            *until = 0.0;
        }
        self.due.retain(|_, &mut (to, _)| to != j);
    }
}

/// The return link, not the nodes, sets the pace.
fn link_bound(credits: &NodeCredits) -> bool {
    credits.link_bound() < credits.working() as f64
}

/// Work node `j` should have left when its next request is sent: its way
/// there, and a share of a patch for the estimates' error.
fn lead_s(credits: &NodeCredits, j: usize) -> f64 {
    credits.way_s(j, REQUEST_FRAME_BYTES) + FEED_SHARE * credits.mean_patch_s()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_queue_grows_by_what_is_sent_and_moves_by_what_was_misjudged() {
        let mut q = NodeQueues::new(2);
        let ends = |q: &NodeQueues, j| q.short_at(j, 0.0);
        // Two patches of 1 s, the first reaching node 1 after 0.1 s.
        q.sent(1, 7, 0.0, 0.1, 1.0);
        q.sent(1, 8, 0.0, 0.1, 1.0);
        assert!((ends(&q, 1) - 2.1).abs() < 1e-9);
        assert_eq!(ends(&q, 0), 0.0);
        // The first took 1.5 s: back at 1.7 s after 0.1 s on the way.
        q.returned(1, 7, 1.7, 0.1);
        assert!((ends(&q, 1) - 2.6).abs() < 1e-9, "{}", ends(&q, 1));
        assert!((q.short_at(1, 0.4) - 2.2).abs() < 1e-9);
        // A copy's result from another node says nothing of node 1.
        q.returned(0, 8, 2.0, 0.0);
        assert!((ends(&q, 1) - 2.6).abs() < 1e-9);
        // An idle node's next patch starts when it arrives.
        q.sent(0, 9, 5.0, 0.2, 1.0);
        assert!((ends(&q, 0) - 6.2).abs() < 1e-9);
        q.clear(0);
        assert_eq!(ends(&q, 0), 0.0);
    }
}
