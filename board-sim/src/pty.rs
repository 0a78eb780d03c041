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

/// A running chain served on a pty; dropping it stops everything.
pub struct PtyChain {
    path: String,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    // Held open so the pty stays up while no host has it open.
    _slave: TTYPort,
    _chain: Chain,
}

impl PtyChain {
    /// The device a host opens, such as `/dev/pts/3`.
    pub fn path(&self) -> &str {
        &self.path
    }
}

/// Starts `config` and bridges node 0's upstream link to a new pty.
pub fn serve_pty(config: &ChainConfig) -> std::io::Result<PtyChain> {
    let (mut master, slave) = TTYPort::pair().map_err(std::io::Error::other)?;
    let path = slave
        .name()
        .ok_or_else(|| std::io::Error::other("the pty has no name"))?;
    master
        .set_timeout(Duration::from_millis(20))
        .map_err(std::io::Error::other)?;
    let mut master_tx = master.try_clone_native().map_err(std::io::Error::other)?;
    let (chain, links) = Chain::start(config, Duration::from_millis(20));
    let (mut from_chain, mut to_chain) = links.primary;
    let stop = Arc::new(AtomicBool::new(false));
    let (s1, s2) = (stop.clone(), stop.clone());
    let down = std::thread::spawn(move || {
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
    });
    let up = std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        while !s2.load(Ordering::Relaxed) {
            match from_chain.read(&mut buf) {
                Ok(n) if n > 0 => {
                    let _ = master_tx.write_all(&buf[..n]);
                }
                _ => {}
            }
        }
    });
    Ok(PtyChain {
        path,
        stop,
        threads: vec![down, up],
        _slave: slave,
        _chain: chain,
    })
}

impl Drop for PtyChain {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
