//! A raychain node on a QEMU MPS2 board.
//!
//! What this board decides: UART1 is the upstream link (towards the host),
//! UART2 the downstream link, UART0 the log console (defmt frames). The
//! clock is SysTick on the 25 MHz core clock; under QEMU `-icount shift=0`
//! one tick is exactly 40 instructions.
#![no_std]
#![no_main]

mod console;

use cmsdk_uart::{Rx, Uart};
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::debug;
use firmware::irq_link::{IrqRx, RxQueue};
use firmware::node::{Clock, Config};

const SYSCLK_HZ: u32 = 25_000_000;
/// SysTick wraps every millisecond, which also wakes WFI for the timers.
const SYSTICK_RELOAD: u32 = SYSCLK_HZ / 1000 - 1;
const UART0: usize = 0x4000_4000;
const UART1: usize = 0x4000_5000;
const UART2: usize = 0x4000_6000;
/// QEMU ignores the rate; 16 is the smallest divisor it accepts quietly.
const BAUDDIV: u32 = 16;
/// RX interrupts: UART n receive is IRQ 2n.
const IRQ_UART1_RX: i16 = 2;
const IRQ_UART2_RX: i16 = 4;
const RX_QUEUE: usize = 2048;

static UP_QUEUE: RxQueue<RX_QUEUE> = RxQueue::new();
static UP_RX: IrqRx<Rx, RX_QUEUE> = IrqRx::new(&UP_QUEUE);
static DOWN_QUEUE: RxQueue<RX_QUEUE> = RxQueue::new();
static DOWN_RX: IrqRx<Rx, RX_QUEUE> = IrqRx::new(&DOWN_QUEUE);
static MILLIS: AtomicU32 = AtomicU32::new(0);

struct SysTickClock;

impl Clock for SysTickClock {
    fn now(&self) -> u64 {
        // The counter may wrap before its exception is taken (QEMU takes
        // interrupts between translation blocks, and not while they are
        // masked), so a SysTick pending means one more millisecond. Pending
        // before the counter is read, it wrapped before, however late the
        // handler runs; pending only after, it wrapped in between, and a
        // freshly reloaded counter says which side the read fell on. Retry
        // if the handler ran meanwhile.
        loop {
            let ms = MILLIS.load(Ordering::Acquire);
            let before = cortex_m::peripheral::SCB::is_pendst_pending();
            let val = cortex_m::peripheral::SYST::get_current();
            let after = cortex_m::peripheral::SCB::is_pendst_pending();
            if MILLIS.load(Ordering::Acquire) == ms {
                let wrapped = before || (after && val > SYSTICK_RELOAD / 2);
                let ms = ms as u64 + wrapped as u64;
                return ms * (SYSTICK_RELOAD as u64 + 1) + (SYSTICK_RELOAD - val) as u64;
            }
        }
    }
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| fail());
    raychain_board::start_systick(&mut cp.SYST, SYSTICK_RELOAD);

    // SAFETY: the three UART addresses are this board's, each made once, here.
    let (console, mut up, mut down) = unsafe { (Uart::new(UART0), Uart::new(UART1), Uart::new(UART2)) };
    console::init(console, BAUDDIV);
    up.enable(BAUDDIV);
    down.enable(BAUDDIV);
    // Each receive half goes to its interrupt, each transmit half to the node.
    let ((up_rx, up_tx), (down_rx, down_tx)) = (up.split(), down.split());
    UP_RX.install(up_rx);
    DOWN_RX.install(down_rx);
    // SAFETY: the handlers below only touch their own receive half and queue.
    unsafe {
        cp.NVIC.set_priority(Irq(IRQ_UART1_RX as u16), 0);
        cp.NVIC.set_priority(Irq(IRQ_UART2_RX as u16), 0);
        cortex_m::peripheral::NVIC::unmask(Irq(IRQ_UART1_RX as u16));
        cortex_m::peripheral::NVIC::unmask(Irq(IRQ_UART2_RX as u16));
    }

    let config = Config {
        board: env!("RAYCHAIN_BOARD"),
        tick_hz: SYSCLK_HZ,
        hard_float: cfg!(target_abi = "eabihf"),
        neighbour_timeout: SYSCLK_HZ as u64 / 20,
    };
    defmt::info!("raychain node on {=str}", config.board);
    let node = raychain_board::node(config).unwrap_or_else(|| fail());
    let (up, down) = (UP_RX.link(up_tx), DOWN_RX.link(down_tx));
    // No LED on an emulated board: its state shows in the host's figures.
    raychain_board::run(node, up, down, &SysTickClock, SYSCLK_HZ as u64 / 1000, |_| {})
}

#[derive(Clone, Copy)]
struct Irq(u16);

// SAFETY: the numbers are valid MPS2 interrupt lines.
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self.0
    }
}

#[exception]
fn SysTick() {
    MILLIS.store(MILLIS.load(Ordering::Relaxed).wrapping_add(1), Ordering::Release);
}

/// Without a device crate every interrupt lands here; dispatch by number.
#[exception]
unsafe fn DefaultHandler(irqn: i16) {
    match irqn {
        IRQ_UART1_RX => UP_RX.on_interrupt(|rx, buf| rx.read_into(buf)),
        IRQ_UART2_RX => DOWN_RX.on_interrupt(|rx, buf| rx.read_into(buf)),
        _ => {}
    }
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    fail()
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    fail()
}

/// Ends the QEMU run with a failure code through semihosting.
fn fail() -> ! {
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
