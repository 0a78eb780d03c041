//! Virtual UARTs: byte streams paced at a baud rate.
//!
//! A [`Wire`] is one direction. A byte written at `t` is on the line for ten
//! bit times (8N1) after the line is free, and only then can the far end
//! read it. The sender's queue is bounded, as a board's is, so a writer
//! cannot run far ahead of the line. The receive side holds a bounded ring;
//! when it is full the sender is held off (hardware flow control), so no
//! byte is lost.

use std::collections::VecDeque;
use std::io;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Bytes a sender may have queued ahead of the line: the Pico firmware's
/// transmit queue (`TX_QUEUE` in firmware/boards/common/rp/pico.rs), which
/// its interrupt empties into the UART's 32-byte FIFO while it renders.
pub(crate) const TX_QUEUE: usize = 512 + UART_FIFO;
/// The UART's own transmit FIFO, which goes on sending through a reset.
const UART_FIFO: usize = 32;
/// Bytes the receiver buffers before the sender is held off.
pub(crate) const RX_RING: usize = 4096;

/// Wakes a thread waiting for bytes on any of its wires.
#[derive(Default)]
pub struct Doorbell {
    rung: Mutex<bool>,
    cv: Condvar,
}

impl Doorbell {
    pub fn ring(&self) {
        *self.rung.lock().unwrap() = true;
        self.cv.notify_all();
    }

    /// Waits until rung or `timeout` passes.
    pub fn wait(&self, timeout: Duration) {
        let mut rung = self.rung.lock().unwrap();
        if !*rung {
            rung = self.cv.wait_timeout(rung, timeout).unwrap().0;
        }
        *rung = false;
    }
}

struct WireState {
    /// Bytes with the instant each finishes arriving.
    bytes: VecDeque<(Instant, u8)>,
    line_free_at: Instant,
    /// xorshift state for noise; fixed per wire, so runs repeat.
    rng: u64,
}

/// Faults a wire can suffer.
#[derive(Default)]
pub struct WireFaults {
    /// Cut, or the receiving board is dead: bytes go nowhere, at once.
    pub severed: AtomicBool,
    /// Each byte is flipped or dropped with this probability (f64 bits).
    pub noise: AtomicU64,
}

/// One direction of a link.
pub struct Wire {
    state: Mutex<WireState>,
    byte_time: Duration,
    reader: Arc<Doorbell>,
    pub faults: WireFaults,
}

impl Wire {
    fn new(baud: u32, reader: Arc<Doorbell>, seed: u64) -> Arc<Self> {
        let byte_time = Duration::from_nanos(10_000_000_000 / baud.max(1) as u64);
        let state = WireState {
            bytes: VecDeque::new(),
            line_free_at: Instant::now(),
            rng: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1,
        };
        Arc::new(Wire {
            state: Mutex::new(state),
            byte_time,
            reader,
            faults: WireFaults::default(),
        })
    }

    /// Bytes the line accepts now, at most `buf.len()`.
    fn try_write(&self, buf: &[u8]) -> usize {
        if self.faults.severed.load(Ordering::Relaxed) {
            return buf.len();
        }
        let noise = f64::from_bits(self.faults.noise.load(Ordering::Relaxed));
        let now = Instant::now();
        let mut s = self.state.lock().unwrap();
        let mut written = 0;
        for &b in buf {
            let start = s.line_free_at.max(now);
            let ahead = start.saturating_duration_since(now).as_nanos() / self.byte_time.as_nanos().max(1);
            if ahead as usize >= TX_QUEUE || s.bytes.len() >= RX_RING {
                break;
            }
            let done = start + self.byte_time;
            s.line_free_at = done;
            written += 1;
            let Some(b) = through_noise(&mut s.rng, noise, b) else {
                continue;
            };
            s.bytes.push_back((done, b));
        }
        drop(s);
        if written > 0 {
            self.reader.ring();
        }
        written
    }

    /// The sending board was reset: what its transmit queue held is lost,
    /// and only the byte on the line and the UART's FIFO still go out.
    /// (Kept whole, a reset board's last frames arrived after its first new
    /// ones were numbered, which no board does.)
    pub fn sender_reset(&self) {
        let now = Instant::now();
        let sent_by = now + self.byte_time * (UART_FIFO as u32 + 1);
        let mut s = self.state.lock().unwrap();
        while s.bytes.back().is_some_and(|&(t, _)| t > sent_by) {
            s.bytes.pop_back();
        }
        let last = s.bytes.back().map_or(now, |&(t, _)| t.max(now));
        s.line_free_at = s.line_free_at.min(last);
    }

    fn write_ready(&self) -> bool {
        let now = Instant::now();
        let s = self.state.lock().unwrap();
        let ahead = s.line_free_at.saturating_duration_since(now).as_nanos() / self.byte_time.as_nanos().max(1);
        (ahead as usize) < TX_QUEUE && s.bytes.len() < RX_RING
    }

    /// When the sender may write again.
    fn writable_at(&self) -> Instant {
        let s = self.state.lock().unwrap();
        s.line_free_at
            .checked_sub(self.byte_time * (TX_QUEUE as u32 - 1))
            .unwrap_or(s.line_free_at)
    }

    fn try_read(&self, buf: &mut [u8]) -> usize {
        let now = Instant::now();
        let mut s = self.state.lock().unwrap();
        let mut n = 0;
        while n < buf.len() {
            match s.bytes.front() {
                Some(&(t, b)) if t <= now => {
                    buf[n] = b;
                    n += 1;
                    s.bytes.pop_front();
                }
                _ => break,
            }
        }
        n
    }

    /// When the next byte has arrived, if one is on its way.
    pub fn next_arrival(&self) -> Option<Instant> {
        self.state.lock().unwrap().bytes.front().map(|&(t, _)| t)
    }

    /// Whether a frame's delimiter has arrived, or half the ring has, as
    /// the firmware's interrupt-fed queue tells ([`firmware::irq_link`]).
    fn frame_arrived(&self) -> bool {
        let now = Instant::now();
        let s = self.state.lock().unwrap();
        let arrived = s.bytes.partition_point(|&(t, _)| t <= now);
        arrived >= RX_RING / 2 || s.bytes.range(..arrived).any(|&(_, b)| b == 0)
    }
}

/// A byte through a line that hits each byte with probability `p`: half
/// the hits flip one bit, half lose the byte. `rng` is the line's own
/// xorshift state, so a run repeats.
pub(crate) fn through_noise(rng: &mut u64, p: f64, b: u8) -> Option<u8> {
    if p <= 0.0 {
        return Some(b);
    }
    let r = next_random(rng);
    if ((r >> 11) as f64 / (1u64 << 53) as f64) >= p {
        return Some(b);
    }
    (r & 1 == 0).then(|| b ^ 1 << ((r >> 1) % 8))
}

fn next_random(s: &mut u64) -> u64 {
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    *s
}

/// One end of a link, or an unconnected UART (reads nothing, sends into the void).
pub struct Uart {
    rx: Option<Arc<Wire>>,
    tx: Option<Arc<Wire>>,
}

impl Uart {
    /// A link at `baud` between two ends; each end's reader is woken by
    /// its doorbell. `seed` fixes the link's noise pattern.
    pub fn pair(baud: u32, a_bell: Arc<Doorbell>, b_bell: Arc<Doorbell>, seed: u64) -> (Uart, Uart) {
        let a_to_b = Wire::new(baud, b_bell, 2 * seed + 1);
        let b_to_a = Wire::new(baud, a_bell, 2 * seed + 2);
        (
            Uart {
                rx: Some(b_to_a.clone()),
                tx: Some(a_to_b.clone()),
            },
            Uart {
                rx: Some(a_to_b),
                tx: Some(b_to_a),
            },
        )
    }

    pub fn unconnected() -> Uart {
        Uart { rx: None, tx: None }
    }

    pub fn next_arrival(&self) -> Option<Instant> {
        self.rx.as_ref().and_then(|w| w.next_arrival())
    }

    /// The wire this end receives on and the one it sends on.
    pub fn wires(&self) -> (Option<Arc<Wire>>, Option<Arc<Wire>>) {
        (self.rx.clone(), self.tx.clone())
    }

    /// Splits a host-side end into blocking std::io halves; `bell` must be
    /// the doorbell this end was paired with.
    pub fn into_host(self, bell: Arc<Doorbell>, read_timeout: Duration) -> (HostReader, HostWriter) {
        (
            HostReader {
                wire: self.rx,
                bell,
                timeout: read_timeout,
            },
            HostWriter { wire: self.tx },
        )
    }
}

impl embedded_io::ErrorType for Uart {
    type Error = core::convert::Infallible;
}

impl embedded_io::ReadReady for Uart {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self
            .rx
            .as_ref()
            .and_then(|w| w.next_arrival())
            .is_some_and(|t| t <= Instant::now()))
    }
}

impl firmware::node::Link for Uart {
    fn frame_ready(&mut self) -> bool {
        self.rx.as_ref().is_some_and(|w| w.frame_arrived())
    }
}

impl embedded_io::Read for Uart {
    /// Called by the node only when [`embedded_io::ReadReady`] said so.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        Ok(self.rx.as_ref().map_or(0, |w| w.try_read(buf)))
    }
}

impl embedded_io::WriteReady for Uart {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.tx.as_ref().is_none_or(|w| w.write_ready()))
    }
}

impl embedded_io::Write for Uart {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        Ok(match &self.tx {
            Some(w) => w.try_write(buf),
            None => buf.len(),
        })
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// The host's receive half: blocks like a serial port, up to its timeout.
pub struct HostReader {
    wire: Option<Arc<Wire>>,
    bell: Arc<Doorbell>,
    timeout: Duration,
}

impl io::Read for HostReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let Some(wire) = &self.wire else {
            return Err(io::ErrorKind::NotConnected.into());
        };
        let deadline = Instant::now() + self.timeout;
        loop {
            let n = wire.try_read(buf);
            if n > 0 || buf.is_empty() {
                return Ok(n);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(io::ErrorKind::TimedOut.into());
            }
            // Sleep until the next byte lands, or briefly if none is on its way.
            let until = wire
                .next_arrival()
                .unwrap_or(now + Duration::from_millis(1))
                .min(deadline);
            self.bell
                .wait(until.saturating_duration_since(now).max(Duration::from_micros(20)));
        }
    }
}

/// The host's send half: blocks until the line has taken every byte.
pub struct HostWriter {
    wire: Option<Arc<Wire>>,
}

impl io::Write for HostWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let Some(wire) = &self.wire else {
            return Err(io::ErrorKind::NotConnected.into());
        };
        loop {
            let n = wire.try_write(buf);
            if n > 0 || buf.is_empty() {
                return Ok(n);
            }
            std::thread::sleep(
                wire.writable_at()
                    .saturating_duration_since(Instant::now())
                    .max(Duration::from_micros(10)),
            );
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    #[test]
    fn bytes_take_their_bit_times() {
        // 100 kbaud: 100 µs a byte, so 500 bytes need at least 50 ms.
        let (hb, nb) = (Arc::new(Doorbell::default()), Arc::new(Doorbell::default()));
        let (host, node) = Uart::pair(100_000, hb.clone(), nb.clone(), 0);
        let (_r, mut w) = host.into_host(hb, Duration::from_secs(1));
        let (mut r, _w) = node.into_host(nb, Duration::from_secs(1));
        let t0 = Instant::now();
        let writer = std::thread::spawn(move || w.write_all(&[7u8; 500]).unwrap());
        let mut got = vec![0u8; 500];
        r.read_exact(&mut got).unwrap();
        let took = t0.elapsed();
        writer.join().unwrap();
        assert_eq!(got, vec![7u8; 500]);
        assert!(
            took >= Duration::from_millis(50),
            "500 bytes at 100 kbaud arrived in {took:?}"
        );
    }

    #[test]
    fn read_times_out_on_silence() {
        let hb = Arc::new(Doorbell::default());
        let (host, _node) = Uart::pair(1_000_000, hb.clone(), Arc::new(Doorbell::default()), 0);
        let (mut r, _w) = host.into_host(hb, Duration::from_millis(20));
        let err = r.read(&mut [0u8; 4]).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::TimedOut);
    }
}
