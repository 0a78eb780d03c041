//! The render's bookkeeping under the answers a chain in trouble gives:
//! nodes that reboot and then fail, refusals, copies, results that make no
//! sense, and no node left at all.

use super::{patches, test_chain as chain, Balance, Credits, Order, Priced, Rect};
use crate::link::Incoming;
use protocol::{ErrorCode, Message, PixelEncoding, Pixels, UNCOUNTED};
use std::time::Duration;

const T: Duration = Duration::from_millis(10);

/// `n` unpriced 4×4 patches in a row.
fn row(n: u16) -> Vec<Priced> {
    (0..n)
        .map(|k| Priced {
            rect: Rect {
                x: k * 4,
                y: 0,
                w: 4,
                h: 4,
            },
            cycles: 0.0,
            bytes: 0.0,
            flat: false,
        })
        .collect()
}

fn balance(patches: u16, nodes: u16) -> Balance<'static> {
    let (w, h) = (patches * 4, 4);
    Balance::new(
        row(patches),
        w,
        h,
        &chain(nodes),
        (Credits::RoundTrip, f64::INFINITY),
        1_000_000,
        |_, _, _| {},
    )
}

/// The requests `send_patches` makes: (patch, node).
fn send(b: &mut Balance, at: Duration) -> Vec<(u32, u16)> {
    let mut sent = Vec::new();
    b.send_patches(1, at, &mut |m| {
        if let Message::Render(p) = m {
            sent.push((p.patch, p.to));
        }
        Ok(())
    })
    .unwrap();
    sent
}

fn error(node: u16, code: ErrorCode) -> Incoming {
    Incoming::Message(Message::Error { node, code })
}

fn result(patch: u32, node: u16, data: &[u8]) -> Incoming {
    Incoming::Message(Message::Pixels(Pixels {
        job: 1,
        patch,
        node,
        encoding: PixelEncoding::Rgb888,
        idle: 0,
        elapsed: 1,
        ticks: 1,
        data: heapless::Vec::from_slice(data).unwrap(),
    }))
}

#[test]
fn a_node_out_alone_that_then_fails_cuts_off_those_beyond() {
    for fails in [
        Incoming::Closed("gone".into()),
        Incoming::Message(Message::NodeLost {
            reporter: 1,
            node: 0,
            bypassed: false,
        }),
    ] {
        let mut b = balance(8, 3);
        send(&mut b, T);
        // Rebooted: out alone, the nodes beyond still reached through it.
        b.handle(error(0, ErrorCode::NoScene), 1, T).unwrap();
        assert_eq!(b.reachable(), [1, 2]);
        // Then gone for good: nobody is reached.
        assert!(b.handle(fails, 1, T).unwrap());
        assert_eq!((b.reachable(), b.capacity()), (vec![], 0));
    }
}

#[test]
fn an_uncounted_node_without_a_scene_is_the_hosts_neighbour() {
    let mut b = balance(8, 3);
    b.handle(error(0, ErrorCode::NoScene), 1, T).unwrap();
    // Node 0 reboots again before it was brought back: node 1 stays in.
    b.handle(error(UNCOUNTED, ErrorCode::NoScene), 1, T).unwrap();
    assert_eq!(b.reachable(), [1, 2]);
}

#[test]
fn a_node_that_refused_and_came_back_is_given_work_again() {
    let mut b = balance(40, 3);
    let first = send(&mut b, T);
    let (to1, _) = *first.iter().find(|&&(_, to)| to == 1).unwrap();
    b.handle(error(1, ErrorCode::NoRoom { patch: to1 }), 1, T).unwrap();
    // It reboots, and is counted and sent the scene again.
    b.handle(error(1, ErrorCode::NoScene), 1, T).unwrap();
    assert!(b.rejoin.next(T, Duration::from_secs(10)).is_some(), "no count");
    let info = chain(3);
    for m in [
        Message::NodeInfo(info[0].clone()),
        Message::NodeInfo(info[1].clone()),
        Message::NodeInfo(info[2].clone()),
        Message::EnumerateEnd { nodes: 3 },
        Message::SceneAck {
            node: 1,
            job: 1,
            checksum: 0,
        },
    ] {
        b.handle(Incoming::Message(m), 1, T).unwrap();
    }
    assert_eq!(b.reachable(), [0, 1, 2]);
    let later: usize = (2..20)
        .map(|k| send(&mut b, T * k).iter().filter(|&&(_, to)| to == 1).count())
        .sum();
    assert!(later > 0, "node 1 was given nothing after it came back");
}

#[test]
fn a_refused_copy_leaves_the_original_where_it_went() {
    // Three patches, two nodes with room for more: once nothing is pending,
    // an idle credit is given a copy of a patch another node holds.
    let mut b = balance(3, 2);
    let sent = send(&mut b, T);
    let twice = |p: u32| sent.iter().filter(|&&(q, _)| q == p).count() == 2;
    let Some(&(copy, original)) = sent.iter().find(|&&(p, _)| twice(p)) else {
        panic!("no copy sent: {sent:?}");
    };
    let &(_, at) = sent.iter().rev().find(|&&(p, _)| p == copy).unwrap();
    assert_ne!(original, at);
    let out = b.outstanding();
    b.handle(error(at, ErrorCode::NoRoom { patch: copy }), 1, T * 2)
        .unwrap();
    assert_eq!(b.outstanding(), out, "the original was taken back");
    // The original's result, and the others', complete the picture.
    for (p, to) in [(copy, original)]
        .into_iter()
        .chain(sent.iter().copied().filter(|&(p, _)| p != copy))
    {
        b.handle(result(p, to, &[0; 48]), 1, T * 3).unwrap();
    }
    assert!(b.finished());
}

#[test]
fn a_result_for_no_patch_or_that_does_not_decode_is_dropped_and_its_patch_stays_out() {
    let mut b = balance(4, 1);
    let first = send(&mut b, T);
    let out = b.outstanding();
    assert!(!b.handle(result(999, 0, &[0; 48]), 1, T).unwrap());
    // Three bytes short of a 4×4 patch's pixels.
    assert!(!b.handle(result(first[0].0, 0, &[0; 45]), 1, T).unwrap());
    assert_eq!((b.faults.bad_results, b.outstanding()), (2, out));
    assert!(b.rgb.iter().all(|&c| c == 0), "a bad result touched the picture");
    b.handle(result(first[0].0, 0, &[9; 48]), 1, T).unwrap();
    assert_eq!(b.outstanding(), out - 1);
}

#[test]
fn with_no_node_left_the_host_renders_as_the_nodes_would() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/whitted.toml");
    let mut scene = crate::scene::Scene::load(path.as_ref()).unwrap();
    scene.set_size(64, 48);
    for number in [protocol::NumberFormat::F32, protocol::NumberFormat::Fixed16] {
        let world = scene.world(number).unwrap();
        let list: Vec<Priced> = (patches(64, 48, 16, Order::Raster, 0).into_iter())
            .map(|rect| Priced {
                rect,
                cycles: 0.0,
                bytes: 0.0,
                flat: false,
            })
            .collect();
        let mut b = Balance::new(
            list,
            64,
            48,
            &chain(1),
            (Credits::RoundTrip, f64::INFINITY),
            1_000_000,
            |_, _, _| {},
        );
        b.lose(0, false, T);
        b.render_locally(&world, T).unwrap();
        let nodes = firmware::node::Scene::new(&world).unwrap();
        let want: Vec<u8> = (0..48)
            .flat_map(|y| (0..64).map(move |x| (x, y)))
            .flat_map(|(x, y)| nodes.pixel(x, y))
            .collect();
        assert!(b.finished() && b.rgb == want, "{number:?}");
    }
}
