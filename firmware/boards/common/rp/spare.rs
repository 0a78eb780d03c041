//! The paper's spare links on a Pico: two full-duplex UARTs in PIO0, to the
//! node after next (the down spare) and to the node before the previous
//! (the up spare), over which the core's bypass reaches past a dead
//! neighbour. Their bytes go through interrupt-fed queues, as the hardware
//! UARTs' do, so the node cannot tell them apart.
//!
//! - down spare: TX GP6 (state machine 0), RX GP7 (state machine 1);
//! - up spare: TX GP8 (state machine 2), RX GP9 (state machine 3);
//! - wiring: Pico i's GP6 to Pico i+2's GP9, Pico i+2's GP8 to Pico i's GP7;
//! - 8N1 at the links' rate, 8 PIO cycles a bit: pico-examples' `uart_tx`
//!   and `uart_rx` (the one that drops a byte whose stop bit is low).

use super::{RX_QUEUE, TX_QUEUE};
use crate::hal::pac::{self, interrupt};
use crate::hal::pio::{
    Buffers, InstalledProgram, PIOBuilder, PIOExt, PinDir, PinState, PioIRQ, Rx, ShiftDirection, StateMachineIndex, Tx,
    UninitStateMachine, SM0, SM1, SM2, SM3,
};
use firmware::irq_link::{IrqRx, IrqTx, QueuedLink, RxQueue, TxLink, TxQueue};

pub const DOWN_TX: u8 = 6;
pub const DOWN_RX: u8 = 7;
pub const UP_TX: u8 = 8;
pub const UP_RX: u8 = 9;

type DownTx = Tx<(pac::PIO0, SM0)>;
type DownRx = Rx<(pac::PIO0, SM1)>;
type UpTx = Tx<(pac::PIO0, SM2)>;
type UpRx = Rx<(pac::PIO0, SM3)>;

static DOWN_QUEUE: RxQueue<RX_QUEUE> = RxQueue::new();
static DOWN_IN: IrqRx<DownRx, RX_QUEUE> = IrqRx::new(&DOWN_QUEUE);
static DOWN_TX_QUEUE: TxQueue<TX_QUEUE> = TxQueue::new();
static DOWN_OUT: IrqTx<DownTx, TX_QUEUE> = IrqTx::new(&DOWN_TX_QUEUE);
static UP_QUEUE: RxQueue<RX_QUEUE> = RxQueue::new();
static UP_IN: IrqRx<UpRx, RX_QUEUE> = IrqRx::new(&UP_QUEUE);
static UP_TX_QUEUE: TxQueue<TX_QUEUE> = TxQueue::new();
static UP_OUT: IrqTx<UpTx, TX_QUEUE> = IrqTx::new(&UP_TX_QUEUE);

/// The up and the down spare, as the node reads and writes them.
pub type Spares = (
    QueuedLink<TxLink<TX_QUEUE>, RX_QUEUE>,
    QueuedLink<TxLink<TX_QUEUE>, RX_QUEUE>,
);

/// Loads the programs into PIO0 and starts its four state machines at
/// `baud`, the system clock running at `sys_hz`. The pins must already be
/// PIO0's. `None` if the programs do not fit (they take 24 of 32 words).
pub fn start(pio0: pac::PIO0, resets: &mut pac::RESETS, sys_hz: u32, baud: u32) -> Option<Spares> {
    let (mut pio, sm0, sm1, sm2, sm3) = pio0.split(resets);
    let tx = pio::pio_asm!(
        ".side_set 1 opt",
        "    pull       side 1 [7]", // stop bit, or idle until a byte comes
        "    set x, 7   side 0 [7]", // start bit
        "bitloop:",
        "    out pins, 1",
        "    jmp x-- bitloop [6]",
    );
    let rx = pio::pio_asm!(
        "start:",
        "    wait 0 pin 0",  // a start bit
        "    set x, 7 [10]", // to the middle of the first data bit
        "bitloop:",
        "    in pins, 1",
        "    jmp x-- bitloop [6]",
        "    jmp pin good_stop",
        "    wait 1 pin 0", // a framing error or a break: drop it, wait for idle
        "    jmp start",
        "good_stop:",
        "    push",
    );
    // 8 PIO cycles a bit: the divisor in 16.8 fixed point.
    let div = (sys_hz as u64 * 256 / (8 * baud.max(1) as u64)) as u32;
    let clock = ((div >> 8) as u16, div as u8);
    DOWN_OUT.install(transmitter(pio.install(&tx.program).ok()?, sm0, DOWN_TX, clock));
    DOWN_IN.install(receiver(pio.install(&rx.program).ok()?, sm1, DOWN_RX, clock));
    UP_OUT.install(transmitter(pio.install(&tx.program).ok()?, sm2, UP_TX, clock));
    UP_IN.install(receiver(pio.install(&rx.program).ok()?, sm3, UP_RX, clock));
    Some((UP_IN.link(UP_OUT.link(pump_up)), DOWN_IN.link(DOWN_OUT.link(pump_down))))
}

fn transmitter<SM: StateMachineIndex>(
    program: InstalledProgram<pac::PIO0>,
    sm: UninitStateMachine<(pac::PIO0, SM)>,
    pin: u8,
    (int, frac): (u16, u8),
) -> Tx<(pac::PIO0, SM)> {
    let (mut sm, _, tx) = PIOBuilder::from_installed_program(program)
        .out_pins(pin, 1)
        .side_set_pin_base(pin)
        .out_shift_direction(ShiftDirection::Right)
        .autopull(false)
        .buffers(Buffers::OnlyTx)
        .clock_divisor_fixed_point(int, frac)
        .build(sm);
    // Idle high before the pin is driven, so no false start bit.
    sm.set_pins([(pin, PinState::High)]);
    sm.set_pindirs([(pin, PinDir::Output)]);
    sm.start();
    tx
}

fn receiver<SM: StateMachineIndex>(
    program: InstalledProgram<pac::PIO0>,
    sm: UninitStateMachine<(pac::PIO0, SM)>,
    pin: u8,
    (int, frac): (u16, u8),
) -> Rx<(pac::PIO0, SM)> {
    let (mut sm, rx, _) = PIOBuilder::from_installed_program(program)
        .in_pin_base(pin)
        .jmp_pin(pin)
        .in_shift_direction(ShiftDirection::Right)
        .autopush(false)
        .buffers(Buffers::OnlyRx)
        .clock_divisor_fixed_point(int, frac)
        .build(sm);
    sm.set_pindirs([(pin, PinDir::Input)]);
    sm.start();
    rx.enable_rx_not_empty_interrupt(PioIRQ::Irq0);
    rx
}

/// Bytes from a receiver's FIFO: each word holds one in its top 8 bits.
fn read<SM: StateMachineIndex>(rx: &mut Rx<(pac::PIO0, SM)>, buf: &mut [u8]) -> usize {
    let mut n = 0;
    while n < buf.len() {
        let Some(word) = rx.read() else { break };
        buf[n] = (word >> 24) as u8;
        n += 1;
    }
    n
}

/// What a transmitter's FIFO took of `bytes`.
fn write<SM: StateMachineIndex>(tx: &mut Tx<(pac::PIO0, SM)>, bytes: &[u8]) -> usize {
    bytes.iter().take_while(|&&b| tx.write(b as u32)).count()
}

fn arm<SM: StateMachineIndex>(tx: &mut Tx<(pac::PIO0, SM)>, on: bool) {
    if on {
        tx.enable_tx_not_full_interrupt(PioIRQ::Irq0);
    } else {
        tx.disable_tx_not_full_interrupt(PioIRQ::Irq0);
    }
}

fn pump_down() {
    DOWN_OUT.pump(write, arm);
}

fn pump_up() {
    UP_OUT.pump(write, arm);
}

#[interrupt]
fn PIO0_IRQ_0() {
    DOWN_IN.on_interrupt(read);
    UP_IN.on_interrupt(read);
    pump_down();
    pump_up();
}
