// N boards in a row, stepped in lockstep on one emulated clock.
//
//   host ── board 0 ── board 1 ── ... ── board N-1 ── (nothing)
//         UART0   UART1 UART0           UART0   UART1
//    (or USB)
//
// With hostLink 'usb' the host is on board 0's own USB port (lib/usb.js)
// and board 0's UART0 is loose, as on a Pico plugged into the PC. With
// bypass, each board's PIO spare links (firmware/boards/common/rp/spare.rs)
// are wired to the board after next:
//
//   board i GP6 (down spare TX) ──> board i+2 GP9 (up spare RX)
//   board i GP7 (down spare RX) <── board i+2 GP8 (up spare TX)
//
// and the host has a spare port of its own (lib/pinuart.js) on board 1's
// up spare link, board 1 GP8/GP9, as board -1 would be: with board 0 dead
// the host reaches the rest of the chain there.
import { Board } from './board.js';
import { PinUart } from './pinuart.js';
import { UsbHost } from './usb.js';
import { wirePin } from './pio.js';
import { FRAMING_ERROR, SINK, Wire } from './wire.js';

const FIFO = 32;
// The spare links' pins (firmware/boards/common/rp/spare.rs).
const SPARE = { downTx: 6, downRx: 7, upTx: 8, upRx: 9 };

export class Chain {
  /**
   * @param {{bootrom:Uint32Array, segments:object[], boards:number, baud:number, hostLink?:'uart'|'usb', bypass?:boolean, noise?:number, verbose?:boolean}} o
   *   noise: each byte on every UART line is hit with this probability (lib/wire.js)
   */
  constructor(o) {
    // 8N1: a start bit, 8 data bits and a stop bit on the wire per byte.
    this.byteNs = Math.round(10e9 / o.baud);
    // The quantum: how far one board may run ahead of the others. A byte
    // written at t reaches the other end no sooner than t + byteNs, so with
    // a quantum of at most one byte time every byte that arrives during a
    // quantum was already on the wire when the quantum began: each board can
    // run its whole quantum alone and still be handed every byte at its exact
    // arrival time. Any larger and a byte could be due before it was sent;
    // any smaller only adds overhead.
    this.quantum = this.byteNs;
    this.now = 0; // ns, the time every live board has reached
    this.fromHost = []; // bytes board 0 sent to the host, not yet collected
    this.frameEnds = 0; // 0x00 bytes among them (each ends a frame)
    this.boards = [];
    for (let i = 0; i < o.boards; i++) {
      this.boards.push(new Board(i, o.bootrom, o.segments, { baud: o.baud, verbose: o.verbose }));
    }
    // up[i]: board i's UART0 TX, towards the host; down[i]: its UART1 TX.
    this.toHost = null;
    const noise = o.noise ?? 0;
    this.hostTx = new Wire('host TX', this.byteNs, Infinity, noise); // the host's adapter has no FIFO limit
    const up = this.boards.map((_, i) => new Wire(`board ${i} UART0 TX`, this.byteNs, FIFO, noise));
    const down = this.boards.map((_, i) => new Wire(`board ${i} UART1 TX`, this.byteNs, FIFO, noise));
    const usb = o.hostLink === 'usb';
    this.boards.forEach((b, i) => {
      const fromAbove = i > 0 ? down[i - 1] : usb ? null : this.hostTx;
      b.connect(0, up[i], fromAbove);
      b.connect(1, down[i], i + 1 < o.boards ? up[i + 1] : null); // the last UART1 RX hears nothing
    });
    // The last board's UART1 TX keeps the default sink: an unconnected pin.
    const heard = (byte) => {
      this.fromHost.push(byte);
      if (byte === 0) this.frameEnds++;
    };
    this.usb = usb ? new UsbHost(this.boards[0].rp, (bytes) => bytes.forEach(heard)) : null;
    if (!usb) {
      this.toHost = up[0];
      up[0].rx = {
        // The host's adapter hands on a byte with a framing error as it came.
        accept: (byte) => {
          heard(byte & 0xff);
          return true;
        },
      };
    }
    this.wires = [this.hostTx, ...up, ...down];
    if (o.bypass) {
      for (let i = 0; i + 2 < o.boards; i++) {
        const [near, far] = [this.boards[i], this.boards[i + 2]];
        wirePin(near, SPARE.downTx, far, SPARE.upRx, this.quantum);
        wirePin(far, SPARE.upTx, near, SPARE.downRx, this.quantum);
      }
    }
    this.spare = o.bypass && o.boards >= 2 ? new PinUart(this.boards[1], SPARE.upTx, SPARE.upRx, o.baud, this.quantum) : null;
  }

  /** Bytes from the host's spare port into board 1's up spare link (none without one). */
  sendSpare(bytes) {
    this.spare?.send(bytes, this.now);
  }

  /** Everything board 1 has sent the host's spare port so far, and forgets it. */
  collectSpare() {
    return this.spare ? this.spare.collect() : Buffer.alloc(0);
  }

  /** Bytes from the host into board 0, from now on, after any still queued. */
  send(bytes) {
    if (this.usb) this.usb.send(bytes);
    else for (const b of bytes) this.hostTx.write(b, this.now);
  }

  /** One byte into board 0's UART0 with its stop bit hit by the line: a framing error. */
  sendFramingError(byte) {
    this.hostTx.write(byte | FRAMING_ERROR, this.now);
  }

  /** Everything board 0 has sent the host so far, and forgets it. */
  collect() {
    const out = Buffer.from(this.fromHost);
    this.fromHost.length = 0;
    this.frameEnds = 0;
    return out;
  }

  kill(i) {
    this.boards[i].powerOff();
  }

  /**
   * Runs every live board until `deadline` ns, or, with `untilFrameEnd`,
   * until the moment a 0x00 has reached the host if that is sooner (on the
   * spare port, by the end of that quantum). Returns whether it stopped for
   * a frame end.
   */
  run(deadline, untilFrameEnd = false) {
    const { boards, wires, toHost, spare } = this;
    const ended = () => this.frameEnds > 0 || (spare !== null && spare.frameEnds > 0);
    while (this.now < deadline) {
      if (untilFrameEnd && ended()) return true;
      const t = this.now;
      // Put every byte whose start bit is due by t on its wire, so arrivals
      // in [t, t + quantum) are all known before any board runs.
      for (const w of wires) w.advance(t);
      let end = t + this.quantum;
      if (end > deadline) end = deadline;
      if (untilFrameEnd && toHost) {
        const z = toHost.arrivalOf(0);
        if (z < end) end = z; // stop on the very nanosecond the frame ended
      }
      for (const b of boards) b.runTo(end);
      this.now = end;
      toHost?.deliver(end);
      // Wires into nothing (the last UART1, a dead board) have no board to
      // take their bytes: let them fall off the end.
      for (const w of wires) if (w.rx === SINK) w.deliver(end);
      spare?.poll(end);
    }
    return untilFrameEnd && ended();
  }
}
