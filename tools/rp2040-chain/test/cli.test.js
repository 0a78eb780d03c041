// What chain.js says about bad input and broken boards. Needs neither the
// firmware nor the ROM (the images here never call into the ROM).
import { test, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import { mkdtempSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { CHAIN_JS } from './helpers.js';

const dir = mkdtempSync(join(tmpdir(), 'rp2040-chain-'));
after(() => rmSync(dir, { recursive: true, force: true }));
const rom = join(dir, 'rom.bin');
writeFileSync(rom, Buffer.alloc(16384)); // the right size; never run
const notElf = join(dir, 'not.elf');
writeFileSync(notElf, 'hello');

const run = (...args) => spawnSync(process.execPath, [CHAIN_JS, ...args], { input: '', encoding: 'utf8' });

test('a missing ELF: exit 2, naming the file', () => {
  const r = run('--elf', join(dir, 'nope.elf'), '--bootrom', rom);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /firmware ELF .*nope\.elf: no such file/);
  assert.equal(r.stdout, '');
});

test('a file that is not an ELF: exit 2, naming the file', () => {
  const r = run('--elf', notElf, '--bootrom', rom);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /not\.elf: not an ELF file/);
});

test('a boot ROM of the wrong size: exit 2, naming the file', () => {
  const r = run('--elf', notElf, '--bootrom', notElf);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /boot ROM .*not\.elf: 5 bytes, expected 16384/);
});

test('a missing boot ROM: exit 2, naming the file', () => {
  const r = run('--elf', notElf, '--bootrom', join(dir, 'none.bin'));
  assert.equal(r.status, 2);
  assert.match(r.stderr, /boot ROM .*none\.bin: no such file/);
});

test('bad arguments: exit 2 with the usage', () => {
  assert.equal(run('--boards', '0').status, 2);
  const r = run('--elf', notElf);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /--bootrom is required/);
  assert.match(r.stderr, /usage: chain\.js/);
  for (const noise of ['0.5', '-1', 'x', '']) {
    const n = run('--elf', notElf, '--bootrom', rom, '--noise', noise);
    assert.equal(n.status, 2, `--noise ${noise}`);
    assert.match(n.stderr, /--noise must be a probability from 0 to 0\.1/);
  }
});

/** A minimal ARM ELF: one PT_LOAD of `code` at 0x10000000 (where boot2 would be). */
function tinyElf(code) {
  const h = Buffer.alloc(52 + 32);
  h.writeUInt32BE(0x7f454c46, 0);
  h[4] = 1; // 32-bit
  h[5] = 1; // little endian
  h[6] = 1;
  h.writeUInt16LE(2, 16); // ET_EXEC
  h.writeUInt16LE(40, 18); // EM_ARM
  h.writeUInt32LE(1, 20);
  h.writeUInt32LE(0x10000001, 24);
  h.writeUInt32LE(52, 28); // e_phoff
  h.writeUInt16LE(52, 40);
  h.writeUInt16LE(32, 42);
  h.writeUInt16LE(1, 44);
  const p = 52;
  h.writeUInt32LE(1, p); // PT_LOAD
  h.writeUInt32LE(84, p + 4); // p_offset
  h.writeUInt32LE(0x10000000, p + 8);
  h.writeUInt32LE(0x10000000, p + 12);
  h.writeUInt32LE(code.length, p + 16);
  h.writeUInt32LE(code.length, p + 20);
  return Buffer.concat([h, code]);
}

for (const [name, code, says] of [
  ['a UDF (a panic)', [0x00, 0xbf, 0x00, 0xde], /board 1: breakpoint \(BKPT\/UDF 0x0\) at PC 0x10000002/],
  ['a branch to itself (a default handler)', [0x00, 0xbf, 0xfe, 0xe7], /board 1: locked up .* at PC 0x10000002/],
]) {
  test(`a board that hits ${name} is reported once on stderr and stopped`, () => {
    const elf = join(dir, 'fault.elf');
    writeFileSync(elf, tinyElf(Buffer.from(code))); // nop, then the fault
    // R 1 ms, C 1, R 2 ms, C 1, Q: the cycle count must not move after the fault.
    const rec = Buffer.alloc(9 + 2 + 9 + 2 + 1);
    rec[0] = 0x52;
    rec.writeBigUInt64LE(1_000_000n, 1);
    rec[9] = 0x43;
    rec[10] = 1;
    rec[11] = 0x52;
    rec.writeBigUInt64LE(2_000_000n, 12);
    rec[20] = 0x43;
    rec[21] = 1;
    rec[22] = 0x51;
    const r = spawnSync(process.execPath, [CHAIN_JS, '--elf', elf, '--bootrom', rom, '--boards', '2'], { input: rec });
    assert.equal(r.status, 0, r.stderr.toString());
    const err = r.stderr.toString();
    assert.match(err, says);
    assert.equal(err.match(/board 1:/g).length, 1, err);
    const out = r.stdout;
    // 'O' with nothing from either port: 13 bytes and a zero length (4).
    const o = 13 + 4;
    assert.equal(out.length, o + 9 + o + 9);
    assert.equal(out[o], 0x63);
    assert.equal(out.readBigUInt64LE(o + 1), out.readBigUInt64LE(o + 9 + o + 1));
    assert.equal(Number(out.readBigUInt64LE(o + 9 + 1)), 2_000_000); // 'O' now_ns
  });
}
