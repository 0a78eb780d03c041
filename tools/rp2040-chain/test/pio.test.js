// The PIO spare links: the firmware's PIO UARTs, clocked in emulated time
// by lib/pio.js and wired to the board after next, carry whole frames.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readBootrom, readElf } from '../lib/image.js';
import { Chain } from '../lib/chain.js';
import { BOOTROM, ELF, FLAG, MSG, frames, missingImages } from './helpers.js';

const skip = missingImages() ?? false;

/** Bytes each spare receiver of `board` pushes (state machine 1: down spare, 3: up spare). */
function tap(board, sm) {
  const got = [];
  const fifo = board.pio.pio.machines[sm].rxFIFO;
  const push = fifo.push.bind(fifo);
  fifo.push = (word) => {
    got.push(word >>> 24); // uart_rx shifts right: the byte is the word's top 8 bits
    push(word);
  };
  return got;
}

test('boards two apart exchange heartbeats over their PIO spare links, both ways', { skip, timeout: 120e3 }, () => {
  const chain = new Chain({ bootrom: readBootrom(BOOTROM), segments: readElf(ELF), boards: 3, baud: 1e6, bypass: true });
  const [first, , last] = chain.boards;
  const down = tap(first, 1); // from board 2's up spare
  const up = tap(last, 3); // from board 0's down spare
  const unwired = tap(chain.boards[1], 1); // board 1 has no board 3
  chain.run(400e6);
  for (const [name, bytes] of [['board 0 from board 2', down], ['board 2 from board 0', up]]) {
    const { frames: fs } = frames(Buffer.from(bytes)); // throws on a bad CRC
    assert.ok(fs.length >= 3, `${name}: ${fs.length} frames`);
    assert.ok(fs.every((f) => f.variant === MSG.HEARTBEAT), `${name}: ${fs.map((f) => f.variant)}`);
    assert.ok(fs.some((f) => f.flags & FLAG.SYN), `${name}: a spare link starts with SYN`);
  }
  assert.equal(unwired.length, 0, 'a receiver with nothing wired hears nothing');
  // Parked between bytes: far fewer PIO cycles than 8 a bit time for 400 ms.
  assert.ok(first.pio.cycle < 0.1 * 400e6 / 125, `${first.pio.cycle} PIO cycles run`);
});
