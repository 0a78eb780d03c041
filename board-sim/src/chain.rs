//! A chain of simulated boards, each a thread running the firmware core.

use crate::uart::{Doorbell, HostReader, HostWriter, Uart};
use firmware::node::{Clock, Config, Node};
use firmware::Activity;
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct ChainConfig {
    pub nodes: usize,
    pub baud: u32,
    /// The throughput buffer (the paper's second patch per node).
    pub buffered: bool,
    pub neighbour_timeout: Duration,
    /// Each pixel takes this many times the CPU time it cost the host, so a
    /// sim board renders at the speed of a slower board and a chain of them
    /// is not held back by the host's few cores. 1 renders at host speed.
    pub slowdown: f64,
}

impl Default for ChainConfig {
    fn default() -> Self {
        ChainConfig { nodes: 1, baud: 1_000_000, buffered: true, neighbour_timeout: Duration::from_millis(50), slowdown: 1.0 }
    }
}

/// A running chain; dropping it stops every node thread.
pub struct Chain {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

/// Microseconds since the chain started: the sim boards' clock. It also
/// paces rendering by [`ChainConfig::slowdown`].
struct SimClock {
    epoch: Instant,
    slowdown: f64,
    /// The paced pixel is done at this instant.
    pixel_done_at: Cell<Instant>,
}

impl Clock for SimClock {
    fn now(&self) -> u64 {
        self.epoch.elapsed().as_micros() as u64
    }

    fn measure(&self, pixel: impl FnOnce() -> [u8; 3]) -> ([u8; 3], u64) {
        // Thread CPU time, not wall time, so that sharing the host's cores
        // with other nodes does not count as rendering.
        let cpu = thread_cpu_time();
        let rgb = pixel();
        let cost = thread_cpu_time().saturating_sub(cpu).mul_f64(self.slowdown);
        if self.slowdown > 1.0 {
            self.pixel_done_at.set(Instant::now() + cost.mul_f64(1.0 - 1.0 / self.slowdown));
        }
        (rgb, cost.as_micros() as u64)
    }

    fn render_ready(&self) -> bool {
        Instant::now() >= self.pixel_done_at.get()
    }
}

fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

pub const SIM_TICK_HZ: u32 = 1_000_000;

impl Chain {
    /// Starts `config.nodes` nodes and returns the host's end of node 0's upstream link.
    pub fn start(config: &ChainConfig, host_read_timeout: Duration) -> (Chain, HostReader, HostWriter) {
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let bells: Vec<Arc<Doorbell>> = (0..config.nodes).map(|_| Arc::new(Doorbell::default())).collect();
        let host_bell = Arc::new(Doorbell::default());
        // With no nodes the host's link leads nowhere, like an unplugged cable.
        let first_bell = bells.first().cloned().unwrap_or_default();
        let (host_end, mut upstream) = Uart::pair(config.baud, host_bell.clone(), first_bell);
        let mut threads = Vec::new();
        for i in 0..config.nodes {
            let (down, next_up) = if i + 1 < config.nodes {
                Uart::pair(config.baud, bells[i].clone(), bells[i + 1].clone())
            } else {
                (Uart::unconnected(), Uart::unconnected())
            };
            let up = std::mem::replace(&mut upstream, next_up);
            let node_config = Config {
                board: "board-sim",
                buffered: config.buffered,
                tick_hz: SIM_TICK_HZ,
                neighbour_timeout: config.neighbour_timeout.as_micros() as u64,
            };
            let bell = bells[i].clone();
            let stop = stop.clone();
            let clock = SimClock { epoch, slowdown: config.slowdown, pixel_done_at: Cell::new(epoch) };
            threads.push(
                std::thread::Builder::new()
                    .name(format!("node{i}"))
                    .spawn(move || run_node(Node::new(node_config), up, down, clock, bell, stop))
                    .expect("spawn node thread"),
            );
        }
        let (r, w) = host_end.into_host(host_bell, host_read_timeout);
        (Chain { stop, threads }, r, w)
    }
}

fn run_node(mut node: Node, mut up: Uart, mut down: Uart, clock: SimClock, bell: Arc<Doorbell>, stop: Arc<AtomicBool>) {
    while !stop.load(Ordering::Relaxed) {
        let activity = node.poll(&mut up, &mut down, &clock);
        let pacing = !clock.render_ready();
        if activity == Activity::Idle || pacing {
            // Like WFI: sleep until a byte lands or the paced pixel is done,
            // with a tick for timers.
            let now = Instant::now();
            let paced = pacing.then(|| clock.pixel_done_at.get());
            let next = [up.next_arrival(), down.next_arrival(), paced].into_iter().flatten().min();
            let wait = next.map_or(Duration::from_millis(1), |t| t.saturating_duration_since(now).min(Duration::from_millis(1)));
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
