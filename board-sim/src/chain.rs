//! A chain of simulated boards, each a thread running the firmware core.

use crate::uart::{Doorbell, HostReader, HostWriter, Uart};
use firmware::node::{Clock, Config, Node};
use firmware::Activity;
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
}

impl Default for ChainConfig {
    fn default() -> Self {
        ChainConfig { nodes: 1, baud: 1_000_000, buffered: true, neighbour_timeout: Duration::from_millis(50) }
    }
}

/// A running chain; dropping it stops every node thread.
pub struct Chain {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

/// Microseconds since the chain started: the sim boards' clock.
struct SimClock(Instant);

impl Clock for SimClock {
    fn now(&self) -> u64 {
        self.0.elapsed().as_micros() as u64
    }
}

pub const SIM_TICK_HZ: u32 = 1_000_000;

impl Chain {
    /// Starts `config.nodes` nodes and returns the host's end of node 0's upstream link.
    pub fn start(config: &ChainConfig, host_read_timeout: Duration) -> (Chain, HostReader, HostWriter) {
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let bells: Vec<Arc<Doorbell>> = (0..config.nodes).map(|_| Arc::new(Doorbell::default())).collect();
        let host_bell = Arc::new(Doorbell::default());
        let (host_end, mut upstream) = Uart::pair(config.baud, host_bell.clone(), bells[0].clone());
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
            threads.push(
                std::thread::Builder::new()
                    .name(format!("node{i}"))
                    .spawn(move || run_node(Node::new(node_config), up, down, SimClock(epoch), bell, stop))
                    .expect("spawn node thread"),
            );
        }
        let (r, w) = host_end.into_host(host_bell, host_read_timeout);
        (Chain { stop, threads }, r, w)
    }
}

fn run_node(mut node: Node, mut up: Uart, mut down: Uart, clock: SimClock, bell: Arc<Doorbell>, stop: Arc<AtomicBool>) {
    while !stop.load(Ordering::Relaxed) {
        if node.poll(&mut up, &mut down, &clock) == Activity::Idle {
            // Like WFI: sleep until a byte lands, with a tick for timers.
            let now = Instant::now();
            let next = [up.next_arrival(), down.next_arrival()].into_iter().flatten().min();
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
