//! Nodes die, links are cut or noisy, boards stall: the picture still
//! completes, byte for byte the same as without faults.

use board_sim::{ChainConfig, Fault, PixelModel, When};
use host_tool::control::{LinkTiming, Order};
use host_tool::{connect, run_render, RenderSettings, Rendered, Target};
use std::sync::{Arc, OnceLock};
use std::time::Duration;
use system_tests::*;

/// The sim chain's own link timing. These chains run in threads on wall
/// time, so the timeout is a margin both ways: a live node whose thread is
/// not run for a whole timeout is taken for dead (100 ms was seen to be too
/// little on a loaded two-core machine), and a render must outlast a death
/// by a timeout for the death to be noticed. How fast a death is found is
/// asserted in emulated time, on the Pico chain (tests/rp2040.rs).
const TIMING: LinkTiming = LinkTiming {
    heartbeat: Duration::from_millis(25),
    timeout: Duration::from_millis(250),
};

fn scene() -> host_tool::scene::Scene {
    load_scene("whitted.toml", Some((96, 64)))
}

/// The picture with no faults, once.
fn reference() -> &'static [u8] {
    static PNG: OnceLock<Vec<u8>> = OnceLock::new();
    PNG.get_or_init(|| png_bytes(&render_sim(&scene(), sim(1), Order::Random)))
}

fn render_faulty(chain: ChainConfig) -> Rendered {
    render_scene(&scene(), chain)
}

fn render_scene(scene: &host_tool::scene::Scene, chain: ChainConfig) -> Rendered {
    let mut c = connect(&Target::Sim(chain.clone())).unwrap();
    // The paper's scheme, so that a patch a dead node held is found by an
    // audit. (The default also sends idle nodes copies of queued patches at
    // the end, which can finish a dead node's work before it is missed;
    // `addressed_credits_survive_a_death_too` renders with its credits and cuts.)
    let settings = RenderSettings {
        timing: Some(TIMING),
        schedule: Schedule::paper(),
        ..RenderSettings::default()
    };
    let r = run_render(&mut c, scene, &settings, |_, _, _| {}).unwrap_or_else(|e| panic!("{chain:?}: {e:#}"));
    // A chain counted short would leave its far nodes, and their faults, out.
    assert_eq!(
        r.chain.len(),
        chain.nodes,
        "{:?}: the chain was counted short",
        chain.faults
    );
    r
}

/// Boards that take 1 ms over every pixel, by the clock rather than by the
/// host's CPU time, so that a render lasts about as long on any machine
/// (load only stretches it): a second or more, several timeouts. Long enough
/// to fail in, for an early death to be noticed before the end, and for
/// the survivors to go on after it is. So paced the render is compute-bound,
/// and the far end of the chain is never short of credits.
fn chain(nodes: usize, faults: Vec<Fault>) -> ChainConfig {
    ChainConfig {
        pixel_model: Some(PixelModel {
            cycles: Arc::new(|_, _| 1),
            cpu_hz: 1_000,
        }),
        faults,
        ..sim(nodes)
    }
}

#[test]
fn killing_any_node_early_midway_or_late_loses_nothing() {
    let _serial = one_chain_at_a_time();
    for node in 0..6 {
        for share in [0.1, 0.5, 0.9] {
            let r = render_faulty(chain(
                6,
                vec![Fault::Kill {
                    node,
                    at: When::Share(share),
                }],
            ));
            let f = &r.stats.faults;
            assert!(
                png_bytes(&r) == reference(),
                "kill:{node}@{}%: picture differs",
                share * 100.0
            );
            assert_eq!(r.stats.pixels, 96 * 64);
            // A late death may go unnoticed if the render ends within the
            // timeout; an early one never does.
            if share < 0.5 || !f.lost.is_empty() {
                assert_eq!(
                    f.lost.first(),
                    Some(&(node as u16)),
                    "kill:{node}@{}%: {f:?}",
                    share * 100.0
                );
            }
        }
    }
}

#[test]
fn with_bypass_every_survivor_keeps_working() {
    let _serial = one_chain_at_a_time();
    for dead in [0, 2, 5] {
        let mut cfg = chain(
            6,
            vec![Fault::Kill {
                node: dead,
                at: When::Share(0.3),
            }],
        );
        cfg.bypass = true;
        let r = render_faulty(cfg);
        assert!(png_bytes(&r) == reference(), "kill:{dead} with bypass: picture differs");
        let f = &r.stats.faults;
        assert_eq!(f.lost, [dead as u16], "only the dead node is lost: {f:?}");
        assert_eq!(f.rendered_by_host, 0, "the chain finished the render");
        let found = f.detections[0].1;
        for n in (0..6u16).filter(|&n| n != dead as u16) {
            let after = results_after(&r, n, found);
            assert!(
                after >= 2,
                "node {n} returned {after} patches after node {dead} was lost"
            );
        }
    }
}

#[test]
fn without_bypass_the_rest_of_the_chain_finishes() {
    let _serial = one_chain_at_a_time();
    let r = render_faulty(chain(
        6,
        vec![Fault::Kill {
            node: 2,
            at: When::Share(0.3),
        }],
    ));
    assert!(png_bytes(&r) == reference());
    let lost: Vec<u16> = r.stats.nodes.iter().filter(|n| n.lost).map(|n| n.id).collect();
    assert_eq!(lost, [2, 3, 4, 5], "nodes beyond the failure are dropped");
    let found = r.stats.faults.detections[0].1;
    for n in [0u16, 1] {
        assert!(results_after(&r, n, found) > 0, "node {n} kept rendering");
    }
}

#[test]
fn a_cut_link_is_a_lost_neighbour() {
    let _serial = one_chain_at_a_time();
    let r = render_faulty(chain(
        4,
        vec![Fault::Cut {
            a: 1,
            b: 2,
            at: When::Share(0.3),
        }],
    ));
    assert!(png_bytes(&r) == reference());
    assert_eq!(r.stats.faults.lost, [2]);
}

#[test]
fn noisy_links_corrupt_frames_but_not_the_picture() {
    let _serial = one_chain_at_a_time();
    let r = render_faulty(ChainConfig {
        faults: vec![Fault::Noise { p: 1e-4 }],
        ..sim(8)
    });
    assert!(png_bytes(&r) == reference(), "noise 1e-4: picture differs");
    let f = &r.stats.faults;
    assert!(f.frames_dropped > 0, "noise at 1e-4 should damage some frame: {f:?}");
    assert_eq!(f.detected, 0, "noise is not a failure: {f:?}");
}

/// Every link acknowledges what it carries and repeats what was damaged,
/// so heavy noise costs link time, not patches: no node is given up and
/// the host renders nothing itself.
#[test]
fn heavy_noise_on_eight_boards_keeps_the_picture() {
    let _serial = one_chain_at_a_time();
    let r = render_faulty(ChainConfig {
        faults: vec![Fault::Noise { p: 1e-3 }],
        ..sim(8)
    });
    assert!(png_bytes(&r) == reference(), "noise 1e-3: picture differs");
    let f = &r.stats.faults;
    assert!(f.frames_dropped > 0, "noise at 1e-3 should damage frames: {f:?}");
    assert_eq!((f.detected, f.rendered_by_host), (0, 0), "{f:?}");
    assert_rendered_by_the_chain(&r);
}

#[test]
fn a_stall_shorter_than_the_timeout_is_not_a_failure() {
    let _serial = one_chain_at_a_time();
    // Far enough below the timeout that a thread woken late does not make
    // it one: the stall and the wake-up together must still be shorter.
    let short = TIMING.timeout.as_secs_f64() * 0.2;
    let r = render_faulty(chain(
        4,
        vec![Fault::Stall {
            node: 1,
            at: When::Share(0.3),
            secs: short,
        }],
    ));
    assert!(png_bytes(&r) == reference());
    assert_eq!(r.stats.faults.detected, 0, "{:?}", r.stats.faults);

    let long = TIMING.timeout.as_secs_f64() * 4.0;
    let r = render_faulty(chain(
        4,
        vec![Fault::Stall {
            node: 1,
            at: When::Share(0.3),
            secs: long,
        }],
    ));
    assert!(png_bytes(&r) == reference());
    assert_eq!(r.stats.faults.lost.first(), Some(&1), "{:?}", r.stats.faults);
}

#[test]
fn a_death_is_found_after_it_strikes() {
    let _serial = one_chain_at_a_time();
    let r = render_faulty(chain(
        4,
        vec![Fault::Kill {
            node: 2,
            at: When::Share(0.3),
        }],
    ));
    assert!(png_bytes(&r) == reference());
    let f = &r.stats.faults;
    assert_eq!(f.lost, [2], "{f:?}");
    // Only sanity on wall time, which a loaded machine stretches: the
    // detection is timed from the death, and lies within the render. How
    // long it takes is asserted in emulated time (tests/rp2040.rs).
    let ms = f.detect_ms.expect("fault time known");
    assert!(
        ms.is_finite() && ms > 0.0 && ms <= r.stats.wall_s * 1000.0,
        "detected {ms} ms after the death in a {} s render",
        r.stats.wall_s
    );
}

#[test]
fn a_rebooted_node_rejoins_and_the_nodes_beyond_keep_working() {
    let _serial = one_chain_at_a_time();
    let r = render_faulty(chain(
        4,
        vec![Fault::Reboot {
            node: 1,
            at: When::Share(0.3),
        }],
    ));
    assert!(png_bytes(&r) == reference(), "reboot: picture differs");
    let f = &r.stats.faults;
    assert_eq!(f.lost, [1], "the rebooted node is taken out: {f:?}");
    let found = f.detections[0].1;
    for n in [0u16, 2, 3] {
        assert!(
            results_after(&r, n, found) > 0,
            "node {n} kept rendering after the reboot"
        );
    }
    // And it comes back: counted again, sent the scene, given work.
    let &[(1, back)] = &f.rejoined[..] else {
        panic!("node 1 did not rejoin: {f:?}")
    };
    let after = results_after(&r, 1, Duration::from_secs_f64(back));
    assert!(
        after > 0,
        "node 1 rendered nothing after it rejoined at {back:.3} s: {f:?}"
    );
    let spans = &r.stats.nodes[1].spans;
    assert!(spans.len() == 2 && spans[0].1 < back && spans[1].0 > back, "{spans:?}");
}

#[test]
fn addressed_credits_survive_a_death_too() {
    let _serial = one_chain_at_a_time();
    use host_tool::control::Credits;
    for (credits, bypass) in [
        (Credits::RoundTrip, false),
        (Credits::RoundTrip, true),
        (Credits::Paper, false),
    ] {
        let chain = ChainConfig {
            bypass,
            ..chain(
                5,
                vec![Fault::Kill {
                    node: 2,
                    at: When::Share(0.3),
                }],
            )
        };
        let mut c = connect(&Target::Sim(chain)).unwrap();
        let settings = RenderSettings {
            timing: Some(TIMING),
            schedule: Schedule {
                credits,
                split_costly: true,
                ..Schedule::default()
            },
            ..RenderSettings::default()
        };
        let r = run_render(&mut c, &scene(), &settings, |_, _, _| {}).unwrap_or_else(|e| panic!("{credits:?}: {e:#}"));
        assert!(
            png_bytes(&r) == reference(),
            "{credits:?}, bypass {bypass}: picture differs"
        );
        assert_eq!(
            r.stats.faults.lost.first(),
            Some(&2),
            "{credits:?}: {:?}",
            r.stats.faults
        );
    }
}
