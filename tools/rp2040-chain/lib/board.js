// One emulated RP2040 running the firmware, with its two UARTs wired to
// Wire objects (lib/wire.js) instead of rp2040js's untimed byte callbacks.
import { RP2040, Simulator } from 'rp2040js';
import { loadSegments, FLASH_BASE } from './image.js';
import { SINK } from './wire.js';
import { PioClock } from './pio.js';
import { addCore1 } from './core1.js';
import { writeFileSync } from 'node:fs';

const NS_PER_CYCLE = 8; // rp2040js counts cycles at a fixed 125 MHz
const UARTDR = 0x00;
const UARTRSR = 0x04; // receive status; written, it is UARTECR (error clear)
const UARTIFLS = 0x48; // FIFO interrupt levels
const UARTICR = 0x44; // interrupt clear
const UARTLCR_H = 0x2c; // line control: FEN turns the FIFOs on
// UARTFR bits (PL011)
const BUSY = 1 << 3;
const RXFE = 1 << 4;
const TXFF = 1 << 5;
const RXFF = 1 << 6;
const TXFE = 1 << 7;
const TX_FIFO = 32;
const RXINTR = 1 << 4; // UARTRIS/UARTIMSC: receive
const TXINTR = 1 << 5; // transmit
const RTINTR = 1 << 6; // receive timeout
// UARTIFLS.TXIFLSEL: the TX interrupt asserts while the FIFO holds at most
// this many; RXIFLSEL: the RX interrupt while it holds at least this many.
const TX_LEVELS = [4, 8, 16, 24, 28];
const RX_LEVELS = [4, 8, 16, 24, 28];
// The receive timeout: a FIFO holding bytes and no new one for 32 bit times.
const RX_TIMEOUT_BITS = 32;
const B_SELF = 0xe7fe; // `b .`: a core spinning on itself (cortex-m-rt's default handlers)
const EXC_HARDFAULT = 3;

/** rp2040js logs to the console (stdout for info/debug): send it to stderr, once per message. */
function makeLogger(tag, verbose) {
  const seen = new Set();
  const say = (level, component, msg) => {
    const line = `${tag}: [${component}] ${msg}`;
    if (seen.has(line) || seen.size > 50) return;
    seen.add(line);
    process.stderr.write(`${level} ${line}\n`);
  };
  return {
    debug: (c, m) => verbose && say('debug', c, m),
    info: (c, m) => verbose && say('info', c, m),
    warn: (c, m) => say('warn', c, m),
    // rp2040js's own logger throws on errors too (e.g. an unaligned read): the
    // board's step loop catches it and reports the board as faulted.
    error: (c, m) => {
      throw new Error(`[${c}] ${m}`);
    },
  };
}

/*
 * rp2040js's 32-bit bus access looks up the peripheral table before it
 * tries SRAM on every store, and tests the boot ROM before flash and SRAM on
 * every load: a sixth of the run time. These go straight to SRAM, flash
 * and the ROM for aligned words there and leave everything else to rp2040js, so they
 * change nothing but speed. One function shared by every board (not a
 * closure each) keeps the core's call to it monomorphic, so V8 inlines it.
 */
const SRAM = 0x20000000;
const SRAM_END = SRAM + 264 * 1024;
const FLASH = 0x10000000;
const FLASH_END = FLASH + 16 * 1024 * 1024; // rp2040js's flash array; XIP aliases go the slow way
const BOOTROM_END = 16 * 1024;
const slowRead32 = RP2040.prototype.readUint32;
const slowWrite32 = RP2040.prototype.writeUint32;
function fastRead32(address) {
  address >>>= 0;
  if ((address & 3) === 0) {
    if (address >= SRAM && address < SRAM_END) return this.sramView.getUint32(address - SRAM, true);
    if (address >= FLASH && address < FLASH_END) return this.flashView.getUint32(address - FLASH, true);
    if (address < BOOTROM_END) return this.bootrom[address >>> 2]; // the float routines run from here
  }
  return slowRead32.call(this, address);
}
function fastWrite32(address, value) {
  address >>>= 0;
  if ((address & 3) === 0 && address >= SRAM && address < SRAM_END) this.sramView.setUint32(address - SRAM, value, true);
  else slowWrite32.call(this, address, value);
}
function fastMemory(rp) {
  if (rp.sram.length !== SRAM_END - SRAM || rp.flash.length !== FLASH_END - FLASH || rp.bootrom.length * 4 !== BOOTROM_END) return; // another rp2040js: leave it be
  rp.readUint32 = fastRead32;
  rp.writeUint32 = fastWrite32;
}

/*
 * rp2040js takes an exception's vector as the handler's PC with the Thumb
 * bit still set, where the architecture clears it (ExceptionTaken:
 * BranchTo(vector AND NOT 1)). Fetches mask the bit, PC-relative arithmetic
 * does not: a handler with a jump table (`add r3, pc; ldrh r3, [r3, #4]`,
 * as usb-device's control handling compiles to) reads its table a byte off
 * and jumps astray. This clears it, as the chip does.
 */
function thumbVectors(core) {
  const entry = core.exceptionEntry;
  core.exceptionEntry = function (exceptionNumber) {
    entry.call(this, exceptionNumber);
    this.PC &= ~1;
  };
}

/*
 * With RAYCHAIN_RP2040_PROFILE=PREFIX set, each board samples its PC every
 * PROFILE_EVERY cycles and keeps the counts in PREFIX.boardN ("pc count" a
 * line, and the caller's address after a sample in the boot ROM; rewritten
 * as samples come in, so a killed chain leaves them too);
 * profile.js names the functions. Off, the hot loop is untouched.
 */
const PROFILE = process.env.RAYCHAIN_RP2040_PROFILE;
const PROFILE_EVERY = 97; // prime, so no loop's period aliases with it
const PROFILE_FLUSH = 1 << 16; // samples between rewrites of the file

/**
 * Who called into the boot ROM (float routines, memcpy): its link register,
 * then the code addresses on the stack above it, since the ROM is reached
 * through the hal's thunks (`__aeabi_memcpy`), which keep the real caller's
 * return address there. profile.js names the first that is not a thunk.
 */
function romCallers(rp, core) {
  const found = [(core.LR >>> 0).toString(16)];
  const sp = core.SP >>> 0;
  for (let i = 0; i < STACK_SCAN_WORDS && found.length < 4; i++) {
    const word = rp.readUint32(sp + 4 * i) >>> 0;
    if (word & 1 && word >= FLASH && word < FLASH_END) found.push(word.toString(16));
  }
  return found.join(',');
}
const STACK_SCAN_WORDS = 24;

class Profile {
  constructor(path) {
    this.path = path;
    this.counts = new Map();
    this.nextSample = 0;
    this.unsaved = 0;
    process.on('exit', () => this.save());
  }

  /** The hot loop of Board.step, sampling. */
  run(core, clock, next, board) {
    const { pio } = board;
    do {
      const t = clock.nanosCounter + core.executeInstruction() * NS_PER_CYCLE;
      if (pio.nextNs <= t) pio.runTo(t);
      if (core.cycles >= this.nextSample) {
        this.nextSample = core.cycles + PROFILE_EVERY;
        const pc = core.PC >>> 0;
        const key = pc < BOOTROM_END ? `${pc.toString(16)} ${romCallers(board.rp, core)}` : pc.toString(16);
        this.counts.set(key, (this.counts.get(key) ?? 0) + 1);
        if (++this.unsaved >= PROFILE_FLUSH) this.save();
      }
      const alarm = clock.nextAlarm;
      if (alarm !== null && alarm.nanos <= t) clock.tick(t - clock.nanosCounter);
      else clock.nanosCounter = t;
    } while (clock.nanosCounter < next && !core.waiting && !board.dead);
  }

  save() {
    this.unsaved = 0;
    const lines = [...this.counts].map(([key, n]) => {
      const [pc, callers] = key.split(' ');
      return callers ? `${pc} ${n} ${callers}` : `${pc} ${n}`;
    });
    writeFileSync(this.path, lines.join('\n') + '\n');
  }
}

export class Board {
  /**
   * @param {number} index place in the chain, 0 nearest the host
   * @param {Uint32Array} bootrom
   * @param {{paddr:number,data:Uint8Array}[]} segments the firmware
   * @param {{baud:number, verbose?:boolean}} opts
   */
  constructor(index, bootrom, segments, opts) {
    this.index = index;
    this.baud = opts.baud;
    const sim = new Simulator();
    this.rp = sim.rp2040;
    this.core = this.rp.core;
    this.clock = sim.clock;
    this.rp.logger = makeLogger(`board ${index}`, !!opts.verbose);
    fastMemory(this.rp);
    thumbVectors(this.core);
    this.rp.loadBootrom(bootrom); // resets the chip, blanking flash: load the firmware after
    loadSegments(this.rp, segments);
    this.core1 = addCore1(this.rp); // parked in the boot ROM until core 0 starts it
    thumbVectors(this.core1);
    this.core.PC = FLASH_BASE; // boot2, which maps flash and jumps to the vector table
    this.rp.onBreak = (code) => this.fault(`breakpoint (BKPT/UDF 0x${code.toString(16)})`, this.core.PC - this.core.breakRewind);
    this.dead = false; // lost power ('K') or faulted: never stepped again
    this.out = [null, null]; // Wire from UART n's TX
    this.in = [null, null]; // Wire into UART n's RX
    this.bauds = [0, 0]; // as the firmware programmed UARTIBRD/FBRD
    this.txLevel = [null, null]; // per UART: re-evaluates its TX interrupt (see connect)
    this.rxTimeout = [null, null]; // per UART: (ns) -> when its receive timeout falls due, or Infinity
    this.baudWarned = false;
    this.profile = PROFILE ? new Profile(`${PROFILE}.board${index}`) : null;
    this.pio = new PioClock(this.rp); // after loadBootrom, which resets the PIO blocks
  }

  /** Total cycles core 0 executed (sleep in WFI is not counted). */
  get cycles() {
    return this.core.cycles;
  }

  /** Cycles core 1 executed since it last left reset. */
  get cycles1() {
    return this.core1.cycles;
  }

  /**
   * Core 1 runs up to `t` (ns), as core 0's last instruction took the clock
   * there: the two interleave an instruction apart. A core that has slept
   * starts again from the clock.
   */
  catchUp1(t) {
    const c1 = this.core1;
    let n = c1.ns > this.clock.nanosCounter ? c1.ns : this.clock.nanosCounter;
    while (n < t && !c1.waiting && !c1.off) n += c1.executeInstruction() * NS_PER_CYCLE;
    c1.ns = n;
  }

  /** Core 0 asleep: core 1 alone moves the clock, until `next` or either core's wake or sleep. */
  runCore1(next) {
    const { core, core1: c1, clock, pio } = this;
    let n = c1.ns > clock.nanosCounter ? c1.ns : clock.nanosCounter;
    do {
      n += c1.executeInstruction() * NS_PER_CYCLE;
      const alarm = clock.nextAlarm;
      if (alarm !== null && alarm.nanos <= n) clock.tick(n - clock.nanosCounter);
      else clock.nanosCounter = n;
      if (pio.nextNs <= n) pio.runTo(n);
    } while (n < next && !c1.waiting && !c1.off && core.waiting && !core.interruptsUpdated && !this.dead);
    c1.ns = n;
  }

  get now() {
    return this.clock.nanosCounter;
  }

  /**
   * Wires UART n: its TX into `out`, `inWire` into its RX. UARTFR is
   * overridden on this instance so the firmware sees the TX FIFO as the
   * wire paces it (rp2040js always says "TX FIFO empty").
   */
  connect(n, out, inWire) {
    const uart = this.rp.uart[n];
    const clock = this.clock;
    this.out[n] = out;
    this.in[n] = inWire;
    const depth = () => (uart.fifosEnabled ? TX_FIFO : 1);
    Object.defineProperty(uart, 'flags', {
      configurable: true,
      get() {
        const ns = clock.nanosCounter;
        const rx = uart.rxFIFO;
        const queued = out.queued(ns);
        return (
          (rx.full ? RXFF : 0) |
          (rx.empty ? RXFE : 0) |
          (queued >= depth() ? TXFF : 0) |
          (queued === 0 ? TXFE : 0) |
          (out.busy(ns) ? BUSY : 0)
        );
      },
    });
    uart.onByte = (byte) => {
      if (!this.baudWarned) this.checkBaud(n);
      out.write(byte, clock.nanosCounter, depth());
      if (uart.interruptMask & TXINTR) uart.checkInterrupts();
    };
    uart.onBaudRateChange = (baud) => {
      this.bauds[n] = baud;
    };
    // rp2040js raises the RX interrupt for every byte received; the PL011
    // raises it once its FIFO holds the UARTIFLS level, and the receive
    // timeout once bytes have waited there 32 bit times with none coming
    // after them. So a driver takes a burst a FIFO-half at a time, and the
    // cost of an interrupt a byte is rp2040js's, not the chip's.
    let ifls = 0x12; // UARTIFLS at reset: both levels half the FIFO
    const timeoutNs = (RX_TIMEOUT_BITS * 1e9) / this.baud;
    // When the newest byte went into the RX FIFO: its delivery, within an
    // instruction of its arrival (the step loop stops at each arrival).
    let lastRx = 0;
    const rxInterrupt = (ns) => {
      const fifo = uart.rxFIFO;
      const level = uart.fifosEnabled ? (RX_LEVELS[(ifls >> 3) & 7] ?? 16) : 1;
      let status = uart.interruptStatus & ~RXINTR;
      if (fifo.itemCount >= level) status |= RXINTR;
      if (fifo.empty) status &= ~RTINTR;
      else if (ns >= lastRx + timeoutNs) status |= RTINTR;
      uart.interruptStatus = status;
    };
    this.rxTimeout[n] = (ns) => {
      const before = uart.interruptStatus;
      rxInterrupt(ns);
      if (uart.interruptStatus !== before) uart.checkInterrupts();
      const waiting = !uart.rxFIFO.empty && !(uart.interruptStatus & RTINTR);
      return waiting ? lastRx + timeoutNs : Infinity;
    };
    if (inWire) {
      inWire.rx = {
        // A disabled UART hears nothing; a full RX FIFO holds the wire.
        accept(byte, ns) {
          if (!uart.enabled || !uart.rxEnabled) return true;
          if (uart.rxFIFO.full) return false;
          uart.rxFIFO.push(byte);
          lastRx = ns;
          uart.checkInterrupts();
          return true;
        },
      };
    }
    // Two registers rp2040js leaves out. UARTRSR would read 0xffffffff, every
    // error flag set, so the HAL would take an IRQ with an empty FIFO for an
    // overrun; here no byte is ever lost, so it reads 0. UARTIFLS sets the
    // interrupt levels modelled here, which rp2040js does not model.
    // rp2040js raises the TX interrupt always; the PL011 raises it while its
    // TX FIFO holds no more than the UARTIFLS level, which is what lets a
    // driver refill the FIFO by interrupt instead of polling it.
    const txInterrupt = () => {
      rxInterrupt(clock.nanosCounter);
      const level = TX_LEVELS[ifls & 7] ?? 16;
      if (out.queued(clock.nanosCounter) <= level) uart.interruptStatus |= TXINTR;
      else uart.interruptStatus &= ~TXINTR;
      uart.rp2040.setInterrupt(uart.irq, !!(uart.interruptStatus & uart.interruptMask));
    };
    uart.checkInterrupts = txInterrupt;
    // The FIFO drains with time, not with instructions: step() looks again
    // at every event (at least once a byte time) while the interrupt is enabled.
    this.txLevel[n] = () => {
      if (uart.interruptMask & TXINTR) txInterrupt();
    };
    const read = uart.readUint32.bind(uart);
    uart.readUint32 = (offset) => {
      if (offset === UARTRSR) return 0;
      if (offset === UARTIFLS) return ifls;
      const value = read(offset);
      if (offset === UARTDR && inWire?.held) inWire.release(clock.nanosCounter);
      return value;
    };
    const write = uart.writeUint32.bind(uart);
    uart.writeUint32 = (offset, value) => {
      if (offset === UARTRSR) return;
      // A receive timeout cleared by hand counts 32 bit times afresh.
      if (offset === UARTICR && value & RTINTR & uart.interruptStatus) lastRx = clock.nanosCounter;
      if (offset === UARTIFLS) ifls = value & 0x3f;
      else write(offset, value);
      // New levels, or FIFOs turned on or off, move the interrupts at once.
      if (offset === UARTIFLS || offset === UARTLCR_H) uart.checkInterrupts();
    };
  }

  /** Once: say so if the firmware's UART runs at another rate than the links. */
  checkBaud(n) {
    this.baudWarned = true;
    const b = this.bauds[n];
    if (b && Math.abs(b - this.baud) > this.baud * 0.05) {
      process.stderr.write(
        `board ${this.index}: UART${n} is programmed for ${b} baud but the links run at ${this.baud} ` +
          `(rebuild with RAYCHAIN_BAUD=${this.baud} or pass --baud ${b})\n`,
      );
    }
  }

  /**
   * Runs this board until its clock reaches `target` ns, handing it the
   * bytes that arrive on its RX wires at their times. While the core sleeps
   * in WFI, time jumps to the next alarm (SysTick, TIMER), arrival or
   * receive timeout instead of executing. rp2040js's SysTick only flags `interruptsUpdated` without
   * waking the core, so a sleeping core is woken here by checking interrupts
   * whenever that flag is set.
   */
  runTo(target) {
    if (this.dead) return;
    try {
      this.step(target);
    } catch (e) {
      this.fault(`emulator error: ${e.message}`, this.core.PC);
    }
    if (!this.dead && !this.core.waiting) this.checkStuck();
  }

  step(target) {
    const { core, core1: c1, clock, pio } = this;
    const in0 = this.in[0];
    const in1 = this.in[1];
    for (;;) {
      const now = clock.nanosCounter;
      pio.runTo(now);
      let next = target;
      if (in0) {
        in0.deliver(now);
        const a = in0.nextArrival();
        if (a < next) next = a;
      }
      if (in1) {
        in1.deliver(now);
        const a = in1.nextArrival();
        if (a < next) next = a;
      }
      this.txLevel[0]?.();
      this.txLevel[1]?.();
      for (const due of this.rxTimeout) {
        const at = due?.(now) ?? Infinity;
        if (at < next) next = at;
      }
      if (now >= target || this.dead) return;
      // rp2040js's SysTick only flags a sleeping core's interrupts (above).
      if (c1.waiting && c1.interruptsUpdated && !c1.off && c1.checkForInterrupts()) c1.waiting = false;
      if (core.waiting) {
        if (core.interruptsUpdated && core.checkForInterrupts()) {
          core.waiting = false;
          continue;
        }
        if (!c1.waiting && !c1.off) {
          this.runCore1(next);
          continue;
        }
        const alarm = clock.nextAlarm;
        if (alarm && alarm.nanos < next) next = alarm.nanos;
        if (pio.nextNs < next) next = pio.nextNs;
        clock.tick(next - now); // fires the alarms due by then
        continue;
      }
      // The hot loop: nothing but instructions until the next event. The
      // clock's tick() is only needed when an alarm falls due; otherwise
      // moving its counter is the same thing, for less.
      if (this.profile) {
        this.profile.run(core, clock, next, this); // core 1 follows a stretch at a time here
        if (!c1.waiting && !c1.off) this.catchUp1(clock.nanosCounter);
        continue;
      }
      do {
        const t = clock.nanosCounter + core.executeInstruction() * NS_PER_CYCLE;
        if (!c1.waiting && !c1.off) this.catchUp1(t);
        const alarm = clock.nextAlarm;
        if (alarm !== null && alarm.nanos <= t) clock.tick(t - clock.nanosCounter);
        else clock.nanosCounter = t;
        if (pio.nextNs <= t) pio.runTo(t); // PIO cycles, each at its time, as the core passes them
      } while (clock.nanosCounter < next && !core.waiting && !this.dead);
    }
  }

  /** A core that can never leave where it is: report it once and stop it. */
  checkStuck() {
    const { core } = this;
    if (core.IPSR === EXC_HARDFAULT) this.fault('HardFault', core.PC);
    else if (this.rp.readUint16(core.PC) === B_SELF) this.fault(`locked up (spinning on itself, IPSR ${core.IPSR})`, core.PC);
  }

  fault(what, pc) {
    if (this.dead) return;
    process.stderr.write(
      `board ${this.index}: ${what} at PC 0x${(pc >>> 0).toString(16).padStart(8, '0')}, ` +
        `${(this.now / 1e6).toFixed(3)} ms emulated; it is stopped\n`,
    );
    this.powerOff();
  }

  /** Power lost: never stepped again, TX stops, bytes sent to it vanish. */
  powerOff() {
    if (this.dead) return;
    this.dead = true;
    const ns = this.now;
    for (const w of this.out) if (w) w.cut(ns);
    for (const w of this.in) {
      if (w) {
        w.rx = SINK;
        w.held = false;
      }
    }
  }
}
