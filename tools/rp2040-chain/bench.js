#!/usr/bin/env node
// Speed and cost figures from a replayed host session, in lockstep.
//
//   node bench.js --elf FILE --bootrom FILE --boards N --trace FILE [--pixels P]
//
// The trace is chain.js --pty --trace's stderr while a real host ran against
// it (e.g. `raychain render scenes/whitted.toml --port PTY --size 32x32`).
// Each chunk the host wrote is sent again once as many replies (frames other
// than heartbeats) have come back as had when the host wrote it, so the
// boards see the same requests in the same order, paced by their own
// answers rather than by the host's wall clock. Prints emulated time, cycles
// per board, cycles per wall second, and with --pixels cycles per pixel.
import { performance } from 'node:perf_hooks';
import { readFileSync } from 'node:fs';
import { readBootrom, readElf } from './lib/image.js';
import { Chain } from './lib/chain.js';

const HEARTBEAT = 11; // protocol::Message::Heartbeat's postcard variant
const PIXELS = 7; // protocol::Message::Pixels
const BOOT_NS = 50e6; // let every board come up before the first request
const STEP_NS = 10e6; // run at most this far between looks for replies
const QUIET_NS = 500e6; // after the last chunk: done once this long without a reply

const args = {};
for (let i = 2; i + 1 < process.argv.length; i += 2) {
  if (!process.argv[i].startsWith('--')) break;
  args[process.argv[i].slice(2)] = process.argv[i + 1];
}
if (!args.elf || !args.bootrom || !args.trace) {
  process.stderr.write('usage: bench.js --elf FILE --bootrom FILE --boards N --trace FILE [--pixels P]\n');
  process.exit(2);
}
const chunks = readFileSync(args.trace, 'utf8')
  .split('\n')
  .map((l) => /^trace .* after (\d+) replies: host -> chain (.*)$/.exec(l))
  .filter(Boolean)
  .map((m) => ({ after: Number(m[1]), bytes: Buffer.from(m[2].replace(/ /g, ''), 'hex') }));

const chain = new Chain({
  bootrom: readBootrom(args.bootrom),
  segments: readElf(args.elf),
  boards: Number(args.boards ?? 1),
  baud: Number(args.baud ?? 1e6),
});
const t0 = performance.now();
chain.run(BOOT_NS);
let replies = 0;
let pixelFrames = 0;
let frame = [];
let lastReply = chain.now;
let next = 0;
let cyclesAtFirst = 0;
while (next < chunks.length || chain.now - lastReply < QUIET_NS) {
  while (next < chunks.length && chunks[next].after <= replies) {
    if (next === 0) cyclesAtFirst = chain.boards.reduce((a, b) => a + b.cycles, 0);
    chain.send(chunks[next++].bytes);
  }
  chain.run(chain.now + STEP_NS, true);
  for (const b of chain.collect()) {
    if (b !== 0) {
      frame.push(b);
      continue;
    }
    const variant = frame.length === 0 ? null : frame[0] === 1 ? 0 : frame[1];
    if (variant !== null && variant !== HEARTBEAT) {
      replies++;
      lastReply = chain.now;
      if (variant === PIXELS) pixelFrames++;
    }
    frame = [];
  }
}
const wall = (performance.now() - t0) / 1e3;
const cycles = chain.boards.map((b) => b.cycles);
const total = cycles.reduce((a, b) => a + b, 0);
console.log(`boards ${chain.boards.length}, ${chunks.length} host chunks, ${replies} replies, ${pixelFrames} Pixels frames`);
console.log(`emulated ${(chain.now / 1e9).toFixed(4)} s (last reply at ${(lastReply / 1e9).toFixed(4)} s), wall ${wall.toFixed(2)} s`);
console.log(`cycles per board: ${cycles.join(' ')}; total ${total}`);
console.log(`${(total / wall / 1e6).toFixed(1)} M cycles per wall second (all boards), ${((total / wall / 1e6) / chain.boards.length).toFixed(1)} M per board`);
if (args.pixels) {
  const job = total - cyclesAtFirst;
  console.log(`${Math.round(job / Number(args.pixels))} cycles per pixel (all cycles from the first request on, over ${args.pixels} pixels)`);
}
