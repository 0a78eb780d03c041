//! A simulated chain behind a pseudo-terminal, so that a host opens it by
//! path as it would a USB-serial adapter, and the real serial-port code
//! (termios, timeouts) runs.

use crate::chain::{Chain, ChainConfig};
use serialport::{SerialPort, TTYPort};
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// A running chain served on a pty (and its spare link to node 1 on a
/// second, with bypass wiring); dropping it stops everything.
pub struct PtyChain {
    path: String,
    spare_path: Option<String>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    // Held open so the ptys stay up while no host has them open.
    _slaves: Vec<TTYPort>,
    chain: Chain,
}

impl PtyChain {
    /// The device a host opens, such as `/dev/pts/3`.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The host's spare port to node 1, when the chain has bypass wiring.
    pub fn spare_path(&self) -> Option<&str> {
        self.spare_path.as_deref()
    }

    /// The chain behind the ports, for faults triggered by progress.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }
}

/// Starts `config` and bridges node 0's upstream link to a new pty, and
/// with bypass wiring node 1's spare link to the host to another.
pub fn serve_pty(config: &ChainConfig) -> std::io::Result<PtyChain> {
    let (chain, links) = Chain::start(config, Duration::from_millis(20));
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();
    let mut slaves = Vec::new();
    let mut paths = Vec::new();
    for (from_chain, to_chain) in std::iter::once(links.primary).chain(links.spare) {
        let (path, slave) = bridge(from_chain, to_chain, &stop, &mut threads)?;
        paths.push(path);
        slaves.push(slave);
    }
    let mut paths = paths.into_iter();
    Ok(PtyChain {
        path: paths.next().unwrap_or_default(),
        spare_path: paths.next(),
        stop,
        threads,
        _slaves: slaves,
        chain,
    })
}

/// A new pty whose far end is one host link of the chain.
fn bridge(
    mut from_chain: impl Read + Send + 'static,
    mut to_chain: impl Write + Send + 'static,
    stop: &Arc<AtomicBool>,
    threads: &mut Vec<JoinHandle<()>>,
) -> std::io::Result<(String, TTYPort)> {
    let (mut master, slave) = TTYPort::pair().map_err(std::io::Error::other)?;
    let path = slave
        .name()
        .ok_or_else(|| std::io::Error::other("the pty has no name"))?;
    master
        .set_timeout(Duration::from_millis(20))
        .map_err(std::io::Error::other)?;
    let mut master_tx = master.try_clone_native().map_err(std::io::Error::other)?;
    let (s1, s2) = (stop.clone(), stop.clone());
    threads.push(std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        while !s1.load(Ordering::Relaxed) {
            match master.read(&mut buf) {
                Ok(n) if n > 0 => {
                    if to_chain.write_all(&buf[..n]).is_err() {
                        return;
                    }
                }
                Ok(_) => std::thread::sleep(Duration::from_millis(1)),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) => {}
                // EIO while no host has the slave open: wait for one.
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    }));
    threads.push(std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        while !s2.load(Ordering::Relaxed) {
            if let Ok(n) = from_chain.read(&mut buf) {
                if n > 0 {
                    let _ = master_tx.write_all(&buf[..n]);
                }
            }
        }
    }));
    Ok((path, slave))
}

impl Drop for PtyChain {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
