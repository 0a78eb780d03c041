//! A ring of bytes that moves them in slices. heapless's `Deque` moves one
//! element a call: queuing a forwarded result a byte at a time cost an
//! RP2040 a twelfth of its routing (rp2040js's profile of node 0), and a
//! UART's bytes come and go in bursts, each burst inside one critical
//! section shared with an interrupt.

/// Up to `N` bytes, oldest first.
pub struct ByteRing<const N: usize> {
    buf: [u8; N],
    /// Index of the oldest byte.
    head: usize,
    len: usize,
}

impl<const N: usize> Default for ByteRing<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> ByteRing<N> {
    pub const fn new() -> Self {
        ByteRing {
            buf: [0; N],
            head: 0,
            len: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn is_full(&self) -> bool {
        self.len == N
    }

    /// `i` places on from `at`, round the ring: no division, which an M0+
    /// does in software where `N` is not a power of two.
    fn wrap(at: usize, i: usize) -> usize {
        let j = at + i;
        if j >= N {
            j - N
        } else {
            j
        }
    }

    /// The free space after the newest byte, as one slice (empty when full).
    pub fn free(&mut self) -> &mut [u8] {
        if self.len == N {
            return &mut [];
        }
        let tail = Self::wrap(self.head, self.len);
        let end = if tail >= self.head { N } else { self.head };
        &mut self.buf[tail..end]
    }

    /// The `n` bytes just put in [`ByteRing::free`] are queued.
    pub fn filled(&mut self, n: usize) {
        self.len = (self.len + n).min(N);
    }

    /// Queues bytes from `read` (which fills the slice it is given and says
    /// how many) until it has none or the ring is full; returns whether
    /// the ring is full.
    pub fn fill_from(&mut self, read: &mut impl FnMut(&mut [u8]) -> usize) -> bool {
        loop {
            let free = self.free();
            if free.is_empty() {
                return true;
            }
            let room = free.len();
            let n = read(free).min(room);
            if n == 0 {
                return false;
            }
            self.filled(n);
        }
    }

    /// Queues `byte`, if there is room.
    pub fn push(&mut self, byte: u8) -> bool {
        if self.len == N {
            return false;
        }
        self.buf[Self::wrap(self.head, self.len)] = byte;
        self.len += 1;
        true
    }

    /// Queues what fits of `bytes`; returns how many.
    pub fn extend(&mut self, bytes: &[u8]) -> usize {
        let mut done = 0;
        while done < bytes.len() {
            let free = self.free();
            let n = free.len().min(bytes.len() - done);
            if n == 0 {
                break;
            }
            free[..n].copy_from_slice(&bytes[done..done + n]);
            self.filled(n);
            done += n;
        }
        done
    }

    /// The oldest bytes, as one slice.
    pub fn front(&self) -> &[u8] {
        let end = (self.head + self.len).min(N);
        &self.buf[self.head..end]
    }

    /// Every byte, oldest first, in the two slices the ring holds them in.
    pub fn as_slices(&self) -> (&[u8], &[u8]) {
        let first = self.front();
        let rest = self.len - first.len();
        (first, &self.buf[..rest])
    }

    /// Drops the `n` oldest bytes.
    pub fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.head = if self.len == n { 0 } else { Self::wrap(self.head, n) };
        self.len -= n;
    }

    /// Keeps the `len` oldest bytes, dropping the newest.
    pub fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }

    pub fn clear(&mut self) {
        (self.head, self.len) = (0, 0);
    }

    /// Moves the oldest bytes into `out`; returns how many.
    pub fn take(&mut self, out: &mut [u8]) -> usize {
        let mut done = 0;
        while done < out.len() {
            let front = self.front();
            let n = front.len().min(out.len() - done);
            if n == 0 {
                break;
            }
            out[done..done + n].copy_from_slice(&front[..n]);
            self.consume(n);
            done += n;
        }
        done
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contents<const N: usize>(r: &ByteRing<N>) -> heapless::Vec<u8, N> {
        let (a, b) = r.as_slices();
        let mut v = heapless::Vec::new();
        v.extend_from_slice(a).unwrap();
        v.extend_from_slice(b).unwrap();
        v
    }

    #[test]
    fn bytes_come_out_as_they_went_in_round_the_end() {
        // Not a power of two, as the link layer's queue is not.
        let mut r: ByteRing<7> = ByteRing::new();
        assert_eq!(r.extend(&[1, 2, 3, 4]), 4);
        assert!(r.push(5));
        r.consume(4);
        assert_eq!(r.extend(&[6, 7, 8, 9, 10, 11, 12]), 6, "one byte short of room");
        assert!(r.is_full() && r.free().is_empty() && !r.push(0));
        assert_eq!(contents(&r).as_slice(), &[5, 6, 7, 8, 9, 10, 11]);
        r.truncate(3);
        assert_eq!(contents(&r).as_slice(), &[5, 6, 7]);
        let mut out = [0u8; 2];
        assert_eq!(r.take(&mut out), 2);
        assert_eq!(out, [5, 6]);
        r.consume(9);
        assert!(r.is_empty());
        assert_eq!(r.extend(&[1; 7]), 7, "an emptied ring has all its room in one piece");
        r.clear();
        assert_eq!(r.len(), 0);
    }

    #[test]
    fn fill_from_stops_when_the_source_runs_dry_or_the_ring_is_full() {
        let mut r: ByteRing<5> = ByteRing::new();
        let mut left = 3;
        let mut read = |buf: &mut [u8]| {
            let n = buf.len().min(left);
            buf[..n].fill(9);
            left -= n;
            n
        };
        assert!(!r.fill_from(&mut read));
        assert_eq!(r.len(), 3);
        let mut read = |buf: &mut [u8]| {
            buf.fill(8);
            buf.len()
        };
        assert!(r.fill_from(&mut read));
        assert_eq!(contents(&r).as_slice(), &[9, 9, 9, 8, 8]);
    }
}
