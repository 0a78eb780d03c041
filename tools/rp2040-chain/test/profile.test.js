// The profiler's naming: Rust symbols demangled, the firmware's own symbols
// found, and a profiled board sampling where its cycles went.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { demangle, readSymbols } from '../lib/image.js';
import { ELF, TOOL, missingImages } from './helpers.js';

test('legacy Rust names are demangled, hash dropped', () => {
  assert.equal(demangle('_ZN8firmware5trace11V3$LT$S$GT$3dot17h3a4e6e05999f47cfE'), 'firmware::trace::V3<S>::dot');
  assert.equal(
    demangle('_ZN63_$LT$firmware..scalar..Q16$u20$as$u20$core..ops..arith..Mul$GT$3mul17h92bfc5bc0bb92b6aE'),
    '<firmware::scalar::Q16 as core::ops::arith::Mul>::mul',
  );
  assert.equal(demangle('__aeabi_uidiv'), '__aeabi_uidiv');
});

test('the firmware ELF names its functions, and profile.js sums samples by them', { skip: missingImages() ?? false }, () => {
  const symbols = readSymbols(ELF);
  const run = symbols.find((s) => s.name === 'firmware::board::run_spares');
  assert.ok(run, 'firmware::board::run_spares (the main loop) among the symbols');
  assert.ok(symbols.every((s, i) => i === 0 || symbols[i - 1].addr <= s.addr), 'sorted by address');
  const dir = mkdtempSync(join(tmpdir(), 'profile-'));
  try {
    const samples = join(dir, 'p.board0');
    // Three samples inside board::run_spares (one with the Thumb bit), one in the ROM.
    writeFileSync(samples, `${run.addr.toString(16)} 2\n${(run.addr + 1).toString(16)} 1\n100 1\n`);
    const r = spawnSync(process.execPath, [join(TOOL, 'profile.js'), '--elf', ELF, samples], { encoding: 'utf8' });
    assert.equal(r.status, 0, r.stderr);
    assert.match(r.stdout, /^4 samples/);
    assert.match(r.stdout, / 75\.0% {2}firmware::board::run_spares\n/);
    assert.match(r.stdout, / 25\.0% {2}\(boot ROM\)\n/);
    assert.ok(readFileSync(samples, 'utf8').length > 0);
  } finally {
    rmSync(dir, { recursive: true, force: true });
  }
});
