//! The credit scheme: how many patches the host may have out at each node.

use super::patches::RESULT_FRAME_BYTES;
use protocol::{NodeInfo, Pixels};

/// The longest a frame waits at a busy node before it is routed, unless a
/// pixel ends first: as often as the firmware looks at its links between a
/// pixel's rays.
const MID_PIXEL_CHECK_S: f64 = firmware::node::MID_PIXEL_CHECK_US as f64 * 1e-6;

/// A request's frame on the wire, about: its header, COBS, CRC and end.
pub(super) const REQUEST_FRAME_BYTES: f64 = 24.0;

/// How the host gives out credits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Credits {
    /// The paper's: one credit per slot of every node, and a request goes
    /// to the first node with room. On a long chain the credits in flight
    /// are all missing at the far end, which starves.
    Shared,
    /// Credits per node, sized to its round trip, and requests addressed to
    /// it: a node finishing a patch gets the next one back however far away
    /// it is. Node j (its result up j+1 store-and-forward hops at `baud`,
    /// the reply down, each hop also waiting for the next node's pixel or
    /// its look at its links between two rays) gets 2 + ⌈round trip / patch time⌉, the patch time
    /// measured as results come back. Where the render is link-bound, a
    /// node's credits beyond two are used only as its queue runs short
    /// (`queues`).
    RoundTrip,
    /// The paper's loadBalance: 2n requests out whatever the slots. Here
    /// they are placed where the paper's end up without the buffer: one
    /// for each node but the last, and the surplus, n + 1, at the last,
    /// which keeps it (addressed, so the surplus stays there).
    Paper,
}

impl Credits {
    /// The slots each node is asked for at enumeration, `slots` wanted:
    /// all it has when the host sizes credits per node.
    pub fn asked_slots(self, slots: u8) -> u8 {
        match self {
            Credits::Shared | Credits::Paper => slots,
            Credits::RoundTrip => protocol::MAX_SLOTS as u8,
        }
    }
}

/// Credits at the start of a render, before any patch time is known.
pub fn first_credits(chain: &[NodeInfo], credits: Credits) -> usize {
    let slots = chain.iter().map(|n| n.slots.max(1) as usize);
    match credits {
        Credits::Shared => slots.sum(),
        Credits::Paper => 2 * chain.len(),
        Credits::RoundTrip => slots.map(|s| s.min(2)).sum(),
    }
}

/// Each node's credits as the render goes: they follow from its slots,
/// whether it can still be reached and, for [`Credits::RoundTrip`], the
/// patch time and result size measured so far.
pub(super) struct NodeCredits {
    policy: Credits,
    slots: Vec<usize>,
    reachable: Vec<bool>,
    tick_hz: Vec<f64>,
    /// Pixels of the job's mean patch: patches differ once costly ones are cut.
    mean_patch_px: f64,
    /// The speedup the return link allows by the host's estimates, until
    /// results say better.
    planned_link_bound: f64,
    /// What the results so far took: compute seconds, pixel bytes, pixels, count.
    measured: (f64, f64, f64, usize),
    /// A mean patch's compute seconds and result frame by the host's
    /// estimates, until results say better.
    planned_patch: Option<(f64, f64)>,
    baud: u32,
}

impl NodeCredits {
    /// `baud` is the links' rate.
    pub fn new(chain: &[NodeInfo], policy: Credits, mean_patch_px: f64, planned_link_bound: f64, baud: u32) -> Self {
        NodeCredits {
            policy,
            slots: chain.iter().map(|n| n.slots.max(1) as usize).collect(),
            reachable: vec![true; chain.len()],
            tick_hz: chain.iter().map(|n| n.tick_hz.max(1) as f64).collect(),
            mean_patch_px,
            planned_link_bound,
            measured: (0.0, 0.0, 0.0, 0),
            planned_patch: None,
            baud,
        }
    }

    /// Sizes the first credits by the host's estimates of a mean patch:
    /// its compute seconds and its result frame's bytes.
    pub fn with_planned_patch(self, seconds: f64, frame_bytes: f64) -> Self {
        let planned_patch = (seconds > 0.0 && frame_bytes > 0.0).then_some((seconds, frame_bytes));
        NodeCredits { planned_patch, ..self }
    }

    /// Whether enough results are in to go by.
    fn measured_enough(&self) -> bool {
        let (_, _, px, n) = self.measured;
        n >= self.nodes().min(32) && px > 0.0
    }

    /// The speedup the return link allows: one node's compute time over the
    /// link time of the results, measured once enough are in.
    pub fn link_bound(&self) -> f64 {
        if !self.measured_enough() {
            return self.planned_link_bound;
        }
        let (s, bytes, _, n) = self.measured;
        let frame_bytes = bytes + n as f64 * RESULT_FRAME_BYTES;
        s / (frame_bytes * 10.0 / self.baud.max(1) as f64)
    }

    /// Whether the return link, not the nodes given work, sets the pace.
    pub fn is_link_bound(&self) -> bool {
        self.link_bound() < self.working() as f64
    }

    /// A mean patch's compute time and result frame, once enough results
    /// are in to say: per pixel over all of them, so that a run of small
    /// pieces first does not make every patch look short. Until then the
    /// host's estimates, if it has them.
    fn mean_patch(&self) -> Option<(f64, f64)> {
        if !self.measured_enough() {
            return self.planned_patch;
        }
        let (s, bytes, px, _) = self.measured;
        let patch_s = s / px * self.mean_patch_px;
        Some((patch_s, bytes / px * self.mean_patch_px + RESULT_FRAME_BYTES))
    }

    /// How long `frame_bytes` take between the host and node `j`: each
    /// link crossed whole and then a wait for the next node to end its
    /// pixel or look at its links (the wait counted once a hop, as the
    /// firmware routes both ways at one look).
    pub fn way_s(&self, j: usize, frame_bytes: f64) -> f64 {
        let hop_s = frame_bytes * 10.0 / self.baud.max(1) as f64 + self.look_s();
        (j + 1) as f64 * hop_s
    }

    /// Longest a frame waits at a node for it to look at its links: the
    /// rest of its pixel, or the time between looks mid-pixel.
    pub fn look_s(&self) -> f64 {
        let pixel_s = self.mean_patch().map_or(0.0, |(s, _)| s / self.mean_patch_px.max(1.0));
        pixel_s.min(MID_PIXEL_CHECK_S)
    }

    /// A mean patch's compute seconds, by the estimates until results say.
    pub fn mean_patch_s(&self) -> f64 {
        self.mean_patch().map_or(0.0, |(s, _)| s)
    }

    pub fn baud(&self) -> u32 {
        self.baud
    }

    pub fn policy(&self) -> Credits {
        self.policy
    }

    /// Nodes in the chain, reachable or not.
    pub fn nodes(&self) -> usize {
        self.slots.len()
    }

    /// Node `j`'s own credits (its slots, when credits are shared).
    pub fn of(&self, j: usize) -> usize {
        if !self.reachable[j] {
            return 0;
        }
        match (self.policy, self.mean_patch()) {
            (Credits::Shared, _) => self.slots[j],
            (Credits::Paper, _) => {
                let last = self.reachable.iter().rposition(|&r| r);
                let n = self.reachable.iter().filter(|&&r| r).count();
                if last == Some(j) {
                    (n + 1).min(protocol::MAX_SLOTS)
                } else {
                    1
                }
            }
            (Credits::RoundTrip, None) => self.slots[j].min(2),
            (Credits::RoundTrip, Some((patch_s, frame_bytes))) => {
                let round_trip = self.way_s(j, frame_bytes + REQUEST_FRAME_BYTES);
                (2 + (round_trip / patch_s.max(1e-9)).ceil() as usize).min(self.slots[j])
            }
        }
    }

    /// Nodes with credits: those given work.
    pub fn working(&self) -> usize {
        (0..self.nodes()).filter(|&j| self.of(j) > 0).count()
    }

    /// The reachable node nearest the host (0 if none is).
    pub fn nearest_reachable(&self) -> usize {
        self.reachable.iter().position(|&r| r).unwrap_or(0)
    }

    /// `ticks` of node `node`'s clock, in seconds.
    pub fn seconds(&self, node: u16, ticks: u32) -> Option<f64> {
        self.tick_hz.get(node as usize).map(|hz| ticks as f64 / hz)
    }

    /// Credits of the whole chain: what may be out at once.
    pub fn total(&self) -> usize {
        (0..self.nodes()).map(|j| self.of(j)).sum()
    }

    /// Folds a result into the measured patch time and frame size.
    pub fn observe(&mut self, px: &Pixels, pixels: u32) {
        if let Some(seconds) = self.seconds(px.node, px.ticks) {
            let pixels = pixels as f64;
            let (s, bytes, n_px, n) = &mut self.measured;
            *s += seconds;
            *bytes += px.data.len() as f64;
            *n_px += pixels;
            *n += 1;
        }
    }

    /// The nodes still reachable, in chain order.
    pub fn reachable_nodes(&self) -> Vec<u16> {
        (0..self.nodes() as u16)
            .filter(|&n| self.reachable[n as usize])
            .collect()
    }

    /// Puts node `n` back (it rebooted and came back).
    pub fn restore(&mut self, n: usize) {
        if let Some(r) = self.reachable.get_mut(n) {
            *r = true;
        }
    }

    /// Takes node `n` out, and without a bypass everything beyond it too;
    /// false if none of those was reachable. A node taken out alone (it
    /// rebooted) that then fails for good cuts off the nodes beyond it.
    pub fn cut_off(&mut self, n: usize, bypassed: bool) -> bool {
        let end = if bypassed { n + 1 } else { self.nodes() };
        let Some(cut) = self.reachable.get_mut(n..end) else {
            return false;
        };
        let any = cut.contains(&true);
        cut.fill(false);
        any
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_chain as chain;
    use super::*;

    #[test]
    fn every_reachable_node_has_credits_and_a_lost_one_none() {
        // However low the link bound, every node works: what each is given
        // is chosen by how far its result has to travel (`Pending::next`).
        let mut c = NodeCredits::new(&chain(4), Credits::RoundTrip, 64.0, 1.5, 1_000_000);
        assert!((0..4).all(|j| c.of(j) == 2), "two each before any result");
        // Node 1 dies and is bypassed: the others keep theirs.
        assert!(c.cut_off(1, true));
        assert_eq!((0..4).map(|j| c.of(j)).collect::<Vec<_>>(), [2, 0, 2, 2]);
        assert_eq!(c.working(), 3);
        // Without a bypass, everything beyond is cut off too.
        assert!(c.cut_off(2, false));
        assert_eq!(c.total(), 2);
    }

    #[test]
    fn the_first_credits_cover_the_round_trip_by_the_estimates() {
        // Patches of 10 ms whose results take 276 bytes: result and request
        // cross a link in 3 ms, so node 3's round trip (4 links) is 12 ms.
        let c =
            NodeCredits::new(&chain(4), Credits::RoundTrip, 64.0, 100.0, 1_000_000).with_planned_patch(0.010, 276.0);
        assert_eq!((0..4).map(|j| c.of(j)).collect::<Vec<_>>(), [3, 3, 3, 4]);
        // The same patches of 16 pixels: each hop also waits for a 0.625 ms
        // pixel, so node 2's round trip (3 links) passes 10 ms.
        let c =
            NodeCredits::new(&chain(4), Credits::RoundTrip, 16.0, 100.0, 1_000_000).with_planned_patch(0.010, 276.0);
        assert_eq!((0..4).map(|j| c.of(j)).collect::<Vec<_>>(), [3, 3, 4, 4]);
        // Patches of one 10 ms pixel: a hop waits a millisecond, not the
        // pixel (which would make them 4, 4, 5, 6).
        let c = NodeCredits::new(&chain(4), Credits::RoundTrip, 1.0, 100.0, 1_000_000).with_planned_patch(0.010, 276.0);
        assert_eq!((0..4).map(|j| c.of(j)).collect::<Vec<_>>(), [3, 3, 4, 4]);
        // Without estimates, the paper's two each.
        let c = NodeCredits::new(&chain(4), Credits::RoundTrip, 64.0, 100.0, 1_000_000).with_planned_patch(0.0, 0.0);
        assert!((0..4).all(|j| c.of(j) == 2));
    }
}
