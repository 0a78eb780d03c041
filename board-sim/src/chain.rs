//! A chain of simulated boards, each a thread running the firmware core,
//! with the faults a real chain suffers, on demand.

use crate::fault::{Fault, When};
use crate::uart::{Doorbell, HostReader, HostWriter, Uart, Wire};
use firmware::node::{Clock, Config, Node};
use firmware::Activity;
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct ChainConfig {
    pub nodes: usize,
    pub baud: u32,
    /// How long a node waits for the next one to answer enumeration.
    pub neighbour_timeout: Duration,
    /// Each pixel takes this many times the CPU time it cost the host, so a
    /// sim board renders at the speed of a slower board and a chain of them
    /// is not held back by the host's few cores. 1 renders at host speed.
    pub slowdown: f64,
    /// Instead of the host's CPU time, pace each pixel by this model of a
    /// board (cycles a pixel, at the clock rate given), as the virtual-time
    /// chain charges it: the two modes can then be compared. Such a board
    /// reports no FPU, as the RP2040 the model stands for has none.
    pub pixel_model: Option<crate::PixelModel>,
    /// Wire the paper's spare links: every node (and the host) also to the
    /// node after next, so a failed node can be bypassed.
    pub bypass: bool,
    pub faults: Vec<Fault>,
}

impl Default for ChainConfig {
    fn default() -> Self {
        ChainConfig {
            nodes: 1,
            baud: 1_000_000,
            neighbour_timeout: Duration::from_millis(50),
            slowdown: 1.0,
            pixel_model: None,
            bypass: false,
            faults: Vec::new(),
        }
    }
}

/// What the chain's owner can do to one node thread.
#[derive(Default)]
struct NodeControl {
    killed: AtomicBool,
    reboot: AtomicBool,
    stalled_until: Mutex<Option<Instant>>,
    /// Wires into this node: severed when it dies.
    inbound: Mutex<Vec<Arc<Wire>>>,
}

/// The host's ends: the link to node 0, and with bypass wiring the spare to node 1.
pub struct HostLinks {
    pub primary: (HostReader, HostWriter),
    pub spare: Option<(HostReader, HostWriter)>,
}

/// Both wires of a primary link (one each way), keyed by (upstream node,
/// downstream node).
type LinkWires = ((usize, usize), [Arc<Wire>; 2]);

/// A running chain; dropping it stops every node thread.
pub struct Chain {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    control: Vec<Arc<NodeControl>>,
    links: Vec<LinkWires>,
    all_wires: Vec<Arc<Wire>>,
    waiting: Mutex<Vec<Fault>>,
    fired: Arc<Mutex<Vec<(Fault, Instant)>>>,
}

/// Microseconds since the chain started: the sim boards' clock. It also
/// paces rendering by [`ChainConfig::slowdown`].
struct SimClock {
    epoch: Instant,
    slowdown: f64,
    pixel_model: Option<crate::PixelModel>,
    /// The paced pixel is done at this instant.
    pixel_done_at: Cell<Instant>,
    /// The node has had no patch since its last pixel.
    out_of_work: Cell<bool>,
}

impl Clock for SimClock {
    fn now(&self) -> u64 {
        self.epoch.elapsed().as_micros() as u64
    }

    fn measure(&self, (x, y): (u16, u16), pixel: impl FnOnce() -> [u8; 3]) -> ([u8; 3], u64) {
        if let Some(model) = &self.pixel_model {
            let cost = Duration::from_nanos(model.ns((model.cycles)(x, y)));
            // Keep to the schedule: a pixel that follows straight on from
            // the last starts when that one was due, however late the
            // thread woke, so wake-up latency does not add up. Only a
            // board that ran out of work starts afresh.
            let due = self.pixel_done_at.get();
            let start = if self.out_of_work.get() {
                Instant::now().max(due)
            } else {
                due.max(self.epoch)
            };
            self.out_of_work.set(false);
            self.pixel_done_at.set(start + cost);
            return (pixel(), cost.as_micros() as u64);
        }
        // Thread CPU time, not wall time, so that sharing the host's cores
        // with other nodes does not count as rendering.
        let cpu = thread_cpu_time();
        let rgb = pixel();
        let cost = thread_cpu_time().saturating_sub(cpu).mul_f64(self.slowdown);
        if self.slowdown > 1.0 {
            self.pixel_done_at
                .set(Instant::now() + cost.mul_f64(1.0 - 1.0 / self.slowdown));
        }
        (rgb, cost.as_micros() as u64)
    }

    fn render_ready(&self) -> bool {
        Instant::now() >= self.pixel_done_at.get()
    }

    /// The pixel is computed at once; routing runs while its pace passes.
    fn routes_mid_pixel(&self) -> bool {
        false
    }
}

fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

pub const SIM_TICK_HZ: u32 = 1_000_000;

/// One node's four links while the chain is being wired.
#[derive(Default)]
struct Wiring {
    up: Option<Uart>,
    down: Option<Uart>,
    up_spare: Option<Uart>,
    down_spare: Option<Uart>,
}

impl Chain {
    /// Starts `config.nodes` nodes and returns the host's ends.
    pub fn start(config: &ChainConfig, host_read_timeout: Duration) -> (Chain, HostLinks) {
        let n = config.nodes;
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let bells: Vec<Arc<Doorbell>> = (0..n).map(|_| Arc::new(Doorbell::default())).collect();
        let control: Vec<Arc<NodeControl>> = (0..n).map(|_| Arc::new(NodeControl::default())).collect();
        let mut wiring: Vec<Wiring> = (0..n).map(|_| Wiring::default()).collect();
        let mut links = Vec::new();
        let mut all_wires = Vec::new();
        let mut seed = 0;
        // With no nodes the host's link leads nowhere, like an unplugged cable.
        let bell = |i: usize| bells.get(i).cloned().unwrap_or_default();
        let mut host_link = |skip: usize| {
            let host_bell = Arc::new(Doorbell::default());
            seed += 1;
            let (host, node) = Uart::pair(config.baud, host_bell.clone(), bell(skip), seed);
            (host.into_host(host_bell, host_read_timeout), node)
        };
        let (primary, node0) = host_link(0);
        let spare_link = (config.bypass && n > 1).then(|| host_link(1));
        let record = |u: &Uart, to: usize, all: &mut Vec<Arc<Wire>>| {
            let (rx, tx) = u.wires();
            if let Some(tx) = tx {
                control[to].inbound.lock().unwrap().push(tx.clone());
                all.push(tx);
            }
            rx
        };
        if let Some(w) = wiring.first_mut() {
            record(&node0, 0, &mut all_wires);
            w.up = Some(node0);
        }
        let spare = spare_link.map(|(host, node1)| {
            record(&node1, 1, &mut all_wires);
            wiring[1].up_spare = Some(node1);
            host
        });
        for i in 0..n {
            for (skip, spare) in [(1, false), (2, true)] {
                let j = i + skip;
                if j >= n || (spare && !config.bypass) {
                    continue;
                }
                seed += 1;
                let (mine, theirs) = Uart::pair(config.baud, bells[i].clone(), bells[j].clone(), seed);
                let into_j = record(&mine, j, &mut all_wires);
                let into_i = record(&theirs, i, &mut all_wires);
                if !spare {
                    if let (Some(a), Some(b)) = (into_i, into_j) {
                        links.push(((i, j), [a, b]));
                    }
                    wiring[i].down = Some(mine);
                    wiring[j].up = Some(theirs);
                } else {
                    wiring[i].down_spare = Some(mine);
                    wiring[j].up_spare = Some(theirs);
                }
            }
        }
        let mut threads = Vec::new();
        for (i, w) in wiring.into_iter().enumerate() {
            let node_config = Config {
                board: "board-sim",
                tick_hz: SIM_TICK_HZ,
                // A board paced as a chip without an FPU (the RP2040) says
                // so, so that --number auto picks what that chip would.
                hard_float: config.pixel_model.is_none(),
                neighbour_timeout: config.neighbour_timeout.as_micros() as u64,
            };
            let clock = SimClock {
                epoch,
                slowdown: config.slowdown,
                pixel_model: config.pixel_model.clone(),
                pixel_done_at: Cell::new(epoch),
                out_of_work: Cell::new(true),
            };
            let (bell, stop, ctl) = (bells[i].clone(), stop.clone(), control[i].clone());
            let links = [w.up, w.down, w.up_spare, w.down_spare].map(|l| l.unwrap_or_else(Uart::unconnected));
            threads.push(
                std::thread::Builder::new()
                    .name(format!("node{i}"))
                    .spawn(move || run_node(node_config, links, clock, bell, stop, ctl))
                    .expect("spawn node thread"),
            );
        }
        let chain = Chain {
            stop,
            threads,
            control,
            links,
            all_wires,
            waiting: Mutex::new(Vec::new()),
            fired: Arc::new(Mutex::new(Vec::new())),
        };
        for f in &config.faults {
            chain.schedule(*f);
        }
        (chain, HostLinks { primary, spare })
    }

    fn schedule(&self, f: Fault) {
        match f {
            Fault::Noise { .. } => self.strike(f),
            _ => self.waiting.lock().unwrap().push(f),
        }
    }

    /// Starts the clock of time-triggered faults: call when the render begins.
    pub fn arm(self: &Arc<Self>) {
        let timed: Vec<(f64, Fault)> = self
            .waiting
            .lock()
            .unwrap()
            .iter()
            .filter_map(|f| match f {
                Fault::Kill {
                    at: When::Seconds(s), ..
                }
                | Fault::Cut {
                    at: When::Seconds(s), ..
                }
                | Fault::Stall {
                    at: When::Seconds(s), ..
                }
                | Fault::Reboot {
                    at: When::Seconds(s), ..
                }
                | Fault::Burst {
                    at: When::Seconds(s), ..
                } => Some((*s, *f)),
                _ => None,
            })
            .collect();
        let start = Instant::now();
        for (secs, f) in timed {
            let me = Arc::downgrade(self);
            std::thread::spawn(move || {
                std::thread::sleep((start + Duration::from_secs_f64(secs)).saturating_duration_since(Instant::now()));
                if let Some(chain) = me.upgrade() {
                    chain.fire(f);
                }
            });
        }
    }

    /// Tells the chain what share of the patches has come back, for
    /// share-triggered faults.
    pub fn progress(&self, share: f64) {
        let due: Vec<Fault> = self
            .waiting
            .lock()
            .unwrap()
            .iter()
            .filter(|f| {
                matches!(f, Fault::Kill { at: When::Share(s), .. } | Fault::Cut { at: When::Share(s), .. } | Fault::Stall { at: When::Share(s), .. } | Fault::Reboot { at: When::Share(s), .. } | Fault::Burst { at: When::Share(s), .. } if share >= *s)
            })
            .copied()
            .collect();
        for f in due {
            self.fire(f);
        }
    }

    fn fire(&self, f: Fault) {
        let mut waiting = self.waiting.lock().unwrap();
        let Some(at) = waiting.iter().position(|w| *w == f) else {
            return;
        };
        waiting.remove(at);
        drop(waiting);
        self.strike(f);
    }

    /// Both directions of the link between nodes `a` and `b`.
    fn wires_between(&self, a: usize, b: usize) -> impl Iterator<Item = &Arc<Wire>> {
        self.links
            .iter()
            .filter(move |((x, y), _)| (*x, *y) == (a, b))
            .flat_map(|(_, wires)| wires.iter())
    }

    fn strike(&self, f: Fault) {
        match f {
            Fault::Kill { node, .. } => {
                if let Some(c) = self.control.get(node) {
                    c.killed.store(true, Ordering::Relaxed);
                    // A dead board's UARTs take bytes and do nothing with them.
                    for w in c.inbound.lock().unwrap().iter() {
                        w.faults.severed.store(true, Ordering::Relaxed);
                    }
                }
            }
            Fault::Cut { a, b, .. } => {
                for w in self.wires_between(a, b) {
                    w.faults.severed.store(true, Ordering::Relaxed);
                }
            }
            Fault::Burst { a, b, secs, .. } => {
                let wires: Vec<Arc<Wire>> = self.wires_between(a, b).cloned().collect();
                let before: Vec<u64> = wires.iter().map(|w| w.faults.noise.load(Ordering::Relaxed)).collect();
                for w in &wires {
                    w.faults.noise.store(crate::BURST_NOISE.to_bits(), Ordering::Relaxed);
                }
                std::thread::spawn(move || {
                    std::thread::sleep(Duration::from_secs_f64(secs));
                    for (w, p) in wires.iter().zip(before) {
                        w.faults.noise.store(p, Ordering::Relaxed);
                    }
                });
            }
            Fault::Noise { p } => {
                for w in &self.all_wires {
                    w.faults.noise.store(p.to_bits(), Ordering::Relaxed);
                }
            }
            Fault::Reboot { node, .. } => {
                if let Some(c) = self.control.get(node) {
                    c.reboot.store(true, Ordering::Relaxed);
                }
            }
            Fault::Stall { node, secs, .. } => {
                if let Some(c) = self.control.get(node) {
                    *c.stalled_until.lock().unwrap() = Some(Instant::now() + Duration::from_secs_f64(secs));
                }
            }
        }
        self.fired.lock().unwrap().push((f, Instant::now()));
    }

    /// The faults that have struck, and when.
    pub fn fired(&self) -> Vec<(Fault, Instant)> {
        self.fired.lock().unwrap().clone()
    }
}

fn run_node(
    config: Config,
    links: [Uart; 4],
    clock: SimClock,
    bell: Arc<Doorbell>,
    stop: Arc<AtomicBool>,
    ctl: Arc<NodeControl>,
) {
    let [mut up, mut down, mut up2, mut down2] = links;
    let mut node = Node::new(config.clone());
    while !stop.load(Ordering::Relaxed) && !ctl.killed.load(Ordering::Relaxed) {
        if ctl.reboot.swap(false, Ordering::Relaxed) {
            node = Node::new(config.clone());
            for link in [&up, &down, &up2, &down2] {
                if let (_, Some(tx)) = link.wires() {
                    tx.sender_reset();
                }
            }
        }
        let stalled = *ctl.stalled_until.lock().unwrap();
        if let Some(until) = stalled.filter(|u| *u > Instant::now()) {
            std::thread::sleep(
                until
                    .saturating_duration_since(Instant::now())
                    .min(Duration::from_millis(5)),
            );
            continue;
        }
        let activity = node.poll_spares(&mut up, &mut down, &mut up2, &mut down2, &clock);
        if !node.rendering() {
            clock.out_of_work.set(true);
        }
        let pacing = !clock.render_ready();
        if activity == Activity::Idle || pacing {
            // Like WFI, with a tick for timers: until a byte lands or the
            // paced pixel is done. It routes during a paced pixel, as the
            // firmware routes between a pixel's rays.
            let now = Instant::now();
            let paced = pacing.then(|| clock.pixel_done_at.get());
            let next = [
                up.next_arrival(),
                down.next_arrival(),
                up2.next_arrival(),
                down2.next_arrival(),
                paced,
            ]
            .into_iter()
            .flatten()
            .min();
            let wait = next.map_or(Duration::from_millis(1), |t| {
                t.saturating_duration_since(now).min(Duration::from_millis(1))
            });
            bell.wait(wait.max(Duration::from_micros(5)));
        }
    }
}

impl Drop for Chain {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_specs_parse() {
        assert_eq!(
            "kill:3@1.5".parse(),
            Ok(Fault::Kill {
                node: 3,
                at: When::Seconds(1.5)
            })
        );
        assert_eq!(
            "kill:0@40%".parse(),
            Ok(Fault::Kill {
                node: 0,
                at: When::Share(0.4)
            })
        );
        assert_eq!(
            "cut:2-1@10%".parse(),
            Ok(Fault::Cut {
                a: 1,
                b: 2,
                at: When::Share(0.1)
            })
        );
        assert_eq!("noise:1e-4".parse(), Ok(Fault::Noise { p: 1e-4 }));
        assert_eq!(
            "stall:2@0.5+0.1".parse(),
            Ok(Fault::Stall {
                node: 2,
                at: When::Seconds(0.5),
                secs: 0.1
            })
        );
        assert_eq!(
            "reboot:1@20%".parse(),
            Ok(Fault::Reboot {
                node: 1,
                at: When::Share(0.2)
            })
        );
        for bad in [
            "kill:3",
            "kill:x@1",
            "cut:1-3@1",
            "noise:2",
            "stall:1@1",
            "zap:1@1",
            "kill:1@150%",
        ] {
            assert!(bad.parse::<Fault>().is_err(), "{bad}");
        }
    }
}
