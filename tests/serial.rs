//! The host's real serial-port path (serialport, termios) against a chain
//! behind a pseudo-terminal.

use host_tool::control::Order;
use host_tool::{connect, run_render, RenderSettings, Target};
use system_tests::*;

#[test]
fn render_over_a_serial_port_matches_the_sim() {
    let _serial = one_chain_at_a_time();
    let served = board_sim::pty::serve_pty(&sim(3)).expect("a pty pair");
    let mut c = connect(&Target::Serial {
        path: served.path().to_owned(),
        baud: 1_000_000,
    })
    .expect("the pty opens as a serial port");
    let scene = load_scene("whitted.toml", Some((48, 32)));
    let r = run_render(&mut c, &scene, &RenderSettings::default(), |_, _, _| {}).expect("render over the pty");
    assert_eq!(r.chain.len(), 3);
    assert_rendered_by_the_chain(&r);
    assert!(png_bytes(&r) == png_bytes(&render_sim(&scene, sim(1), Order::Random)));
}

#[test]
fn a_missing_port_is_a_clear_error() {
    let err = connect(&Target::Serial {
        path: "/dev/raychain-no-such-port".into(),
        baud: 115_200,
    })
    .err()
    .expect("no such port")
    .to_string();
    assert!(
        err.contains("/dev/raychain-no-such-port") && err.contains("115200"),
        "{err}"
    );
}
