//! Which patch goes out next. The list's order (costliest first, the
//! longest-processing-time rule) stands while the compute is what is left
//! to wait for. Once the results still to come would take the host link
//! longer than the compute left takes the nodes in use, the rest of the
//! render is link-bound: then the detailed patches go first, so that their
//! bytes are on the link early, and the flat ones, a few bytes each, fill
//! the end (sparse at 128 boards: 0.392 s -> 0.325 s, docs/scaling.md).

use super::Priced;
use std::collections::VecDeque;

/// Results measured before the estimates are scaled by what came back.
const MEASURED_ENOUGH: usize = 8;

/// The patches waiting to go out, with the host's estimates of each and
/// of all that is not in yet.
pub(super) struct Pending {
    queue: VecDeque<usize>,
    /// Each patch's estimated compute seconds on the modelled board, and
    /// its result's bytes on the link, framing included.
    estimates: Vec<(f64, f64)>,
    pixels: Vec<f64>,
    /// The same summed over the patches not in yet, with their pixels.
    left: Left,
    /// Over the results in: (estimated, measured) compute seconds and bytes.
    seen_s: (f64, f64),
    seen_bytes: (f64, f64),
    seen: usize,
    byte_s: f64,
}

#[derive(Default)]
struct Left {
    s: f64,
    bytes: f64,
    pixels: f64,
}

impl Pending {
    /// Every patch of `list` in its order; `cpu_hz` is the clock the
    /// estimates count in, `baud` the links' rate.
    pub fn new(list: &[Priced], cpu_hz: f64, baud: u32) -> Self {
        let estimates: Vec<(f64, f64)> = list.iter().map(|p| (p.cycles / cpu_hz, p.bytes)).collect();
        let pixels: Vec<f64> = list.iter().map(|p| p.rect.pixels() as f64).collect();
        Pending {
            queue: (0..list.len()).collect(),
            left: Left {
                s: estimates.iter().map(|e| e.0).sum(),
                bytes: estimates.iter().map(|e| e.1).sum(),
                pixels: pixels.iter().sum(),
            },
            estimates,
            pixels,
            seen_s: (0.0, 0.0),
            seen_bytes: (0.0, 0.0),
            seen: 0,
            byte_s: 10.0 / baud.max(1) as f64,
        }
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Patch `i` goes out again before any other (lost, or refused).
    pub fn push_front(&mut self, i: usize) {
        self.queue.push_front(i);
    }

    /// Patch `i` is in: `measured` its compute seconds and `bytes` its
    /// frame, or `None` when the host rendered it.
    pub fn complete(&mut self, i: usize, measured: Option<(f64, f64)>) {
        let (Some(&(s, bytes)), Some(&px)) = (self.estimates.get(i), self.pixels.get(i)) else {
            return;
        };
        self.left.s -= s;
        self.left.bytes -= bytes;
        self.left.pixels -= px;
        if let Some((ms, mb)) = measured {
            self.seen_s = (self.seen_s.0 + s, self.seen_s.1 + ms);
            self.seen_bytes = (self.seen_bytes.0 + bytes, self.seen_bytes.1 + mb);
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

    /// Whether the results not in yet would take the link longer than the
    /// compute left takes `nodes` nodes.
    fn link_bound(&self, nodes: usize) -> bool {
        let compute = self.left.s.max(0.0) * self.scale(self.seen_s) / nodes.max(1) as f64;
        let link = self.left.bytes.max(0.0) * self.scale(self.seen_bytes) * self.byte_s;
        compute > 0.0 && link > compute
    }

    /// The next patch to send to one of `nodes` in use, skipping those
    /// `done` meanwhile; `None` when none is left.
    pub fn next(&mut self, done: &[bool], nodes: usize) -> Option<usize> {
        self.queue.retain(|&i| !done[i]);
        if self.link_bound(nodes) {
            let mean = self.left.bytes / self.left.pixels.max(1.0);
            let dense = |&i: &usize| {
                self.estimates
                    .get(i)
                    .zip(self.pixels.get(i))
                    .is_some_and(|(e, px)| e.1 / px > mean)
            };
            if let Some(at) = self.queue.iter().position(dense) {
                return self.queue.remove(at);
            }
        }
        self.queue.pop_front()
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
        std::iter::from_fn(|| p.next(&done, nodes)).collect()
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

    #[test]
    fn done_and_refused_patches_are_handled() {
        let mut p = Pending::new(&list(), 1e6, 1_000_000);
        let mut done = vec![false; 4];
        assert_eq!(p.next(&done, 1), Some(0));
        done[1] = true;
        p.complete(1, Some((0.2, 300.0)));
        p.push_front(0);
        assert_eq!(p.next(&done, 1), Some(0));
        assert_eq!(p.next(&done, 1), Some(2));
        assert_eq!(p.len(), 1);
    }
}
