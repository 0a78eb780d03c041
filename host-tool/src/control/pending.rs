//! Which patch goes out next. The list's order (costliest first, the
//! longest-processing-time rule) stands while the compute is what is left
//! to wait for. Once the results still to come would take the host link
//! longer than the compute left takes the nodes in use, the rest of the
//! render is link-bound: then the detailed patches go first, so that their
//! bytes are on the link early, and the flat ones, a few bytes each, fill
//! the end (sparse at 128 boards: 0.392 s -> 0.325 s, docs/scaling.md).
//! Which patch suits which board depends on its distance: see `REACH`
//! and `START_FEED`.

use super::{PatchRecord, Priced};
use std::collections::VecDeque;
use std::time::Duration;

/// A node is given a patch only if its result's extra time on the way
/// back, one frame time for each link further than the nearest node in
/// use, is at most this share of what is left of the render: the links
/// store and forward, so a far node's big result comes late however early
/// it starts (sparse at 64 / 128 boards: 0.325 / 0.325 s -> 0.274 / 0.284 s;
/// whitted at 128: 0.925 -> 0.831 s).
const REACH: f64 = 0.2;

/// Where the render is link-bound, the share of the boards in use, nearest
/// the host, whose first patches are the cheapest detailed ones rather than
/// the costliest: otherwise every board's first patch is one of the
/// costliest and the link carries nothing until they end (whitted at 128
/// boards: no result for 0.17 s; 0.842 -> 0.806 s, sparse at 64 0.275 ->
/// 0.259 s).
const START_FEED: f64 = 0.3;

/// Later in a link-bound render, the same boards take the cheapest detail
/// again while the host link is short of work: it carried less than this
/// share of its rate over the last [`LINK_USE_WINDOW_S`], the near boards
/// being on costly patches (whitted at 96 / 128 boards: 50.35 / 56.52 ->
/// 55.68 / 58.41 times one board; at 0.7, 55.26 / 58.41; always, 59.29 at
/// 128 but sparse 35.94 -> 33.37).
const LINK_SHORT_BELOW: f64 = 0.9;

/// The span over which the host link's use is judged, in seconds.
const LINK_USE_WINDOW_S: f64 = 0.05;

/// Whether the host link at `baud` carried less than [`LINK_SHORT_BELOW`]
/// of its rate in results over the [`LINK_USE_WINDOW_S`] before `now`, by
/// the `records` of the results in so far, oldest first.
pub(super) fn link_short(records: &[PatchRecord], now: Duration, baud: u32) -> bool {
    let since = now.as_secs_f64() - LINK_USE_WINDOW_S;
    if since < 0.0 {
        return false;
    }
    let bytes: u64 = (records.iter().rev())
        .take_while(|r| r.received.as_secs_f64() > since)
        .map(|r| r.frame_bytes as u64)
        .sum();
    bytes as f64 * 10.0 / (baud.max(1) as f64) < LINK_SHORT_BELOW * LINK_USE_WINDOW_S
}

/// Results measured before the estimates are scaled by what came back.
const MEASURED_ENOUGH: usize = 8;

/// The patches waiting to go out, with the host's estimates of each and
/// of all that is not in yet.
pub(super) struct Pending {
    queue: VecDeque<usize>,
    /// Each patch's estimates, by patch index.
    estimates: Vec<Estimate>,
    /// The same summed over the patches not in yet.
    left: Estimate,
    /// Over the results in: (estimated, measured) compute seconds and bytes.
    seen_s: (f64, f64),
    seen_bytes: (f64, f64),
    seen: usize,
    byte_s: f64,
}

/// A patch's compute seconds on the modelled board, its result's bytes on
/// the link (framing included) and its pixels.
#[derive(Clone, Copy, Default)]
struct Estimate {
    s: f64,
    bytes: f64,
    pixels: f64,
}

impl Pending {
    /// Every patch of `list` in its order; `cpu_hz` is the clock the
    /// estimates count in, `baud` the links' rate.
    pub fn new(list: &[Priced], cpu_hz: f64, baud: u32) -> Self {
        let estimates: Vec<Estimate> = list
            .iter()
            .map(|p| Estimate {
                s: p.cycles / cpu_hz,
                bytes: p.bytes,
                pixels: p.rect.pixels() as f64,
            })
            .collect();
        let left = estimates.iter().fold(Estimate::default(), |sum, e| Estimate {
            s: sum.s + e.s,
            bytes: sum.bytes + e.bytes,
            pixels: sum.pixels + e.pixels,
        });
        Pending {
            queue: (0..list.len()).collect(),
            estimates,
            left,
            seen_s: (0.0, 0.0),
            seen_bytes: (0.0, 0.0),
            seen: 0,
            byte_s: 10.0 / baud.max(1) as f64,
        }
    }

    /// Patch `i`'s compute seconds by the estimates, scaled by what came back.
    pub fn seconds(&self, i: usize) -> f64 {
        self.estimates.get(i).map_or(0.0, |e| e.s) * self.scale(self.seen_s)
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// A new patch, `pixels` of patch `i` and estimated as its share; its
    /// index, next after the last. Not queued: see [`Pending::push_front`].
    pub fn add_part(&mut self, i: usize, pixels: u32) -> usize {
        let whole = self.estimates.get(i).copied().unwrap_or_default();
        let share = pixels as f64 / whole.pixels.max(1.0);
        let part = Estimate {
            s: whole.s * share,
            bytes: whole.bytes * share,
            pixels: pixels as f64,
        };
        self.left.s += part.s;
        self.left.bytes += part.bytes;
        self.left.pixels += part.pixels;
        self.estimates.push(part);
        self.estimates.len() - 1
    }

    /// Patch `i` goes out again before any other (lost, or refused).
    pub fn push_front(&mut self, i: usize) {
        self.queue.push_front(i);
    }

    /// Patch `i` is in: `measured` its compute seconds and `bytes` its
    /// frame, or `None` when the host rendered it.
    pub fn complete(&mut self, i: usize, measured: Option<(f64, f64)>) {
        let Some(&e) = self.estimates.get(i) else {
            return;
        };
        self.left.s -= e.s;
        self.left.bytes -= e.bytes;
        self.left.pixels -= e.pixels;
        if let Some((ms, mb)) = measured {
            self.seen_s = (self.seen_s.0 + e.s, self.seen_s.1 + ms);
            self.seen_bytes = (self.seen_bytes.0 + e.bytes, self.seen_bytes.1 + mb);
            self.seen += 1;
        }
    }

    /// Measured over estimated, once enough results are in.
    fn scale(&self, (estimated, measured): (f64, f64)) -> f64 {
        if self.seen >= MEASURED_ENOUGH && estimated > 0.0 {
            measured / estimated
        } else {
            1.0
        }
    }

    /// The compute left spread over `nodes` and the link time of the
    /// results not in yet, scaled by what came back so far.
    fn left_s(&self, nodes: usize) -> (f64, f64) {
        let compute = self.left.s.max(0.0) * self.scale(self.seen_s) / nodes.max(1) as f64;
        let link = self.left.bytes.max(0.0) * self.scale(self.seen_bytes) * self.byte_s;
        (compute, link)
    }

    /// The next patch to send to one of `nodes` in use, `hops` links beyond
    /// the nearest of them (`None` for whichever node has room), skipping
    /// those `done` meanwhile; `None` when none is left that suits it. The
    /// nearest node in use is suited by every patch; `look_s` is the longest
    /// a frame waits at a node on its way. `link_short`: the host link
    /// lately carried less than [`LINK_SHORT_BELOW`] of its rate.
    pub fn next(
        &mut self,
        done: &[bool],
        nodes: usize,
        (hops, look_s): (Option<usize>, f64),
        link_short: bool,
    ) -> Option<usize> {
        // Done meanwhile: a copy came back first, or it was sent again.
        while self.queue.front().is_some_and(|&i| done[i]) {
            self.queue.pop_front();
        }
        let (compute, link) = self.left_s(nodes);
        let byte_s = self.byte_s * self.scale(self.seen_bytes);
        // A result crosses each link whole before the next (store and
        // forward): from a far node a big one is late however early it starts.
        let reach = REACH * compute.max(link);
        // A frame waits half a look at each node on the way, as it comes.
        let wait = look_s / 2.0;
        // Unpriced patches (no estimates) go anywhere, as they always did.
        let priced = self.left.s > 0.0 || self.left.bytes > 0.0;
        let near_enough = |e: &Estimate| !priced || hops.is_none_or(|h| (e.bytes * byte_s + wait) * h as f64 <= reach);
        let fits = |&i: &usize| !done[i] && self.estimates.get(i).is_some_and(near_enough);
        if compute > 0.0 && link > compute {
            let mean = self.left.bytes / self.left.pixels.max(1.0);
            let dense = |i: &usize| fits(i) && self.estimates.get(*i).is_some_and(|e| e.bytes / e.pixels > mean);
            // Before any result (the whole first burst of credits), and
            // whenever the link runs short: the nearest boards feed the link
            // the cheapest detail while the rest compute the costly patches.
            let feeds_the_link =
                (self.seen == 0 || link_short) && hops.is_some_and(|h| (h as f64) < START_FEED * nodes as f64);
            let at = if feeds_the_link {
                self.queue.iter().rposition(dense)
            } else {
                self.queue.iter().position(dense)
            };
            if let Some(at) = at {
                return self.queue.remove(at);
            }
        }
        let at = self.queue.iter().position(fits)?;
        self.queue.remove(at)
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Rect;

    fn patch(x: u16, s: f64, bytes: f64) -> Priced {
        Priced {
            rect: Rect { x, y: 0, w: 16, h: 16 },
            cycles: s * 1e6,
            bytes,
            flat: false,
        }
    }

    /// Costliest first: a flat patch of 0.3 s, detailed ones of 0.2 s, a
    /// flat one of 0.1 s.
    fn list() -> Vec<Priced> {
        vec![
            patch(0, 0.3, 40.0),
            patch(16, 0.2, 300.0),
            patch(32, 0.2, 300.0),
            patch(48, 0.1, 40.0),
        ]
    }

    fn order(mut p: Pending, nodes: usize) -> Vec<usize> {
        let done = vec![false; 4];
        std::iter::from_fn(|| p.next(&done, nodes, (None, 0.0), false)).collect()
    }

    #[test]
    fn compute_bound_the_list_order_stands() {
        // 0.8 s of compute on 1 node against 680 bytes, 6.8 ms at 1 Mbaud.
        assert_eq!(order(Pending::new(&list(), 1e6, 1_000_000), 1), [0, 1, 2, 3]);
    }

    #[test]
    fn link_bound_the_detailed_patches_go_first() {
        // At 9600 baud the same bytes take 0.71 s: more than 0.8 s of compute on 2 nodes.
        let p = Pending::new(&list(), 1e6, 9_600);
        assert_eq!(order(p, 2), [1, 2, 0, 3]);
    }

    /// Three detailed patches of 0.3, 0.2 and 0.1 s, then flat ones of
    /// 0.05 s and on (`flat` of them): on 100 boards, link-bound at 1 Mbaud.
    fn detail_first(flat: usize) -> Vec<Priced> {
        let mut list = vec![patch(0, 0.3, 300.0), patch(16, 0.2, 300.0), patch(32, 0.1, 300.0)];
        list.extend((0..flat).map(|k| patch(48 + 16 * k as u16, 0.05 - 0.01 * k as f64, 40.0)));
        list
    }

    #[test]
    fn link_bound_the_nearest_boards_start_on_the_cheapest_detail() {
        // 0.65 s of compute on 100 boards against 9.4 ms of link.
        let mut p = Pending::new(&detail_first(1), 1e6, 1_000_000);
        let done = vec![false; 4];
        assert_eq!(
            p.next(&done, 100, (Some(0), 0.0), false),
            Some(2),
            "the nearest: the cheapest detailed patch"
        );
        assert_eq!(
            p.next(&done, 100, (None, 0.0), false),
            Some(0),
            "a shared credit: the costliest detailed one"
        );
        // Once a result is in, the nearest take the costliest detail too.
        p.complete(2, Some((0.1, 300.0)));
        assert_eq!(p.next(&done, 100, (Some(0), 0.0), false), Some(1));
    }

    #[test]
    fn link_bound_the_nearest_boards_feed_a_link_short_of_work() {
        let mut p = Pending::new(&detail_first(2), 1e6, 1_000_000);
        let done = vec![false; 5];
        p.complete(3, Some((0.05, 40.0)));
        assert_eq!(
            p.next(&done, 100, (None, 0.0), true),
            Some(0),
            "a shared credit: the costliest detail"
        );
        assert_eq!(
            p.next(&done, 100, (Some(0), 0.0), true),
            Some(2),
            "the nearest: the cheapest detail"
        );
        assert_eq!(p.next(&done, 100, (Some(0), 0.0), false), Some(1));
    }

    #[test]
    fn a_far_node_is_given_only_what_comes_back_in_time() {
        // 0.8 s of compute on 2 nodes, 6.8 ms of link: 0.4 s left, so a
        // result may take 0.08 s more on its way. 300 bytes are 3 ms a
        // link, 40 bytes 0.4 ms.
        let mut p = Pending::new(&list(), 1e6, 1_000_000);
        let done = vec![false; 4];
        assert_eq!(
            p.next(&done, 2, (Some(100), 0.0), false),
            Some(0),
            "40 bytes over 100 more links: 0.04 s"
        );
        assert_eq!(
            p.next(&done, 2, (Some(30), 0.0), false),
            Some(3),
            "300 bytes over 30 more (0.09 s) wait"
        );
        assert_eq!(p.next(&done, 2, (Some(30), 0.0), false), None);
        assert_eq!(p.next(&done, 2, (Some(26), 0.0), false), Some(1), "over 26: 0.078 s");
        // The nearest node in use takes anything, and so does a shared credit.
        assert_eq!(p.next(&done, 2, (Some(0), 0.0), false), Some(2));
        assert_eq!(p.next(&done, 2, (None, 0.0), false), None);
        // Where a frame waits half a look of 1 ms at each node, 40 bytes
        // over 100 more links take 0.09 s.
        let mut q = Pending::new(&list(), 1e6, 1_000_000);
        assert_eq!(q.next(&done, 2, (Some(100), 1e-3), false), None);
        assert_eq!(q.next(&done, 2, (Some(80), 1e-3), false), Some(0), "over 80: 0.072 s");
        // Patches without estimates go anywhere: there is no reach to judge.
        let unpriced: Vec<Priced> = list()
            .iter()
            .map(|p| Priced {
                cycles: 0.0,
                bytes: 0.0,
                ..*p
            })
            .collect();
        let mut u = Pending::new(&unpriced, 1e6, 1_000_000);
        assert_eq!(u.next(&done, 2, (Some(100), 1e-3), false), Some(0));
    }

    #[test]
    fn the_link_runs_short_below_nine_tenths_of_its_rate() {
        let record = |ms: u64, frame_bytes: u32| PatchRecord {
            patch: 0,
            node: Some(0),
            pixels: 1,
            idle: 0,
            elapsed: 0,
            ticks: 0,
            data_bytes: frame_bytes,
            frame_bytes,
            received: Duration::from_millis(ms),
        };
        // 50 ms of the link at 1 Mbaud carry 5 000 bytes.
        let at = Duration::from_millis(100);
        assert!(
            !link_short(&[], Duration::from_millis(10), 1_000_000),
            "too early to say"
        );
        assert!(link_short(&[record(60, 4_400)], at, 1_000_000));
        assert!(!link_short(&[record(60, 2_300), record(90, 2_300)], at, 1_000_000));
        // Bytes before the window do not count.
        assert!(link_short(&[record(40, 4_600), record(90, 100)], at, 1_000_000));
    }

    #[test]
    fn done_and_refused_patches_are_handled() {
        let mut p = Pending::new(&list(), 1e6, 1_000_000);
        let mut done = vec![false; 4];
        assert_eq!(p.next(&done, 1, (Some(0), 0.0), false), Some(0));
        done[1] = true;
        p.complete(1, Some((0.2, 300.0)));
        p.push_front(0);
        assert_eq!(p.next(&done, 1, (Some(0), 0.0), false), Some(0));
        assert_eq!(p.next(&done, 1, (Some(0), 0.0), false), Some(2));
        assert_eq!(p.len(), 1);
    }
}
