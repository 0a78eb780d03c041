// The PL011 receive interrupts as lib/board.js models them over rp2040js's
// UART: at the UARTIFLS level, and after 32 bit times of quiet. The core
// never runs here; the test plays the driver through the registers.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { Board } from '../lib/board.js';
import { FRAMING_ERROR, Wire } from '../lib/wire.js';

const BYTE = 10_000; // ns, 1 Mbaud 8N1
const TIMEOUT = 32_000; // 32 bit times at 1 Mbaud
const [UARTDR, UARTLCR_H, UARTCR, UARTIMSC, UARTMIS, UARTIFLS] = [0x00, 0x2c, 0x30, 0x38, 0x40, 0x48];
const RXINTR = 1 << 4;
const RTINTR = 1 << 6;
const UART1_IRQ = 21;

/** Board 0's UART1 on its own, enabled with FIFOs and both receive interrupts. */
function uart1() {
  const board = new Board(0, new Uint32Array(4096), [], { baud: 1_000_000 });
  const into = new Wire('into UART1', BYTE, Infinity);
  board.connect(1, new Wire('from UART1', BYTE, 32), into);
  const uart = board.rp.uart[1];
  uart.writeUint32(UARTLCR_H, 0x70); // 8 bits, FIFOs on
  uart.writeUint32(UARTCR, 0x301); // UART, TX and RX on
  uart.writeUint32(UARTIMSC, RXINTR | RTINTR);
  /** Delivers what has arrived by `ns` and looks at the receive timeout, as Board.step does. */
  const at = (ns) => {
    board.clock.nanosCounter = ns;
    into.advance(ns);
    into.deliver(ns);
    return board.rxTimeout[1](ns);
  };
  const raised = () => uart.readUint32(UARTMIS) & (RXINTR | RTINTR);
  const pending = () => !!(board.core.pendingInterrupts & (1 << UART1_IRQ));
  return { board, uart, into, at, raised, pending };
}

test('the RX interrupt waits for the FIFO level, not every byte, and clears below it', () => {
  const { uart, into, at, raised, pending } = uart1();
  for (let i = 0; i < 16; i++) into.write(i + 1, 0);
  at(15 * BYTE);
  assert.equal(raised(), 0, 'fifteen bytes are under the half-full level');
  assert.equal(pending(), false);
  at(16 * BYTE);
  assert.equal(raised(), RXINTR, 'the sixteenth reaches it');
  assert.equal(pending(), true);
  assert.equal(uart.readUint32(UARTDR), 1);
  assert.equal(raised(), 0, 'fifteen left: under the level again');
  assert.equal(pending(), false);
});

test('bytes left under the level raise the receive timeout after 32 bit times of quiet', () => {
  const { uart, into, at, raised, pending } = uart1();
  for (let i = 0; i < 3; i++) into.write(i + 1, 0);
  const due = at(3 * BYTE);
  assert.equal(due, 3 * BYTE + TIMEOUT, 'the step loop is told when to look again');
  at(3 * BYTE + TIMEOUT - 1);
  assert.equal(raised(), 0);
  assert.equal(at(3 * BYTE + TIMEOUT), Infinity, 'raised: nothing more to wait for');
  assert.equal(raised(), RTINTR);
  assert.equal(pending(), true);
  for (let i = 0; i < 3; i++) assert.equal(uart.readUint32(UARTDR), i + 1);
  assert.equal(raised(), 0, 'an empty FIFO clears it');
  assert.equal(pending(), false);
});

test('a byte arriving restarts the timeout, and a lower UARTIFLS level interrupts sooner', () => {
  const { uart, into, at, raised } = uart1();
  into.write(1, 0);
  at(BYTE);
  into.write(2, BYTE + TIMEOUT / 2);
  at(2 * BYTE + TIMEOUT / 2);
  at(BYTE + TIMEOUT);
  assert.equal(raised(), 0, 'the second byte came within 32 bit times of the first');
  at(2 * BYTE + TIMEOUT / 2 + TIMEOUT);
  assert.equal(raised(), RTINTR);
  uart.readUint32(UARTDR);
  uart.readUint32(UARTDR);
  uart.writeUint32(UARTIFLS, 0); // RX level 1/8: four bytes
  const t = 3 * BYTE + 2 * TIMEOUT;
  for (let i = 0; i < 4; i++) into.write(i, t);
  at(t + 3 * BYTE);
  assert.equal(raised(), 0);
  at(t + 4 * BYTE);
  assert.equal(raised(), RXINTR);
});

test('a core asleep in WFI has its receive timeout raised when it falls due, not at the end of the run', () => {
  const { board, into, raised } = uart1();
  const rose = [];
  const setInterrupt = board.rp.setInterrupt.bind(board.rp);
  board.rp.setInterrupt = (irq, value) => {
    if (irq === UART1_IRQ && value && !(board.core.pendingInterrupts & (1 << irq))) rose.push(board.clock.nanosCounter);
    setInterrupt(irq, value);
  };
  into.write(7, 0);
  into.advance(0); // on the wire: it arrives a byte time later
  board.core.waiting = true; // asleep, with no interrupt enabled to wake it
  board.runTo(BYTE + 100 * TIMEOUT);
  assert.equal(raised(), RTINTR);
  assert.deepEqual(rose, [BYTE + TIMEOUT], 'the step loop stopped at the due time');
});

test('a byte that came with a framing error reads with UARTDR bit 8 (FE) set', () => {
  const { uart, into, at } = uart1();
  into.write(0x41, 0);
  into.write(0x42 | FRAMING_ERROR, 0);
  at(2 * BYTE);
  assert.equal(uart.readUint32(UARTDR), 0x41);
  assert.equal(uart.readUint32(UARTDR), 0x142, 'the data, and the PL011 FE flag above it');
});
