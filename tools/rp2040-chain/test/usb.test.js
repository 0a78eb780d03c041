// lib/usb.js's bus timing, without a board.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { packetNs } from '../lib/usb.js';

test('a full-speed bulk packet takes its bits at 12 Mbit/s, stuffed at worst', () => {
  // 64 bytes: token 35 + data 43 + 512 + handshake 19 + turnarounds 16 bits, x 7/6.
  assert.equal(packetNs(64), Math.round((625 * 7) / 6 / 12e-3));
  assert.ok(packetNs(64) > 55e3 && packetNs(64) < 65e3);
  // Under full speed's best, 19 packets of 64 bytes a 1 ms frame.
  assert.ok(64 / packetNs(64) < (19 * 64) / 1e6);
  assert.ok(packetNs(1) < packetNs(64));
});
