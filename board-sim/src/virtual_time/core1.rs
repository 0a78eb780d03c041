//! A modelled Pico's core 1, which traces the pixels core 0 hands it one
//! after another, each taking the model's cost, while core 0 routes: the
//! firmware's `PixelCore` (firmware/boards/common/rp/core1.rs) in virtual
//! time. A pixel's colour is computed when it is handed over; when it is
//! done is settled once the poll that handed it has paid for its routing.

use super::{PixelModel, TickCarry};
use firmware::node::{PixelCore, Scene, PIXELS_IN_FLIGHT};
use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::rc::Rc;

struct Traced {
    at: (u16, u16),
    rgb: [u8; 3],
    ticks: u32,
    cost_ns: u64,
    /// When core 1 has it done; unknown until the poll that handed it over ends.
    done: Option<u64>,
}

pub(super) struct ModelledCore {
    now: Rc<Cell<u64>>,
    pixel: PixelModel,
    /// The firmware's own cycles a pixel ([`super::VirtualConfig::pixel_cycles`]).
    overhead: u64,
    pixels: RefCell<VecDeque<Traced>>,
    /// When core 1 is through with what it holds (ns).
    free_at: Cell<u64>,
    tick_rest: TickCarry,
}

impl ModelledCore {
    pub(super) fn new(now: Rc<Cell<u64>>, pixel: PixelModel, overhead: u64) -> Self {
        ModelledCore {
            now,
            pixel,
            overhead,
            pixels: RefCell::new(VecDeque::new()),
            free_at: Cell::new(0),
            tick_rest: TickCarry::default(),
        }
    }

    /// The pixels handed over in a poll whose routing ended at `routed`
    /// (ns): core 1 takes each once it has it and is free.
    pub(super) fn settle(&self, routed: u64) {
        for p in self.pixels.borrow_mut().iter_mut().filter(|p| p.done.is_none()) {
            let done = routed.max(self.free_at.get()) + p.cost_ns;
            self.free_at.set(done);
            p.done = Some(done);
        }
    }

    /// When the next pixel to take back is done, if one is out.
    pub(super) fn next_done(&self) -> Option<u64> {
        self.pixels.borrow().front().and_then(|p| p.done)
    }
}

impl PixelCore for ModelledCore {
    unsafe fn start(&self, scene: &Scene, (px, py): (u16, u16)) -> bool {
        let mut pixels = self.pixels.borrow_mut();
        if pixels.len() >= PIXELS_IN_FLIGHT {
            return false;
        }
        let cycles = (self.pixel.cycles)(px, py);
        let ticks = self.tick_rest.ticks(cycles, self.pixel.cpu_hz);
        pixels.push_back(Traced {
            at: (px, py),
            rgb: scene.pixel(px, py),
            ticks: ticks.min(u32::MAX as u64) as u32,
            cost_ns: self.pixel.ns(cycles.saturating_add(self.overhead)),
            done: None,
        });
        true
    }

    fn take(&self) -> Option<((u16, u16), [u8; 3], u32)> {
        let mut pixels = self.pixels.borrow_mut();
        let now = self.now.get();
        if pixels.front()?.done.is_none_or(|d| d > now) {
            return None;
        }
        let p = pixels.pop_front()?;
        Some((p.at, p.rgb, p.ticks))
    }

    fn idle(&self) -> bool {
        self.pixels.borrow().is_empty()
    }
}
