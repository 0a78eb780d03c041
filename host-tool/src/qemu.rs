//! Chains of real firmware binaries on QEMU's MPS2 boards.
//!
//! Board i's UART2 is a socket client of board i+1's UART1 server; the host
//! connects to board 0's UART1. Boards start last first, so each client
//! finds its server listening. Every QEMU process is stopped when the chain
//! is dropped, when raychain is interrupted, and (through the parent-death
//! signal) even when raychain is killed.

use anyhow::{bail, Context, Result};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Machine {
    /// Cortex-M3; runs the thumbv6m (M0+ stand-in) and thumbv7m builds.
    An385,
    /// Cortex-M4F with its FPU; runs the thumbv7em-none-eabihf build.
    An386,
}

impl Machine {
    pub fn qemu_name(self) -> &'static str {
        match self {
            Machine::An385 => "mps2-an385",
            Machine::An386 => "mps2-an386",
        }
    }

    /// The build a machine runs unless told otherwise.
    pub fn default_target(self) -> &'static str {
        match self {
            Machine::An385 => "thumbv6m-none-eabi",
            Machine::An386 => "thumbv7em-none-eabihf",
        }
    }
}

#[derive(Debug, Clone)]
pub struct QemuConfig {
    pub nodes: usize,
    pub machine: Machine,
    pub target: String,
    /// A firmware ELF to run instead of building the bundled board crate.
    pub firmware: Option<PathBuf>,
}

impl QemuConfig {
    pub fn new(nodes: usize, machine: Machine) -> Self {
        QemuConfig {
            nodes,
            machine,
            target: machine.default_target().into(),
            firmware: None,
        }
    }
}

/// Is everything there to run QEMU boards of this target? Says what is missing.
pub fn missing_tools(target: &str) -> Option<String> {
    if !crate::processes::installed("qemu-system-arm") {
        return Some("qemu-system-arm is not installed (apt-get install qemu-system-arm)".into());
    }
    crate::boards::missing_target(target)
}

/// The MPS2 firmware ELF for `target`, built on demand.
pub fn firmware_elf(target: &str) -> Result<PathBuf> {
    crate::boards::firmware("mps2", target)
}

/// A running chain of QEMU boards.
pub struct QemuChain {
    children: Vec<Child>,
    dir: tempfile::TempDir,
}

impl QemuChain {
    /// Starts the boards and connects to board 0; returns the host's stream.
    pub fn start(cfg: &QemuConfig) -> Result<(QemuChain, UnixStream)> {
        if cfg.nodes == 0 {
            bail!("--qemu needs at least one board");
        }
        if cfg.machine == Machine::An385 && cfg.target.ends_with("eabihf") {
            bail!(
                "{} has no FPU: the {} build would fault at its first float instruction; use --qemu-machine an386",
                cfg.machine.qemu_name(),
                cfg.target
            );
        }
        let elf = match &cfg.firmware {
            Some(p) => p.clone(),
            None => {
                if let Some(why) = missing_tools(&cfg.target) {
                    bail!("cannot run QEMU boards: {why}");
                }
                firmware_elf(&cfg.target)?
            }
        };
        let dir = tempfile::Builder::new()
            .prefix("raychain-qemu-")
            .tempdir()
            .context("making a folder for the board sockets")?;
        let mut chain = QemuChain {
            children: Vec::new(),
            dir,
        };
        for i in (0..cfg.nodes).rev() {
            let child = chain.spawn_board(cfg, &elf, i)?;
            crate::processes::register(child.id(), chain.dir.path().to_owned());
            chain.children.push(child);
            chain.wait_for(&chain.sock(i), i)?;
        }
        let stream = chain.connect()?;
        Ok((chain, stream))
    }

    fn sock(&self, i: usize) -> PathBuf {
        self.dir.path().join(format!("link{i}.sock"))
    }

    /// The log console of board `i` (defmt frames).
    pub fn console(&self, i: usize) -> PathBuf {
        self.dir.path().join(format!("con{i}.log"))
    }

    fn spawn_board(&self, cfg: &QemuConfig, elf: &Path, i: usize) -> Result<Child> {
        let d = self.dir.path().display();
        let mut cmd = Command::new("qemu-system-arm");
        cmd.args([
            "-M",
            cfg.machine.qemu_name(),
            "-display",
            "none",
            "-monitor",
            "none",
            "-nodefaults",
        ])
        .args(["-semihosting-config", "enable=on,target=native"])
        // One instruction, one virtual nanosecond: SysTick counts instructions.
        .args(["-icount", "shift=0"])
        .args(["-chardev", &format!("file,id=con,path={d}/con{i}.log")])
        .args([
            "-chardev",
            &format!("socket,id=up,path={d}/link{i}.sock,server=on,wait=off"),
        ]);
        let down = if i + 1 < cfg.nodes {
            cmd.args([
                "-chardev",
                &format!("socket,id=down,path={d}/link{}.sock,reconnect=1", i + 1),
            ]);
            "chardev:down"
        } else {
            "null"
        };
        cmd.args(["-serial", "chardev:con", "-serial", "chardev:up", "-serial", down])
            .arg("-kernel")
            .arg(elf)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(self.dir.path().join(format!("qemu{i}.err")))?);
        crate::processes::die_with_parent(&mut cmd);
        cmd.spawn().context("starting qemu-system-arm")
    }

    fn wait_for(&mut self, sock: &Path, board: usize) -> Result<()> {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !sock.exists() {
            if let Some(why) = self.failure() {
                bail!("board {board} did not start: {why}");
            }
            if Instant::now() > deadline {
                bail!("board {board} did not open its link socket within 10 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    fn connect(&mut self) -> Result<UnixStream> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match UnixStream::connect(self.sock(0)) {
                Ok(s) => return Ok(s),
                Err(e) if Instant::now() > deadline => return Err(e).context("connecting to board 0"),
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }

    /// Why a board has stopped, if one has: a panic or fault exits with a failure code.
    pub fn failure(&mut self) -> Option<String> {
        let n = self.children.len();
        for (k, child) in self.children.iter_mut().enumerate() {
            // Children were started last first.
            let board = n - 1 - k;
            if let Ok(Some(status)) = child.try_wait() {
                let err = std::fs::read_to_string(self.dir.path().join(format!("qemu{board}.err"))).unwrap_or_default();
                return Some(format!(
                    "QEMU board {board} exited ({status}){}",
                    if err.trim().is_empty() {
                        String::new()
                    } else {
                        format!(": {}", err.trim())
                    }
                ));
            }
        }
        None
    }

    /// The process id of board `i` (numbered from the host), for killing it
    /// as a failing board would stop.
    pub fn pid(&self, i: usize) -> Option<u32> {
        let n = self.children.len();
        self.children.get(n.checked_sub(1 + i)?).map(|c| c.id())
    }
}

impl Drop for QemuChain {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
        crate::processes::unregister(&self.children.iter().map(|c| c.id()).collect::<Vec<_>>());
    }
}
