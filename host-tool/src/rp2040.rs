//! A chain of emulated Raspberry Pi Picos: the real `firmware/boards/rp2040`
//! image on rp2040js, stepped in lockstep by `tools/rp2040-chain` (Node).
//!
//! The host talks to it through a pipe in records (tools/rp2040-chain/README.md):
//! `S` bytes for board 0's UART0, `T` for the host's spare port (board 1's
//! up spare link, with bypass wiring), `R` run until a time (or until a
//! frame reaches the host), `K` cut a board's power. Every byte on every link
//! takes its 10 bit times in emulated time, so the host's clock here is the
//! chain's: enumeration, heartbeats, timeouts and the render all run in
//! emulated time, and the same input gives the same cycles.

use crate::control::LinkTiming;
use crate::link::Incoming;
use crate::transport::{LinkCounts, Steppable};
use anyhow::{bail, Context, Result};
use protocol::{DropReason, Heard, HostEnd, Message};
use std::collections::VecDeque;
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Duration;

/// rp2040js counts cycles of a 125 MHz core (the Pico's default clock).
pub const CPU_HZ: f64 = 125e6;

/// The board's firmware build.
pub const TARGET: &str = "thumbv6m-none-eabi";

/// Link timing in emulated time: a heartbeat each 100 ms, and a neighbour
/// given 1 s, well above the slowest pixel of a bundled scene (a uniform.toml
/// pixel takes about 0.16 s on the M0+).
pub const TIMING: LinkTiming = LinkTiming {
    heartbeat: Duration::from_millis(100),
    timeout: Duration::from_secs(1),
};

/// What a chain of Picos needs besides its length.
#[derive(Debug, Clone)]
pub struct Rp2040Config {
    pub nodes: usize,
    /// The RP2040 boot ROM image (B1); never shipped with raychain.
    pub bootrom: Option<PathBuf>,
    /// A firmware ELF to run instead of building the bundled board crate.
    pub firmware: Option<PathBuf>,
    /// Board `kill:K@T` faults (power cuts, in emulated time or by
    /// progress) and `noise:P` on every UART line.
    pub faults: Vec<board_sim::Fault>,
    /// The link rate the firmware was built for (`RAYCHAIN_BAUD`).
    pub baud: u32,
    /// What the host is plugged into on board 0.
    pub host_link: HostLink,
    /// Wire each board's PIO spare links to the board after next, and the
    /// host's spare port to board 1's.
    pub bypass: bool,
}

/// Board 0's link to the host: its UART0 (through a USB-serial adapter),
/// or its own USB port as a CDC-ACM serial port.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum HostLink {
    #[default]
    Uart,
    Usb,
}

impl HostLink {
    pub fn name(self) -> &'static str {
        match self {
            HostLink::Uart => "uart",
            HostLink::Usb => "usb",
        }
    }
}

impl Rp2040Config {
    pub fn new(nodes: usize) -> Self {
        Rp2040Config {
            nodes,
            bootrom: None,
            firmware: None,
            faults: Vec::new(),
            baud: 1_000_000,
            host_link: HostLink::Uart,
            bypass: false,
        }
    }
}

/// The most line noise the emulated chain takes (chain.js `--noise`).
pub const MAX_NOISE: f64 = 0.1;

/// The line noise `faults` ask for (the last `noise:P`), if any.
pub fn noise(faults: &[board_sim::Fault]) -> Option<f64> {
    faults.iter().rev().find_map(|f| match *f {
        board_sim::Fault::Noise { p } => Some(p),
        _ => None,
    })
}

/// The environment variable that names the boot ROM.
pub const BOOTROM_ENV: &str = "RAYCHAIN_RP2040_BOOTROM";

/// The boot ROM to load: `--rp2040-bootrom`, else `RAYCHAIN_RP2040_BOOTROM`.
/// Says what the file is and where to get it when neither names one that exists.
pub fn bootrom(asked: Option<&Path>) -> Result<PathBuf> {
    let path = asked
        .map(Path::to_path_buf)
        .or_else(|| std::env::var_os(BOOTROM_ENV).map(PathBuf::from));
    let what = "the RP2040 boot ROM (revision B1, 16 KiB, a flat image loaded at address 0; \
                built from raspberrypi/pico-bootrom tag b1, BSD-3-Clause, its float library licensed for use on an RP2040). \
                raychain does not ship it: build it from that source, or take the bootromB1 words of rp2040js's demo/bootrom.ts";
    match path {
        None => bail!("the emulated Picos need {what}; pass --rp2040-bootrom FILE or set {BOOTROM_ENV}"),
        Some(p) if !p.is_file() => bail!("{} does not exist: it should be {what}", p.display()),
        Some(p) => {
            let len = std::fs::metadata(&p)?.len();
            if len != 16 * 1024 {
                bail!(
                    "{} has {len} bytes, but the RP2040 boot ROM has 16384: it should be {what}",
                    p.display()
                );
            }
            Ok(p)
        }
    }
}

/// Where the chain driver lives (RAYCHAIN_RP2040_CHAIN_DIR overrides the tree's).
pub fn tool_dir() -> PathBuf {
    std::env::var_os("RAYCHAIN_RP2040_CHAIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/rp2040-chain"))
}

/// Is everything there to run emulated Picos, bar the boot ROM and the
/// firmware's build target? Says what is missing.
pub fn missing_tools() -> Option<String> {
    if Command::new("node")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_err()
    {
        return Some("Node.js is not installed (the emulated Picos run on rp2040js under node)".into());
    }
    let dir = tool_dir();
    if !dir.join("node_modules/rp2040js").is_dir() {
        return Some(format!("rp2040js is not installed: run `npm ci` in {}", dir.display()));
    }
    None
}

/// A record from the chain driver.
enum Reply {
    /// What board 0 sent the host, and what board 1 sent its spare port.
    Output {
        now_ns: u64,
        bytes: Vec<u8>,
        spare: Vec<u8>,
    },
    Cycles(u64),
    Closed(String),
}

/// The chain driver process and the host's ends of its links: board 0's
/// UART0 and, with bypass wiring, the spare port to board 1.
pub struct Rp2040Chain {
    child: Child,
    stdin: ChildStdin,
    replies: Receiver<Reply>,
    /// Port 0 to board 0, port 1 (if wired) to board 1's up spare link.
    ports: Vec<Port>,
    /// The port the host's messages go to.
    active: usize,
    now_ns: u64,
    incoming: VecDeque<Incoming>,
    closed: Option<String>,
    counts: LinkCounts,
    dir: tempfile::TempDir,
}

/// One of the host's ports: its link layer, and when it last brought a valid frame.
#[derive(Default)]
struct Port {
    end: HostEnd,
    heard_ns: Option<u64>,
}

/// Wall time the driver may take over one step before it is taken as hung.
const STEP_WALL_LIMIT: Duration = Duration::from_secs(600);

impl Rp2040Chain {
    /// Builds the firmware (unless given one), starts the chain and waits for nothing:
    /// the boards boot in the chain's own time, on the first step.
    pub fn start(cfg: &Rp2040Config) -> Result<Rp2040Chain> {
        if cfg.nodes == 0 {
            bail!("--rp2040 needs at least one board");
        }
        let bootrom = bootrom(cfg.bootrom.as_deref())?;
        if let Some(why) = missing_tools() {
            bail!("cannot run emulated Picos: {why}");
        }
        let elf = match &cfg.firmware {
            Some(p) => p.clone(),
            None => {
                if let Some(why) = crate::boards::missing_target(TARGET) {
                    bail!("cannot build the Pico firmware: {why}");
                }
                crate::boards::firmware("rp2040", TARGET)?
            }
        };
        let dir = tempfile::Builder::new()
            .prefix("raychain-rp2040-")
            .tempdir()
            .context("making a folder for the chain's log")?;
        let log = dir.path().join("chain.err");
        let mut cmd = Command::new("node");
        cmd.arg(tool_dir().join("chain.js"))
            .arg("--elf")
            .arg(&elf)
            .arg("--bootrom")
            .arg(&bootrom)
            .args([
                "--boards",
                &cfg.nodes.to_string(),
                "--baud",
                &cfg.baud.to_string(),
                "--host-link",
                cfg.host_link.name(),
                "--stdio",
            ])
            .args(cfg.bypass.then_some("--bypass"))
            .args(
                noise(&cfg.faults)
                    .into_iter()
                    .flat_map(|p| ["--noise".to_string(), p.to_string()]),
            )
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log)?);
        crate::processes::die_with_parent(&mut cmd);
        let mut child = cmd.spawn().context("starting node for the emulated Picos")?;
        crate::processes::register(child.id(), dir.path().to_owned());
        let stdin = child.stdin.take().context("the chain's stdin")?;
        let stdout = child.stdout.take().context("the chain's stdout")?;
        let (tx, replies) = mpsc::channel();
        std::thread::Builder::new()
            .name("rp2040-chain".into())
            .spawn(move || read_replies(BufReader::new(stdout), tx))
            .context("starting the chain reader")?;
        let ports = if cfg.bypass && cfg.nodes >= 2 { 2 } else { 1 };
        Ok(Rp2040Chain {
            child,
            stdin,
            replies,
            ports: (0..ports).map(|_| Port::default()).collect(),
            active: 0,
            now_ns: 0,
            incoming: VecDeque::new(),
            closed: None,
            counts: LinkCounts::default(),
            dir,
        })
    }

    fn write(&mut self, record: &[u8]) -> Result<()> {
        self.stdin
            .write_all(record)
            .and_then(|()| self.stdin.flush())
            .map_err(|e| anyhow::anyhow!("writing to the emulated chain: {e}{}", self.why_stopped()))
    }

    /// What the driver said before it stopped, if anything.
    fn why_stopped(&mut self) -> String {
        let status = self.child.try_wait().ok().flatten();
        let log = std::fs::read_to_string(self.dir.path().join("chain.err")).unwrap_or_default();
        let log = log.trim();
        match (status, log.is_empty()) {
            (None, true) => String::new(),
            (None, false) => format!(" ({log})"),
            (Some(s), true) => format!(" (the chain exited: {s})"),
            (Some(s), false) => format!(" (the chain exited: {s}: {log})"),
        }
    }

    fn take_bytes(&mut self, port: usize, bytes: &[u8]) {
        if port == 0 {
            self.counts.bytes_rx += bytes.len() as u64;
        }
        for &b in bytes {
            let p = &mut self.ports[port];
            match p.end.push(b) {
                Some(Heard::Message(m)) => {
                    p.heard_ns = Some(self.now_ns);
                    self.incoming.push_back(Incoming::Message(m));
                }
                // Heartbeats are passed up so the host hears them, from
                // the port in use: the other's only say it could take over.
                Some(Heard::Link) => {
                    p.heard_ns = Some(self.now_ns);
                    if port == self.active {
                        self.incoming.push_back(Incoming::Message(Message::Heartbeat));
                    }
                }
                Some(Heard::Dropped { reason, payload }) => {
                    self.counts.frames_dropped += 1;
                    if reason == DropReason::Undecodable {
                        if let Some((id, protocol)) = crate::link::foreign_node_info(payload) {
                            self.incoming.push_back(Incoming::ForeignNode { id, protocol });
                        }
                    }
                }
                None => {}
            }
        }
    }

    /// Writes what each port's link layer has ready: board 0's UART ('S'),
    /// the spare port ('T').
    fn transmit(&mut self) -> Result<()> {
        for port in 0..self.ports.len() {
            let mut record = vec![if port == 0 { b'S' } else { b'T' }, 0, 0, 0, 0];
            self.ports[port].end.output(&mut record);
            let n = record.len() - 5;
            if n == 0 {
                continue;
            }
            record[1..5].copy_from_slice(&(n as u32).to_le_bytes());
            self.write(&record)?;
            if port == 0 {
                self.counts.bytes_tx += n as u64;
            }
        }
        Ok(())
    }

    /// Cycles board `node` has executed since it started (its 'C' record).
    pub fn cycles(&mut self, node: usize) -> Result<u64> {
        self.write(&[b'C', node as u8])?;
        match self.replies.recv_timeout(STEP_WALL_LIMIT) {
            Ok(Reply::Cycles(c)) => Ok(c),
            Ok(Reply::Closed(why)) => bail!("the emulated chain closed: {why}"),
            Ok(Reply::Output { .. }) => bail!("the emulated chain answered a cycle count with output"),
            Err(_) => bail!("the emulated chain did not answer"),
        }
    }
}

impl Steppable for Rp2040Chain {
    fn send(&mut self, msg: &Message) -> Result<()> {
        if *msg == Message::Heartbeat {
            // Every port beats, so board 1 knows its spare to the host is there.
            self.ports.iter_mut().for_each(|p| p.end.send(msg));
        } else {
            self.ports[self.active].end.send(msg);
        }
        self.transmit()
    }

    fn recv(&mut self, until_ns: u64) -> Option<Incoming> {
        loop {
            if let Some(item) = self.incoming.pop_front() {
                return Some(item);
            }
            if let Some(why) = &self.closed {
                return Some(Incoming::Closed(why.clone()));
            }
            if self.now_ns >= until_ns {
                return None;
            }
            let mut record = vec![b'R'];
            record.extend_from_slice(&until_ns.to_le_bytes());
            if let Err(e) = self.write(&record) {
                self.closed = Some(format!("{e:#}"));
                continue;
            }
            match self.replies.recv_timeout(STEP_WALL_LIMIT) {
                Ok(Reply::Output { now_ns, bytes, spare }) => {
                    self.now_ns = self.now_ns.max(now_ns);
                    self.take_bytes(0, &bytes);
                    if self.ports.len() > 1 {
                        self.take_bytes(1, &spare);
                    }
                    // Acknowledgements and repeats go at once.
                    if let Err(e) = self.transmit() {
                        self.closed = Some(format!("{e:#}"));
                    }
                }
                Ok(Reply::Closed(why)) => {
                    self.closed = Some(format!("the emulated chain closed: {why}{}", self.why_stopped()));
                }
                Ok(Reply::Cycles(_)) => {}
                Err(RecvTimeoutError::Timeout) => {
                    self.closed = Some(format!(
                        "the emulated chain took over {STEP_WALL_LIMIT:?} of wall time for one step{}",
                        self.why_stopped()
                    ));
                }
                Err(RecvTimeoutError::Disconnected) => self.closed = Some("the chain reader ended".into()),
            }
        }
    }

    /// The chain ran to the stop already: `recv` only returns empty there.
    fn advance_to(&mut self, _t_ns: u64) {}

    fn now_ns(&self) -> u64 {
        self.now_ns
    }

    fn counts(&self) -> LinkCounts {
        self.counts
    }

    fn kill(&mut self, node: usize) -> bool {
        u8::try_from(node).is_ok_and(|n| self.write(&[b'K', n]).is_ok())
    }

    fn switch_to_spare(&mut self, timeout_ns: u64) -> bool {
        let spare = self.active + 1;
        let heard = self.ports.get(spare).and_then(|p| p.heard_ns);
        if heard.is_some_and(|t| self.now_ns.saturating_sub(t) <= timeout_ns) {
            self.active = spare;
            return true;
        }
        false
    }

    fn on_spare(&self) -> bool {
        self.active > 0
    }
}

impl Drop for Rp2040Chain {
    fn drop(&mut self) {
        let _ = self.stdin.write_all(b"Q");
        let _ = self.child.kill();
        let _ = self.child.wait();
        crate::processes::unregister(&[self.child.id()]);
    }
}

/// Parses the driver's records: `O u64 now_ns u32 len bytes u32 len bytes`
/// and `c u64 cycles`.
fn read_replies(mut out: impl Read, tx: mpsc::Sender<Reply>) {
    let u64_of = |out: &mut dyn Read| -> std::io::Result<u64> {
        let mut b = [0u8; 8];
        out.read_exact(&mut b)?;
        Ok(u64::from_le_bytes(b))
    };
    loop {
        let mut kind = [0u8; 1];
        let reply = (|| -> std::io::Result<Reply> {
            out.read_exact(&mut kind)?;
            match kind[0] {
                b'O' => {
                    let now_ns = u64_of(&mut out)?;
                    let mut bytes = || -> std::io::Result<Vec<u8>> {
                        let mut len = [0u8; 4];
                        out.read_exact(&mut len)?;
                        let mut bytes = vec![0u8; u32::from_le_bytes(len) as usize];
                        out.read_exact(&mut bytes)?;
                        Ok(bytes)
                    };
                    let (bytes, spare) = (bytes()?, bytes()?);
                    Ok(Reply::Output { now_ns, bytes, spare })
                }
                b'c' => Ok(Reply::Cycles(u64_of(&mut out)?)),
                other => Ok(Reply::Closed(format!("unknown record {other:#04x} from the chain"))),
            }
        })();
        let reply = reply.unwrap_or_else(|e| Reply::Closed(format!("reading the chain: {e}")));
        let last = matches!(reply, Reply::Closed(_));
        if tx.send(reply).is_err() || last {
            return;
        }
    }
}
