// The PIO spare links: the firmware's PIO UARTs, clocked in emulated time
// by lib/pio.js and wired to the board after next, carry whole frames.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readBootrom, readElf } from '../lib/image.js';
import { Chain } from '../lib/chain.js';
import { BOOTROM, ELF, FLAG, MSG, ackFrame, frames, missingImages } from './helpers.js';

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

test("the host's spare port and board 1 hear each other over board 1's up spare link", { skip, timeout: 120e3 }, () => {
  const chain = new Chain({ bootrom: readBootrom(BOOTROM), segments: readElf(ELF), boards: 2, baud: 1e6, bypass: true });
  chain.run(300e6);
  const before = frames(chain.collectSpare()).frames; // throws on a bad CRC
  assert.ok(before.length >= 3, `${before.length} frames from board 1's up spare`);
  assert.ok(before.every((f) => f.variant === MSG.HEARTBEAT), `${before.map((f) => f.variant)}`);
  assert.ok(before.every((f) => !(f.flags & FLAG.ACK)), 'nothing heard from the host yet: no acknowledgement');
  // The host's bare acknowledgements, bit by bit into GP9: board 1 now has
  // heard this link, and says so in every frame.
  for (let i = 0; i < 4; i++) {
    chain.sendSpare(ackFrame(0, 0));
    chain.run(chain.now + 50e6);
  }
  chain.run(chain.now + 200e6);
  const after = frames(chain.collectSpare()).frames;
  assert.ok(after.some((f) => f.flags & FLAG.ACK), `board 1 acknowledges the host: ${after.map((f) => f.flags)}`);
  assert.equal(frames(chain.collect()).frames.every((f) => f.variant === MSG.HEARTBEAT), true, 'board 0 only beats');
});
