//! The paper's patches: the image cut into squares, put in the order they
//! go out, and (optionally) cut smaller where they would hold up the end.

use super::split::{fit_frames, price, split_costly, Priced, SplitPlan};
use super::RenderJob;
use protocol::PixelEncoding;

/// One patch of the image: its top-left pixel and its size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    pub x: u16,
    pub y: u16,
    pub w: u8,
    pub h: u8,
}

impl Rect {
    pub fn pixels(self) -> u32 {
        self.w as u32 * self.h as u32
    }

    /// The longer of its two sides.
    pub fn longest_side(self) -> u8 {
        self.w.max(self.h)
    }

    /// The rectangle `self` and `next` make when `next` continues it to the
    /// right or below along a whole side.
    pub fn joined(self, next: Rect) -> Option<Rect> {
        let right = self.y == next.y && self.h == next.h && self.x + self.w as u16 == next.x;
        let below = self.x == next.x && self.w == next.w && self.y + self.h as u16 == next.y;
        if right {
            Some(Rect {
                w: self.w.checked_add(next.w)?,
                ..self
            })
        } else if below {
            Some(Rect {
                h: self.h.checked_add(next.h)?,
                ..self
            })
        } else {
            None
        }
    }

    /// The patch cut in four (in two, or left whole, where an edge is 1).
    pub fn quarters(self) -> impl Iterator<Item = Rect> {
        let Rect { x, y, w, h } = self;
        let (hw, hh) = (w.div_ceil(2), h.div_ceil(2));
        [(0, hh), (hh, h - hh)]
            .into_iter()
            .flat_map(move |(dy, ph)| {
                [(0, hw), (hw, w - hw)].into_iter().map(move |(dx, pw)| Rect {
                    x: x + dx as u16,
                    y: y + dy as u16,
                    w: pw,
                    h: ph,
                })
            })
            .filter(|p| p.w > 0 && p.h > 0)
    }
}

/// As [`crate::cost`] takes a patch.
impl From<Rect> for (u16, u16, u8, u8) {
    fn from(r: Rect) -> Self {
        (r.x, r.y, r.w, r.h)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Order {
    /// Pseudo-random, so a partial picture is already useful early.
    Random,
    Raster,
    /// The costliest patches first (by a sparse estimate on the host), so
    /// none is left to hold up the end: longest processing time first.
    Costliest,
}

/// Splits the image into square patches of edge `edge` (smaller at the
/// right and bottom borders) and orders them.
pub fn patches(width: u16, height: u16, edge: u8, order: Order, seed: u64) -> Vec<Rect> {
    let e = edge as u16;
    let mut out = Vec::new();
    for y in (0..height).step_by(e as usize) {
        for x in (0..width).step_by(e as usize) {
            out.push(Rect {
                x,
                y,
                w: e.min(width - x) as u8,
                h: e.min(height - y) as u8,
            });
        }
    }
    if order == Order::Random {
        // Fisher–Yates with a fixed-seed xorshift: the same order every run.
        let mut s = seed | 1;
        for i in (1..out.len()).rev() {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            out.swap(i, (s % (i as u64 + 1)) as usize);
        }
    }
    out
}

/// Cuts the last patches of `list` into quarters, and the last of those
/// again, down to edge 2: as the picture nears completion every node gets
/// shorter work, so none holds up the end with a big patch while the rest
/// wait. `credits` patches are out at any time, so that many are cut at
/// each level.
pub fn shrink_tail(list: Vec<Rect>, credits: usize) -> Vec<Rect> {
    let mut list = list;
    let mut tail_at = list.len().saturating_sub(credits);
    loop {
        let tail = list.split_off(tail_at);
        if tail.iter().all(|p| p.longest_side() <= 2) {
            list.extend(tail);
            return list;
        }
        let pieces: Vec<Rect> = tail
            .into_iter()
            .flat_map(|p| {
                if p.longest_side() <= 2 {
                    vec![p]
                } else {
                    p.quarters().collect()
                }
            })
            .collect();
        // The next level cuts the last of the pieces just made.
        tail_at = list.len() + pieces.len().saturating_sub(credits);
        list.extend(pieces);
    }
}

/// The patches of a job in the order they go out, with the host's
/// estimates where it has them, for a chain of `nodes`
/// with `credits` out at first, and the speedup the return link allows by
/// the host's estimates (unbounded when the patches are not priced).
pub fn job_patches(job: &RenderJob, nodes: usize, credits: usize) -> (Vec<Priced>, f64) {
    let s = job.schedule;
    let list = patches(job.world.width, job.world.height, s.patch, s.order, s.seed);
    let plan = SplitPlan {
        nodes,
        baud: job.baud,
        cpu_hz: crate::bench::RP2040_HZ as f64,
        frame_bytes: RESULT_FRAME_BYTES,
        // Compressed: what the bundled scenes' patches take, in detail and flat.
        pixel_bytes: match s.encoding {
            PixelEncoding::Rgb888 => 3.0,
            PixelEncoding::Rgb565 => 2.0,
            PixelEncoding::Rgb565Rle | PixelEncoding::Qoi => 1.0,
        },
        flat_pixel_bytes: match s.encoding {
            PixelEncoding::Rgb888 => 3.0,
            PixelEncoding::Rgb565 => 2.0,
            PixelEncoding::Rgb565Rle | PixelEncoding::Qoi => 0.05,
        },
        tail_share: TAIL_SHARE,
    };
    let (priced, link_bound) = if s.split_costly {
        let split = split_costly(job.world, list, &plan);
        (split.patches, split.link_bound)
    } else if s.order == Order::Costliest {
        (
            fit_frames(job.world, price(job.world, &list, &plan), &plan),
            f64::INFINITY,
        )
    } else {
        (list.into_iter().map(unpriced).collect(), f64::INFINITY)
    };
    let mut list: Vec<Priced> = if s.order == Order::Costliest {
        costliest_first(priced)
    } else {
        priced
    };
    if s.shrink_tail {
        // The quarters are not priced: they go out in the list's order.
        let rects = shrink_tail(list.into_iter().map(|p| p.rect).collect(), credits);
        list = rects.into_iter().map(unpriced).collect();
    }
    (list, link_bound)
}

/// A patch without estimates.
fn unpriced(rect: Rect) -> Priced {
    Priced {
        rect,
        cycles: 0.0,
        bytes: 0.0,
        flat: false,
    }
}

/// Costliest first: the longest-processing-time rule, which keeps the end short.
fn costliest_first(mut priced: Vec<Priced>) -> Vec<Priced> {
    priced.sort_by(|a, b| b.cycles.total_cmp(&a.cycles));
    priced
}

/// What a result frame adds to its pixel bytes (header, COBS, CRC, the
/// frame's end): measured on the wire, about 25 whatever the patch.
pub const RESULT_FRAME_BYTES: f64 = 28.0;

/// No patch is to cost more than this share of the expected span.
pub const TAIL_SHARE: f64 = 0.12;

#[cfg(test)]
mod tests {
    use super::*;

    /// How many patches of `list` cover each pixel of a `w`×`h` image.
    fn coverage(w: u16, h: u16, list: &[Rect]) -> Vec<u8> {
        let mut seen = vec![0u8; w as usize * h as usize];
        for p in list {
            for y in p.y..p.y + p.h as u16 {
                for x in p.x..p.x + p.w as u16 {
                    seen[y as usize * w as usize + x as usize] += 1;
                }
            }
        }
        seen
    }

    #[test]
    fn both_orders_cover_every_pixel_once() {
        for (w, h, e) in [(320, 240, 8), (64, 64, 16), (37, 23, 5), (1, 1, 16), (100, 3, 16)] {
            for order in [Order::Raster, Order::Random] {
                let list = patches(w, h, e, order, 42);
                assert!(list.iter().all(|p| p.w >= 1 && p.h >= 1 && p.longest_side() <= e));
                assert!(
                    coverage(w, h, &list).iter().all(|&c| c == 1),
                    "{w}x{h} edge {e} {order:?}"
                );
            }
        }
    }

    #[test]
    fn a_shrunk_tail_still_covers_every_pixel_once_and_ends_small() {
        for (w, h, e, credits) in [(320, 240, 16, 16), (64, 48, 8, 6), (37, 23, 5, 4), (3, 3, 16, 100)] {
            let list = shrink_tail(patches(w, h, e, Order::Random, 1), credits);
            assert!(coverage(w, h, &list).iter().all(|&c| c == 1), "{w}x{h} edge {e}");
            assert!(
                list.iter()
                    .rev()
                    .take(credits.min(list.len()))
                    .all(|p| p.longest_side() <= 2),
                "{w}x{h}: the last patches are the smallest"
            );
        }
        // The front of the order is left as it was.
        assert_eq!(
            shrink_tail(patches(320, 240, 16, Order::Raster, 1), 16)[..200],
            patches(320, 240, 16, Order::Raster, 1)[..200]
        );
    }

    #[test]
    fn two_rects_join_only_along_a_whole_side() {
        let a = Rect { x: 4, y: 8, w: 2, h: 3 };
        assert_eq!(
            a.joined(Rect { x: 6, y: 8, w: 5, h: 3 }),
            Some(Rect { x: 4, y: 8, w: 7, h: 3 })
        );
        assert_eq!(
            a.joined(Rect {
                x: 4,
                y: 11,
                w: 2,
                h: 1
            }),
            Some(Rect { x: 4, y: 8, w: 2, h: 4 })
        );
        // Beside it but shorter, below it but off by one, or before it: no rectangle.
        assert_eq!(a.joined(Rect { x: 6, y: 8, w: 2, h: 2 }), None);
        assert_eq!(
            a.joined(Rect {
                x: 5,
                y: 11,
                w: 2,
                h: 1
            }),
            None
        );
        assert_eq!(a.joined(Rect { x: 2, y: 8, w: 2, h: 3 }), None);
    }

    #[test]
    fn quarters_cover_their_patch_once() {
        for p in [
            Rect { x: 3, y: 5, w: 8, h: 8 },
            Rect { x: 0, y: 0, w: 5, h: 3 },
            Rect { x: 7, y: 1, w: 1, h: 4 },
            Rect { x: 2, y: 2, w: 1, h: 1 },
        ] {
            let parts: Vec<Rect> = p.quarters().collect();
            assert_eq!(coverage(16, 16, &parts), coverage(16, 16, &[p]), "{p:?} -> {parts:?}");
            assert_eq!(parts.len(), p.w.min(2) as usize * p.h.min(2) as usize, "{p:?}");
        }
    }

    #[test]
    fn random_order_is_a_fixed_shuffle() {
        let a = patches(320, 240, 8, Order::Random, 7);
        assert_eq!(a, patches(320, 240, 8, Order::Random, 7));
        assert_ne!(a, patches(320, 240, 8, Order::Raster, 7));
        // Early patches come from all over the image, not just the top rows.
        let first: Vec<u16> = a.iter().take(40).map(|p| p.y).collect();
        assert!(first.iter().any(|&y| y > 120) && first.iter().any(|&y| y < 120));
    }
}
