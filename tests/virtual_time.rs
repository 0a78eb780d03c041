//! The virtual-time chain: deterministic, the same picture as the thread
//! mode, and the same cost for every patch as the thread mode when both
//! boards cost the same model. Claims about speed are made in virtual time
//! alone, where they are exact; a thread chain's speed depends on the load
//! of the machine it runs on.

use board_sim::ChainConfig;
use host_tool::bench::{run_virtual, scene_cost, VirtualRun, VirtualSettings};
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
    let threads = render_sim(&scene, sim(3), Schedule::default().order);
    assert_rendered_by_the_chain(&threads);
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
fn the_thread_mode_charges_every_patch_what_virtual_time_does() {
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 48)));
    // No modelled routing time, as in the thread mode; small patches.
    let base = VirtualSettings {
        poll_cycles: 0,
        frame_cycles: 0,
        byte_cycles: 0,
        // Whole 4x4 patches, so both modes cut the image alike.
        schedule: Schedule {
            patch: 4,
            encoding: protocol::PixelEncoding::Qoi,
            ..Schedule::paper()
        },
        ..VirtualSettings::default()
    };
    let cost = scene_cost(&scene, &base).unwrap();
    let hz = base.cpu_hz as f64;
    let compute_s = cost.cycles as f64 / hz;
    let one = run_virtual(&scene, &base, &cost).unwrap();
    for nodes in [1, 2, 4] {
        let v = run_virtual(&scene, &VirtualSettings { nodes, ..base.clone() }, &cost).unwrap();
        // Threads paced by the same model: the speed of a thread chain
        // depends on the machine's load, so only what does not is compared.
        let chain = ChainConfig {
            pixel_model: Some(cost.model.clone()),
            ..sim(nodes)
        };
        let mut c = connect(&Target::Sim(chain)).unwrap();
        let settings = RenderSettings {
            schedule: base.schedule.clone(),
            ..RenderSettings::default()
        };
        let r = run_render(&mut c, &scene, &settings, |_, _, _| {}).unwrap();
        assert!(r.rgb == v.rgb, "{nodes} node(s): the pictures differ");
        assert_rendered_by_the_chain(&r);
        // Every patch once, and each charged the model's cycles in both
        // modes, counted as a Pico counts them, in microseconds of its
        // timer: in virtual time with nothing lost between pixels (a node's
        // ticks add up to its cycles, less under one tick), in threads in
        // whole ticks of the sim boards' clock (each pixel rounded down).
        let sim_hz = r.chain[0].tick_hz as f64;
        assert_eq!(v.tick_hz as f64, sim_hz, "both modes count a Pico's ticks");
        let by_patch = |recs: &[host_tool::control::PatchRecord]| {
            let mut m: Vec<(u32, u32, u32)> = recs.iter().map(|p| (p.patch, p.pixels, p.ticks)).collect();
            m.sort_unstable();
            m
        };
        let (vp, tp) = (by_patch(&v.records), by_patch(&r.records));
        assert_eq!(vp.len(), 192, "{nodes} node(s)");
        assert!(
            vp.iter().map(|p| p.0).eq(0..192),
            "{nodes} node(s): patches missing or twice"
        );
        assert!(vp.iter().map(|p| p.0).eq(tp.iter().map(|p| p.0)));
        let exact = cost.cycles as f64 / hz * sim_hz;
        let total = vp.iter().map(|p| p.2 as f64).sum::<f64>();
        assert!(
            total <= exact + 1e-6 && total > exact - nodes as f64 - 1e-6,
            "{nodes} node(s): {total} ticks in virtual time for {exact:.1} ticks of cycles"
        );
        for (a, b) in vp.iter().zip(&tp) {
            let want = a.2 as f64;
            assert!(
                b.2 as f64 <= want + 1.0 + 1e-6 && b.2 as f64 > want - b.1 as f64 - 1.0 - 1e-6,
                "patch {}: {} ticks in virtual time, {} ticks in threads",
                a.0,
                a.2,
                b.2
            );
        }
        // The pacing only ever loses time, so no thread render beats the
        // model: its wall time is at least its busiest node's cycles.
        let busiest_s = (0..nodes as u16)
            .map(|n| {
                r.records
                    .iter()
                    .filter(|p| p.node == Some(n))
                    .map(|p| p.ticks as f64)
                    .sum::<f64>()
                    / sim_hz
            })
            .fold(0.0, f64::max);
        assert!(
            r.stats.wall_s >= busiest_s,
            "{nodes} node(s): {} s of wall time for {busiest_s} s of one node's pixels",
            r.stats.wall_s
        );
        // In virtual time, speed is exact: N nodes with free routing come
        // within a tail (the last, uneven whitted patches) and the requests'
        // way down (each hop waits for the pixel under way, as on a Pico)
        // of N times faster.
        let speedup = one.virtual_s / v.virtual_s;
        eprintln!(
            "{nodes} node(s): virtual {:.4} s, compute {compute_s:.4} s, speedup {speedup:.4}, threads {:.4} s",
            v.virtual_s, r.stats.wall_s
        );
        assert!(
            v.virtual_s >= compute_s / nodes as f64,
            "{nodes} node(s): faster than the compute allows"
        );
        assert!(
            speedup > 0.8 * nodes as f64 && speedup <= nodes as f64 * 1.0001,
            "{nodes} node(s): speedup {speedup:.3}"
        );
    }
}

#[test]
fn the_default_schedule_keeps_a_long_chain_busy_where_the_papers_does_not() {
    // whitted-aa: 4 to 16 rays a pixel, so patches differ in cost by a
    // hundred times; speedup over one node, both in virtual time.
    let scene = load_scene("whitted-aa.toml", Some((128, 96)));
    let efficiency = |schedule: Schedule, nodes: usize| {
        let s = VirtualSettings {
            schedule,
            ..VirtualSettings::default()
        };
        let cost = scene_cost(&scene, &s).unwrap();
        let one = run_virtual(&scene, &s, &cost).unwrap();
        let many = run_virtual(&scene, &VirtualSettings { nodes, ..s }, &cost).unwrap();
        assert_eq!(one.rgb, many.rgb);
        one.virtual_s / many.virtual_s / nodes as f64
    };
    let tuned = efficiency(Schedule::default(), 16);
    let paper = efficiency(Schedule::paper(), 16);
    eprintln!("16 nodes: efficiency {tuned:.3} tuned, {paper:.3} the paper's");
    // Each hop waits for the pixel under way (up to 16 rays here), so a
    // small image's few patches keep the far nodes waiting at the start.
    assert!(tuned > 0.85, "tuned: {tuned:.3}");
    assert!(paper < tuned - 0.05, "the paper's {paper:.3} against {tuned:.3}");
}

#[test]
fn the_link_bound_counts_the_pictures_frames_alone() {
    // One board at whole 16×16 patches in QOI, as the bound is measured:
    // the link also carries that board's acknowledgements of every request,
    // which are the link's cost, not the picture's.
    let scene = load_scene("whitted.toml", Some((96, 64)));
    let base = VirtualSettings::default();
    let sweep = host_tool::bench::Sweep::new(&scene, &base, &[1]).unwrap();
    let bound = sweep.scaling(false, |_| {}).unwrap()[0].link_bound;
    let least = run_virtual(
        &scene,
        &VirtualSettings {
            schedule: host_tool::bench::least_link_schedule(),
            ..base.clone()
        },
        &sweep.cost,
    )
    .unwrap();
    assert!(least.return_bytes > least.pixel_frame_bytes, "no other frame came up");
    let link_s = |bytes: u64| bytes as f64 * 10.0 / base.baud as f64;
    let expected = sweep.one.virtual_s / link_s(least.pixel_frame_bytes);
    assert!(
        (bound - expected).abs() < 1e-9 * expected,
        "bound {bound}, the picture's frames give {expected}"
    );
}

/// Whitted's scene at 160×120 on six boards at the defaults, priced, and
/// its fault-free run.
fn whitted_on_six() -> (
    host_tool::scene::Scene,
    VirtualSettings,
    host_tool::bench::SceneCost,
    VirtualRun,
) {
    let scene = load_scene("whitted.toml", Some((160, 120)));
    let clean = VirtualSettings {
        nodes: 6,
        ..VirtualSettings::default()
    };
    let cost = scene_cost(&scene, &clean).unwrap();
    let base = run_virtual(&scene, &clean, &cost).unwrap();
    (scene, clean, cost, base)
}

/// `clean` with link `a`-`b` garbled for `secs` from `at` seconds in.
fn burst(clean: &VirtualSettings, (a, b): (usize, usize), at: f64, secs: f64) -> VirtualSettings {
    VirtualSettings {
        bursts: vec![board_sim::Fault::Burst {
            a,
            b,
            at: board_sim::When::Seconds(at),
            secs,
        }],
        ..clean.clone()
    }
}

/// The link layer's repeats cost little time and no pixel: on 6 boards at
/// the defaults, noise of 1e-4 a byte costs at most 5%, 1e-3 at most 30%,
/// and 1e-2 still completes, each with the fault-free picture; a link
/// garbled for half a second, under the timeout, loses no node.
#[test]
fn retransmission_keeps_noise_cheap_and_pictures_identical() {
    let (scene, clean, cost, base) = whitted_on_six();
    for (p, most) in [(1e-4, 1.05), (1e-3, 1.3), (1e-2, f64::INFINITY)] {
        let noisy = VirtualSettings {
            noise: p,
            ..clean.clone()
        };
        let r = run_virtual(&scene, &noisy, &cost).unwrap();
        let ratio = r.virtual_s / base.virtual_s;
        eprintln!(
            "noise {p:e}: {:.3} s against {:.3} s ({ratio:.3}x)",
            r.virtual_s, base.virtual_s
        );
        assert!(r.rgb == base.rgb, "noise {p:e}: picture differs");
        assert!(ratio <= most, "noise {p:e} costs {ratio:.3}x");
        assert_eq!(r.faults.detected, 0, "noise {p:e} lost a node: {:?}", r.faults);
    }
    let r = run_virtual(&scene, &burst(&clean, (2, 3), 0.5, 0.5), &cost).unwrap();
    assert!(r.rgb == base.rgb, "burst: picture differs");
    assert_eq!(
        r.faults.detected, 0,
        "a burst under the timeout lost a node: {:?}",
        r.faults
    );
    // Buffered credits may hide the half second; that it struck shows in the time.
    assert!(
        r.virtual_s != base.virtual_s,
        "the burst changed nothing: did it strike?"
    );
}

/// A link garbled for longer than the timeout loses the node beyond it;
/// once the link carries again, a count finds the node and it is given
/// work again, with the picture the same.
#[test]
fn a_node_whose_link_comes_back_rejoins() {
    let (scene, clean, cost, base) = whitted_on_six();
    let r = run_virtual(&scene, &burst(&clean, (2, 3), 0.2, 1.5), &cost).unwrap();
    assert!(r.rgb == base.rgb, "picture differs");
    assert_eq!(r.faults.lost, [3], "{:?}", r.faults);
    assert!(
        r.faults.rejoined.iter().any(|&(n, _)| n == 3),
        "node 3 did not rejoin: {:?}",
        r.faults
    );
    eprintln!(
        "{:.3} s against {:.3} s: {:?}",
        r.virtual_s, base.virtual_s, r.faults.rejoined
    );
}

#[test]
fn noise_in_virtual_time_costs_time_not_pixels_and_repeats() {
    let scene = load_scene("whitted.toml", Some((96, 64)));
    let clean = VirtualSettings {
        nodes: 6,
        ..VirtualSettings::default()
    };
    let cost = scene_cost(&scene, &clean).unwrap();
    // Enough noise that its repeats (1.1% here) outweigh the few tenths of
    // a per cent by which any change of timing moves the schedule: at 1e-4
    // they cost 0.1%, and a run could come out ahead.
    let noisy = VirtualSettings {
        noise: 1e-3,
        ..clean.clone()
    };
    let a = run_virtual(&scene, &clean, &cost).unwrap();
    let b = run_virtual(&scene, &noisy, &cost).unwrap();
    let c = run_virtual(&scene, &noisy, &cost).unwrap();
    assert_eq!(b.rgb, a.rgb, "noise loses no pixel");
    assert_eq!(
        (b.virtual_s, b.return_bytes),
        (c.virtual_s, c.return_bytes),
        "the same noise each run"
    );
    assert!(
        b.virtual_s > a.virtual_s,
        "{} s noisy against {} s",
        b.virtual_s,
        a.virtual_s
    );
    eprintln!(
        "noise 1e-3 on 6 boards: {:.3} s against {:.3} s ({:.3}x), {} patches reissued",
        b.virtual_s,
        a.virtual_s,
        b.virtual_s / a.virtual_s,
        b.faults.patches_reissued
    );
}

#[test]
fn a_link_bound_chain_keeps_its_near_boards_working_to_the_end() {
    // whitted on 128 boards is link-bound (its bound is about 100). Were
    // every board given its round-trip credits at once, most of the
    // picture would wait in the far boards' queues while the nearest
    // stood idle for the last half of the render (0.525 s of 0.969). Now
    // they end a little before the far ones (0.715 s of 0.814), having
    // fed the link the cheapest detail while it ran short.
    let scene = load_scene("whitted.toml", None);
    let s = settings(128);
    let cost = scene_cost(&scene, &s).unwrap();
    let run = run_virtual(&scene, &s, &cost).unwrap();
    let near_last = run
        .records
        .iter()
        .filter(|r| r.node.is_some_and(|n| n < 32))
        .map(|r| r.received.as_secs_f64())
        .fold(0.0, f64::max);
    eprintln!("near boards' last result at {near_last:.3} s of {:.3} s", run.virtual_s);
    assert!(
        near_last > 0.8 * run.virtual_s,
        "the nearest 32 boards' last result at {near_last:.3} s of {:.3} s",
        run.virtual_s
    );
    // Fed as they run short, the boards beyond a lost link are cut off
    // with little queued, and come back with nothing: the picture is the same.
    let r = run_virtual(&scene, &burst(&s, (5, 6), 0.3, 1.5), &cost).unwrap();
    assert!(r.rgb == run.rgb, "picture differs");
    assert_eq!(r.faults.lost, [6], "{:?}", r.faults);
    assert!(
        r.faults.rejoined.iter().any(|&(n, _)| n == 6),
        "node 6 did not rejoin: {:?}",
        r.faults
    );
}

/// Patches of 32×32, most of them too detailed for one frame: each such
/// comes back as an error, goes out again as its four quarters, and the
/// picture is the default one. The sparse background's flat patches, four
/// to a frame, come back whole.
#[test]
fn patches_too_big_for_a_frame_go_out_again_as_quarters() {
    let _serial = one_chain_at_a_time();
    for (name, size) in [("whitted.toml", (64, 48)), ("sparse.toml", (96, 96))] {
        let scene = load_scene(name, Some(size));
        let s = settings(4);
        let cost = scene_cost(&scene, &s).unwrap();
        let plain = run_virtual(&scene, &s, &cost).unwrap();
        let big = |order| VirtualSettings {
            // Whole, not cut first by the host's estimates.
            schedule: Schedule {
                patch: protocol::MAX_PATCH_EDGE,
                split_costly: false,
                order,
                ..Schedule::default()
            },
            ..s.clone()
        };
        // Priced, the detailed ones are quartered before they go out.
        let priced = run_virtual(&scene, &big(Order::Costliest), &cost).unwrap();
        assert!(priced.rgb == plain.rgb, "{name}: the pictures differ");
        // Unpriced (in raster order), the nodes find them too big.
        let r = run_virtual(&scene, &big(Order::Raster), &cost).unwrap();
        assert!(
            priced.faults.too_big < r.faults.too_big,
            "{name}: {} refused priced, {} unpriced",
            priced.faults.too_big,
            r.faults.too_big
        );
        assert!(r.rgb == plain.rgb, "{name}: the pictures differ");
        let whole = r.records.iter().filter(|p| p.pixels == 32 * 32).count();
        let quarters = r.records.iter().filter(|p| p.pixels == 16 * 16).count();
        assert!(
            r.faults.too_big > 0 && quarters >= 4 * r.faults.too_big as usize,
            "{name}: {:?}",
            r.faults
        );
        assert!(
            name != "sparse.toml" || whole > 0,
            "{name}: no flat 32x32 patch came back whole"
        );
        assert_eq!(
            r.records.iter().map(|p| p.pixels as u64).sum::<u64>(),
            r.pixels,
            "{name}"
        );
    }
}

#[test]
fn a_second_core_tracing_draws_the_same_picture_and_no_routing_delays_a_pixel() {
    let _serial = one_chain_at_a_time();
    // Sparse on eight boards moves the most bytes a pixel of the suite.
    let scene = load_scene("sparse.toml", Some((96, 96)));
    let two = settings(8);
    let one = VirtualSettings {
        second_core: false,
        ..settings(8)
    };
    let cost = scene_cost(&scene, &two).unwrap();
    let (a, b) = (
        run_virtual(&scene, &two, &cost).unwrap(),
        run_virtual(&scene, &one, &cost).unwrap(),
    );
    assert_eq!(a.rgb, b.rgb);
    assert!(
        a.virtual_s < b.virtual_s * 0.97,
        "two cores {} s, one {} s: routing off the tracer's core saves its time",
        a.virtual_s,
        b.virtual_s
    );
    // Routing that cost nothing would leave one core as fast as two.
    let free = |second_core| VirtualSettings {
        poll_cycles: 0,
        frame_cycles: 0,
        byte_cycles: 0,
        second_core,
        ..settings(1)
    };
    let (c, d) = (
        run_virtual(&scene, &free(true), &cost).unwrap(),
        run_virtual(&scene, &free(false), &cost).unwrap(),
    );
    assert!(
        (c.virtual_s / d.virtual_s - 1.0).abs() < 0.01,
        "free routing: two cores {} s, one {} s",
        c.virtual_s,
        d.virtual_s
    );
}
