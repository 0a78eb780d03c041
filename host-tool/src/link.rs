//! The host's end of the chain: any byte stream (serial port, board-sim,
//! QEMU socket), with a reader thread per port that turns bytes into
//! messages, a writer thread per port that sends what the link layer has
//! ready (messages, acknowledgements, repeats, heartbeats on a quiet port),
//! and a record of when each port was last heard. With bypass wiring the
//! host has a spare port to node 1.

use crate::transport::{LinkCounts, Transport};
use protocol::{DropReason, Heard, HostEnd, Message};
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the reader threads hand over.
// Moved once per frame; boxing the message would cost an allocation a frame
// and a deref in every match on it.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Incoming {
    Message(Message),
    /// A node answered enumeration in a protocol version we do not speak.
    ForeignNode {
        id: u16,
        protocol: u16,
    },
    /// A port closed or failed.
    Closed(String),
}

#[derive(Default, Debug)]
pub struct HostCounters {
    pub bytes_tx: AtomicU64,
    pub bytes_rx: AtomicU64,
    pub frames_dropped: AtomicU64,
    pub frames_rx: AtomicU64,
    pub nonzero_rx: AtomicU64,
}

/// A byte stream to a node, split for the reader thread and the senders.
pub type Halves = (Box<dyn Read + Send>, Box<dyn Write + Send>);

const NEVER: u64 = u64::MAX;

struct Port {
    /// The link layer, shared by the reader (acknowledgements in) and the
    /// writer (frames out); `ready` wakes the writer.
    end: Mutex<HostEnd>,
    ready: Condvar,
    counters: HostCounters,
    /// Milliseconds since the connection's epoch.
    heard_ms: AtomicU64,
    sent_ms: AtomicU64,
}

impl Port {
    fn end(&self) -> MutexGuard<'_, HostEnd> {
        self.end.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn send(&self, msg: &Message) {
        self.end().send(msg);
        self.ready.notify_one();
    }
}

/// Heartbeat period in ms ([`crate::transport::FIRST_HEARTBEAT`] before
/// [`Transport::keep_alive`]).
type Period = Arc<AtomicU64>;

/// A connection to node 0 (and, with bypass wiring, to node 1).
pub struct Connection {
    ports: Vec<Arc<Port>>,
    active: usize,
    rx: Receiver<Incoming>,
    epoch: Instant,
    stop: Arc<AtomicBool>,
    heartbeat_ms: Period,
    threads: Vec<JoinHandle<()>>,
    /// Keeps whatever owns the other end alive (a sim chain, QEMU processes).
    _backing: Box<dyn Send>,
}

impl Connection {
    /// `reader`s should time out now and then so their threads can notice a stop.
    pub fn new(primary: Halves, spare: Option<Halves>, backing: Box<dyn Send>) -> Connection {
        let (tx, rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let heartbeat_ms = Period::new(AtomicU64::new(crate::transport::FIRST_HEARTBEAT.as_millis() as u64));
        let mut ports = Vec::new();
        let mut threads = Vec::new();
        for (i, (reader, writer)) in std::iter::once(primary).chain(spare).enumerate() {
            let port = Arc::new(Port {
                end: Mutex::new(HostEnd::default()),
                ready: Condvar::new(),
                counters: HostCounters::default(),
                heard_ms: AtomicU64::new(NEVER),
                sent_ms: AtomicU64::new(0),
            });
            let (p, t, s) = (port.clone(), tx.clone(), stop.clone());
            threads.push(
                std::thread::Builder::new()
                    .name(format!("port{i}-reader"))
                    .spawn(move || read_loop(reader, t, p, s, epoch))
                    .expect("spawn port reader"),
            );
            let (p, t, s, h) = (port.clone(), tx.clone(), stop.clone(), heartbeat_ms.clone());
            threads.push(
                std::thread::Builder::new()
                    .name(format!("port{i}-writer"))
                    .spawn(move || write_loop(writer, t, p, s, h, epoch))
                    .expect("spawn port writer"),
            );
            ports.push(port);
        }
        Connection {
            ports,
            active: 0,
            rx,
            epoch,
            stop,
            heartbeat_ms,
            threads,
            _backing: backing,
        }
    }

    /// When this connection's clock started: its times count from here.
    pub fn epoch(&self) -> Instant {
        self.epoch
    }

    fn silence_of(&self, port: usize) -> Duration {
        let now = self.epoch.elapsed().as_millis() as u64;
        let heard = self.ports[port].heard_ms.load(Ordering::Relaxed);
        Duration::from_millis(now.saturating_sub(if heard == NEVER { 0 } else { heard }))
    }
}

impl Transport for Connection {
    /// Each port's writer sends the heartbeats (node 1 on the spare too).
    fn keep_alive(&mut self, period: Duration) {
        self.heartbeat_ms
            .store(period.as_millis().max(1) as u64, Ordering::Relaxed);
        for p in &self.ports {
            p.ready.notify_one();
        }
    }

    fn send(&mut self, msg: &Message) -> anyhow::Result<()> {
        self.ports[self.active].send(msg);
        Ok(())
    }

    fn recv_until(&mut self, deadline: Duration) -> Option<Incoming> {
        let wait = (self.epoch + deadline).saturating_duration_since(Instant::now());
        match self.rx.recv_timeout(wait) {
            Ok(m) => Some(m),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(Incoming::Closed("port reader ended".into())),
        }
    }

    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }

    fn drain(&mut self) {
        while self.rx.try_recv().is_ok() {}
    }

    /// Since connecting, if never heard.
    fn silence(&self) -> Duration {
        self.silence_of(self.active)
    }

    fn switch_to_spare(&mut self, timeout: Duration) -> bool {
        let spare = self.active + 1;
        let heard = self
            .ports
            .get(spare)
            .is_some_and(|p| p.heard_ms.load(Ordering::Relaxed) != NEVER);
        if heard && self.silence_of(spare) <= timeout {
            self.active = spare;
            return true;
        }
        false
    }

    fn on_spare(&self) -> bool {
        self.active > 0
    }

    /// Of the link to node 0.
    fn counts(&self) -> LinkCounts {
        let c = &self.ports[0].counters;
        LinkCounts {
            bytes_tx: c.bytes_tx.load(Ordering::Relaxed),
            bytes_rx: c.bytes_rx.load(Ordering::Relaxed),
            frames_dropped: c.frames_dropped.load(Ordering::Relaxed),
            frames_rx: c.frames_rx.load(Ordering::Relaxed),
            nonzero_rx: c.nonzero_rx.load(Ordering::Relaxed),
        }
    }

    fn frames_dropped(&self) -> u64 {
        self.ports
            .iter()
            .map(|p| p.counters.frames_dropped.load(Ordering::Relaxed))
            .sum()
    }
}

impl Drop for Connection {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for p in &self.ports {
            p.ready.notify_one();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn read_loop(
    mut port: Box<dyn Read + Send>,
    tx: mpsc::Sender<Incoming>,
    shared: Arc<Port>,
    stop: Arc<AtomicBool>,
    epoch: Instant,
) {
    let mut buf = [0u8; 4096];
    let counters = &shared.counters;
    while !stop.load(Ordering::Relaxed) {
        let n = match port.read(&mut buf) {
            Ok(0) => {
                let _ = tx.send(Incoming::Closed("the port closed".into()));
                return;
            }
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                ) =>
            {
                continue
            }
            Err(e) => {
                let _ = tx.send(Incoming::Closed(format!("reading the port: {e}")));
                return;
            }
        };
        counters.bytes_rx.fetch_add(n as u64, Ordering::Relaxed);
        let mut end = shared.end();
        for &b in &buf[..n] {
            if b != 0 {
                counters.nonzero_rx.fetch_add(1, Ordering::Relaxed);
            }
            let item = match end.push(b) {
                Some(Heard::Message(m)) => {
                    counters.frames_rx.fetch_add(1, Ordering::Relaxed);
                    shared
                        .heard_ms
                        .store(epoch.elapsed().as_millis() as u64, Ordering::Relaxed);
                    Incoming::Message(m)
                }
                Some(Heard::Link) => {
                    counters.frames_rx.fetch_add(1, Ordering::Relaxed);
                    shared
                        .heard_ms
                        .store(epoch.elapsed().as_millis() as u64, Ordering::Relaxed);
                    continue;
                }
                Some(Heard::Dropped {
                    reason: DropReason::Undecodable,
                    payload,
                }) => {
                    counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    match foreign_node_info(payload) {
                        Some((id, protocol)) => Incoming::ForeignNode { id, protocol },
                        None => continue,
                    }
                }
                Some(Heard::Dropped { .. }) => {
                    counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                None => continue,
            };
            if tx.send(item).is_err() {
                return;
            }
        }
        drop(end);
        // Acknowledgements and repeats to send.
        shared.ready.notify_one();
    }
}

/// Sends whatever the port's link layer has ready, and a heartbeat when the
/// port has been quiet for the period.
fn write_loop(
    mut port: Box<dyn Write + Send>,
    tx: Sender<Incoming>,
    shared: Arc<Port>,
    stop: Arc<AtomicBool>,
    heartbeat_ms: Period,
    epoch: Instant,
) {
    let mut bytes = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let mut end = shared.end();
        bytes.clear();
        end.output(&mut bytes);
        if bytes.is_empty() {
            let now = epoch.elapsed().as_millis() as u64;
            let period = heartbeat_ms.load(Ordering::Relaxed);
            let quiet = now.saturating_sub(shared.sent_ms.load(Ordering::Relaxed));
            if quiet >= period {
                end.send(&Message::Heartbeat);
                continue;
            }
            let _ = shared
                .ready
                .wait_timeout(end, Duration::from_millis((period - quiet).max(1)));
            continue;
        }
        drop(end);
        if let Err(e) = port.write_all(&bytes).and_then(|()| port.flush()) {
            let _ = tx.send(Incoming::Closed(format!("writing to the chain: {e}")));
            return;
        }
        shared
            .counters
            .bytes_tx
            .fetch_add(bytes.len() as u64, Ordering::Relaxed);
        shared
            .sent_ms
            .store(epoch.elapsed().as_millis() as u64, Ordering::Relaxed);
    }
}

/// Reads the version-stable prefix of a `NodeInfo` (variant 1, then the
/// protocol version and the id) from a payload the current format rejects.
pub(crate) fn foreign_node_info(payload: &[u8]) -> Option<(u16, u16)> {
    let (variant, rest) = postcard::take_from_bytes::<u32>(payload).ok()?;
    if variant != 1 {
        return None;
    }
    let (protocol, rest) = postcard::take_from_bytes::<u16>(rest).ok()?;
    let (id, _) = postcard::take_from_bytes::<u16>(rest).ok()?;
    (protocol != protocol::PROTOCOL_VERSION).then_some((id, protocol))
}

/// How long the host waits for a port read before checking for a stop.
pub const READ_POLL: Duration = Duration::from_millis(50);
