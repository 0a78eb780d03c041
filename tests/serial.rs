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
        spare: None,
    })
    .expect("the pty opens as a serial port");
    let scene = load_scene("whitted.toml", Some((48, 32)));
    let r = run_render(&mut c, &scene, &RenderSettings::default(), |_, _, _| {}).expect("render over the pty");
    assert_eq!(r.chain.len(), 3);
    assert_rendered_by_the_chain(&r);
    assert!(png_bytes(&r) == png_bytes(&render_sim(&scene, sim(1), Order::Random)));
}

#[test]
fn the_first_board_dies_and_the_host_goes_on_over_its_spare_port() {
    let _serial = one_chain_at_a_time();
    // Both of the host's ports are ptys: node 0's and the spare to node 1.
    let cfg = board_sim::ChainConfig {
        bypass: true,
        faults: vec!["kill:0@40%".parse().unwrap()],
        ..sim(3)
    };
    let served = board_sim::pty::serve_pty(&cfg).expect("two pty pairs");
    let mut c = connect(&Target::Serial {
        path: served.path().to_owned(),
        baud: 1_000_000,
        spare: served.spare_path().map(str::to_owned),
    })
    .expect("both ptys open as serial ports");
    let scene = load_scene("whitted.toml", Some((48, 32)));
    // The chain behind the ports hears how far the render is, to time the death.
    let r = run_render(&mut c, &scene, &RenderSettings::default(), |_, done, all| {
        served.chain().progress(done as f64 / all as f64)
    })
    .expect("render over the ptys");
    let f = &r.stats.faults;
    assert_eq!(f.lost, [0], "{f:?}");
    assert_eq!(f.rendered_by_host, 0, "nodes 1 and 2 finished the render: {f:?}");
    assert!(png_bytes(&r) == png_bytes(&render_sim(&scene, sim(1), Order::Random)));
}

#[test]
fn a_missing_port_is_a_clear_error() {
    let err = connect(&Target::Serial {
        path: "/dev/raychain-no-such-port".into(),
        baud: 115_200,
        spare: None,
    })
    .err()
    .expect("no such port")
    .to_string();
    assert!(
        err.contains("/dev/raychain-no-such-port") && err.contains("115200"),
        "{err}"
    );
}

/// Counts over a pty whose far end sends `feed` bytes (nothing if empty,
/// `feed` repeated otherwise); the error, what it says it waited, and the
/// time it took.
fn count_over_a_pty(feed: &'static [u8]) -> (String, f64, f64) {
    use serialport::SerialPort;
    use std::io::Write;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::time::{Duration, Instant};
    let (mut master, slave) = serialport::TTYPort::pair().expect("a pty pair");
    let path = slave.name().expect("the pty has a name");
    let stop = Arc::new(AtomicBool::new(false));
    let talking = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let _slave = slave;
            while !stop.load(Ordering::Relaxed) {
                if !feed.is_empty() {
                    let _ = master.write_all(feed);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = master.clear(serialport::ClearBuffer::All);
        })
    };
    let mut c = connect(&Target::Serial {
        path,
        baud: 115_200,
        spare: None,
    })
    .expect("the pty opens");
    let timing = host_tool::control::LinkTiming {
        heartbeat: Duration::from_millis(25),
        timeout: Duration::from_millis(250),
    };
    let started = Instant::now();
    let err = host_tool::control::enumerate(c.conn.as_mut(), timing, 2, Duration::from_millis(300))
        .expect_err("nobody answers")
        .to_string();
    let took = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    talking.join().unwrap();
    let said: f64 = err
        .split(" in ")
        .nth(1)
        .and_then(|rest| rest.split(" s").next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no time in: {err}"));
    (err, said, took)
}

#[test]
fn silence_garbage_and_zeros_on_the_port_each_say_what_was_heard() {
    let _serial = one_chain_at_a_time();
    let cases: [(&[u8], &str); 3] = [
        (b"", "nothing heard from the chain"),
        (
            b"\x13\x9f\x00\xa7\x42\x00\x01\xfe\xc3\x00",
            "but no valid frame: is the baud rate right?",
        ),
        (&[0; 16], "every one 0x00"),
    ];
    let mut seen = Vec::new();
    for (feed, says) in cases {
        let (err, said, took) = count_over_a_pty(feed);
        assert!(err.contains(says), "{says:?} expected, got: {err}");
        // The time it states is the time it waited: four counts of 0.3 s
        // at least, and no more than the call took.
        assert!(said >= 1.2 - 0.05 && said <= took + 0.05, "{err}: it took {took:.2} s");
        seen.push(err);
    }
    seen.dedup();
    assert_eq!(seen.len(), 3, "three distinct messages");
}
