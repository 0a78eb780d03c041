// The link model alone (lib/wire.js): pacing, the TX FIFO, back-pressure.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { FRAMING_ERROR, Wire, hitByte } from '../lib/wire.js';

const BYTE = 10_000; // ns, 1 Mbaud 8N1

/** A receiver with an RX FIFO of `room` entries that nobody reads unless told. */
function receiver(room) {
  const got = [];
  return {
    got,
    fifo: [],
    accept(byte, ns) {
      if (this.fifo.length >= room) return false;
      this.fifo.push(byte);
      got.push([byte, ns]);
      return true;
    },
  };
}

test('bytes arrive one byte time apart, the first one byte time after its write', () => {
  const w = new Wire('t', BYTE, 32);
  const rx = receiver(Infinity);
  w.rx = rx;
  for (let i = 0; i < 5; i++) w.write(i, 1000);
  for (let t = 0; t <= 100_000; t += 500) {
    w.advance(t);
    w.deliver(t);
  }
  assert.deepEqual(
    rx.got,
    [0, 1, 2, 3, 4].map((i) => [i, 1000 + (i + 1) * BYTE]),
  );
});

test('the TX FIFO holds 32: full until a byte goes on the wire, and a write to it while full is lost', () => {
  const w = new Wire('t', BYTE, 32);
  for (let i = 0; i < 33; i++) w.write(i, 0);
  // The first byte went on the wire at once, so 32 wait: full.
  assert.equal(w.queued(0), 32);
  w.write(99, 1);
  assert.equal(w.dropped, 1);
  assert.equal(w.queued(BYTE - 1), 32);
  assert.equal(w.queued(BYTE), 31);
  assert.ok(w.busy(BYTE));
});

test('a full receiver holds the wire: the sender backs up and no byte is lost or reordered', () => {
  const w = new Wire('t', BYTE, 32);
  const rx = receiver(4);
  w.rx = rx;
  for (let i = 0; i < 40; i++) w.write(i, 0); // more than the FIFO: the rest would be dropped
  let t = 0;
  for (; t <= 20 * BYTE; t += 1000) {
    w.advance(t);
    w.deliver(t);
  }
  assert.equal(rx.fifo.length, 4);
  assert.ok(w.held);
  // Nothing new goes out while held: the sender's FIFO stays as it was.
  const queued = w.queued(t);
  assert.equal(w.queued(t + 50 * BYTE), queued);
  // The receiver reads everything, one byte at a time, from t on.
  const seen = [];
  for (; seen.length < 33; t += 1000) {
    w.advance(t);
    w.deliver(t);
    if (rx.fifo.length) {
      seen.push(rx.fifo.shift());
      w.release(t);
    }
  }
  assert.deepEqual(seen, [...Array(33).keys()]);
  assert.equal(w.dropped, 7);
  // Arrival times never closer than a byte time.
  for (let k = 1; k < rx.got.length; k++) assert.ok(rx.got[k][1] - rx.got[k - 1][1] >= BYTE - 1000);
});

test('a sender that loses power: queued bytes and the one half sent are gone', () => {
  const w = new Wire('t', BYTE, 32);
  const rx = receiver(Infinity);
  w.rx = rx;
  for (let i = 0; i < 4; i++) w.write(i, 0);
  w.cut(BYTE + BYTE / 2); // byte 0 has arrived, byte 1 is half way
  for (let t = 0; t < 10 * BYTE; t += 1000) w.deliver(t);
  assert.deepEqual(
    rx.got.map(([b]) => b),
    [0],
  );
});

test('noise hits each bit of a byte on the wire alike: start, data or stop', () => {
  assert.equal(hitByte(0x5a, 0), null, 'a start bit hit: the receiver misses the byte');
  for (let bit = 1; bit <= 8; bit++) assert.equal(hitByte(0x5a, bit), 0x5a ^ (1 << (bit - 1)));
  assert.equal(hitByte(0x5a, 9), 0x5a | FRAMING_ERROR, 'a stop bit hit: a framing error');
});

test('a noisy wire hits about its share of bytes, the same ones every run, and keeps the line time', () => {
  const run = () => {
    const w = new Wire('board 3 UART1 TX', BYTE, Infinity, 0.1);
    const rx = receiver(Infinity);
    w.rx = rx;
    for (let i = 0; i < 10_000; i++) w.write(0x41, 0);
    const end = 10_001 * BYTE;
    w.advance(end);
    w.deliver(end);
    return { w, got: rx.got };
  };
  const { w, got } = run();
  assert.ok(w.hits > 900 && w.hits < 1100, `${w.hits} of 10000 hit at 0.1`);
  const changed = got.filter(([b]) => b !== 0x41).length;
  const missed = 10_000 - got.length;
  const framing = got.filter(([b]) => b & FRAMING_ERROR).length;
  assert.equal(changed + missed, w.hits, 'every hit shows');
  assert.ok(missed > 50 && framing > 50, `${missed} missed, ${framing} framing errors`);
  // Missed bytes still took their line time.
  assert.equal(w.freeAt, 10_000 * BYTE);
  assert.deepEqual(run().got, got, 'seeded by the wire: a run repeats');
  const clean = new Wire('t', BYTE, Infinity);
  assert.equal(clean.noise, 0);
});
