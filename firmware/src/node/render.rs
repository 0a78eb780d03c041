//! The paper's `render`, at low priority: the loaded scene, and the patch
//! being traced one pixel a poll, routing between its rays.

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
            pixels: Vec::new(),
        }
    }

    /// Starts on `patch` afresh.
    pub(super) fn restart(&mut self, patch: Patch) {
        (self.patch, self.start, self.idle, self.ticks, self.next) = (patch, 0, 0, 0, (0, 0));
        self.pixels.clear();
    }

    pub(super) fn done(&self) -> bool {
        self.pixels.len() == self.patch.pixels() * 3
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
        let (dx, dy) = work.next;
        let (px, py) = (p.x + dx as u16, p.y + dy as u16);
        if before == 0 {
            work.start = clock.now();
            let since = router.last_result.or(router.render_since).unwrap_or(work.start);
            work.idle = work.start.saturating_sub(since);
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
            work.ticks = work.ticks.wrapping_add(ticks);
            let _ = work.pixels.extend_from_slice(&rgb);
            work.next = if dx + 1 < p.w {
                (dx + 1, dy)
            } else {
                (0, dy.wrapping_add(1))
            };
        }
    }
}
