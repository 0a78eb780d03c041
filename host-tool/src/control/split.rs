//! Cutting costly patches before the render, as far as the link allows.
//!
//! A render ends when its last patch does: one patch that costs a large
//! share of the span keeps every other node waiting. Cutting it helps only
//! until the extra frames cost the shared return link more than the cut
//! saves, so the cuts are planned from the host's cost estimates, the chain
//! length and the link's byte budget together.

use super::Rect;
use protocol::World;
use std::collections::BinaryHeap;

/// What the cuts are planned for.
#[derive(Debug, Clone, Copy)]
pub struct SplitPlan {
    pub nodes: usize,
    pub baud: u32,
    /// Clock of the boards the cost estimates price (cycles a second).
    pub cpu_hz: f64,
    /// Bytes a result frame adds to its pixels: header, COBS and CRC.
    pub frame_bytes: f64,
    /// Bytes a pixel takes in the code the pixels come back in, and in a
    /// patch of one flat colour.
    pub pixel_bytes: f64,
    pub flat_pixel_bytes: f64,
    /// No patch may cost more than this share of the span, where the link allows.
    pub tail_share: f64,
}

/// The share of its link time the return link may spend on results, so
/// that cutting never makes the link the bottleneck.
const LINK_USE: f64 = 0.8;

/// How much more link time than the uncut patches need the cuts may add
/// where the link is the bottleneck.
const LINK_SLACK: f64 = 0.1;

/// A patch with the host's estimates of what it costs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Priced {
    pub rect: Rect,
    /// Cycles on the modelled board.
    pub cycles: f64,
    /// Bytes its result takes on the link, framing included.
    pub bytes: f64,
    /// Every probe saw one colour: likely flat background.
    pub flat: bool,
}

/// Each patch of `list`, priced by the host's estimate
/// ([`crate::cost::estimate_patches`]).
pub fn price(world: &World, list: &[Rect], plan: &SplitPlan) -> Vec<Priced> {
    let tuples: Vec<(u16, u16, u8, u8)> = list.iter().map(|&r| r.into()).collect();
    crate::cost::estimate_patches(world, &tuples)
        .into_iter()
        .zip(list)
        .map(|(e, &rect)| Priced {
            rect,
            cycles: e.cycles,
            bytes: plan.frame_bytes
                + rect.pixels() as f64
                    * if e.flat {
                        plan.flat_pixel_bytes
                    } else {
                        plan.pixel_bytes
                    },
            flat: e.flat,
        })
        .collect()
}

/// Cuts the costliest patches into quarters, costliest first, while one
/// costs more than `plan.tail_share` of the expected span (compute or
/// link, whichever is longer) and the results' bytes stay within
/// `LINK_USE` (80%) of the compute span, or, where the link is the bottleneck
/// already, within `LINK_SLACK` (10%) more than the uncut patches need: then
/// each byte of framing lengthens the render, and only the few patches that
/// would hold up its end are worth it.
///
/// Then neighbouring pieces too cheap for their frames are joined again
/// (`join_link_heavy`), and flat patches four to one (`join_flat`), within
/// the same share of the span. Pieces stay where their patch stood in the
/// order.
pub fn split_costly(world: &World, list: Vec<Rect>, plan: &SplitPlan) -> Split {
    let priced = fit_frames(world, price(world, &list, plan), plan);
    let nodes = plan.nodes.max(1) as f64;
    let compute_span = priced.iter().map(|p| p.cycles).sum::<f64>() / plan.cpu_hz / nodes;
    let byte_s = 10.0 / plan.baud.max(1) as f64;
    let frame_s = plan.frame_bytes * byte_s;
    // Link time of the results as cut so far.
    let mut link_s = priced.iter().map(|p| p.bytes).sum::<f64>() * byte_s;
    let link_limit = (LINK_USE * compute_span).max((1.0 + LINK_SLACK) * link_s);
    let budget = compute_span.max(link_s) * plan.tail_share;
    // Each original patch's pieces, in order; the heap holds the pieces by cost.
    let mut slots: Vec<Vec<Priced>> = priced.into_iter().map(|p| vec![p]).collect();
    let mut heap: BinaryHeap<Piece> = slots
        .iter()
        .enumerate()
        .map(|(slot, v)| Piece::new(v[0], slot))
        .collect();
    while let Some(top) = heap.pop() {
        if top.cycles / plan.cpu_hz <= budget {
            break;
        }
        let Some(at) = slots[top.slot].iter().position(|p| p.rect == top.rect) else {
            continue;
        };
        let parts: Vec<Rect> = top.rect.quarters().collect();
        if parts.len() < 2 {
            continue;
        }
        let extra = (parts.len() - 1) as f64 * frame_s;
        if link_s + extra > link_limit {
            break;
        }
        link_s += extra;
        let pieces = price(world, &parts, plan);
        heap.extend(pieces.iter().map(|&p| Piece::new(p, top.slot)));
        slots[top.slot].splice(at..=at, pieces);
    }
    let link_heavy = |p: &Priced| p.cycles / plan.cpu_hz < nodes * p.bytes * byte_s / LINK_HEAVY;
    for slot in slots.iter_mut() {
        *slot = join_link_heavy(std::mem::take(slot), plan.cpu_hz * budget, plan.frame_bytes, link_heavy);
    }
    let patches = join_flat(slots.into_iter().flatten().collect(), plan, plan.cpu_hz * budget);
    let link_s = patches.iter().map(|p| p.bytes).sum::<f64>() * byte_s;
    Split {
        patches,
        link_bound: compute_span * nodes / link_s,
    }
}

/// Each patch of `list` whose pixels, by the estimate, would not fit one
/// frame, quartered (and so on) before the render, in its place: the node
/// would otherwise compute it whole, only to answer `TooBig` and have it
/// sent out again in quarters (whitted-aa with `--patch 32` on one board:
/// 536.8 s, against 292.8 s at the default 16). Flat patches stay whole.
pub fn fit_frames(world: &World, list: Vec<Priced>, plan: &SplitPlan) -> Vec<Priced> {
    let fits = |p: &Priced| p.flat || p.rect.pixels() as f64 * plan.pixel_bytes <= protocol::MAX_PIXEL_BYTES as f64;
    if list.iter().all(fits) {
        return list;
    }
    let mut out = Vec::with_capacity(list.len());
    for p in list {
        if fits(&p) || p.rect.pixels() <= 1 {
            out.push(p);
        } else {
            let parts: Vec<Rect> = p.rect.quarters().collect();
            out.extend(fit_frames(world, price(world, &parts, plan), plan));
        }
    }
    out
}

/// A piece is link-heavy when, were every node to compute such pieces,
/// their results would keep the return link busier than this.
const LINK_HEAVY: f64 = 0.6;

/// Joins each two neighbouring pieces of one patch (in `pieces`' order,
/// sharing a whole side) where both are `link_heavy` and together cost no
/// more than `max_cycles`: a quarter cut off only because its sibling was
/// costly would otherwise cost the link a frame for little compute, and at
/// the end of a long chain the cheapest pieces come back faster than the
/// link takes them (whitted-aa at 128 boards: 2.687 s -> 2.632 s).
fn join_link_heavy(
    pieces: Vec<Priced>,
    max_cycles: f64,
    frame_bytes: f64,
    link_heavy: impl Fn(&Priced) -> bool,
) -> Vec<Priced> {
    let join = |a: &Priced, b: &Priced| {
        let rect = a.rect.joined(b.rect)?;
        (link_heavy(a) && link_heavy(b) && a.cycles + b.cycles <= max_cycles).then_some(Priced {
            rect,
            cycles: a.cycles + b.cycles,
            bytes: a.bytes + b.bytes - frame_bytes,
            flat: a.flat && b.flat,
        })
    };
    let mut out: Vec<Priced> = Vec::with_capacity(pieces.len());
    for p in pieces {
        out.push(p);
        // A join may make a piece that joins the one before it: two halves.
        while let [.., a, b] = out[..] {
            let Some(both) = join(&a, &b) else { break };
            out.pop();
            if let Some(last) = out.last_mut() {
                *last = both;
            }
        }
    }
    out
}

/// Joins each square of four flat patches, square, of one edge and aligned
/// on twice it, into one patch, and so on up while the result costs at
/// most `max_cycles` and its pixels, flat, are estimated to take at most
/// half a frame: a flat patch's frame is most of its bytes (a sparse
/// background patch: some 9 bytes of QOI in a frame of 35), so four in one
/// frame take the link about a quarter of the time. Where the probes
/// missed detail, a node answers [`protocol::ErrorCode::TooBig`] and the
/// host sends the four after all.
fn join_flat(mut list: Vec<Priced>, plan: &SplitPlan, max_cycles: f64) -> Vec<Priced> {
    loop {
        let before = list.len();
        list = join_flat_once(list, plan, max_cycles);
        if list.len() == before {
            return list;
        }
    }
}

fn join_flat_once(list: Vec<Priced>, plan: &SplitPlan, max_cycles: f64) -> Vec<Priced> {
    let joinable = |p: &Priced| {
        let e = p.rect.w as u16;
        p.flat
            && p.rect.w == p.rect.h
            && 2 * e <= protocol::MAX_PATCH_EDGE as u16
            && (4 * p.rect.pixels()) as f64 * plan.flat_pixel_bytes <= protocol::MAX_PIXEL_BYTES as f64 / 2.0
    };
    let at: std::collections::HashMap<(u16, u16, u8), usize> = (list.iter().enumerate())
        .filter(|(_, p)| joinable(p))
        .map(|(i, p)| ((p.rect.x, p.rect.y, p.rect.w), i))
        .collect();
    let mut joined: Vec<Option<Priced>> = vec![None; list.len()];
    let mut gone = vec![false; list.len()];
    for (i, p) in list.iter().enumerate() {
        let (x, y, w) = (p.rect.x, p.rect.y, p.rect.w);
        let e = w as u16;
        if !joinable(p) || x % (2 * e) != 0 || y % (2 * e) != 0 || gone[i] {
            continue;
        }
        let [Some(a), Some(b), Some(c)] =
            [(x + e, y), (x, y + e), (x + e, y + e)].map(|(x, y)| at.get(&(x, y, w)).copied())
        else {
            continue;
        };
        let four = [i, a, b, c].map(|k| list[k]);
        let cycles: f64 = four.iter().map(|q| q.cycles).sum();
        if cycles > max_cycles {
            continue;
        }
        joined[i] = Some(Priced {
            rect: Rect {
                x,
                y,
                w: 2 * w,
                h: 2 * w,
            },
            cycles,
            bytes: four.iter().map(|q| q.bytes).sum::<f64>() - 3.0 * plan.frame_bytes,
            flat: true,
        });
        for k in [a, b, c] {
            gone[k] = true;
        }
    }
    (list.into_iter().zip(joined).zip(gone))
        .filter(|(_, gone)| !gone)
        .map(|((p, joined), _)| joined.unwrap_or(p))
        .collect()
}

/// What [`split_costly`] made.
pub struct Split {
    pub patches: Vec<Priced>,
    /// The speedup the return link allows, by the estimates: compute time
    /// on one node over the link time of every result.
    pub link_bound: f64,
}

/// A patch in the heap of [`split_costly`], costliest on top.
struct Piece {
    cycles: f64,
    rect: Rect,
    slot: usize,
}

impl Piece {
    fn new(p: Priced, slot: usize) -> Self {
        Piece {
            cycles: p.cycles,
            rect: p.rect,
            slot,
        }
    }
}

impl PartialEq for Piece {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}

impl Eq for Piece {}

impl PartialOrd for Piece {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Piece {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Ties by place, so the cuts (and the order) are the same every run.
        self.cycles
            .total_cmp(&other.cycles)
            .then((other.slot, other.rect.y, other.rect.x).cmp(&(self.slot, self.rect.y, self.rect.x)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::patches;
    use crate::control::Order;

    fn world() -> World {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/whitted-aa.toml");
        let mut scene = crate::scene::Scene::load(path.as_ref()).unwrap();
        scene.set_size(96, 64);
        scene.world(protocol::NumberFormat::F32).unwrap()
    }

    fn plan(nodes: usize, baud: u32) -> SplitPlan {
        SplitPlan {
            nodes,
            baud,
            cpu_hz: 125e6,
            frame_bytes: 28.0,
            pixel_bytes: 1.0,
            flat_pixel_bytes: 0.05,
            tail_share: 0.1,
        }
    }

    fn covered_once(list: &[Priced]) -> bool {
        let mut seen = vec![0u8; 96 * 64];
        for p in list {
            for y in p.rect.y..p.rect.y + p.rect.h as u16 {
                for x in p.rect.x..p.rect.x + p.rect.w as u16 {
                    seen[y as usize * 96 + x as usize] += 1;
                }
            }
        }
        seen.iter().all(|&c| c == 1)
    }

    #[test]
    fn a_detailed_patch_too_big_for_a_frame_is_quartered_before_the_render() {
        let w = world();
        let plan = plan(4, 1_000_000);
        let list: Vec<Rect> = patches(96, 64, 32, Order::Raster, 1);
        let fitted = fit_frames(&w, price(&w, &list, &plan), &plan);
        assert!(covered_once(&fitted));
        let room = protocol::MAX_PIXEL_BYTES as f64;
        assert!(fitted
            .iter()
            .all(|p| p.flat || p.rect.pixels() as f64 * plan.pixel_bytes <= room));
        // Some were detailed, and each of those now goes in quarters.
        assert!(fitted.len() > list.len(), "{} pieces", fitted.len());
        // A list that fits is left as it is.
        let small = price(&w, &patches(96, 64, 16, Order::Raster, 1), &plan);
        assert_eq!(fit_frames(&w, small.clone(), &plan), small);
    }

    #[test]
    fn costly_patches_are_cut_where_the_link_has_room() {
        let w = world();
        let list = patches(96, 64, 16, Order::Random, 1);
        let split = split_costly(&w, list.clone(), &plan(16, 1_000_000));
        assert!(covered_once(&split.patches));
        let cut = split.patches.iter().filter(|p| p.rect.w < 16).count();
        let whole = split.patches.iter().filter(|p| p.rect.w == 16).count();
        assert!(cut > 0 && whole > 0, "cut {cut}, whole {whole}");
        // The costliest piece left is far cheaper than the costliest patch was.
        let before = price(&w, &list, &plan(16, 1_000_000));
        let max = |v: &[Priced]| v.iter().map(|p| p.cycles).fold(0.0, f64::max);
        assert!(max(&split.patches) < max(&before) / 4.0);
    }

    #[test]
    fn link_heavy_neighbours_are_joined_again_within_the_budget() {
        let piece = |x, y, cycles| Priced {
            rect: Rect { x, y, w: 2, h: 2 },
            cycles,
            bytes: 32.0,
            flat: false,
        };
        // The quarters of a 4×4 patch, in the order a cut leaves them; the
        // first is costly, the others cheap for their frames.
        let quarters = vec![
            piece(0, 0, 900.0),
            piece(2, 0, 10.0),
            piece(0, 2, 10.0),
            piece(2, 2, 10.0),
        ];
        let heavy = |p: &Priced| p.cycles < 100.0;
        let joined = join_link_heavy(quarters.clone(), 1000.0, 28.0, heavy);
        let rects: Vec<Rect> = joined.iter().map(|p| p.rect).collect();
        assert_eq!(
            rects,
            [quarters[0].rect, quarters[1].rect, Rect { x: 0, y: 2, w: 4, h: 2 }],
            "the costly quarter stays, the one beside it has no neighbour after it"
        );
        // One frame fewer, the same compute.
        assert_eq!(joined[2].bytes, 32.0 + 32.0 - 28.0);
        assert_eq!(joined[2].cycles, 20.0);
        // Joined pieces that are still link-heavy join again: back to the patch.
        let all_cheap: Vec<Priced> = quarters.iter().map(|p| Priced { cycles: 10.0, ..*p }).collect();
        let whole = join_link_heavy(all_cheap.clone(), 1000.0, 28.0, heavy);
        assert_eq!(
            whole.iter().map(|p| p.rect).collect::<Vec<_>>(),
            [Rect { x: 0, y: 0, w: 4, h: 4 }]
        );
        // No join makes a piece costlier than the budget.
        assert_eq!(join_link_heavy(all_cheap, 15.0, 28.0, heavy).len(), 4);
    }

    #[test]
    fn a_slow_link_stops_the_cuts_at_its_slack() {
        let w = world();
        let list = patches(96, 64, 16, Order::Random, 1);
        // At 20 kbaud the uncut picture already takes the link longer than
        // 64 boards take to compute it: only a tenth more link time is allowed.
        let p = plan(64, 20_000);
        let split = split_costly(&w, list.clone(), &p);
        assert!(covered_once(&split.patches));
        let link = |v: &[Priced]| v.iter().map(|x| x.bytes).sum::<f64>();
        let uncut = link(&price(&w, &list, &p));
        assert!(link(&split.patches) <= uncut * (1.0 + LINK_SLACK) + 1e-9);
        assert!(split.link_bound < 64.0, "{}", split.link_bound);
    }

    #[test]
    fn flat_squares_join_four_to_one_up_to_the_largest_patch_within_the_budget() {
        let sq = |x, y, e, flat| Priced {
            rect: Rect { x, y, w: e, h: e },
            cycles: 100.0 * e as f64 * e as f64,
            bytes: 28.0 + e as f64 * e as f64 * if flat { 0.05 } else { 1.0 },
            flat,
        };
        // A 64x32 picture of 8x8 patches, flat but for one.
        let list: Vec<Priced> = (0..4u16)
            .flat_map(|r| (0..8u16).map(move |c| sq(c * 8, r * 8, 8, !(r == 3 && c == 7))))
            .collect();
        let p = plan(4, 1_000_000);
        let rects = |v: &[Priced]| -> Vec<Rect> { v.iter().map(|q| q.rect).collect() };
        let joined = join_flat(list.clone(), &p, f64::INFINITY);
        // 8 -> 16 -> 32 on the left half; the right half's lower right
        // quarter holds the detailed patch, so only its other three 16s form.
        assert!(
            rects(&joined).contains(&Rect {
                x: 0,
                y: 0,
                w: 32,
                h: 32
            }),
            "{:?}",
            rects(&joined)
        );
        let (big, small) = (
            joined.iter().filter(|q| q.rect.w == 16).count(),
            joined.iter().filter(|q| q.rect.w == 8).count(),
        );
        assert_eq!((big, small), (3, 4), "{:?}", rects(&joined));
        let total = |v: &[Priced]| {
            v.iter()
                .map(|q| (q.cycles, q.rect.pixels()))
                .fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        assert_eq!(total(&joined), total(&list), "the same compute and pixels");
        let saved = list.iter().map(|q| q.bytes).sum::<f64>() - joined.iter().map(|q| q.bytes).sum::<f64>();
        assert!(
            (saved - (list.len() - joined.len()) as f64 * 28.0).abs() < 1e-9,
            "a frame saved for each patch joined away: {saved}"
        );
        // Within the budget: no patch costlier than it.
        let capped = join_flat(list.clone(), &p, 100.0 * 256.0);
        assert!(capped.iter().all(|q| q.rect.w <= 16) && capped.len() < list.len());
        // Nothing flat joins in a code that does not shrink flat pixels.
        let raw = SplitPlan {
            flat_pixel_bytes: 3.0,
            ..p
        };
        assert_eq!(join_flat(list.clone(), &raw, f64::INFINITY).len(), list.len());
    }
}
