// The RP2040's second core (lib/core1.js): the FIFO, CPUID, per-core
// divider and reset on their own, then a real image that starts core 1
// through the boot ROM as rp2040-hal does and trades words with it.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync } from 'node:fs';
import { RP2040 } from 'rp2040js';
import { Board } from '../lib/board.js';
import { addCore1 } from '../lib/core1.js';
import { readBootrom, readElf } from '../lib/image.js';
import { BOOTROM, CORE1_ELF } from './helpers.js';

const SIO = 0xd0000000;
const [CPUID, FIFO_ST, FIFO_WR, FIFO_RD] = [0x000, 0x050, 0x054, 0x058];
const [VLD, RDY, WOF, ROE] = [1, 2, 4, 8];
const DIV_UDIVIDEND = 0x060;
const DIV_UDIVISOR = 0x064;
const DIV_QUOTIENT = 0x070;
const PSM_FRCE_OFF = 0x40010004;
const SIO_IRQ_PROC0 = 15;

/** A bare chip with core 1 added, and each core's view of the bus. */
function chip() {
  const rp = new RP2040();
  const core1 = addCore1(rp);
  return { rp, core1, bus0: rp, bus1: core1.rp2040 };
}

test('each core reads its own CPUID, and the other core gets what one writes to the FIFO, in order', () => {
  const { bus0, bus1 } = chip();
  assert.equal(bus0.readUint32(SIO + CPUID), 0);
  assert.equal(bus1.readUint32(SIO + CPUID), 1);
  assert.equal(bus1.readUint32(SIO + FIFO_ST) & VLD, 0);
  bus0.writeUint32(SIO + FIFO_WR, 0xdeadbeef);
  bus0.writeUint32(SIO + FIFO_WR, 7);
  assert.equal(bus1.readUint32(SIO + FIFO_ST) & VLD, VLD);
  assert.equal(bus0.readUint32(SIO + FIFO_ST) & VLD, 0, 'core 0 has nothing from core 1');
  assert.equal(bus1.readUint32(SIO + FIFO_RD), 0xdeadbeef);
  assert.equal(bus1.readUint32(SIO + FIFO_RD), 7);
  assert.equal(bus1.readUint32(SIO + FIFO_ST) & VLD, 0);
});

test('a full FIFO refuses a ninth word and says so; an empty one, a read; writing the flags clears them', () => {
  const { bus0, bus1 } = chip();
  for (let i = 0; i < 8; i++) bus0.writeUint32(SIO + FIFO_WR, i);
  assert.equal(bus0.readUint32(SIO + FIFO_ST) & (RDY | WOF), 0);
  bus0.writeUint32(SIO + FIFO_WR, 99);
  assert.equal(bus0.readUint32(SIO + FIFO_ST) & WOF, WOF);
  const got = Array.from({ length: 8 }, () => bus1.readUint32(SIO + FIFO_RD));
  assert.deepEqual(got, [0, 1, 2, 3, 4, 5, 6, 7], 'the refused word is not kept');
  bus1.readUint32(SIO + FIFO_RD);
  assert.equal(bus1.readUint32(SIO + FIFO_ST) & ROE, ROE);
  bus0.writeUint32(SIO + FIFO_ST, WOF);
  bus1.writeUint32(SIO + FIFO_ST, ROE);
  assert.equal(bus0.readUint32(SIO + FIFO_ST) & (WOF | ROE), 0);
  assert.equal(bus1.readUint32(SIO + FIFO_ST) & (WOF | ROE), 0);
});

/** Core 0 asleep at a WFE (0xbf20) or a WFI (0xbf30) in SRAM. */
function asleepAt(rp, opcode) {
  rp.writeUint16(0x20000000, opcode);
  rp.core.PC = 0x20000002; // past it, as rp2040js leaves a waiting core
  rp.core.waiting = true;
  rp.core.eventRegistered = false;
}

test("a word for core 0 raises its SIO interrupt, not core 1's, and ends a WFE but not a WFI", () => {
  const { rp, core1, bus1 } = chip();
  asleepAt(rp, 0xbf20);
  bus1.writeUint32(SIO + FIFO_WR, 1);
  assert.ok(rp.core.pendingInterrupts & (1 << SIO_IRQ_PROC0));
  assert.equal(core1.pendingInterrupts & (1 << SIO_IRQ_PROC0), 0);
  assert.equal(rp.core.waiting, false, 'the WFE ends');
  rp.readUint32(SIO + FIFO_RD);
  assert.equal(rp.core.pendingInterrupts & (1 << SIO_IRQ_PROC0), 0, 'drained, the line drops');
  asleepAt(rp, 0xbf30);
  bus1.writeUint32(SIO + FIFO_WR, 2);
  assert.equal(rp.core.waiting, true, 'a WFI wakes for an interrupt, not an event');
  assert.equal(rp.core.eventRegistered, true, 'the next WFE returns at once');
});

test('each core divides on its own divider', () => {
  const { bus0, bus1 } = chip();
  bus0.writeUint32(SIO + DIV_UDIVIDEND, 100);
  bus1.writeUint32(SIO + DIV_UDIVIDEND, 900);
  bus0.writeUint32(SIO + DIV_UDIVISOR, 7);
  bus1.writeUint32(SIO + DIV_UDIVISOR, 9);
  // As a core's 32-bit register holds it (rp2040js keeps the JS quotient).
  assert.equal(bus0.readUint32(SIO + DIV_QUOTIENT) >>> 0, 14);
  assert.equal(bus1.readUint32(SIO + DIV_QUOTIENT) >>> 0, 100);
});

const noImage = !existsSync(BOOTROM)
  ? `no boot ROM at ${BOOTROM}`
  : !existsSync(CORE1_ELF)
    ? `no test image at ${CORE1_ELF} (cd firmware/boards/rp2040 && cargo build --release --examples)`
    : false;
if (noImage && process.env.RAYCHAIN_REQUIRE_RP2040) throw new Error(`RAYCHAIN_REQUIRE_RP2040 is set but ${noImage}`);

/** Runs the test image until its breakpoint (or 20 ms); returns the code and the board. */
function runImage(spoil = () => {}) {
  const board = new Board(0, readBootrom(BOOTROM), readElf(CORE1_ELF), { baud: 1_000_000 });
  spoil(board.core1.rp2040.sio);
  let code = null;
  board.rp.onBreak = (c) => {
    code = c;
    board.dead = true;
  };
  for (let ms = 1; ms <= 20 && code === null; ms++) board.runTo(ms * 1e6);
  return { code, board };
}

test('the boot ROM parks core 1 until the image starts it, and then it runs its task', { skip: noImage }, () => {
  const { code, board } = runImage();
  assert.equal(code, 0x11, `the image's verdict (0xee: a wrong answer; none: it hung)`);
  assert.ok(board.cycles1 > 1000, `core 1 ran ${board.cycles1} cycles`);
});

test("the image's verdict fails where core 1 is not a core of its own", { skip: noImage }, () => {
  // (Core 1 saying it is core 0 would take the boot ROM's path for core 0.)
  assert.equal(runImage((sio) => (sio.own = sio.shared)).code, 0xee, "core 1 dividing on core 0's divider");
});

test('core 1 held in reset by the PSM does not run, and starts again in the boot ROM when let go', () => {
  const { rp, core1 } = chip();
  rp.loadBootrom(readBootrom(BOOTROM));
  rp.writeUint32(PSM_FRCE_OFF, 1 << 16);
  assert.equal(core1.off, true);
  core1.PC = 0x20000000;
  rp.writeUint32(PSM_FRCE_OFF, 0);
  assert.equal(core1.off, false);
  assert.equal(core1.PC, rp.readUint32(4) & ~1, "the boot ROM's reset vector");
});
