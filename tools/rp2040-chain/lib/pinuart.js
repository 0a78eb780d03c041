// The host's spare port: a UART of the host's own (a USB-serial adapter)
// wired to two pins of board 1, its up spare link (GP8 TX, GP9 RX), so that
// with board 0 dead the host still reaches the chain (the paper's bypass of
// the first transputer). The board's side is its PIO UART; this is the
// adapter's, bit by bit in emulated time: what it sends becomes level
// changes on the board's RX pin, and the board's TX pin is sampled at the
// middle of each bit, as a UART receiver does.

import { GPIOPinState } from 'rp2040js';

export class PinUart {
  /**
   * @param {import('./board.js').Board} board
   * @param {number} txPin the board's output this port hears
   * @param {number} rxPin the board's input this port drives
   * @param {number} latencyNs at least the chain's quantum (see `wirePin`)
   */
  constructor(board, txPin, rxPin, baud, latencyNs) {
    this.board = board;
    this.rxPin = rxPin;
    this.bitNs = 1e9 / baud;
    this.latencyNs = latencyNs;
    this.sendFree = 0; // when the next start bit may go out
    this.edges = []; // [ns, high] of the board's TX pin, in time order
    this.head = 0; // edges before this one are decoded
    this.line = true; // the TX line's level after the decoded edges: idle high
    this.received = [];
    this.frameEnds = 0; // 0x00 bytes among them
    board.rp.gpio[txPin].addListener((state) => {
      if (!board.dead) this.edges.push([board.pio.nowNs + latencyNs, state !== GPIOPinState.Low]);
    });
  }

  /** Bytes from the host, on the wire from `now` on, after any still going out. */
  send(bytes, now) {
    let t = Math.max(this.sendFree, now + this.latencyNs);
    const { pio } = this.board;
    for (const byte of bytes) {
      // 8N1, least significant bit first; only changes reach the pin.
      let level = true;
      for (let k = 0; k < 10; k++) {
        const bit = k === 0 ? false : k === 9 ? true : ((byte >> (k - 1)) & 1) === 1;
        if (bit !== level) pio.input(Math.round(t + k * this.bitNs), this.rxPin, bit);
        level = bit;
      }
      t += 10 * this.bitNs;
    }
    this.sendFree = t;
  }

  /** Decodes every byte the board sent whose stop bit is over by `now`. */
  poll(now) {
    const { edges, bitNs } = this;
    while (this.head < edges.length) {
      const [start, high] = edges[this.head];
      if (high || !this.line) {
        // Not a start bit: the line going high, or low again (a break).
        this.line = high;
        this.head++;
        continue;
      }
      const stopAt = start + 9.5 * bitNs;
      if (stopAt > now) break;
      let j = this.head;
      let level = false;
      const at = (t) => {
        while (j + 1 < edges.length && edges[j + 1][0] <= t) level = edges[++j][1];
        return level;
      };
      let byte = 0;
      for (let k = 0; k < 8; k++) if (at(start + (1.5 + k) * bitNs)) byte |= 1 << k;
      const framed = at(stopAt);
      this.head = j + 1;
      this.line = level;
      // A byte without its stop bit is dropped, as a UART flags a framing error.
      if (framed) {
        this.received.push(byte);
        if (byte === 0) this.frameEnds++;
      }
    }
    if (this.head > 4096) {
      edges.splice(0, this.head);
      this.head = 0;
    }
  }

  /** What the host has heard so far, forgotten once taken. */
  collect() {
    const out = Buffer.from(this.received);
    this.received.length = 0;
    this.frameEnds = 0;
    return out;
  }
}
