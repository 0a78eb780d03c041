//! A raychain node on a Raspberry Pi Pico 2 (RP2350, Cortex-M33 with FPU):
//! the Pico's roles, on a core that runs f32 in hardware. Its links, clock
//! and LED are every Pico's: `../../common/rp/pico.rs`.
#![no_std]
#![no_main]

use defmt_rtt as _;
use panic_probe as _;
use rp235x_hal as hal;

/// Tells the boot ROM this is an Arm executable to run in secure mode.
#[link_section = ".start_block"]
#[used]
pub static IMAGE_DEF: hal::block::ImageDef = hal::block::ImageDef::secure_exe();

const BOARD: &str = "rp2350-pico2";
/// The M33's FPU runs f32.
const HARD_FLOAT: bool = true;

/// Core 0 alone runs the node: core 1's split (`../../common/rp/core1.rs`)
/// is measured on the emulated RP2040 only, and no emulator runs an RP2350.
const TRACE_ON_CORE1: bool = false;

/// TIMER0 of the RP2350's two 64-bit timers, at 1 MHz.
type BoardTimer = hal::Timer<hal::timer::CopyableTimer0>;
macro_rules! board_timer {
    ($pac:ident, $clocks:expr) => {
        hal::Timer::new_timer0($pac.TIMER0, &mut $pac.RESETS, $clocks)
    };
}

/// The USB controller as a device, for the host link on Pico 0.
macro_rules! usb_bus {
    ($pac:ident, $clocks:expr) => {
        hal::usb::UsbBus::new($pac.USB, $pac.USB_DPRAM, $clocks.usb_clock, true, &mut $pac.RESETS)
    };
}

#[path = "../../common/rp/pico.rs"]
mod pico;
