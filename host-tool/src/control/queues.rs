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

use super::credits::{Credits, NodeCredits, REQUEST_FRAME_BYTES};
use std::collections::BTreeMap;

/// Work left in a node's queue, as a share of a mean patch, when the
/// request for its next patch should reach it: the estimates err, and
/// a node that runs dry waits a request's way. Chosen by measurement
/// (`bench scaling`): 0, 0.25, 0.5 and 1 give whitted at 128 boards
/// 58.75, 58.41, 57.45 and 56.27, sparse at 64 35.89, 35.91, 35.81 and
/// 35.68, and sparse at 128 36.14, 35.94, 34.90 and 33.20. 0 and 0.25 are
/// within 0.6% of each other; the quarter leaves the estimates room to err
/// on a real chain, where a patch's time varies more than in the model.
const FEED_SHARE: f64 = 0.25;

/// How much sooner than due the host may feed a node: what it would do at
/// the due time it does now, and so never waits again for the same moment.
const LOOK_S: f64 = 1e-4;

/// Per node, when (seconds since the render started) it ends the patches
/// sent to it; per patch out, its node, when that node is due to end it,
/// and its seconds.
pub(super) struct NodeQueues {
    until: Vec<f64>,
    due: BTreeMap<usize, Due>,
}

#[derive(Clone, Copy)]
struct Due {
    node: usize,
    at: f64,
    seconds: f64,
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
            let at = *until;
            self.due.insert(i, Due { node: j, at, seconds });
        }
    }

    /// Patch `i`'s result in from node `j` at `now`, `way` seconds after
    /// the node ended it: what the node has queued behind it ends as much
    /// later (or sooner) as this patch did. A copy's result from another
    /// node says nothing of the node it was sent to first.
    pub fn returned(&mut self, j: usize, i: usize, now: f64, way: f64) {
        let Some(d) = self.due.get(&i).copied().filter(|d| d.node == j) else {
            return;
        };
        self.due.remove(&i);
        self.shift_behind(d, now - way - d.at);
    }

    /// Patch `i` will not be computed where it was sent (refused, or lost):
    /// what was queued behind it moves up.
    pub fn withdrawn(&mut self, i: usize) {
        if let Some(d) = self.due.remove(&i) {
            self.shift_behind(d, -d.seconds);
        }
    }

    /// Moves by `by` the end of every patch queued behind `d` at its node.
    fn shift_behind(&mut self, d: Due, by: f64) {
        if let Some(until) = self.until.get_mut(d.node) {
            *until += by;
        }
        for e in self.due.values_mut().filter(|e| e.node == d.node && e.at > d.at) {
            e.at += by;
        }
    }

    /// When node `j` has `lead` seconds of work left.
    fn short_at(&self, j: usize, lead: f64) -> f64 {
        self.until.get(j).map_or(0.0, |&u| u - lead)
    }

    /// Whether node `j`, holding `held` patches, is given another at `now`:
    /// up to the paper's two always, and beyond them, where nodes are `fed`
    /// as needed ([`fed_as_needed`], worked out once for all of them), only
    /// as its queue runs short.
    pub fn wants_work(&self, fed: bool, credits: &NodeCredits, j: usize, held: usize, now: f64) -> bool {
        held < 2 || !fed || self.short_at(j, lead_s(credits, j)) <= now + LOOK_S
    }

    /// When next a node, of those `open` to requests, runs short where
    /// it is given only what it needs: the host looks then, as no result
    /// may come in meanwhile.
    pub fn next_due(&self, credits: &NodeCredits, open: impl Fn(usize) -> bool, now: f64) -> Option<f64> {
        if !fed_as_needed(credits) {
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
        self.due.retain(|_, d| d.node != j);
    }
}

/// Whether nodes are fed as they run short: round-trip credits, and the
/// return link, not the nodes, sets the pace.
pub(super) fn fed_as_needed(credits: &NodeCredits) -> bool {
    credits.policy() == Credits::RoundTrip && credits.is_link_bound()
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
        let near = |a: f64, b: f64| (a - b).abs() < 1e-9;
        // Three patches of 1 s, the first reaching node 1 after 0.1 s.
        for i in [7, 8, 9] {
            q.sent(1, i, 0.0, 0.1, 1.0);
        }
        assert!(near(ends(&q, 1), 3.1));
        assert_eq!(ends(&q, 0), 0.0);
        // The first took 1.5 s: back at 1.7 s after 0.1 s on the way.
        q.returned(1, 7, 1.7, 0.1);
        assert!(near(ends(&q, 1), 3.6), "{}", ends(&q, 1));
        assert!(near(q.short_at(1, 0.4), 3.2));
        // The second took its 1 s: the first's miss is not counted again.
        q.returned(1, 8, 2.7, 0.1);
        assert!(near(ends(&q, 1), 3.6), "{}", ends(&q, 1));
        // A copy's result from another node says nothing of node 1, and
        // node 1's own result still does.
        q.returned(0, 9, 3.0, 0.0);
        q.returned(1, 9, 3.2, 0.1);
        assert!(near(ends(&q, 1), 3.1), "{}", ends(&q, 1));
        // A refused patch leaves the queue, and what was behind it moves up.
        q.sent(0, 10, 5.0, 0.2, 1.0);
        q.sent(0, 11, 5.0, 0.2, 2.0);
        assert!(near(ends(&q, 0), 8.2));
        q.withdrawn(10);
        assert!(near(ends(&q, 0), 7.2));
        q.returned(0, 11, 7.4, 0.2);
        assert!(near(ends(&q, 0), 7.2), "{}", ends(&q, 0));
        // Withdrawn behind another: the one ahead still ends when due.
        q.sent(0, 12, 7.2, 0.2, 1.0);
        q.sent(0, 13, 7.2, 0.2, 1.0);
        assert!(near(ends(&q, 0), 9.4));
        q.withdrawn(13);
        q.returned(0, 12, 8.6, 0.2);
        assert!(near(ends(&q, 0), 8.4), "{}", ends(&q, 0));
        q.clear(0);
        assert_eq!(ends(&q, 0), 0.0);
    }
}
