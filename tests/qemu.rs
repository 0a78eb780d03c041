//! The real firmware on QEMU's MPS2 boards, chained over their UARTs.
//!
//! These skip, saying why, when qemu-system-arm or a thumb target is
//! missing; with RAYCHAIN_REQUIRE_QEMU set (as .ci/run does) that is a failure.

use host_tool::control::Order;
use host_tool::qemu::{missing_tools, Machine, QemuConfig};
use host_tool::{connect, run_render, RenderSettings, Rendered, Target};
use system_tests::*;

fn available(target: &str) -> bool {
    nothing_missing(missing_tools(target))
}

/// Whether nothing is missing; else says what is, and with
/// RAYCHAIN_REQUIRE_QEMU set fails.
fn nothing_missing(missing: Option<String>) -> bool {
    match missing {
        None => true,
        Some(why) if std::env::var_os("RAYCHAIN_REQUIRE_QEMU").is_some() => {
            panic!("RAYCHAIN_REQUIRE_QEMU is set but {why}")
        }
        Some(why) => {
            eprintln!("skipping: {why}");
            false
        }
    }
}

fn render_qemu(scene: &host_tool::scene::Scene, cfg: QemuConfig) -> Rendered {
    let mut c = connect(&Target::Qemu(cfg)).expect("QEMU chain starts");
    run_render(&mut c, scene, &RenderSettings::default(), |_, _, _| {}).expect("render completes")
}

#[test]
fn whitted_through_three_soft_float_boards_matches_the_sim() {
    let _serial = one_chain_at_a_time();
    if !available("thumbv6m-none-eabi") {
        return;
    }
    let scene = load_scene("whitted.toml", Some((64, 64)));
    let q = render_qemu(&scene, QemuConfig::new(3, Machine::An385));
    assert_eq!(q.chain.len(), 3);
    assert_rendered_by_the_chain(&q);
    assert!(q.chain.iter().all(|n| n.board.as_str() == "an385-m0"));
    let sim = render_sim(&scene, sim(1), Order::Random);
    assert!(
        png_bytes(&q) == png_bytes(&sim),
        "thumbv6m soft float on QEMU differs from x86 f32"
    );
    // Every node that rendered reports its cost in instructions.
    for n in q.stats.nodes.iter().filter(|n| n.pixels > 0) {
        assert!(
            n.cost.instructions_per_pixel.is_some_and(|i| i > 1000.0),
            "node {}: {:?}",
            n.id,
            n.cost
        );
    }
}

#[test]
fn whitted_through_two_hard_float_boards_matches_the_sim() {
    let _serial = one_chain_at_a_time();
    if !available("thumbv7em-none-eabihf") {
        return;
    }
    let scene = load_scene("whitted.toml", Some((64, 64)));
    let q = render_qemu(&scene, QemuConfig::new(2, Machine::An386));
    assert!(q.chain.iter().all(|n| n.board.as_str() == "an386-m4f"));
    assert_rendered_by_the_chain(&q);
    let sim = render_sim(&scene, sim(1), Order::Random);
    assert!(
        png_bytes(&q) == png_bytes(&sim),
        "thumbv7em-hf on QEMU differs from x86 f32"
    );
}

#[test]
fn instruction_counts_do_not_depend_on_the_chain() {
    let _serial = one_chain_at_a_time();
    if !available("thumbv6m-none-eabi") || !available("thumbv7em-none-eabihf") {
        return;
    }
    let scene = load_scene("whitted.toml", Some((32, 32)));
    let per_pixel = |cfg| {
        render_qemu(&scene, cfg)
            .stats
            .cost
            .instructions_per_pixel
            .expect("instructions counted")
    };
    let one = per_pixel(QemuConfig::new(1, Machine::An385));
    let three = per_pixel(QemuConfig::new(3, Machine::An385));
    // The same pixels cost the same instructions whichever board computed
    // them; the receive interrupts of bytes routed mid-pixel and SysTick's
    // 40-instruction granularity are all that may differ. Those interrupts
    // come when QEMU delivers the bytes, which a loaded host delays and
    // bunches: 0.03-0.2% here with the CPUs busy, 1.2% in one CI run.
    assert!(
        (one - three).abs() / one < 0.02,
        "1 board: {one:.0}, 3 boards: {three:.0} instructions per pixel"
    );
    let hard = per_pixel(QemuConfig::new(1, Machine::An386));
    assert!(
        hard * 3.0 < one,
        "hard float {hard:.0} should be far cheaper than soft float {one:.0}"
    );
}

#[test]
fn a_hard_float_build_is_refused_on_the_fpu_less_board() {
    let _serial = one_chain_at_a_time();
    let cfg = QemuConfig {
        target: "thumbv7em-none-eabihf".into(),
        ..QemuConfig::new(1, Machine::An385)
    };
    let err = connect(&Target::Qemu(cfg)).err().expect("refused").to_string();
    assert!(err.contains("no FPU"), "{err}");
}

/// The RP2040's flash and RAM, as `raychain sizes` judges every build by.
/// host-tool has no public constant for them: the other copy is
/// `RP2040_FLASH` and `RP2040_RAM` in `sizes()`, host-tool/src/main.rs.
const RP2040_FLASH: u64 = 2 * 1024 * 1024;
const RP2040_RAM: u64 = 264 * 1024;

#[test]
fn every_build_fits_an_rp2040() {
    let mut measured = 0;
    for (board, target) in host_tool::boards::BUILDS {
        // Only the Rust target is needed here, not QEMU. A missing one skips
        // its own builds, not the rest.
        if !nothing_missing(host_tool::boards::missing_target(target)) {
            continue;
        }
        let elf = host_tool::boards::firmware(board, target).expect("firmware builds");
        let fp = host_tool::sizes::footprint(&elf).unwrap();
        assert!(
            fp.flash > 8 * 1024 && fp.ram > 8 * 1024,
            "{board} {target}: implausible {fp:?}"
        );
        // The limits `raychain sizes` fails on: more than the chip has.
        assert!(
            fp.flash <= RP2040_FLASH && fp.ram <= RP2040_RAM,
            "{board} {target}: {fp:?} does not fit an RP2040 ({RP2040_FLASH} bytes flash, {RP2040_RAM} RAM)"
        );
        measured += 1;
    }
    eprintln!("{measured} of {} builds measured", host_tool::boards::BUILDS.len());
}

#[test]
fn killing_a_board_mid_render_still_completes_the_picture() {
    let _serial = one_chain_at_a_time();
    if !available("thumbv6m-none-eabi") {
        return;
    }
    let scene = load_scene("whitted.toml", Some((64, 64)));
    let mut c = connect(&Target::Qemu(QemuConfig::new(3, Machine::An385))).expect("QEMU chain starts");
    let victim = c.qemu.as_ref().and_then(|q| q.pid(1)).expect("board 1 runs");
    let mut killed = false;
    let r = run_render(&mut c, &scene, &RenderSettings::default(), |_, done, total| {
        if !killed && done * 4 >= total {
            // SAFETY: kill(2) on a QEMU process this test started.
            unsafe { libc::kill(victim as i32, libc::SIGKILL) };
            killed = true;
        }
    })
    .expect("render completes");
    assert!(killed);
    let sim = render_sim(&scene, sim(1), Order::Random);
    assert!(png_bytes(&r) == png_bytes(&sim), "picture differs after a board died");
    assert_eq!(r.stats.faults.lost.first(), Some(&1), "{:?}", r.stats.faults);
}

#[test]
fn fixed_point_on_qemu_matches_the_sim_and_auto_follows_the_fpu() {
    let _serial = one_chain_at_a_time();
    if !available("thumbv6m-none-eabi") || !available("thumbv7em-none-eabihf") {
        return;
    }
    let scene = load_scene("whitted.toml", Some((32, 32)));
    let auto = RenderSettings {
        number: None,
        ..RenderSettings::default()
    };
    let mut c = connect(&Target::Qemu(QemuConfig::new(2, Machine::An385))).unwrap();
    let soft = run_render(&mut c, &scene, &auto, |_, _, _| {}).unwrap();
    assert_rendered_by_the_chain(&soft);
    assert_eq!(
        soft.world.number,
        protocol::NumberFormat::Fixed16,
        "no FPU: fixed point is cheapest"
    );
    let fixed = RenderSettings {
        number: Some(protocol::NumberFormat::Fixed16),
        ..RenderSettings::default()
    };
    let mut s = connect(&Target::Sim(sim(1))).unwrap();
    let on_sim = run_render(&mut s, &scene, &fixed, |_, _, _| {}).unwrap();
    assert!(
        png_bytes(&soft) == png_bytes(&on_sim),
        "Q16.16 on thumbv6m differs from Q16.16 on x86"
    );
    let mut c = connect(&Target::Qemu(QemuConfig::new(1, Machine::An386))).unwrap();
    let hard = run_render(&mut c, &scene, &auto, |_, _, _| {}).unwrap();
    assert_rendered_by_the_chain(&hard);
    assert_eq!(
        hard.world.number,
        protocol::NumberFormat::F32,
        "with an FPU f32 is cheapest"
    );
}
