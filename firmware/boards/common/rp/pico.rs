//! What every Raspberry Pi Pico board of raychain decides, over whichever
//! rp-rs HAL the board crate names `hal` (rp2040-hal, rp235x-hal): their
//! UART, GPIO and clock APIs are the same, their types are not, so this is
//! one source compiled into each board (`#[path]`) rather than a crate.
//! The board gives [`crate::BOARD`], [`crate::HARD_FLOAT`],
//! [`crate::TRACE_ON_CORE1`], its timer type `crate::BoardTimer` and a
//! `board_timer!` macro that makes it.
//!
//! - UART0 (GP0 TX, GP1 RX) is the upstream link: to the previous Pico, or
//!   for the first board to the PC through a 3.3 V USB-serial adapter;
//! - or, while the PC holds the Pico's own USB serial port open, that port
//!   is the upstream link instead (`usb.rs`);
//! - UART1 (GP4 TX, GP5 RX) is the downstream link, to the next Pico;
//! - both run at `RAYCHAIN_BAUD` (build time, 1 Mbaud by default), 8N1,
//!   received and sent by interrupt through fixed queues;
//! - PIO0 runs the two spare links of the paper's bypass, to the Picos two
//!   away (GP6-GP9, `spare.rs`);
//! - the clock is the 1 MHz timer; SysTick wakes WFI every millisecond;
//! - on a board whose [`crate::TRACE_ON_CORE1`] says so, core 1 traces the
//!   pixels and core 0 routes (`core1.rs`); else core 0 does both;
//! - the LED (GP25) blinks slowly when idle, is lit while rendering and
//!   flickers fast when a neighbour was lost;
//! - logs go out as defmt over RTT, to the probe.

use crate::hal::{
    self,
    clocks::init_clocks_and_plls,
    gpio::{bank0, FunctionPio0, FunctionUart, Pin, PullDown, PullUp},
    pac::{self, interrupt},
    uart::{DataBits, Enabled, Reader, StopBits, UartConfig, UartDevice, UartPeripheral, ValidUartPinout, Writer},
    Clock as _, Sio, Watchdog,
};
use cortex_m::peripheral::NVIC;
use cortex_m_rt::exception;
use embedded_hal::digital::OutputPin;
use firmware::board::parse_baud;
use firmware::irq_link::{IrqRx, IrqTx, RxQueue, TxQueue};
use firmware::node::{Clock, Config, PixelCore};
use fugit::{HertzU32, RateExtU32};

#[path = "core1.rs"]
mod core1;
#[path = "spare.rs"]
mod spare;
#[path = "usb.rs"]
mod usb;

const XTAL_HZ: u32 = 12_000_000;
const BAUD: u32 = parse_baud(env!("RAYCHAIN_BAUD"));
pub(crate) const RX_QUEUE: usize = 2048;
/// Enough to keep the 32-byte FIFO fed between two polls of the node.
pub(crate) const TX_QUEUE: usize = 512;

// Receivers pulled up, so that a loose RX pin (UART0 of a Pico on USB,
// UART1 of the last) idles high instead of reading a break.
type UpPins = (
    Pin<bank0::Gpio0, FunctionUart, PullDown>,
    Pin<bank0::Gpio1, FunctionUart, PullUp>,
);
type DownPins = (
    Pin<bank0::Gpio4, FunctionUart, PullDown>,
    Pin<bank0::Gpio5, FunctionUart, PullUp>,
);

static UP_QUEUE: RxQueue<RX_QUEUE> = RxQueue::new();
static UP_RX: IrqRx<Reader<pac::UART0, UpPins>, RX_QUEUE> = IrqRx::new(&UP_QUEUE);
static DOWN_QUEUE: RxQueue<RX_QUEUE> = RxQueue::new();
static DOWN_RX: IrqRx<Reader<pac::UART1, DownPins>, RX_QUEUE> = IrqRx::new(&DOWN_QUEUE);
static UP_TX_QUEUE: TxQueue<TX_QUEUE> = TxQueue::new();
static UP_TX: IrqTx<Writer<pac::UART0, UpPins>, TX_QUEUE> = IrqTx::new(&UP_TX_QUEUE);
static DOWN_TX_QUEUE: TxQueue<TX_QUEUE> = TxQueue::new();
static DOWN_TX: IrqTx<Writer<pac::UART1, DownPins>, TX_QUEUE> = IrqTx::new(&DOWN_TX_QUEUE);

/// What the FIFO took of `bytes`.
fn write_fifo<D: UartDevice, P: ValidUartPinout<D>>(w: &mut Writer<D, P>, bytes: &[u8]) -> usize {
    w.write_raw(bytes).map_or(0, |rest| bytes.len() - rest.len())
}

/// The TX interrupt fires while the FIFO is at most half full.
fn arm<D: UartDevice, P: ValidUartPinout<D>>(w: &mut Writer<D, P>, on: bool) {
    if on {
        w.enable_tx_interrupt();
    } else {
        w.disable_tx_interrupt();
    }
}

/// Upstream bytes go to whichever link is the host's now: USB while the PC
/// holds it open, UART0 otherwise.
fn pump_up() {
    if usb::is_open() {
        UP_TX.pump(|_, bytes| usb::write(bytes), |w, _| arm(w, false));
    } else {
        UP_TX.pump(write_fifo, arm);
    }
}

fn pump_down() {
    DOWN_TX.pump(write_fifo, arm);
}

/// A UART at the link's rate, receiving by interrupt.
fn link<D: UartDevice, P: ValidUartPinout<D>>(
    device: D,
    pins: P,
    resets: &mut pac::RESETS,
    peripheral_hz: HertzU32,
) -> UartPeripheral<Enabled, D, P> {
    let config = UartConfig::new(BAUD.Hz(), DataBits::Eight, None, StopBits::One);
    let mut uart = UartPeripheral::new(device, pins, resets)
        .enable(config, peripheral_hz)
        .unwrap();
    uart.enable_rx_interrupt();
    uart
}

/// Microseconds from the chip's 64-bit timer, and core 1 if it traces.
struct TimerClock(crate::BoardTimer, Option<core1::Core1>);

impl Clock for TimerClock {
    fn now(&self) -> u64 {
        self.0.get_counter().ticks()
    }

    fn pixel_core(&self) -> Option<&dyn PixelCore> {
        self.1.as_ref().map(|c| c as &dyn PixelCore)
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
    let fifo = sio.fifo;
    let pins = hal::gpio::Pins::new(pac.IO_BANK0, pac.PADS_BANK0, sio.gpio_bank0, &mut pac.RESETS);
    let uart_hz = clocks.peripheral_clock.freq();

    let up_pins: UpPins = (pins.gpio0.into_function(), pins.gpio1.into_function().into_pull_type());
    let (up_reader, up_writer) = link(pac.UART0, up_pins, &mut pac.RESETS, uart_hz).split();
    UP_RX.install(up_reader);
    UP_TX.install(up_writer);
    let down_pins: DownPins = (pins.gpio4.into_function(), pins.gpio5.into_function().into_pull_type());
    let (down_reader, down_writer) = link(pac.UART1, down_pins, &mut pac.RESETS, uart_hz).split();
    DOWN_RX.install(down_reader);
    DOWN_TX.install(down_writer);

    // SAFETY: the handlers only touch their halves and queues, behind critical sections.
    unsafe {
        NVIC::unmask(pac::Interrupt::UART0_IRQ);
        NVIC::unmask(pac::Interrupt::UART1_IRQ);
    }
    // A millisecond tick, only to wake WFI for the node's timers.
    raychain_board::start_systick(&mut core.SYST, clocks.system_clock.freq().to_Hz() / 1000 - 1);

    // The spare links' pins are PIO0's; their receivers idle high.
    let _spare_pins = (
        pins.gpio6.into_function::<FunctionPio0>(),
        pins.gpio7.into_function::<FunctionPio0>().into_pull_type::<PullUp>(),
        pins.gpio8.into_function::<FunctionPio0>(),
        pins.gpio9.into_function::<FunctionPio0>().into_pull_type::<PullUp>(),
    );
    let (up_spare, down_spare) =
        spare::start(pac.PIO0, &mut pac.RESETS, clocks.system_clock.freq().to_Hz(), BAUD).unwrap();
    // SAFETY: as for the UARTs: the handler touches the spares' halves and queues only.
    unsafe { NVIC::unmask(pac::Interrupt::PIO0_IRQ_0) };

    let mut led = pins.gpio25.into_push_pull_output();
    let timer = board_timer!(pac, &clocks);
    let core1 = if crate::TRACE_ON_CORE1 {
        core1::Core1::start(&mut pac.PSM, &mut pac.PPB, fifo, timer)
    } else {
        None
    };
    let clock = TimerClock(timer, core1);
    usb::start(usb_bus!(pac, clocks));
    // SAFETY: as for the UARTs: the handler touches the port and UP_QUEUE only.
    unsafe { NVIC::unmask(pac::Interrupt::USBCTRL_IRQ) };
    let config = Config {
        board: crate::BOARD,
        tick_hz: 1_000_000,
        hard_float: crate::HARD_FLOAT,
        // Time for the next board to answer enumeration: ample at any baud.
        neighbour_timeout: 50_000,
    };
    defmt::info!("raychain node on {=str} at {=u32} baud", crate::BOARD, BAUD);
    let node = raychain_board::node(config).unwrap();
    let (up, down) = (UP_RX.link(UP_TX.link(pump_up)), DOWN_RX.link(DOWN_TX.link(pump_down)));
    let show = |lit: bool| {
        let _ = if lit { led.set_high() } else { led.set_low() };
    };
    // Core 0 polls on while core 1 traces, as it did while it traced
    // itself: a first version that slept meanwhile, woken by the FIFO's
    // interrupt, lost frames on its PIO spare links once a neighbour had
    // died (tests/rp2040.rs, the bypass), for a cause not found.
    let tracing = || clock.1.as_ref().is_some_and(|c| !c.idle());
    raychain_board::run_spares(node, (up, down, up_spare, down_spare), &clock, 1000, show, tracing)
}

/// Whether a UART's TX interrupt is raised (its FIFO down to the level):
/// only then does its interrupt refill the FIFO. The TX interrupt stays
/// armed while bytes are queued, so a receive alone need not pump: with
/// an RX interrupt for every byte (rp2040js's own UART), a pump each time
/// moved one byte for what the TX interrupt pays for sixteen.
fn tx_due(uart: *const pac::uart0::RegisterBlock) -> bool {
    // SAFETY: a read of the masked interrupt status, which has no side effects.
    unsafe { (*uart).uartmis().read().txmis().bit_is_set() }
}

/// Reads what the UART holds into `buf`; how many bytes. On a line error
/// the HAL stops and hands back the good bytes it read as `discarded`:
/// they are kept, as a frame's end may be among them (else that frame is
/// lost with the next). A byte with a framing, parity or break error is
/// gone, and its frame fails its CRC and is sent again; on an overrun the
/// byte flagged is good and among those kept, and the bytes lost are the
/// ones the full FIFO could not take. An error with no good byte before it
/// is read past, at most a FIFO's worth of them.
fn read_uart<D: UartDevice, P: ValidUartPinout<D>>(r: &Reader<D, P>, buf: &mut [u8]) -> usize {
    for _ in 0..UART_FIFO {
        match r.read_raw(buf) {
            Ok(n) => return n,
            Err(nb::Error::WouldBlock) => return 0,
            Err(nb::Error::Other(e)) if e.discarded.is_empty() => {}
            Err(nb::Error::Other(e)) => return e.discarded.len(),
        }
    }
    0
}

/// Entries of the PL011's receive FIFO.
const UART_FIFO: usize = 32;

#[interrupt]
fn UART0_IRQ() {
    // Once USB is the host link, UART0's pin is loose: drain what it hears.
    let heard = |r: &mut Reader<pac::UART0, UpPins>, buf: &mut [u8]| read_uart(r, buf);
    if usb::is_open() {
        UP_RX.on_interrupt(|r, buf| {
            while heard(r, buf) > 0 {}
            0
        });
    } else {
        UP_RX.on_interrupt(heard);
    }
    if tx_due(pac::UART0::ptr()) {
        pump_up();
    }
}

#[interrupt]
fn USBCTRL_IRQ() {
    usb::on_interrupt(&UP_QUEUE);
    pump_up();
}

#[interrupt]
fn UART1_IRQ() {
    DOWN_RX.on_interrupt(|r, buf| read_uart(r, buf));
    if tx_due(pac::UART1::ptr()) {
        pump_down();
    }
}

#[exception]
fn SysTick() {
    // USB bytes left with the host while the queue was full come in now.
    if usb::is_held() {
        usb::on_interrupt(&UP_QUEUE);
        pump_up();
    }
}
