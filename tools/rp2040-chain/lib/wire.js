// One direction of one serial link, in emulated nanoseconds:
//
//   sender's TX FIFO (txq) --> the wire, one byte per byteNs --> receiver
//
// A byte leaves the FIFO when its start bit goes out (as on the PL011, whose
// shift register is not a FIFO entry) and reaches the receiver byteNs later,
// after its stop bit. The FIFO drains lazily: start times depend only on
// the write times and on when the wire was last free, so whoever asks
// (the sender reading UARTFR, the chain at a quantum edge) gets the same
// answer whenever it asks. That is what keeps a run deterministic.
//
// Back-pressure: a byte that arrives while the receiver's RX FIFO is full
// stays on the wire (held); no new byte starts until the receiver reads and
// takes it. So the sender's FIFO fills and its UARTFR says TXFF, and no byte
// is ever lost. The hold is discovered when the receiver is stepped to the
// arrival, which may be up to one quantum after the sender was stepped past
// it; a byte the sender started in that window waits in `flight` behind the
// held one, in order. The node drains its RX FIFO by interrupt, so this is
// a rare path; it costs timing exactness there, never bytes.

/** An end that takes every byte: the host, a dead board, an unconnected pin. */
export const SINK = { accept: () => true };

/**
 * The PL011's framing-error flag, bit 8 of a UARTDR read: a byte whose stop
 * bit was hit reaches the receiver with it (its RX FIFO entries are 12 bits).
 */
export const FRAMING_ERROR = 0x100;

/**
 * What line noise does to a byte it hits: one of its ten bits on the wire,
 * each as likely. A hit start bit makes the receiver miss the byte (null);
 * a data bit arrives flipped; a stop bit arrives as a framing error. This is
 * board-sim's noise (a bit flipped or the byte lost) with the third case a
 * real UART adds, so the firmware's UART error path is exercised too.
 */
export function hitByte(byte, bit) {
  if (bit === 0) return null;
  if (bit <= 8) return byte ^ (1 << (bit - 1));
  return byte | FRAMING_ERROR;
}

export class Wire {
  /**
   * @param {string} name for diagnostics, e.g. "board 0 UART1 TX"
   * @param {number} byteNs one 8N1 byte on the wire: 10 bit times
   * @param {number} depth the sender's TX FIFO entries (Infinity for the host;
   *   a board passes its own at each write, 1 if its FIFOs are off)
   * @param {number} noise the chance that line noise hits each byte (see hitByte)
   */
  constructor(name, byteNs, depth, noise = 0) {
    this.name = name;
    // Each byte is hit with probability `noise` (0 to 1); xorshift32 state
    // seeded from the name, so a run repeats.
    this.noise = noise;
    this.rng = [...name].reduce((h, c) => Math.imul(h ^ c.charCodeAt(0), 0x01000193) >>> 0, 0x811c9dc5) || 1;
    this.hits = 0;
    this.byteNs = byteNs;
    this.depth = depth;
    this.txq = []; // [byte, writeNs] pairs, flattened; txHead indexes the oldest
    this.txHead = 0;
    this.freeAt = 0; // when the wire can take its next start bit
    this.flight = []; // [byte, arriveNs] pairs, flattened: started, not yet taken
    this.flHead = 0;
    this.held = false; // the oldest byte in flight arrived to a full RX FIFO
    this.rx = SINK; // { accept(byte, ns) -> boolean }
    this.dropped = 0; // bytes written while the TX FIFO was full (the PL011 ignores them)
  }

  /** Bytes in the TX FIFO at `ns`, after starting every byte due by then. */
  queued(ns) {
    this.advance(ns);
    return (this.txq.length - this.txHead) >> 1;
  }

  /** The sender writes UARTDR at `ns`, into a TX FIFO `depth` entries deep. */
  write(byte, ns, depth = this.depth) {
    if (this.queued(ns) >= depth) {
      if (this.dropped++ === 0) {
        process.stderr.write(`${this.name}: a byte written to a full TX FIFO was lost (TXFF not checked?)\n`);
      }
      return;
    }
    this.txq.push(byte, ns);
  }

  /** Starts every queued byte whose start bit is due by `ns`. */
  advance(ns) {
    const q = this.txq;
    let h = this.txHead;
    if (h === q.length || this.held) return;
    while (h < q.length) {
      const start = q[h + 1] > this.freeAt ? q[h + 1] : this.freeAt;
      if (start > ns) break;
      this.freeAt = start + this.byteNs;
      const byte = this.noise > 0 ? this.throughNoise(q[h]) : q[h];
      if (byte !== null) this.flight.push(byte, this.freeAt);
      h += 2;
    }
    if (h === q.length) {
      q.length = 0;
      h = 0;
    } else if (h > 1024) {
      q.splice(0, h);
      h = 0;
    }
    this.txHead = h;
  }

  /** `byte` as the receiver gets it: hit with probability `noise` (see hitByte). */
  throughNoise(byte) {
    if (this.random() >= this.noise) return byte;
    this.hits++;
    return hitByte(byte, Math.floor(this.random() * 10));
  }

  /** Uniform in [0, 1), from the wire's own xorshift32. */
  random() {
    let x = this.rng;
    x ^= x << 13;
    x ^= x >>> 17;
    x ^= x << 5;
    this.rng = x >>> 0;
    return this.rng / 4294967296;
  }

  /** True while the sender's UART is shifting or holds bytes (UARTFR.BUSY). */
  busy(ns) {
    this.advance(ns);
    return this.txHead < this.txq.length || this.freeAt > ns || this.held;
  }

  /** When the next byte reaches the receiver; Infinity if none or held. */
  nextArrival() {
    return this.held || this.flHead === this.flight.length ? Infinity : this.flight[this.flHead + 1];
  }

  /**
   * Hands the receiver every byte that has arrived by `ns`. A byte refused
   * (RX FIFO full) holds the wire; it is offered again at the next call
   * (the receiver calls `release` when it reads its RX FIFO).
   */
  deliver(ns) {
    const f = this.flight;
    const first = this.flHead;
    let h = first;
    const wasHeld = this.held;
    this.held = false;
    while (h < f.length && f[h + 1] <= ns) {
      if (!this.rx.accept(f[h], ns)) {
        this.held = true;
        break;
      }
      h += 2;
      if (wasHeld && h === first + 2) this.retime(h, ns);
    }
    if (h === f.length) {
      f.length = 0;
      h = 0;
    }
    this.flHead = h;
  }

  /**
   * A held byte went in late, at `doneAt`: the wire was blocked until then,
   * so each byte behind it arrives a byte time after the one before, and the
   * next start waits for the last of them.
   */
  retime(h, doneAt) {
    const f = this.flight;
    let t = doneAt;
    for (; h < f.length; h += 2) {
      t += this.byteNs;
      if (f[h + 1] < t) f[h + 1] = t;
      else t = f[h + 1];
    }
    if (this.freeAt < t) this.freeAt = t;
  }

  /** The receiver read its RX FIFO at `ns`: a held byte may go in now. */
  release(ns) {
    if (this.held) this.deliver(ns);
  }

  /** The next arrival of `byte` in flight, or Infinity (for the host's frame ends). */
  arrivalOf(byte) {
    const f = this.flight;
    // A byte with a framing error is still that byte to the host's adapter.
    for (let h = this.flHead; h < f.length; h += 2) if ((f[h] & 0xff) === byte) return f[h + 1];
    return Infinity;
  }

  /** The sender lost power at `ns`: its FIFO and any byte not yet fully sent are gone. */
  cut(ns) {
    this.advance(ns);
    this.txq.length = 0;
    this.txHead = 0;
    const f = this.flight;
    let end = f.length;
    while (end > this.flHead && f[end - 1] > ns) end -= 2;
    f.length = end;
  }
}
