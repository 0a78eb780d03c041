//! The real Pico firmware on a chain of emulated RP2040s (rp2040js, in
//! lockstep, in emulated time).
//!
//! These skip, saying why, without Node, rp2040js (`npm ci` in
//! tools/rp2040-chain), the thumbv6m target or the boot ROM (from
//! RAYCHAIN_RP2040_BOOTROM, else ../shared/rp2040/bootrom-b1.bin beside the
//! clone); with RAYCHAIN_REQUIRE_RP2040 set (as .ci/run does) that is a failure.

use host_tool::control::Order;
use host_tool::rp2040::{bootrom, missing_tools, HostLink, Rp2040Config, BOOTROM_ENV, TARGET, TIMING};
use host_tool::{connect, run_render, RenderSettings, Rendered, Target};
use protocol::NumberFormat;
use std::path::{Path, PathBuf};
use system_tests::*;

/// The boot ROM to use, if everything needed is there.
fn available() -> Option<PathBuf> {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/rp2040/bootrom-b1.bin");
    let rom = std::env::var_os(BOOTROM_ENV).map_or(shared, PathBuf::from);
    let missing = missing_tools()
        .or_else(|| host_tool::boards::missing_target(TARGET))
        .or_else(|| bootrom(Some(&rom)).err().map(|e| format!("{e:#}")));
    match missing {
        None => Some(rom),
        Some(why) if std::env::var_os("RAYCHAIN_REQUIRE_RP2040").is_some() => {
            panic!("RAYCHAIN_REQUIRE_RP2040 is set but {why}")
        }
        Some(why) => {
            eprintln!("skipping RP2040 test: {why}");
            None
        }
    }
}

fn config(nodes: usize, rom: PathBuf) -> Rp2040Config {
    Rp2040Config {
        bootrom: Some(rom),
        ..Rp2040Config::new(nodes)
    }
}

fn render_pico(scene: &host_tool::scene::Scene, cfg: Rp2040Config, settings: &RenderSettings) -> Rendered {
    let mut c = connect(&Target::Rp2040(cfg)).expect("emulated chain starts");
    run_render(&mut c, scene, settings, |_, _, _| {}).expect("render completes")
}

fn with_number(number: NumberFormat) -> RenderSettings {
    RenderSettings {
        number: Some(number),
        ..RenderSettings::default()
    }
}

#[test]
fn three_picos_count_themselves() {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let mut c = connect(&Target::Rp2040(config(3, rom))).unwrap();
    let nodes =
        host_tool::control::enumerate(c.conn.as_mut(), c.timing, 2, host_tool::Timeouts::default().enumerate).unwrap();
    assert_eq!(nodes.iter().map(|n| n.id).collect::<Vec<_>>(), [0, 1, 2]);
    assert!(nodes.iter().all(|n| n.board.as_str() == "rp2040-pico" && !n.hard_float));
    assert!(nodes.iter().all(|n| n.tick_hz == 1_000_000));
}

#[test]
fn whitted_on_three_picos_matches_the_sim_in_both_formats() {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let scene = load_scene("whitted.toml", Some((32, 32)));
    for number in [NumberFormat::F32, NumberFormat::Fixed16] {
        let settings = with_number(number);
        let p = render_pico(&scene, config(3, rom.clone()), &settings);
        assert_eq!(p.chain.len(), 3);
        assert_rendered_by_the_chain(&p);
        let s = render_sim_with(&scene, sim(3), &settings);
        assert!(
            png_bytes(&p) == png_bytes(&s),
            "{number:?}: the Pico picture differs from the sim's"
        );
        // Costs are the chip's cycles, measured by each node's own timer.
        assert_eq!(p.stats.clock, "emulated");
        let cpp = p.stats.cost.cycles_per_pixel.expect("cycles counted");
        assert!(cpp > 5_000.0 && cpp < 1_000_000.0, "{number:?}: {cpp} cycles a pixel");
        for n in p.stats.nodes.iter().filter(|n| n.pixels > 0) {
            assert!(
                n.cost.cycles_per_pixel.is_some_and(|c| c > 1000.0),
                "node {}: {:?}",
                n.id,
                n.cost
            );
            assert!(n.cost.instructions_per_pixel.is_none());
        }
    }
}

#[test]
fn the_same_input_gives_the_same_cycles() {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let scene = load_scene("whitted.toml", Some((16, 16)));
    let settings = RenderSettings {
        schedule: Schedule {
            order: Order::Raster,
            ..Schedule::default()
        },
        ..RenderSettings::default()
    };
    let run = || {
        let r = render_pico(&scene, config(2, rom.clone()), &settings);
        assert_rendered_by_the_chain(&r);
        let ticks: Vec<(u32, Option<u16>, u32)> = r.records.iter().map(|x| (x.patch, x.node, x.ticks)).collect();
        (r.stats.wall_s, ticks, r.rgb)
    };
    let (a, b) = (run(), run());
    assert_eq!(a.1, b.1, "patches, nodes and ticks differ between runs");
    assert_eq!(a.0, b.0, "emulated render time differs between runs");
    assert!(a.2 == b.2);
}

#[test]
fn a_pico_that_loses_power_mid_render_loses_no_pixel() {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let scene = load_scene("whitted.toml", Some((32, 32)));
    // The paper's 8x8 patches: enough of them that the render outlasts the
    // death by a timeout, and no copies sent at the end to hide it.
    let settings = RenderSettings {
        schedule: Schedule::paper(),
        ..RenderSettings::default()
    };
    let whole = render_sim_with(&scene, sim(3), &settings);
    let cfg = Rp2040Config {
        faults: vec!["kill:2@40%".parse().unwrap()],
        ..config(3, rom)
    };
    let r = render_pico(&scene, cfg, &settings);
    assert!(png_bytes(&r) == png_bytes(&whole), "the picture differs after a death");
    let f = &r.stats.faults;
    assert_eq!(f.lost, [2], "{f:?}");
    assert!(f.detected == 1 && f.audits >= 1, "{f:?}");
    // How fast, asserted here rather than on threads because emulated time
    // is the same on any machine: the neighbour times the silence from the
    // last frame it heard, at most a heartbeat (and a pixel) before the cut,
    // and checks it before every pixel. So it is found a neighbour timeout
    // after the cut, give or take a heartbeat.
    let ms = f.detect_ms.expect("the cut was timed");
    let (t, p) = (
        TIMING.timeout.as_secs_f64() * 1000.0,
        TIMING.heartbeat.as_secs_f64() * 1000.0,
    );
    assert!(
        ms >= t - p && ms <= t + p,
        "detected {ms} ms after the cut, with a {t} ms timeout and a {p} ms heartbeat"
    );
    assert!(r.stats.nodes.iter().find(|n| n.id == 2).is_some_and(|n| n.lost));
}

#[test]
fn noisy_lines_between_picos_lose_no_pixel() {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let scene = load_scene("whitted.toml", Some((32, 32)));
    let settings = RenderSettings::default();
    let clean = render_sim_with(&scene, sim(3), &settings);
    // One byte in a hundred hit on every UART line, the host's included: a
    // data bit flipped, the byte missed, or its stop bit hit, which the
    // UART reports as a framing error (tools/rp2040-chain/lib/wire.js).
    let cfg = Rp2040Config {
        faults: vec!["noise:0.01".parse().unwrap()],
        ..config(3, rom)
    };
    let r = render_pico(&scene, cfg, &settings);
    assert!(png_bytes(&r) == png_bytes(&clean), "noise changed the picture");
    let f = &r.stats.faults;
    assert!(f.lost.is_empty(), "noise is not a death: {f:?}");
    assert!(f.frames_dropped >= 20, "the noise hit frames: {f:?}");
}

/// `nodes` Picos with their spare links wired, Pico `dead` losing power 40%
/// into the render: only it is lost, the Picos beyond it go on rendering,
/// and the picture is the sim's.
fn a_dead_pico_is_bypassed(nodes: usize, dead: u16) {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let scene = load_scene("whitted.toml", Some((32, 32)));
    let settings = RenderSettings::default();
    let whole = render_sim_with(&scene, sim(nodes), &settings);
    let cfg = Rp2040Config {
        bypass: true,
        faults: vec![format!("kill:{dead}@40%").parse().unwrap()],
        ..config(nodes, rom)
    };
    let r = render_pico(&scene, cfg, &settings);
    assert!(
        png_bytes(&r) == png_bytes(&whole),
        "the picture differs after Pico {dead} died"
    );
    let f = &r.stats.faults;
    assert_eq!(f.lost, [dead], "{f:?}");
    assert_eq!(f.rendered_by_host, 0, "the chain finished the render: {f:?}");
    let found = f.detections[0].1;
    for n in dead + 1..nodes as u16 {
        let after = results_after(&r, n, found);
        assert!(
            after >= 1,
            "node {n} returned {after} patches after node {dead} was lost"
        );
    }
}

#[test]
fn a_dead_pico_is_bypassed_over_the_pio_spare_links() {
    // The command: --rp2040 4 --bypass --fault kill:1@40% --size 32x32.
    // Node 0 reaches 2 and 3 over its PIO link to node 2.
    a_dead_pico_is_bypassed(4, 1);
}

#[test]
fn a_dead_pico_zero_is_bypassed_over_the_hosts_spare_port() {
    // The host's spare port is wired to Pico 1's up spare link (GP8/GP9).
    a_dead_pico_is_bypassed(3, 0);
}

#[test]
fn the_host_on_pico_zeros_own_usb_gets_the_same_picture() {
    let _serial = one_chain_at_a_time();
    let Some(rom) = available() else { return };
    let scene = load_scene("whitted.toml", Some((32, 32)));
    let settings = RenderSettings::default();
    let cfg = Rp2040Config {
        host_link: HostLink::Usb,
        ..config(2, rom)
    };
    let usb = render_pico(&scene, cfg, &settings);
    assert_eq!(usb.chain.len(), 2, "both Picos counted over USB");
    // Every patch came back from the boards, up the USB port: none lost,
    // none left for the host to render.
    assert_rendered_by_the_chain(&usb);
    assert!(usb.stats.faults.lost.is_empty(), "{:?}", usb.stats.faults);
    let s = render_sim_with(&scene, sim(2), &settings);
    assert!(
        png_bytes(&usb) == png_bytes(&s),
        "the picture over USB differs from the sim's"
    );
}

#[test]
fn a_missing_boot_rom_says_what_it_is() {
    let cfg = Rp2040Config {
        bootrom: Some("/nonexistent/bootrom.bin".into()),
        ..Rp2040Config::new(1)
    };
    let e = connect(&Target::Rp2040(cfg)).err().expect("refused").to_string();
    assert!(
        e.contains("/nonexistent/bootrom.bin") && e.contains("RP2040 boot ROM") && e.contains("pico-bootrom"),
        "{e}"
    );
}
