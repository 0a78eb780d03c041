use host_tool::bench::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut scene = host_tool::scene::Scene::load(std::path::Path::new(&args[1])).unwrap();
    let n: usize = args[2].parse().unwrap();
    let slots: u8 = args[3].parse().unwrap();
    let patch: u8 = args[4].parse().unwrap();
    if args.len() > 5 { scene.set_size(args[5].parse().unwrap(), args[6].parse().unwrap()); }
    let s = VirtualSettings { nodes: n, slots, patch, order: host_tool::control::Order::Costliest, credits: host_tool::control::Credits::RoundTrip { baud: 1_000_000 }, ..VirtualSettings::default() };
    let cost = scene_cost(&scene, &s).unwrap();
    let r = run_virtual(&scene, &s, &cost).unwrap();
    println!("virtual {:.3} s deciles {:.2?}", r.virtual_s, r.deciles_s);
    for (i, b) in r.busy.iter().enumerate() { print!("{i}:{b:.2} "); }
    println!();
    let hz = 133e6;
    for node in [0u16, 1, 16, 32, 48, 63] {
        let mut recs: Vec<_> = r.records.iter().filter(|p| p.node == Some(node)).collect();
        recs.sort_by_key(|p| p.start);
        let gaps: f64 = recs.windows(2).map(|w| w[1].start.saturating_sub(w[0].start + w[0].elapsed as u64) as f64 / hz).sum();
        let first = recs.first().map_or(0.0, |p| p.start as f64 / hz);
        let last = recs.last().map_or(0.0, |p| (p.start + p.elapsed as u64) as f64 / hz);
        let waits: f64 = recs.iter().map(|p| (p.elapsed - p.ticks) as f64 / hz).sum();
        println!("node {node}: {} patches, first at {first:.3}, gaps {gaps:.3}, within-patch waits {waits:.3}, last end {last:.3}", recs.len());
    }
    let world = scene.world(s.number).unwrap();
    let w = host_tool::cost::CostModel::calibrated().unwrap().pixel_instructions(&world).unwrap();
    let list = host_tool::control::patches(world.width, world.height, patch, host_tool::control::Order::Raster, 1);
    let mut costs: Vec<f64> = list.iter().map(|&(x, y, pw, ph)| { let mut c = 0u64; for yy in y..y+ph as u16 { for xx in x..x+pw as u16 { c += w[yy as usize * world.width as usize + xx as usize]; } } c as f64 / 133e6 }).collect();
    costs.sort_by(f64::total_cmp);
    println!("patch s: min {:.3} median {:.3} max {:.3} total {:.1}", costs[0], costs[costs.len()/2], costs[costs.len()-1], costs.iter().sum::<f64>());
}
#[allow(dead_code)]
fn unused() {}
