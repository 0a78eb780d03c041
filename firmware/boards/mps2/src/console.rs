//! defmt's global logger, writing its frames to UART0 (the console).
//! Read them with `defmt-print -e <elf> < con.log`.

use cmsdk_uart::Registers;
use core::sync::atomic::{AtomicBool, Ordering};

static mut CONSOLE: Option<Registers> = None;
static TAKEN: AtomicBool = AtomicBool::new(false);
static mut RESTORE: critical_section::RestoreState = critical_section::RestoreState::invalid();
static mut ENCODER: defmt::Encoder = defmt::Encoder::new();

pub fn init(regs: Registers, bauddiv: u32) {
    regs.enable(bauddiv);
    critical_section::with(|_| {
        // SAFETY: written once, before any log, inside a critical section.
        unsafe { CONSOLE = Some(regs) };
    });
}

fn write(bytes: &[u8]) {
    // SAFETY: called only between acquire and release, inside their critical section.
    if let Some(regs) = unsafe { (*core::ptr::addr_of!(CONSOLE)).as_ref() } {
        for &b in bytes {
            // A console that is not drained must not stall the node: bounded wait.
            let mut spins = 0u32;
            while !regs.tx_ready() && spins < 10_000 {
                spins += 1;
            }
            regs.write_byte(b);
        }
    }
}

#[defmt::global_logger]
struct Logger;

// SAFETY: acquire/release bracket each frame in a critical section and
// refuse re-entry, as defmt requires.
unsafe impl defmt::Logger for Logger {
    fn acquire() {
        // SAFETY: paired with `release`.
        let restore = unsafe { critical_section::acquire() };
        // Inside the critical section, so load-then-store cannot race (v6-M has no swap).
        if TAKEN.load(Ordering::Relaxed) {
            panic!("defmt logger taken reentrantly");
        }
        TAKEN.store(true, Ordering::Relaxed);
        unsafe {
            RESTORE = restore;
            (*core::ptr::addr_of_mut!(ENCODER)).start_frame(write);
        }
    }

    unsafe fn flush() {}

    unsafe fn release() {
        unsafe {
            (*core::ptr::addr_of_mut!(ENCODER)).end_frame(write);
        }
        TAKEN.store(false, Ordering::Relaxed);
        unsafe { critical_section::release(RESTORE) };
    }

    unsafe fn write(bytes: &[u8]) {
        unsafe { (*core::ptr::addr_of_mut!(ENCODER)).write(bytes, write) };
    }
}

#[defmt::panic_handler]
fn defmt_panic() -> ! {
    super::fail()
}
