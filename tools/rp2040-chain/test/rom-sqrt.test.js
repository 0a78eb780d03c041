// The boot ROM's f32 square root, which the Pico firmware takes instead of
// libm's (firmware feature board-sqrtf), against a correctly rounded one:
// the pictures stay the simulated chain's only if every root is the same.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync } from 'node:fs';
import { RP2040 } from 'rp2040js';
import { readBootrom } from '../lib/image.js';
import { BOOTROM } from './helpers.js';

const noRom = existsSync(BOOTROM) ? false : `no boot ROM at ${BOOTROM} (set RAYCHAIN_RP2040_BOOTROM)`;
if (noRom && process.env.RAYCHAIN_REQUIRE_RP2040) throw new Error(`RAYCHAIN_REQUIRE_RP2040 is set but ${noRom}`);

/** A soft float routine's address: the ROM data table's 'SF' entry is their table. */
function softFloat(rp, offset) {
  const half = (a) => rp.readUint16(a);
  let entry = half(0x16); // the data table: (code, address) halfword pairs, ending in 0
  for (; half(entry) !== 0; entry += 4) {
    if (half(entry) === 0x4653 /* 'S','F' */) return rp.readUint32(half(entry + 2) + offset);
  }
  throw new Error('no soft float table in the ROM');
}
const [FADD, FMUL, FDIV, FSQRT] = [0x00, 0x08, 0x0c, 0x18];

const f32 = new Float32Array(1);
const u32 = new Uint32Array(f32.buffer);
const bitsOf = (x) => ((f32[0] = x), u32[0]);
const valueOf = (b) => ((u32[0] = b), f32[0]);
const subnormal = (b) => (b & 0x7f800000) === 0 && (b & 0x007fffff) !== 0;

/** Calls the ROM routine at `offset` of the soft float table on f32 bit patterns. */
function romCaller() {
  const rp = new RP2040();
  rp.loadBootrom(readBootrom(BOOTROM));
  const RETURN = 0x20000000; // where a call "returns": stop there
  return (offset, ...args) => {
    const core = rp.core;
    args.forEach((a, i) => (core.registers[i] = a));
    core.SP = 0x20040000;
    core.LR = RETURN | 1;
    core.PC = softFloat(rp, offset) & ~1;
    for (let steps = 0; core.PC !== RETURN; steps++) {
      assert.ok(steps < 10_000, `ROM routine ${offset} did not return`);
      core.executeInstruction();
    }
    return core.registers[0] >>> 0;
  };
}

test("the ROM's fsqrt is correctly rounded on every f32 its arithmetic makes", { skip: noRom }, () => {
  const call = romCaller();
  // A double root rounded once to f32 is the correctly rounded f32 root
  // (53 bits are over twice 24 + 2).
  const exact = (bits) => bitsOf(Math.fround(Math.sqrt(valueOf(bits))));
  const cases = [0, 0x00800000, 0x3f800000, 0x40000000, 0x7f7fffff];
  // Every 1 017 937th f32 up to the largest finite: a spread over every
  // exponent and mantissa.
  for (let b = 1; b < 0x7f800000; b += 997 * 1021) cases.push(b);
  // Squares and their neighbours, where a root is exact or nearly halfway.
  for (let i = 1; i < 4096; i++) {
    const sq = bitsOf(Math.fround(i * i * 1.0009765625));
    cases.push(sq - 1, sq, sq + 1);
  }
  let wrong = 0;
  let first = null;
  let flushed = 0;
  for (const b of cases) {
    const got = call(FSQRT, b);
    if (subnormal(b)) {
      // The ROM flushes subnormals to zero, as its other routines do.
      flushed += got === 0;
      continue;
    }
    if (got !== exact(b)) {
      wrong++;
      first ??= `sqrt(${valueOf(b)}): ROM ${valueOf(got)}, rounded ${valueOf(exact(b))}`;
    }
  }
  assert.equal(wrong, 0, `${wrong} of ${cases.length} roots differ; first ${first}`);
  assert.ok(cases.length > 10_000 && flushed > 0);
  // Which leaves libm's root and the ROM's apart only on subnormals, and
  // the ROM's arithmetic makes none (where IEEE's would): a Pico's f32
  // never had them to take a root of.
  const [a, b] = [2.3e-38, -1.2e-38]; // both normal, their sum not
  for (const [offset, x, y, ieee] of [
    [FADD, a, b, a + b],
    [FMUL, 1e-20, 1e-20, 1e-20 * 1e-20],
    [FDIV, 1e-30, 1e10, 1e-30 / 1e10],
  ]) {
    assert.ok(subnormal(bitsOf(Math.fround(ieee))), `${ieee}`);
    const got = call(offset, bitsOf(x), bitsOf(y));
    assert.equal(got, 0, `ROM routine ${offset} on ${x}, ${y}: ${valueOf(got)} (${got.toString(16)})`);
  }
});
