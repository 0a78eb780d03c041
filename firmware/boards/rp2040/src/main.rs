//! A raychain node on a Raspberry Pi Pico (RP2040, Cortex-M0+, no FPU).
//! Its links, clock and LED are every Pico's: `../../common/rp/pico.rs`.
#![no_std]
#![no_main]

use defmt_rtt as _;
use panic_probe as _;
use rp2040_hal as hal;

/// The second-stage bootloader for the Pico's W25Q080 flash.
#[link_section = ".boot2"]
#[used]
pub static BOOT2: [u8; 256] = rp2040_boot2::BOOT_LOADER_W25Q080;

const BOARD: &str = "rp2040-pico";
/// f32 is soft float here (the boot ROM's routines).
const HARD_FLOAT: bool = false;

/// Core 1 traces while core 0 routes (`../../common/rp/core1.rs`).
const TRACE_ON_CORE1: bool = true;

/// The RP2040's one 64-bit timer, at 1 MHz.
type BoardTimer = hal::Timer;
macro_rules! board_timer {
    ($pac:ident, $clocks:expr) => {
        hal::Timer::new($pac.TIMER, &mut $pac.RESETS, $clocks)
    };
}

/// The USB controller as a device, for the host link on Pico 0.
macro_rules! usb_bus {
    ($pac:ident, $clocks:expr) => {
        hal::usb::UsbBus::new(
            $pac.USBCTRL_REGS,
            $pac.USBCTRL_DPRAM,
            $clocks.usb_clock,
            true,
            &mut $pac.RESETS,
        )
    };
}

#[path = "../../common/rp/pico.rs"]
mod pico;
