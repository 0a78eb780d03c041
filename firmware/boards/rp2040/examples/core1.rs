//! A test image for the emulated chain's second core
//! (`tools/rp2040-chain/lib/core1.js`): not a node. Core 0 starts core 1
//! the way rp2040-hal does (the PSM's reset, then the boot ROM's FIFO
//! handshake), then trades words with it over the inter-core FIFO while
//! both cores divide on their own dividers. It ends in `bkpt 0x11` when
//! every answer is right, `bkpt 0xee` when one is not.
#![no_std]
#![no_main]

use defmt_rtt as _;
use panic_probe as _;
use rp2040_hal::multicore::{Multicore, Stack};
use rp2040_hal::{self as hal, pac, sio::CoreId, Sio};

#[link_section = ".boot2"]
#[used]
pub static BOOT2: [u8; 256] = rp2040_boot2::BOOT_LOADER_W25Q080;

static CORE1_STACK: Stack<1024> = Stack::new();

/// Words traded; more than the FIFO's depth of 8, so both ends wait.
const ROUNDS: u32 = 40;

/// What core 1 answers to `n`: a quotient from its own divider, and its
/// CPUID, which must say 1.
fn answer(n: u32, cpuid: u32) -> u32 {
    ((1_000_003 + n) / n) << 1 | cpuid
}

fn core1_task() {
    // Core 1's own view of the SIO: svd2rust hands out the one SIO once.
    let pac = unsafe { pac::Peripherals::steal() };
    let mut sio = Sio::new(pac.SIO);
    let cpuid = matches!(Sio::core(), CoreId::Core1) as u32;
    loop {
        let n = sio.fifo.read_blocking();
        let q = sio.hwdivider.unsigned(1_000_003 + n, n).quotient;
        sio.fifo.write_blocking(q << 1 | cpuid);
    }
}

#[hal::entry]
fn main() -> ! {
    let mut pac = pac::Peripherals::take().unwrap();
    let mut sio = Sio::new(pac.SIO);
    let mut mc = Multicore::new(&mut pac.PSM, &mut pac.PPB, &mut sio.fifo);
    let cores = mc.cores();
    let mut ok = cores[1].spawn(CORE1_STACK.take().unwrap(), core1_task).is_ok();
    ok &= matches!(Sio::core(), CoreId::Core0);
    // Core 0 keeps its own divider busy meanwhile: shared, core 1's
    // divisions would spoil these.
    let mut sent = 1;
    let mut got = 1;
    while got <= ROUNDS {
        while sent <= ROUNDS && sio.fifo.is_write_ready() {
            sio.fifo.write(sent);
            sent += 1;
        }
        let mine = sio.hwdivider.unsigned(7_777_777, got + 2);
        ok &= mine.quotient == 7_777_777 / (got + 2) && mine.remainder == 7_777_777 % (got + 2);
        if let Some(back) = sio.fifo.read() {
            ok &= back == answer(got, 1);
            got += 1;
        }
    }
    loop {
        if ok {
            unsafe { core::arch::asm!("bkpt 0x11") }
        } else {
            unsafe { core::arch::asm!("bkpt 0xee") }
        }
    }
}
