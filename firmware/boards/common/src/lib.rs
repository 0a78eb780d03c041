//! What every Cortex-M raychain board repeats, written once. A board crate
//! says which UART is which, what its clock is and what its LED is; this
//! crate and the portable core ([`firmware::board`], [`firmware::irq_link`])
//! do the rest.
#![no_std]

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;
use firmware::irq_link::{QueuedLink, RxQueue};
use firmware::node::{Clock, Config, Link, Node};

/// The node, in a static so that its buffers show in the RAM figures of
/// `raychain sizes` (the stack comes on top). `None` if called twice.
pub fn node(config: Config) -> Option<&'static mut Node> {
    cortex_m::singleton!(: Node = Node::new(config))
}

/// Starts SysTick on the core clock, interrupting every `reload + 1`
/// cycles: a wake-up from WFI for the node's timers, and on boards without
/// a timer of their own, the clock.
pub fn start_systick(syst: &mut SYST, reload: u32) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(reload);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
}

/// Runs `node` for ever on two interrupt-fed links ([`firmware::board::run`]),
/// sleeping whenever a poll leaves nothing to do. `show` lights the LED or
/// not; `ticks_per_ms` is `clock`'s rate.
pub fn run<W1, W2, C: Clock, const N: usize>(
    node: &mut Node,
    mut up: QueuedLink<W1, N>,
    mut down: QueuedLink<W2, N>,
    clock: &C,
    ticks_per_ms: u64,
    show: impl FnMut(bool),
) -> !
where
    QueuedLink<W1, N>: Link,
    QueuedLink<W2, N>: Link,
{
    let (up_rx, down_rx) = (up.rx, down.rx);
    firmware::board::run(node, &mut up, &mut down, clock, ticks_per_ms, show, || {
        sleep_unless_heard(&[up_rx, down_rx], || false)
    })
}

/// [`run`] with the two spare links of the paper's bypass as well, and
/// `awake`: whether something besides the links keeps the board from
/// sleeping (a second core tracing), asked with interrupts masked.
pub fn run_spares<W1, W2, W3, W4, C: Clock, const N: usize>(
    node: &mut Node,
    links: QueuedLinks<W1, W2, W3, W4, N>,
    clock: &C,
    ticks_per_ms: u64,
    show: impl FnMut(bool),
    awake: impl Fn() -> bool,
) -> !
where
    QueuedLink<W1, N>: Link,
    QueuedLink<W2, N>: Link,
    QueuedLink<W3, N>: Link,
    QueuedLink<W4, N>: Link,
{
    let (mut up, mut down, mut up_spare, mut down_spare) = links;
    let queues = [up.rx, down.rx, up_spare.rx, down_spare.rx];
    let links = firmware::board::Links {
        up: &mut up,
        down: &mut down,
        up_spare: &mut up_spare,
        down_spare: &mut down_spare,
    };
    firmware::board::run_spares(node, links, clock, ticks_per_ms, show, || {
        sleep_unless_heard(&queues, &awake)
    })
}

/// The four links a board with spares hands over: up, down, up spare, down spare.
pub type QueuedLinks<W1, W2, W3, W4, const N: usize> = (
    QueuedLink<W1, N>,
    QueuedLink<W2, N>,
    QueuedLink<W3, N>,
    QueuedLink<W4, N>,
);

/// Sleeps unless a byte came in since the poll or `awake` says; a pending
/// interrupt wakes WFI even with interrupts masked.
fn sleep_unless_heard<const N: usize>(queues: &[&RxQueue<N>], awake: impl Fn() -> bool) {
    cortex_m::interrupt::free(|_| {
        if queues.iter().all(|q| q.is_empty()) && !awake() {
            cortex_m::asm::wfi();
        }
    })
}
