//! The host's end of the chain: any byte stream (serial port, board-sim,
//! QEMU socket), with a reader thread that turns bytes into messages.

use protocol::{encode, Decoder, DropReason, Event, Message, MAX_FRAME};
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the reader thread hands over.
#[derive(Debug)]
pub enum Incoming {
    Message(Message),
    /// A node answered enumeration in a protocol version we do not speak.
    ForeignNode { id: u16, protocol: u16 },
    /// The port closed or failed.
    Closed(String),
}

#[derive(Default, Debug)]
pub struct HostCounters {
    pub bytes_tx: AtomicU64,
    pub bytes_rx: AtomicU64,
    pub frames_dropped: AtomicU64,
}

/// A connection to node 0.
pub struct Connection {
    writer: Box<dyn Write + Send>,
    rx: Receiver<Incoming>,
    pub counters: Arc<HostCounters>,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
    /// Keeps whatever owns the other end alive (a sim chain, QEMU processes).
    _backing: Box<dyn Send>,
}

impl Connection {
    /// `reader` should time out now and then so the thread can notice a stop.
    pub fn new(reader: Box<dyn Read + Send>, writer: Box<dyn Write + Send>, backing: Box<dyn Send>) -> Connection {
        let (tx, rx) = mpsc::channel();
        let counters = Arc::new(HostCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (counters.clone(), stop.clone());
        let reader = std::thread::Builder::new()
            .name("port-reader".into())
            .spawn(move || read_loop(reader, tx, c, s))
            .expect("spawn port reader");
        Connection { writer, rx, counters, stop, reader: Some(reader), _backing: backing }
    }

    pub fn send(&mut self, msg: &Message) -> anyhow::Result<()> {
        let mut frame = [0u8; MAX_FRAME];
        let n = encode(msg, &mut frame).map_err(|e| anyhow::anyhow!("cannot encode {msg:?}: {e:?}"))?;
        self.writer.write_all(&frame[..n]).map_err(|e| anyhow::anyhow!("writing to the chain: {e}"))?;
        self.writer.flush()?;
        self.counters.bytes_tx.fetch_add(n as u64, Ordering::Relaxed);
        Ok(())
    }

    /// The next incoming item, or `None` if nothing came before `deadline`.
    pub fn recv_until(&self, deadline: Instant) -> Option<Incoming> {
        let wait = deadline.saturating_duration_since(Instant::now());
        match self.rx.recv_timeout(wait) {
            Ok(m) => Some(m),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(Incoming::Closed("port reader ended".into())),
        }
    }

    /// Drops anything already received (stale replies from an earlier phase).
    pub fn drain(&self) {
        while self.rx.try_recv().is_ok() {}
    }
}

impl Drop for Connection {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}

fn read_loop(mut port: Box<dyn Read + Send>, tx: mpsc::Sender<Incoming>, counters: Arc<HostCounters>, stop: Arc<AtomicBool>) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        let n = match port.read(&mut buf) {
            Ok(0) => {
                let _ = tx.send(Incoming::Closed("the port closed".into()));
                return;
            }
            Ok(n) => n,
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted) => continue,
            Err(e) => {
                let _ = tx.send(Incoming::Closed(format!("reading the port: {e}")));
                return;
            }
        };
        counters.bytes_rx.fetch_add(n as u64, Ordering::Relaxed);
        for &b in &buf[..n] {
            let item = match decoder.push(b) {
                Some(Event::Message(m)) => Incoming::Message(m),
                Some(Event::Dropped { reason: DropReason::Undecodable, payload }) => {
                    counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    match foreign_node_info(payload) {
                        Some((id, protocol)) => Incoming::ForeignNode { id, protocol },
                        None => continue,
                    }
                }
                Some(Event::Dropped { .. }) => {
                    counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                None => continue,
            };
            if tx.send(item).is_err() {
                return;
            }
        }
    }
}

/// Reads the version-stable prefix of a `NodeInfo` (variant 1, then the
/// protocol version and the id) from a payload the current format rejects.
fn foreign_node_info(payload: &[u8]) -> Option<(u16, u16)> {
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
