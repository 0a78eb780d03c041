//! defmt's global logger, writing its frames to UART0 (the console).
//! Read them with `defmt-print -e <elf> < con.log`.

use cmsdk_uart::{Tx, Uart};
use core::sync::atomic::{AtomicBool, Ordering};

static mut CONSOLE: Option<Tx> = None;
static TAKEN: AtomicBool = AtomicBool::new(false);
static mut RESTORE: critical_section::RestoreState = critical_section::RestoreState::invalid();
static mut ENCODER: defmt::Encoder = defmt::Encoder::new();

/// Takes UART0 for the log; its receive half is not used.
pub fn init(mut uart: Uart, bauddiv: u32) {
    uart.enable(bauddiv);
    let (_, tx) = uart.split();
    critical_section::with(|_| {
        // SAFETY: written once, before any log, inside a critical section.
        unsafe { CONSOLE = Some(tx) };
    });
}

fn write(bytes: &[u8]) {
    // SAFETY: called only between acquire and release, inside their critical section.
    if let Some(tx) = unsafe { (*core::ptr::addr_of_mut!(CONSOLE)).as_mut() } {
        for &b in bytes {
            // A console that is not drained must not stall the node: bounded wait.
            let mut spins = 0u32;
            while !tx.ready() && spins < 10_000 {
                spins += 1;
            }
            tx.write_byte(b);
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
