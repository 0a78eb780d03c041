//! Helpers shared by the system tests.

use board_sim::ChainConfig;
pub use host_tool::control::{Order, Schedule};
use host_tool::scene::Scene;
use host_tool::{connect, run_render, RenderSettings, Rendered, Target};
use std::path::{Path, PathBuf};

/// Held by every test that runs a chain, so chains in one test binary do
/// not compete for the host's cores: load balance is judged on its own.
pub fn one_chain_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A bundled scene, by name.
pub fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes").join(name)
}

pub fn load_scene(name: &str, size: Option<(u16, u16)>) -> Scene {
    let mut s = Scene::load(&scene_path(name)).expect("bundled scene parses");
    if let Some((w, h)) = size {
        s.set_size(w, h);
    }
    s
}

/// A simulated chain of `nodes` boards. Enumeration ends at the node whose
/// downstream neighbour stays silent for `neighbour_timeout`, in wall time:
/// the default 50 ms counted a 6-node chain as 3 about once in a hundred
/// renders on a loaded two-core machine. It must also end well within the
/// link timeout (the sim's 250 ms): a count alone is not kept alive (as in
/// `raychain scan`), and node 0 takes a host silent that long for lost and
/// drops the count's end. Half of it leaves both margins equal.
pub fn sim(nodes: usize) -> ChainConfig {
    ChainConfig {
        nodes,
        neighbour_timeout: std::time::Duration::from_millis(125),
        ..ChainConfig::default()
    }
}

/// Renders `scene` on a simulated chain.
pub fn render_sim(scene: &Scene, chain: ChainConfig, order: Order) -> Rendered {
    render_sim_with(
        scene,
        chain,
        &RenderSettings {
            schedule: Schedule {
                order,
                ..Schedule::default()
            },
            ..RenderSettings::default()
        },
    )
}

pub fn render_sim_with(scene: &Scene, chain: ChainConfig, settings: &RenderSettings) -> Rendered {
    let mut c = connect(&Target::Sim(chain)).expect("sim chain starts");
    run_render(&mut c, scene, settings, |_, _, _| {}).expect("render completes")
}

/// The PNG bytes the CLI would write for this render.
pub fn png_bytes(r: &Rendered) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.png");
    host_tool::output::write_png(&path, r.width, r.height, &r.rgb).unwrap();
    std::fs::read(path).unwrap()
}

/// Results node `node` returned after `t` (since the render started): how
/// the fault tests show a node kept working once another was found dead.
pub fn results_after(r: &Rendered, node: u16, t: std::time::Duration) -> usize {
    r.records
        .iter()
        .filter(|p| p.node == Some(node) && p.received > t)
        .count()
}

/// Share of node `node`'s own span (first patch start to last result) in
/// which it had no patch to work on, from the patch records alone: the
/// figure the render table prints as `idle`. It is computed as
/// `figures` in host-tool/src/lib.rs computes `NodeFigures::idle` (the other
/// copy), which a virtual run does not produce.
pub fn idle_share(records: &[host_tool::control::PatchRecord], node: u16) -> f64 {
    let recs: Vec<_> = records.iter().filter(|r| r.node == Some(node)).collect();
    let gaps: u64 = recs.iter().skip(1).map(|r| r.idle as u64).sum();
    let span = recs.iter().map(|r| r.elapsed as u64).sum::<u64>() + gaps;
    if span > 0 {
        (gaps as f64 / span as f64).min(1.0)
    } else {
        0.0
    }
}

/// Asserts that the chain rendered the picture, not the host. With no node
/// left the host renders the rest itself, with the nodes' own code (the
/// paper's control transputer calculates too), so without this a picture
/// that matches proves nothing of a chain that failed at its first pixel.
/// (Not that every node rendered: at host speed the first nodes may take
/// every patch before a request reaches the others.)
pub fn assert_rendered_by_the_chain(r: &Rendered) {
    let f = &r.stats.faults;
    assert_eq!(f.rendered_by_host, 0, "the host rendered patches itself: {f:?}");
    assert!(
        !r.records.is_empty() && r.records.iter().all(|p| p.node.is_some()),
        "{f:?}"
    );
}
