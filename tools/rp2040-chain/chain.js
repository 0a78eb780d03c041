#!/usr/bin/env node
// A chain of emulated RP2040s running the real raychain firmware, stepped
// in lockstep on one emulated clock. See README.md for the record protocol.
//
//   node chain.js --elf FILE --bootrom FILE --boards N [--baud B] [--host-link uart|usb] [--bypass] [--noise P] [--pty [--unthrottled] | --stdio] [--verbose] [--trace]
//
// --host-link usb: the host on board 0's own USB port instead of its UART0;
// --bypass: each board's PIO spare links wired to the board after next;
// --noise P: each byte on every UART line is hit with probability P (0 to
// 0.1): a bit flipped, the byte missed, or a framing error (lib/wire.js);
// --verbose: rp2040js's own info messages, and in --pty mode a progress line
// every 5 s; --trace: in --pty mode, every chunk the host writes, with how
// many frames had reached the host before it (bench.js replays such a trace);
// --unthrottled: in --pty mode, let emulated time run ahead of the wall clock
// while the boards sleep.
import { readBootrom, readElf, ImageError } from './lib/image.js';
import { Chain } from './lib/chain.js';
import { serveStdio, ProtocolError } from './lib/stdio.js';
import { servePty } from './lib/serve-pty.js';

const USAGE = 'usage: chain.js --elf FILE --bootrom FILE --boards N [--baud B] [--host-link uart|usb] [--bypass] [--noise P] [--pty [--unthrottled] | --stdio] [--verbose] [--trace]';

function usage(msg) {
  process.stderr.write(`${msg}\n${USAGE}\n`);
  process.exit(2);
}

function parseArgs(argv) {
  const o = { elf: null, bootrom: null, boards: 1, baud: 1_000_000, hostLink: 'uart', bypass: false, noise: 0, mode: 'stdio', verbose: false, trace: false, unthrottled: false };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) usage(`${a} needs a value`);
      return argv[++i];
    };
    const int = (name, v, min, max) => {
      const n = Number(v);
      if (!Number.isInteger(n) || n < min || n > max) usage(`${name} must be a whole number from ${min} to ${max}, not ${v}`);
      return n;
    };
    if (a === '--elf') o.elf = value();
    else if (a === '--bootrom') o.bootrom = value();
    else if (a === '--boards') o.boards = int('--boards', value(), 1, 255);
    else if (a === '--baud') o.baud = int('--baud', value(), 1200, 10_000_000);
    else if (a === '--host-link') {
      o.hostLink = value();
      if (o.hostLink !== 'uart' && o.hostLink !== 'usb') usage(`--host-link is uart or usb, not ${o.hostLink}`);
    } else if (a === '--bypass') o.bypass = true;
    else if (a === '--noise') {
      const v = value();
      o.noise = Number(v);
      if (v.trim() === '' || !(o.noise >= 0 && o.noise <= 0.1)) usage(`--noise must be a probability from 0 to 0.1, not ${v}`);
    }
    else if (a === '--pty') o.mode = 'pty';
    else if (a === '--stdio') o.mode = 'stdio';
    else if (a === '--verbose' || a === '-v') o.verbose = true;
    else if (a === '--trace') o.trace = true;
    else if (a === '--unthrottled') o.unthrottled = true;
    else if (a === '--help' || a === '-h') {
      process.stdout.write(`${USAGE}\n`);
      process.exit(0);
    } else usage(`unknown argument ${a}`);
  }
  if (!o.elf) usage('--elf is required');
  if (!o.bootrom) usage('--bootrom is required');
  return o;
}

async function main() {
  const o = parseArgs(process.argv.slice(2));
  let bootrom, segments;
  try {
    bootrom = readBootrom(o.bootrom);
    segments = readElf(o.elf);
  } catch (e) {
    if (!(e instanceof ImageError)) throw e;
    process.stderr.write(`error: ${e.message}\n`);
    process.exit(2);
  }
  const chain = new Chain({ bootrom, segments, boards: o.boards, baud: o.baud, hostLink: o.hostLink, bypass: o.bypass, noise: o.noise, verbose: o.verbose });
  if (o.mode === 'pty') await servePty(chain, o);
  else await serveStdio(chain, process.stdin, process.stdout);
}

main().catch((e) => {
  process.stderr.write(`error: ${e instanceof ProtocolError ? `record protocol: ${e.message}` : (e.stack ?? e)}\n`);
  process.exit(1);
});
