#!/usr/bin/env node
// Where an emulated Pico spent its cycles, by function.
//
//   RAYCHAIN_RP2040_PROFILE=/tmp/p raychain render SCENE --rp2040 1 …
//   node profile.js --elf FILE /tmp/p.board0 [--top N]
//
// Each board of a profiled chain samples its PC every 97 cycles (see
// lib/board.js); this names the function holding each sample, from the
// ELF's own symbol table (after inlining: a Q16 multiply inlined into
// V3::dot counts as V3::dot), and prints each function's share. A sample
// in the boot ROM is named with its caller: the link register's function,
// or past the hal's thunks the first code address on the stack.
import { readFileSync } from 'node:fs';
import { readSymbols } from './lib/image.js';

const argv = process.argv.slice(2);
const opt = (name, fallback) => {
  const i = argv.indexOf(`--${name}`);
  if (i < 0) return fallback;
  const v = argv[i + 1];
  argv.splice(i, 2);
  return v;
};
const elf = opt('elf');
const top = Number(opt('top', 25));
if (!elf || argv.length === 0 || !(top > 0)) {
  process.stderr.write('usage: profile.js --elf FILE SAMPLES... [--top N]\n');
  process.exit(2);
}
const symbols = readSymbols(elf); // sorted by address
const nameOf = (pc) => {
  let lo = 0;
  let hi = symbols.length - 1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (symbols[mid].addr <= pc) lo = mid + 1;
    else hi = mid - 1;
  }
  const s = symbols[hi];
  if (s && pc < s.addr + Math.max(s.size, 1)) return s.name;
  return pc < 0x4000 ? '(boot ROM)' : '(no symbol)';
};

// A boot-ROM sample's callers (see lib/board.js), as named above.
const romCaller = (list) => {
  const names = list.split(',').map((a) => nameOf(parseInt(a, 16) & ~1));
  const isThunk = (n) => n.startsWith('__aeabi_') || n.startsWith('(');
  if (!isThunk(names[0])) return names[0];
  const past = names.slice(1).find((n) => !isThunk(n));
  return past ? `${names[0]} <- ${past}` : names[0];
};

const shares = new Map();
let total = 0;
for (const path of argv) {
  for (const line of readFileSync(path, 'utf8').split('\n')) {
    const [pc, n, callers] = line.split(' ');
    if (!n) continue;
    const name = callers ? `(boot ROM) <- ${romCaller(callers)}` : nameOf(parseInt(pc, 16) & ~1);
    shares.set(name, (shares.get(name) ?? 0) + Number(n));
    total += Number(n);
  }
}
console.log(`${total} samples (one every 97 cycles) from ${argv.join(', ')}`);
for (const [name, n] of [...shares].sort((a, b) => b[1] - a[1]).slice(0, top)) {
  console.log(`${((100 * n) / total).toFixed(1).padStart(5)}%  ${name}`);
}
