//! The main loop every board runs, so a board crate only wires its
//! peripherals: poll the node, show its state, sleep when there is nothing
//! to do.

use crate::node::{Clock, Link, Node, Status};
use crate::Activity;

/// Whether the status LED is lit `ms` milliseconds into the run: a slow
/// blink when idle, steady while rendering, a fast flicker after a fault.
pub fn led_lit(status: Status, ms: u64) -> bool {
    match status {
        Status::Rendering => true,
        Status::Idle => (ms / 500).is_multiple_of(2),
        Status::Fault => (ms / 100).is_multiple_of(2),
    }
}

/// Runs `node` for ever. `show` sets the LED; `sleep` waits for an
/// interrupt (WFI, with the board's own check that no byte has arrived
/// since the poll); `ticks_per_ms` is the clock's rate.
pub fn run<U: Link, D: Link, C: Clock>(
    node: &mut Node,
    up: &mut U,
    down: &mut D,
    clock: &C,
    ticks_per_ms: u64,
    mut show: impl FnMut(bool),
    mut sleep: impl FnMut(),
) -> ! {
    loop {
        let activity = node.poll(up, down, clock);
        show(led_lit(node.status(), clock.now() / ticks_per_ms.max(1)));
        if activity == Activity::Idle {
            sleep();
        }
    }
}
