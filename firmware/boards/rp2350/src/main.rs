//! A raychain node on a Raspberry Pi Pico 2 (RP2350, Cortex-M33 with FPU):
//! the Pico's roles, on a core that runs f32 in hardware.
//!
//! What this board decides:
//! - UART0 (GP0 TX, GP1 RX) is the upstream link: to the previous Pico, or
//!   for the first board to the PC through a 3.3 V USB-serial adapter;
//! - UART1 (GP4 TX, GP5 RX) is the downstream link, to the next Pico;
//! - both run at `RAYCHAIN_BAUD` (build time, 1 Mbaud by default), 8N1,
//!   received by interrupt into fixed queues;
//! - the clock is the 1 MHz TIMER; SysTick wakes WFI every millisecond;
//! - the LED (GP25) blinks slowly when idle, is lit while rendering and
//!   flickers fast when a neighbour was lost;
//! - logs go out as defmt over RTT, to the probe.
#![no_std]
#![no_main]

use core::cell::RefCell;
use cortex_m_rt::exception;
use critical_section::Mutex;
use defmt_rtt as _;
use embedded_hal::digital::OutputPin;
use firmware::irq_link::{QueuedLink, RxQueue};
use firmware::node::{Clock, Config, Node};
use fugit::RateExtU32;
use panic_probe as _;
use rp235x_hal::{
    self as hal,
    clocks::init_clocks_and_plls,
    gpio::{bank0, FunctionUart, Pin, PullDown},
    pac::{self, interrupt},
    timer::CopyableTimer0,
    uart::{DataBits, Reader, StopBits, UartConfig, UartPeripheral},
    Clock as _, Sio, Timer, Watchdog,
};

/// Tells the boot ROM this is an Arm executable to run in secure mode.
#[link_section = ".start_block"]
#[used]
pub static IMAGE_DEF: hal::block::ImageDef = hal::block::ImageDef::secure_exe();

const XTAL_HZ: u32 = 12_000_000;
const BAUD: u32 = parse_baud(env!("RAYCHAIN_BAUD"));
const RX_QUEUE: usize = 2048;

const fn parse_baud(s: &str) -> u32 {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v: u32 = 0;
    while i < b.len() {
        assert!(b[i].is_ascii_digit(), "RAYCHAIN_BAUD must be a number");
        v = v * 10 + (b[i] - b'0') as u32;
        i += 1;
    }
    v
}

type UpPins = (
    Pin<bank0::Gpio0, FunctionUart, PullDown>,
    Pin<bank0::Gpio1, FunctionUart, PullDown>,
);
type DownPins = (
    Pin<bank0::Gpio4, FunctionUart, PullDown>,
    Pin<bank0::Gpio5, FunctionUart, PullDown>,
);

static UP_RX: RxQueue<RX_QUEUE> = RxQueue::new();
static DOWN_RX: RxQueue<RX_QUEUE> = RxQueue::new();
static UP_READER: Mutex<RefCell<Option<Reader<pac::UART0, UpPins>>>> = Mutex::new(RefCell::new(None));
static DOWN_READER: Mutex<RefCell<Option<Reader<pac::UART1, DownPins>>>> = Mutex::new(RefCell::new(None));

/// Microseconds from the RP2350's 64-bit TIMER0.
struct TimerClock(Timer<CopyableTimer0>);

impl Clock for TimerClock {
    fn now(&self) -> u64 {
        self.0.get_counter().ticks()
    }
}

#[hal::entry]
fn main() -> ! {
    let mut pac = pac::Peripherals::take().unwrap();
    let mut core = cortex_m::Peripherals::take().unwrap();
    let mut watchdog = Watchdog::new(pac.WATCHDOG);
    let clocks = init_clocks_and_plls(
        XTAL_HZ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    )
    .ok()
    .unwrap();
    let sio = Sio::new(pac.SIO);
    let pins = hal::gpio::Pins::new(pac.IO_BANK0, pac.PADS_BANK0, sio.gpio_bank0, &mut pac.RESETS);
    let config = UartConfig::new(BAUD.Hz(), DataBits::Eight, None, StopBits::One);

    let up_pins: UpPins = (pins.gpio0.into_function(), pins.gpio1.into_function());
    let mut up = UartPeripheral::new(pac.UART0, up_pins, &mut pac.RESETS)
        .enable(config, clocks.peripheral_clock.freq())
        .unwrap();
    up.enable_rx_interrupt();
    let (up_reader, up_writer) = up.split();

    let config = UartConfig::new(BAUD.Hz(), DataBits::Eight, None, StopBits::One);
    let down_pins: DownPins = (pins.gpio4.into_function(), pins.gpio5.into_function());
    let mut down = UartPeripheral::new(pac.UART1, down_pins, &mut pac.RESETS)
        .enable(config, clocks.peripheral_clock.freq())
        .unwrap();
    down.enable_rx_interrupt();
    let (down_reader, down_writer) = down.split();

    critical_section::with(|cs| {
        UP_READER.borrow_ref_mut(cs).replace(up_reader);
        DOWN_READER.borrow_ref_mut(cs).replace(down_reader);
    });
    // SAFETY: the handlers only touch their reader and queue, behind critical sections.
    unsafe {
        cortex_m::peripheral::NVIC::unmask(pac::Interrupt::UART0_IRQ);
        cortex_m::peripheral::NVIC::unmask(pac::Interrupt::UART1_IRQ);
    }
    // A millisecond tick, only to wake WFI for the node's timers.
    core.SYST
        .set_clock_source(cortex_m::peripheral::syst::SystClkSource::Core);
    core.SYST.set_reload(clocks.system_clock.freq().to_Hz() / 1000 - 1);
    core.SYST.clear_current();
    core.SYST.enable_interrupt();
    core.SYST.enable_counter();

    let mut led = pins.gpio25.into_push_pull_output();
    let clock = TimerClock(Timer::new_timer0(pac.TIMER0, &mut pac.RESETS, &clocks));
    let config = Config {
        board: "rp2350-pico2",
        tick_hz: 1_000_000,
        hard_float: true,
        // Time for the next board to answer enumeration: ample at any baud.
        neighbour_timeout: 50_000,
    };
    defmt::info!("raychain node on rp2350-pico2 at {=u32} baud", BAUD);
    let node: &'static mut Node = cortex_m::singleton!(: Node = Node::new(config)).unwrap();
    let mut up = QueuedLink {
        tx: up_writer,
        rx: &UP_RX,
    };
    let mut down = QueuedLink {
        tx: down_writer,
        rx: &DOWN_RX,
    };
    let show = |lit: bool| {
        let _ = if lit { led.set_high() } else { led.set_low() };
    };
    firmware::board::run(node, &mut up, &mut down, &clock, 1000, show, || {
        // Sleep unless a byte came in since the poll; a pending interrupt
        // wakes WFI even with interrupts masked.
        cortex_m::interrupt::free(|_| {
            if UP_RX.is_empty() && DOWN_RX.is_empty() {
                cortex_m::asm::wfi();
            }
        })
    })
}

#[interrupt]
fn UART0_IRQ() {
    critical_section::with(|cs| {
        if let Some(r) = UP_READER.borrow_ref_mut(cs).as_mut() {
            UP_RX.fill(|buf| r.read_raw(buf).unwrap_or(0));
        }
    });
}

#[interrupt]
fn UART1_IRQ() {
    critical_section::with(|cs| {
        if let Some(r) = DOWN_READER.borrow_ref_mut(cs).as_mut() {
            DOWN_RX.fill(|buf| r.read_raw(buf).unwrap_or(0));
        }
    });
}

#[exception]
fn SysTick() {}
