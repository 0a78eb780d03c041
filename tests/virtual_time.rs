//! The virtual-time chain: deterministic, the same picture as the thread
//! mode, and the same timing as the thread mode when both boards cost the
//! same model.

use board_sim::ChainConfig;
use host_tool::bench::{run_virtual, scene_cost, VirtualSettings};
use host_tool::{connect, run_render, RenderSettings, Target};
use system_tests::*;

fn settings(nodes: usize) -> VirtualSettings {
    VirtualSettings {
        nodes,
        ..VirtualSettings::default()
    }
}

#[test]
fn the_same_run_gives_the_same_figures_and_the_thread_modes_picture() {
    // Held throughout: this test's CPU load would disturb the other's timing.
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 48)));
    let s = settings(3);
    let cost = scene_cost(&scene, &s).unwrap();
    let a = run_virtual(&scene, &s, &cost).unwrap();
    let b = run_virtual(&scene, &s, &cost).unwrap();
    assert_eq!(
        (a.virtual_s, a.return_bytes, &a.busy, a.patches),
        (b.virtual_s, b.return_bytes, &b.busy, b.patches)
    );
    assert_eq!(a.rgb, b.rgb);
    let threads = render_sim(
        &scene,
        ChainConfig {
            nodes: 3,
            ..ChainConfig::default()
        },
        RenderSettings::default().order,
    );
    assert_eq!(
        a.rgb, threads.rgb,
        "the virtual chain renders the thread chain's picture"
    );
    // Every node worked, and the single-board time is the model's.
    assert!(a.busy.iter().all(|&b| b > 0.5), "{:?}", a.busy);
    let one = run_virtual(&scene, &settings(1), &cost).unwrap();
    let compute_s = cost.cycles as f64 / s.cpu_hz as f64;
    assert!(
        one.virtual_s > compute_s && one.virtual_s < compute_s * 1.1,
        "{} s against {compute_s} s of compute",
        one.virtual_s
    );
}

#[test]
fn virtual_time_agrees_with_the_thread_mode_at_small_chains() {
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 48)));
    // The thread mode spends no modelled time routing; neither does this.
    // Small patches, so that the tail (which board gets the last ones,
    // a matter of thread timing) is a small part of the render.
    let base = VirtualSettings {
        frame_cycles: 0,
        byte_cycles: 0,
        patch: 4,
        ..VirtualSettings::default()
    };
    let cost = scene_cost(&scene, &base).unwrap();
    for nodes in [1, 2, 4] {
        let v = run_virtual(&scene, &VirtualSettings { nodes, ..base.clone() }, &cost).unwrap();
        // The faster of two thread runs: other load on a shared machine
        // only ever slows a thread down, and a modelling error shows in both.
        let threads = (0..2)
            .map(|_| {
                let chain = ChainConfig {
                    nodes,
                    pixel_model: Some(cost.model.clone()),
                    ..ChainConfig::default()
                };
                let mut c = connect(&Target::Sim(chain)).unwrap();
                let r = run_render(
                    &mut c,
                    &scene,
                    &RenderSettings {
                        patch: 4,
                        ..RenderSettings::default()
                    },
                    |_, _, _| {},
                )
                .unwrap();
                assert_eq!(r.rgb, v.rgb);
                r.stats.wall_s
            })
            .fold(f64::INFINITY, f64::min);
        let ratio = threads / v.virtual_s;
        eprintln!(
            "{nodes} node(s): threads {threads:.3} s, virtual {:.3} s, ratio {ratio:.3}",
            v.virtual_s
        );
        // The thread mode only loses time (a late wake-up), never gains it.
        assert!(
            (0.97..1.15).contains(&ratio),
            "{nodes} node(s): threads {threads:.3} s against virtual {:.3} s",
            v.virtual_s
        );
    }
}
