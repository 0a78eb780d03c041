//! The whole chain end to end on board-sim: enumeration, scene loading, the
//! credit scheme and load balance, and identical pictures whatever the chain.

use board_sim::ChainConfig;
use host_tool::bench::{run_virtual, scene_cost, VirtualSettings};
use host_tool::control::{self, Order};
use host_tool::{connect, run_render, RenderSettings, Target};
use system_tests::*;

#[test]
fn scan_counts_five_nodes() {
    let _serial = one_chain_at_a_time();
    let mut c = connect(&Target::Sim(sim(5))).unwrap();
    let nodes = control::enumerate(c.conn.as_mut(), c.timing, 2, host_tool::Timeouts::default().enumerate).unwrap();
    let ids: Vec<u16> = nodes.iter().map(|n| n.id).collect();
    assert_eq!(ids, [0, 1, 2, 3, 4]);
    for n in &nodes {
        assert_eq!(n.protocol, protocol::PROTOCOL_VERSION);
        assert_eq!(n.board.as_str(), "board-sim");
        assert_eq!(n.slots, 2);
        assert!(n.capacity.spheres >= 8 && n.capacity.bytes >= 1024);
        assert_ne!(n.formats & protocol::NumberFormat::F32.bit(), 0);
    }
    // A second count over the same chain gives the same answer.
    let again = control::enumerate(c.conn.as_mut(), c.timing, 2, host_tool::Timeouts::default().enumerate).unwrap();
    assert_eq!(again.len(), 5);
}

#[test]
fn picture_is_identical_for_any_chain_and_order() {
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((160, 120)));
    let reference = png_bytes(&render_sim(&scene, sim(1), Order::Raster));
    for nodes in [1, 3, 8] {
        for order in [Order::Random, Order::Raster] {
            let r = render_sim(&scene, sim(nodes), order);
            assert_eq!(r.stats.pixels, 160 * 120);
            assert_rendered_by_the_chain(&r);
            assert!(
                png_bytes(&r) == reference,
                "--sim {nodes} --order {order:?} differs from --sim 1"
            );
        }
    }
    // Not trivially equal: the picture has structure.
    let r = render_sim(&scene, sim(2), Order::Random);
    let distinct: std::collections::HashSet<&[u8]> = r.rgb.chunks(3).collect();
    assert!(distinct.len() > 500, "only {} colours", distinct.len());
}

#[test]
fn credits_fill_every_slot_and_never_overflow() {
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 48)));
    for slots in [1, 2, 5] {
        let r = render_sim_with(
            &scene,
            sim(3),
            &RenderSettings {
                schedule: Schedule {
                    slots,
                    ..Schedule::paper()
                },
                ..RenderSettings::default()
            },
        );
        assert_eq!(r.max_outstanding, 3 * slots as usize, "slots={slots}");
        assert!(r.chain.iter().all(|n| n.slots == slots));
        assert_eq!(r.refused, 0, "no request bounced: the credits match the slots");
        assert_eq!(r.stats.patches, 48);
        assert_rendered_by_the_chain(&r);
    }
}

#[test]
fn the_default_schedule_gives_the_papers_picture() {
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 48)));
    // Boards paced as RP2040s, as `--sim` runs them: at host speed the
    // link is the bottleneck and the tuned schedule rightly leaves nodes
    // beyond its bound without work.
    let model = host_tool::bench::price_pixels(&scene, protocol::NumberFormat::F32, host_tool::bench::RP2040_HZ)
        .unwrap()
        .model;
    let with = |schedule| {
        render_sim_with(
            &scene,
            ChainConfig {
                pixel_model: Some(model.clone()),
                ..sim(4)
            },
            &RenderSettings {
                schedule,
                ..RenderSettings::default()
            },
        )
    };
    let tuned = with(Schedule::default());
    let rgb888 = with(Schedule {
        encoding: protocol::PixelEncoding::Rgb888,
        ..Schedule::default()
    });
    let paper = with(Schedule::paper());
    assert_eq!(tuned.rgb, rgb888.rgb, "the default code is lossless");
    assert_eq!(
        tuned.rgb, paper.rgb,
        "the tuned schedule changes nothing in the picture"
    );
    // And it did tune: costly patches cut below the 16x16 it starts from,
    // where the paper's are all 8x8, and every node was given work.
    assert!(tuned.patches.iter().any(|p| p.w < 16) && tuned.patches.iter().any(|p| p.w == 16));
    assert!(paper.patches.iter().all(|p| p.w <= 8));
    assert_eq!(tuned.refused, 0);
    assert!(
        tuned.chain.iter().all(|n| !n.hard_float),
        "boards paced as RP2040s have no FPU"
    );
    for r in [&tuned, &paper] {
        assert_rendered_by_the_chain(r);
        assert!(r.stats.nodes.iter().all(|n| n.patches > 0), "{:?}", r.stats.nodes);
    }
}

#[test]
fn smaller_encodings_and_a_shrunk_tail_keep_the_picture() {
    use protocol::PixelEncoding::*;
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 48)));
    let run = |encoding, shrink_tail| {
        render_sim_with(
            &scene,
            sim(3),
            &RenderSettings {
                schedule: Schedule {
                    encoding,
                    shrink_tail,
                    ..Schedule::default()
                },
                ..RenderSettings::default()
            },
        )
    };
    let exact = run(Rgb888, false);
    // The default code, QOI over RGB888, is lossless and takes fewer bytes.
    let qoi = run(Qoi, false);
    assert_eq!(qoi.rgb, exact.rgb, "QOI loses nothing of RGB888");
    assert_eq!(Schedule::default().encoding, Qoi);
    let up_bytes = |r: &host_tool::Rendered| r.stats.links[0].bytes_up;
    // Both counts hold heartbeats and acknowledgements, as many as the
    // threads' wall time makes: QOI's is about half, and a CI run once
    // measured it one byte over half (5 413 of 10 825).
    assert!(
        up_bytes(&qoi) * 5 < up_bytes(&exact) * 3,
        "{} {}",
        up_bytes(&qoi),
        up_bytes(&exact)
    );
    let tail = run(Rgb888, true);
    assert_eq!(tail.rgb, exact.rgb, "smaller tail patches, same picture");
    assert!(tail.stats.patches > exact.stats.patches);
    // Addressed per-node credits, costliest first, costly patches cut: the same picture.
    let settings = RenderSettings {
        schedule: Schedule {
            credits: control::Credits::RoundTrip,
            order: Order::Costliest,
            split_costly: true,
            ..Schedule::default()
        },
        ..RenderSettings::default()
    };
    let addressed = render_sim_with(&scene, sim(3), &settings);
    assert_eq!(addressed.rgb, exact.rgb);
    assert_eq!(addressed.refused, 0, "every addressed request found its node");
    assert!(addressed.chain.iter().all(|n| n.slots as usize == protocol::MAX_SLOTS));
    let (flat, rle) = (run(Rgb565, false), run(Rgb565Rle, false));
    assert_eq!(flat.rgb, rle.rgb, "run-length coding loses nothing of RGB565");
    assert_ne!(flat.rgb, exact.rgb);
    // Within the 5:6:5 quantisation of the exact picture.
    assert!(flat.rgb.iter().zip(&exact.rgb).all(|(a, b)| a.abs_diff(*b) <= 8));
    let up = |r: &host_tool::Rendered| r.stats.links[0].bytes_up;
    assert!(
        up(&rle) < up(&flat) && up(&flat) < up(&exact),
        "{} {} {}",
        up(&rle),
        up(&flat),
        up(&exact)
    );
}

#[test]
fn eight_nodes_share_a_uniform_scene_evenly_and_never_starve() {
    // Balance and starvation are claims about time, so they are judged in
    // virtual time, where they are exact: the same firmware nodes, 1 Mbaud
    // links and routing costs, on RP2040-speed boards. (In threads they
    // would depend on how the host's cores are shared.)
    let scene = load_scene("uniform.toml", None);
    let s = VirtualSettings {
        nodes: 8,
        ..VirtualSettings::default()
    };
    assert_eq!(s.baud, 1_000_000);
    let cost = scene_cost(&scene, &s).unwrap();
    let v = run_virtual(&scene, &s, &cost).unwrap();
    assert_eq!(v.pixels, 128 * 128);
    let mean = v.pixels as f64 / 8.0;
    for node in 0..8u16 {
        let pixels: u64 = v
            .records
            .iter()
            .filter(|r| r.node == Some(node))
            .map(|r| r.pixels as u64)
            .sum();
        let off = (pixels as f64 - mean).abs() / mean;
        let idle = idle_share(&v.records, node);
        let busy = v.busy[node as usize];
        eprintln!(
            "node {node}: {pixels} pixels, {:.2}% off the mean, idle {:.3}%, busy {:.1}%",
            off * 100.0,
            idle * 100.0,
            busy * 100.0
        );
        // Within two 8x8 patches of an even share (of 32 patches each).
        assert!(
            (pixels as f64 - mean).abs() <= 2.0 * 64.0,
            "node {node} rendered {pixels} pixels, {:.0}% off the mean {mean}",
            off * 100.0
        );
        assert!(
            idle < 0.05,
            "node {node} sat idle {:.1}% of its span while patches remained",
            idle * 100.0
        );
        assert!(busy > 0.9, "node {node} busy only {:.1}% of the render", busy * 100.0);
    }

    // The same chain in threads, paced 40x slower than the host so that
    // eight boards are not held back by two cores. What holds whatever the
    // machine's load: the picture, every pixel counted once, and every node
    // given patches (the first credits reach each of them).
    let _serial = one_chain_at_a_time();
    let chain = board_sim::ChainConfig {
        slowdown: 40.0,
        ..sim(8)
    };
    let r = render_sim(&scene, chain, Order::Random);
    assert!(r.rgb == v.rgb, "the thread chain's picture differs from virtual time's");
    let st = &r.stats;
    assert_eq!(st.nodes.len(), 8);
    assert_eq!(st.nodes.iter().map(|n| n.pixels).sum::<u64>(), 128 * 128);
    for n in &st.nodes {
        assert!(n.patches > 0, "node {}: {n:?}", n.id);
    }
}

#[test]
fn over_capacity_scene_is_refused_before_anything_is_sent() {
    let _serial = one_chain_at_a_time();
    let mut text = std::fs::read_to_string(scene_path("whitted.toml")).unwrap();
    for i in 0..40 {
        text += &format!("\n[[sphere]]\ncenter = [{i}.0, 5.0, 9.0]\nradius = 0.2\nmaterial = \"mirror\"\n");
    }
    let scene = host_tool::scene::Scene::parse(std::path::Path::new("crowded.toml"), text).unwrap();
    let mut c = connect(&Target::Sim(sim(2))).unwrap();
    let err = run_render(&mut c, &scene, &RenderSettings::default(), |_, _, _| {})
        .err()
        .expect("refused");
    let msg = format!("{err:#}");
    assert!(
        msg.contains("42 spheres") && msg.contains("at most 32") && msg.contains("node 0"),
        "{msg}"
    );
    // Only the enumeration request went down the link.
    let mut frame = [0u8; protocol::MAX_FRAME];
    let t = c.timing;
    let enumerate = host_tool::control::enumeration(t, Schedule::default().slots);
    let enumerate = protocol::encode(&enumerate, protocol::Trailer::default(), &mut frame).unwrap();
    // Heartbeats and acknowledgements are all that may follow it: each a
    // frame of its own, all of one length.
    let mut hb = [0u8; 16];
    let hb = protocol::encode(&protocol::Message::Heartbeat, protocol::Trailer::default(), &mut hb).unwrap() as u64;
    let sent = c.conn.counts().bytes_tx - enumerate as u64;
    assert_eq!(sent % hb, 0, "{sent} bytes beyond the enumeration");
}

#[test]
fn stats_account_for_every_pixel_and_link() {
    let _serial = one_chain_at_a_time();
    let scene = load_scene("whitted.toml", Some((64, 64)));
    let r = render_sim(&scene, sim(3), Order::Random);
    let s = &r.stats;
    assert_eq!(s.nodes.iter().map(|n| n.pixels).sum::<u64>(), 64 * 64);
    assert_eq!(s.nodes.iter().map(|n| n.patches as usize).sum::<usize>(), s.patches);
    assert_eq!(s.links.len(), 3);
    assert_eq!((s.links[0].from.as_str(), s.links[0].to.as_str()), ("host", "node0"));
    // Every result crossed the host link upwards, framing and all.
    let results: u64 = r.records.iter().map(|x| x.frame_bytes as u64).sum();
    assert!(
        results > 64 * 64 / 4 && s.links[0].bytes_up >= results,
        "{results} {}",
        s.links[0].bytes_up
    );
    assert!(s.links.iter().all(|l| l.frames_dropped == 0));
    // Traffic thins out down the chain.
    assert!(s.links[0].bytes_up >= s.links[1].bytes_up && s.links[1].bytes_up >= s.links[2].bytes_up);
}
