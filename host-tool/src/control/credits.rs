//! The credit scheme: how many patches the host may have out at each node.

use protocol::{NodeInfo, Pixels};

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
    /// the reply down) gets 2 + ⌈round trip / patch time⌉, the patch time
    /// measured as results come back.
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
    /// Running means of a patch's compute time and its result's frame size.
    patch_s: Option<f64>,
    frame_bytes: f64,
    baud: u32,
}

impl NodeCredits {
    /// `frame_bytes` is a first guess at a result's frame size; `baud`
    /// the links' rate.
    pub fn new(chain: &[NodeInfo], policy: Credits, frame_bytes: f64, baud: u32) -> Self {
        NodeCredits {
            policy,
            slots: chain.iter().map(|n| n.slots.max(1) as usize).collect(),
            reachable: vec![true; chain.len()],
            tick_hz: chain.iter().map(|n| n.tick_hz.max(1) as f64).collect(),
            patch_s: None,
            frame_bytes,
            baud,
        }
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
        match (self.policy, self.patch_s) {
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
            (Credits::RoundTrip, Some(patch_s)) => {
                let hop_s = (self.frame_bytes + 24.0) * 10.0 / self.baud.max(1) as f64;
                let round_trip = (j + 1) as f64 * hop_s;
                (2 + (round_trip / patch_s.max(1e-9)).ceil() as usize).min(self.slots[j])
            }
        }
    }

    /// Credits of the whole chain: what may be out at once.
    pub fn total(&self) -> usize {
        (0..self.nodes()).map(|j| self.of(j)).sum()
    }

    /// Folds a result into the measured patch time and frame size.
    pub fn observe(&mut self, px: &Pixels) {
        if let Some(&hz) = self.tick_hz.get(px.node as usize) {
            const WEIGHT: f64 = 1.0 / 16.0;
            let s = px.ticks as f64 / hz;
            self.patch_s = Some(self.patch_s.map_or(s, |m| m + (s - m) * WEIGHT));
            self.frame_bytes += (px.data.len() as f64 + 32.0 - self.frame_bytes) * WEIGHT;
        }
    }

    pub fn reachable(&self, node: usize) -> bool {
        self.reachable.get(node) == Some(&true)
    }

    /// The nodes still reachable, in chain order.
    pub fn reachable_nodes(&self) -> Vec<u16> {
        (0..self.nodes() as u16)
            .filter(|&n| self.reachable[n as usize])
            .collect()
    }

    /// Takes node `n` out, and without a bypass everything beyond it too;
    /// false if it was out already.
    pub fn cut_off(&mut self, n: usize, bypassed: bool) -> bool {
        if !self.reachable(n) {
            return false;
        }
        let end = if bypassed { n + 1 } else { self.nodes() };
        for r in &mut self.reachable[n..end] {
            *r = false;
        }
        true
    }
}
