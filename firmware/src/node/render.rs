//! The paper's `render`, at low priority: the loaded scene, and the patch
//! being traced one pixel a poll, routing between its rays; or, on a board
//! with a second core, traced there while this one routes.

use super::{Clock, Link, Links, Node};
use crate::scalar::Q16;
use crate::trace::Tracer;
use heapless::Vec;
use protocol::{NumberFormat, Patch, World};

/// The loaded world, ready to trace in the number format the host chose.
pub enum Scene {
    F32(Tracer<f32>),
    Fixed16(Tracer<Q16>),
}

impl Scene {
    pub fn new(world: &World) -> Result<Scene, crate::trace::WorldError> {
        Ok(match world.number {
            NumberFormat::F32 => Scene::F32(Tracer::new(world)?),
            NumberFormat::Fixed16 => Scene::Fixed16(Tracer::new(world)?),
        })
    }

    pub fn pixel(&self, px: u16, py: u16) -> [u8; 3] {
        match self {
            Scene::F32(t) => t.pixel(px, py),
            Scene::Fixed16(t) => t.pixel(px, py),
        }
    }

    /// [`Scene::pixel`], calling `between` before every ray.
    pub fn pixel_with<F: FnMut()>(&self, px: u16, py: u16, between: &mut F) -> [u8; 3] {
        match self {
            Scene::F32(t) => t.pixel_with(px, py, between),
            Scene::Fixed16(t) => t.pixel_with(px, py, between),
        }
    }

    pub fn first_hit(&self, px: u16, py: u16) -> u8 {
        match self {
            Scene::F32(t) => t.first_hit(px, py),
            Scene::Fixed16(t) => t.first_hit(px, py),
        }
    }

    pub(super) fn size(&self) -> (u16, u16) {
        match self {
            Scene::F32(t) => (t.width(), t.height()),
            Scene::Fixed16(t) => (t.width(), t.height()),
        }
    }
}

/// A core that traces pixels while the node's own routes: the paper's
/// `render` on a processor of its own (the RP2040's core 1), as the
/// transputer's link engines moved messages while its processor computed.
/// Pixels come back in the order they were handed over.
pub trait PixelCore {
    /// Hands pixel `at` of `scene` over; false while the core holds as
    /// many as it takes.
    ///
    /// # Safety
    /// `scene` must not move, change or be dropped until [`PixelCore::idle`].
    #[allow(unsafe_code)]
    unsafe fn start(&self, scene: &Scene, at: (u16, u16)) -> bool;
    /// The oldest pixel done: where, its colour, and the ticks it took.
    fn take(&self) -> Option<((u16, u16), [u8; 3], u32)>;
    /// Every pixel handed over has been taken back.
    fn idle(&self) -> bool;
}

/// Pixels a [`PixelCore`] holds at most: enough that it has work while
/// the other core goes once round its links (some 4 400 cycles on an
/// RP2040, half of one of sparse's pixels and more than its background's).
/// The Pico's core 1 and its model in virtual time both keep to it.
pub const PIXELS_IN_FLIGHT: usize = 4;

/// The patch render is working on.
pub(super) struct Work {
    pub(super) patch: Patch,
    /// Clock at the first pixel.
    pub(super) start: u64,
    /// Ticks waited for this patch before its first pixel.
    pub(super) idle: u64,
    /// Ticks spent computing its pixels.
    pub(super) ticks: u64,
    /// The next pixel's column and row in the patch: counted, not divided
    /// out of the pixels done, which an M0+ does in software (a sixth of a
    /// lone Pico's cycles besides pixels on sparse's background).
    pub(super) next: (u8, u8),
    /// The next pixel to hand to a [`PixelCore`], ahead of `next`.
    pub(super) handed: (u8, u8),
    /// RGB888, as many as the largest patch takes.
    pub(super) pixels: Vec<u8, { protocol::MAX_PATCH_PIXELS * 3 }>,
}

impl Work {
    pub(super) fn new(patch: Patch) -> Work {
        Work {
            patch,
            start: 0,
            idle: 0,
            ticks: 0,
            next: (0, 0),
            handed: (0, 0),
            pixels: Vec::new(),
        }
    }

    /// Starts on `patch` afresh.
    pub(super) fn restart(&mut self, patch: Patch) {
        (self.patch, self.start, self.idle, self.ticks) = (patch, 0, 0, 0);
        (self.next, self.handed) = ((0, 0), (0, 0));
        self.pixels.clear();
    }

    pub(super) fn done(&self) -> bool {
        self.pixels.len() == self.patch.pixels() * 3
    }

    /// The image pixel at column and row `(dx, dy)` of the patch.
    fn at(&self, (dx, dy): (u8, u8)) -> (u16, u16) {
        (self.patch.x + dx as u16, self.patch.y + dy as u16)
    }

    /// The pixel after `(dx, dy)`, row by row.
    fn after(&self, (dx, dy): (u8, u8)) -> (u8, u8) {
        if dx + 1 < self.patch.w {
            (dx + 1, dy)
        } else {
            (0, dy.wrapping_add(1))
        }
    }

    /// Clock at the first pixel, and how long the patch waited for it.
    fn begin(&mut self, now: u64, since: Option<u64>) {
        self.start = now;
        self.idle = now.saturating_sub(since.unwrap_or(now));
    }

    /// A pixel's colour and cost, the next in the patch.
    fn push(&mut self, rgb: [u8; 3], ticks: u64) {
        self.ticks = self.ticks.wrapping_add(ticks);
        let _ = self.pixels.extend_from_slice(&rgb);
        self.next = self.after(self.next);
    }
}

impl Node {
    /// Traces the next pixel of the patch in hand, if there is one, routing
    /// before each of its rays as the links need.
    pub(super) fn render_pixel<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        links: &mut Links<'_, U, D, U2, D2>,
        clock: &C,
    ) {
        let Node { router, scene } = self;
        let (Some(work), Some(scene), Some(_)) = (&mut router.rendering, scene.as_ref(), router.loaded) else {
            return;
        };
        if work.done() || !clock.render_ready() {
            return;
        }
        let before = work.pixels.len();
        let p = work.patch;
        let (px, py) = work.at(work.next);
        if before == 0 {
            work.begin(clock.now(), router.last_result.or(router.render_since));
        }
        let mid_pixel = clock.routes_mid_pixel();
        let routed = router.mid_pixel_ticks;
        let mut between = || {
            if mid_pixel {
                router.between_rays(links, clock)
            }
        };
        // Only the pixel is counted, so the cost does not depend on traffic.
        let (rgb, ticks) = clock.measure((px, py), || scene.pixel_with(px, py, &mut between));
        let ticks = ticks.saturating_sub(router.mid_pixel_ticks.wrapping_sub(routed));
        // Routing may have dropped the patch meanwhile (a new scene).
        let same = |w: &&mut Work| w.patch == p && w.pixels.len() == before;
        if let Some(work) = router.rendering.as_mut().filter(same) {
            work.push(rgb, ticks);
        }
    }

    /// With a [`PixelCore`]: takes back the pixels it has done, before
    /// routing, so that a patch finished now goes up in this poll.
    pub(super) fn take_pixels(&mut self, core: &dyn PixelCore) {
        while let Some((at, rgb, ticks)) = core.take() {
            // One of a patch dropped meanwhile (a new job) is not the next.
            let next = |w: &&mut Work| !w.done() && w.at(w.next) == at;
            if let Some(work) = self.router.rendering.as_mut().filter(next) {
                work.push(rgb, ticks as u64);
            }
        }
    }

    /// Then, after routing, hands it the patch's next pixels while it has room.
    pub(super) fn hand_pixels<C: Clock>(&mut self, core: &dyn PixelCore, clock: &C) {
        let Node { router, scene } = self;
        let (Some(work), Some(scene), Some(_)) = (&mut router.rendering, scene.as_ref(), router.loaded) else {
            return;
        };
        while work.handed.1 < work.patch.h {
            if work.handed == (0, 0) {
                work.begin(clock.now(), router.last_result.or(router.render_since));
            }
            // SAFETY: `load_scene`, the only place the scene changes, waits
            // for the core to be idle.
            #[allow(unsafe_code)]
            if !unsafe { core.start(scene, work.at(work.handed)) } {
                break;
            }
            work.handed = work.after(work.handed);
        }
    }
}
