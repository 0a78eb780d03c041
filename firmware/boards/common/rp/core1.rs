//! The Pico's second core traces: core 0 routes, and hands core 1 the
//! pixels of the patch in hand over the SIO's inter-core FIFO, as the
//! transputer's link engines moved messages while its processor computed.
//! No pixel waits for a frame to be routed, and no frame for a pixel.
//!
//! A request is two words (the scene's address, then the pixel's column and
//! row); a result two (the colour, the microseconds it took on core 1),
//! the results coming back in order. With [`firmware::node::PIXELS_IN_FLIGHT`]
//! (four) pixels out at most, neither FIFO (8 words each way) ever fills,
//! so neither core waits on the other's FIFO.

use crate::hal::{
    multicore::{Multicore, Stack},
    pac, Sio,
};
use core::cell::{Cell, RefCell};
use firmware::node::{PixelCore, Scene, PIXELS_IN_FLIGHT};
use heapless::Deque;

/// Looks for a result's second word, which core 1 writes right after its
/// first: far more than the few cycles between them. Past it, core 1 has
/// stopped (a fault): the node keeps routing, its patch stays unfinished
/// and the host hands that patch to another board once it is overdue. It
/// loads no new scene either, as the stopped core may still read the old.
const LATER_WORD_TRIES: u32 = 10_000;

/// Core 1's stack: the tracer's recursion and nothing else (no interrupt
/// runs there).
static CORE1_STACK: Stack<{ 16 * 1024 / 4 }> = Stack::new();

// Core 1 reads the scene core 0 holds: it must be shareable.
const _: fn() = || {
    fn shared<T: Sync>() {}
    shared::<Scene>();
};

/// Core 0's side: the FIFO, and which pixels are out.
pub struct Core1 {
    fifo: RefCell<crate::hal::sio::SioFifo>,
    /// The pixels out, in the order handed over (column and row, as sent).
    handed: RefCell<Deque<u32, PIXELS_IN_FLIGHT>>,
    /// Core 1 stopped mid-result: it is given nothing more.
    stopped: Cell<bool>,
}

impl Core1 {
    /// Starts core 1 tracing, timing each pixel on `timer`; `None` if it
    /// did not answer the boot ROM's handshake (the node then traces on
    /// core 0).
    pub fn start(
        psm: &mut pac::PSM,
        ppb: &mut pac::PPB,
        mut fifo: crate::hal::sio::SioFifo,
        timer: crate::BoardTimer,
    ) -> Option<Core1> {
        let mut mc = Multicore::new(psm, ppb, &mut fifo);
        let stack = CORE1_STACK.take()?;
        mc.cores()[1].spawn(stack, move || trace(timer)).ok()?;
        Some(Core1 {
            fifo: RefCell::new(fifo),
            handed: RefCell::new(Deque::new()),
            stopped: Cell::new(false),
        })
    }
}

impl PixelCore for Core1 {
    #[allow(unsafe_code)]
    unsafe fn start(&self, scene: &Scene, (px, py): (u16, u16)) -> bool {
        let at = (px as u32) << 16 | py as u32;
        if self.stopped.get() || self.handed.borrow_mut().push_back(at).is_err() {
            return false;
        }
        let mut fifo = self.fifo.borrow_mut();
        fifo.write(scene as *const Scene as u32);
        fifo.write(at);
        true
    }

    fn take(&self) -> Option<((u16, u16), [u8; 3], u32)> {
        if self.stopped.get() {
            return None;
        }
        let mut handed = self.handed.borrow_mut();
        let &at = handed.front()?;
        let mut fifo = self.fifo.borrow_mut();
        let rgb = fifo.read()?;
        let Some(ticks) = (0..LATER_WORD_TRIES).find_map(|_| fifo.read()) else {
            self.stopped.set(true);
            return None;
        };
        handed.pop_front();
        let [_, r, g, b] = rgb.to_be_bytes();
        Some((((at >> 16) as u16, at as u16), [r, g, b], ticks))
    }

    fn idle(&self) -> bool {
        self.handed.borrow().is_empty()
    }
}

/// Core 1, for ever: a pixel in, its colour and cost out.
fn trace(timer: crate::BoardTimer) -> ! {
    // SAFETY: core 1's own SIO view (its FIFO ends, its divider); svd2rust
    // hands the one SIO to core 0, as rp2040-hal's multicore examples say.
    let pac = unsafe { pac::Peripherals::steal() };
    let mut fifo = Sio::new(pac.SIO).fifo;
    loop {
        let scene = fifo.read_blocking() as *const Scene;
        let at = fifo.read_blocking();
        let started = timer.get_counter_low();
        // SAFETY: core 0 keeps the scene where it is, unchanged, until every
        // pixel it handed over is back (`PixelCore::start`, `load_scene`).
        let [r, g, b] = unsafe { &*scene }.pixel((at >> 16) as u16, at as u16);
        let ticks = timer.get_counter_low().wrapping_sub(started);
        fifo.write_blocking(u32::from_be_bytes([0, r, g, b]));
        fifo.write_blocking(ticks);
    }
}
