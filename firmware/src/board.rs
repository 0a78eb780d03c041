//! What every board does alike, so a board crate only wires its
//! peripherals: the main loop (poll the node, show its state, sleep when
//! there is nothing to do), the LED's meaning, and the baud rate it is
//! built for.

pub use crate::node::Links;
use crate::node::{Clock, Link, NoLink, Node, Status};
use crate::Activity;

/// The link rates a UART runs: 300 baud to an RP2040's 7.8 Mbaud at 125 MHz.
pub const BAUD_RANGE: core::ops::RangeInclusive<u32> = 300..=7_812_500;

/// A decimal baud rate from a build-time variable (`RAYCHAIN_BAUD`), at
/// compile time: `const BAUD: u32 = parse_baud(env!("RAYCHAIN_BAUD"));`
/// fails the build, rather than the board, on anything but digits or a
/// rate outside [`BAUD_RANGE`].
pub const fn parse_baud(s: &str) -> u32 {
    let b = s.as_bytes();
    assert!(!b.is_empty(), "RAYCHAIN_BAUD must be a number");
    let mut i = 0;
    let mut v: u32 = 0;
    while i < b.len() {
        assert!(b[i].is_ascii_digit(), "RAYCHAIN_BAUD must be a number");
        let Some(next) = v.checked_mul(10) else {
            panic!("RAYCHAIN_BAUD is too large")
        };
        let Some(next) = next.checked_add((b[i] - b'0') as u32) else {
            panic!("RAYCHAIN_BAUD is too large")
        };
        v = next;
        i += 1;
    }
    // RangeInclusive::contains is not const.
    assert!(
        v >= *BAUD_RANGE.start() && v <= *BAUD_RANGE.end(),
        "RAYCHAIN_BAUD must be 300 to 7812500"
    );
    v
}

/// Whether the status LED is lit `ms` milliseconds into the run: a slow
/// blink when idle, steady while rendering, a fast flicker after a fault,
/// two short flashes a second while a spare link carries the chain.
pub fn led_lit(status: Status, ms: u64) -> bool {
    match status {
        Status::Rendering => true,
        Status::Idle => (ms / 500).is_multiple_of(2),
        Status::Fault => (ms / 100).is_multiple_of(2),
        Status::Bypass => matches!(ms % 1000, 0..100 | 200..300),
    }
}

/// Runs `node` for ever on a board without spare links: [`run_spares`].
pub fn run<U: Link, D: Link, C: Clock>(
    node: &mut Node,
    up: &mut U,
    down: &mut D,
    clock: &C,
    ticks_per_ms: u64,
    show: impl FnMut(bool),
    sleep: impl FnMut(),
) -> ! {
    let links = Links {
        up,
        down,
        up_spare: &mut NoLink,
        down_spare: &mut NoLink,
    };
    run_spares(node, links, clock, ticks_per_ms, show, sleep)
}

/// Runs `node` for ever. `show` sets the LED; `sleep` waits for an
/// interrupt (WFI, with the board's own check that no byte has arrived
/// since the poll); `ticks_per_ms` is the clock's rate.
pub fn run_spares<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
    node: &mut Node,
    mut links: Links<'_, U, D, U2, D2>,
    clock: &C,
    ticks_per_ms: u64,
    mut show: impl FnMut(bool),
    mut sleep: impl FnMut(),
) -> ! {
    loop {
        let activity = node.poll_links(&mut links, clock);
        show(led_lit(node.status(), clock.now() / ticks_per_ms.max(1)));
        if activity == Activity::Idle {
            sleep();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baud_rates_parse() {
        const BAUD: u32 = parse_baud("1000000");
        assert_eq!(BAUD, 1_000_000);
        assert_eq!(parse_baud("460800"), 460_800);
        assert_eq!((parse_baud("300"), parse_baud("7812500")), (300, 7_812_500));
    }

    #[test]
    #[should_panic(expected = "300 to 7812500")]
    fn a_baud_rate_is_a_uarts() {
        parse_baud("0");
    }

    #[test]
    #[should_panic(expected = "must be a number")]
    fn a_baud_rate_is_digits() {
        parse_baud("1M");
    }

    #[test]
    #[should_panic(expected = "too large")]
    fn a_baud_rate_fits() {
        parse_baud("4294967296");
    }

    #[test]
    fn the_led_says_what_the_node_does() {
        assert!(led_lit(Status::Rendering, 250) && led_lit(Status::Rendering, 750));
        assert!(led_lit(Status::Idle, 250) && !led_lit(Status::Idle, 750));
        assert!(led_lit(Status::Fault, 50) && !led_lit(Status::Fault, 150));
        let lit: usize = (0..1000).step_by(50).filter(|&ms| led_lit(Status::Bypass, ms)).count();
        assert!(led_lit(Status::Bypass, 1250) && !led_lit(Status::Bypass, 1150) && lit == 4);
    }
}
