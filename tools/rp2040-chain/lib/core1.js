// The RP2040's second core, which rp2040js does not model (its issue 109).
// rp2040js has one CortexM0Core, and the NVIC, SysTick and SIO it reaches
// are that core's. Here core 1 is a second CortexM0Core on the same bus,
// seeing its own private peripherals where the chip gives each core its
// own: the PPB (NVIC, SysTick, VTOR, MPU), and in the SIO the CPUID, its
// ends of the inter-core FIFOs, its divider and interpolators. GPIO and
// spinlocks are shared, as every other peripheral and the memory are.
//
// Core 1 starts, as on the chip, in the boot ROM, which parks it waiting
// for core 0 to hand it a vector table, stack and entry over the FIFO; the
// PSM's FRCE_OFF.proc1 resets it there again. An event (SEV) from one core
// is taken to come with each FIFO write, as every FIFO user does (the SDK's
// and rp2040-hal's pushes SEV right after the write): rp2040js's SEV does
// nothing, and a WFE may wake early anyway, so a core waiting in WFE only
// looks again; one in WFI sleeps on, as on the chip.
//
// Not modelled: the MPU's protection (its registers hold what is written),
// SEV outside a FIFO write, and core 1's own SysTick frequency following a
// change of clk_sys.

const SIO_CPUID = 0x000;
const FIFO_ST = 0x050;
const FIFO_WR = 0x054;
const FIFO_RD = 0x058;
const ST_VLD = 1 << 0; // this core's RX FIFO holds a word
const ST_RDY = 1 << 1; // its TX FIFO has room
const ST_WOF = 1 << 2; // written while full (sticky, cleared by writing it)
const ST_ROE = 1 << 3; // read while empty (the same)
const FIFO_DEPTH = 8;
const WFE = 0xbf20; // the Thumb instruction a waiting core stopped at
const SIO_IRQ_PROC = [15, 16];
// Per core in the SIO: the divider (0x060-0x07c) and both interpolators (0x080-0x0fc).
const PER_CORE_FROM = 0x060;
const PER_CORE_TO = 0x100;

// The MPU's registers in the PPB: rp2040js has none, and rp2040-hal's core 1
// start-up reads MPU_CTRL (a UDF unless it is 0) and sets a stack guard.
// SCR too, which the boot ROM sets for core 1's sleep.
const SCR = 0xd10;
const MPU_TYPE = 0xd90;
const MPU_FIRST = 0xd94; // CTRL, RNR, RBAR, RASR
const MPU_LAST = 0xda0;
const MPU_TYPE_REGIONS = 8 << 8; // the M0+ of the RP2040 has 8 regions

const PSM_FRCE_OFF = 0x04;
const PSM_PROC1 = 1 << 16;
const PSM_PAGE = 0x40010; // rp2040js's peripherals are keyed by address >> 12

/** One core's view of the SIO: its own registers here, the shared ones in `shared`. */
class CoreSio {
  constructor(cpu, shared, own, rx, tx) {
    this.cpu = cpu;
    this.shared = shared; // the chip's one RPSIO: GPIO, spinlocks
    this.own = own; // an RPSIO whose divider and interpolators are this core's
    this.rx = rx; // words for this core
    this.tx = tx; // words from this core
    this.sticky = 0; // WOF, ROE
    this.core = null;
    this.peer = null;
  }

  readUint32(offset) {
    switch (offset) {
      case SIO_CPUID:
        return this.cpu;
      case FIFO_ST:
        return (this.rx.length ? ST_VLD : 0) | (this.tx.length < FIFO_DEPTH ? ST_RDY : 0) | this.sticky;
      case FIFO_RD: {
        if (!this.rx.length) {
          this.sticky |= ST_ROE;
          this.updateIrq();
          return 0;
        }
        const word = this.rx.shift();
        this.updateIrq();
        return word;
      }
    }
    if (offset >= PER_CORE_FROM && offset < PER_CORE_TO) return this.own.readUint32(offset);
    return this.shared.readUint32(offset);
  }

  writeUint32(offset, value) {
    switch (offset) {
      case FIFO_ST:
        this.sticky &= ~(value & (ST_WOF | ST_ROE));
        this.updateIrq();
        return;
      case FIFO_WR:
        if (this.tx.length >= FIFO_DEPTH) {
          this.sticky |= ST_WOF;
          this.updateIrq();
          return;
        }
        this.tx.push(value >>> 0);
        this.peer.updateIrq();
        this.peer.event();
        return;
      case FIFO_RD:
      case SIO_CPUID:
        return; // read-only
    }
    if (offset >= PER_CORE_FROM && offset < PER_CORE_TO) this.own.writeUint32(offset, value);
    else this.shared.writeUint32(offset, value);
  }

  /** SIO_IRQ_PROCn: this core's FIFO holds a word or has an error flag up. */
  updateIrq() {
    this.core.setInterrupt(SIO_IRQ_PROC[this.cpu], this.rx.length > 0 || this.sticky !== 0);
  }

  /**
   * The other core's SEV: a WFE under way ends, one to come returns at
   * once. A WFI sleeps on: it wakes for interrupts alone, on the chip too.
   */
  event() {
    const { core } = this;
    core.eventRegistered = true;
    if (core.waiting && core.rp2040.readUint16((core.PC - 2) >>> 0) === WFE) {
      core.eventRegistered = false; // the WFE it ends takes the event
      core.waiting = false;
    }
  }
}

/** Gives a PPB the MPU's registers and SCR, which hold what is written. */
function withMpu(ppb) {
  const regs = new Uint32Array((MPU_LAST - MPU_FIRST) / 4 + 1);
  let scr = 0;
  const read = ppb.readUint32.bind(ppb);
  const write = ppb.writeUint32.bind(ppb);
  ppb.readUint32 = (offset) => {
    if (offset === SCR) return scr;
    if (offset === MPU_TYPE) return MPU_TYPE_REGIONS;
    if (offset >= MPU_FIRST && offset <= MPU_LAST) return regs[(offset - MPU_FIRST) / 4];
    return read(offset);
  };
  ppb.writeUint32 = (offset, value) => {
    if (offset === SCR) scr = value >>> 0;
    else if (offset >= MPU_FIRST && offset <= MPU_LAST) regs[(offset - MPU_FIRST) / 4] = value >>> 0;
    else write(offset, value);
  };
}

// Core 1 runs a copy of rp2040js's core of its own, so that V8 keeps the
// feedback of core 0's hot loop (one bus, one memory function) to itself:
// on the one copy, the two cores' buses made it polymorphic and the whole
// chain ran three times slower with core 1 asleep.
const { CortexM0Core: Core1 } = await import(new URL('./cortex-m0-core.js?core1', import.meta.resolve('rp2040js')));

const PPB_PAGE = 0xe000e;
const SIO_BASE = 0xd0000000;
const SIO_END = 0xe0000000;

/** What core 1 reaches: its PPB and SIO, and everything else as core 0 does. */
class Core1Bus {
  constructor(rp) {
    this.rp = rp;
    this.clock = rp.clock;
    this.clkSys = rp.clkSys;
    this.logger = rp.logger;
    this.core = null;
    this.ppb = null;
    this.sio = null;
  }

  get gpioValues() {
    return this.rp.gpioValues;
  }

  onBreak(code) {
    this.rp.onBreak(code);
  }

  /** Whether `address` is one of core 1's own: its PPB or its SIO. */
  own(address) {
    return address >>> 12 === PPB_PAGE || (address >= SIO_BASE && address < SIO_END);
  }

  readUint32(address) {
    address >>>= 0;
    if (address >>> 12 === PPB_PAGE) return this.ppb.readUint32(address & 0xfff);
    if (address >= SIO_BASE && address < SIO_END) return this.sio.readUint32(address - SIO_BASE);
    return this.rp.readUint32(address);
  }

  writeUint32(address, value) {
    address >>>= 0;
    if (address >>> 12 === PPB_PAGE) this.ppb.writeUint32(address & 0xfff, value >>> 0);
    else if (address >= SIO_BASE && address < SIO_END) this.sio.writeUint32(address - SIO_BASE, value >>> 0);
    else this.rp.writeUint32(address, value);
  }

  readUint16(address) {
    if (!this.own(address >>> 0)) return this.rp.readUint16(address);
    const word = this.readUint32(address & ~3);
    return (word >>> ((address & 2) * 8)) & 0xffff;
  }

  readUint8(address) {
    if (!this.own(address >>> 0)) return this.rp.readUint8(address);
    const word = this.readUint32(address & ~3);
    return (word >>> ((address & 3) * 8)) & 0xff;
  }

  /** A narrow store to a private register: the word, the other lanes kept. */
  writeNarrow(address, value, bits) {
    const shift = (address & (bits === 8 ? 3 : 2)) * 8;
    const mask = ((bits === 8 ? 0xff : 0xffff) << shift) >>> 0;
    const word = this.readUint32(address & ~3);
    this.writeUint32(address & ~3, ((word & ~mask) | ((value << shift) & mask)) >>> 0);
  }

  writeUint16(address, value) {
    if (!this.own(address >>> 0)) this.rp.writeUint16(address, value);
    else this.writeNarrow(address, value, 16);
  }

  writeUint8(address, value) {
    if (!this.own(address >>> 0)) this.rp.writeUint8(address, value);
    else this.writeNarrow(address, value, 8);
  }
}

/**
 * Adds core 1 to `rp` (an RP2040 whose boot ROM is loaded). Returns it: a
 * CortexM0Core, with `off` true while the PSM holds it in reset and `ns` its
 * own time, which the board's step loop keeps up with core 0's.
 */
export function addCore1(rp) {
  const core0 = rp.core;
  const bus = new Core1Bus(rp);
  const core1 = new Core1(bus);
  bus.core = core1;
  bus.ppb = new rp.ppb.constructor(bus, 'PPB1');
  withMpu(rp.ppb);
  withMpu(bus.ppb);

  // rp2040js reaches the SIO as `this.sio.readUint32` from its bus; core 0's
  // stays the RPSIO object the GPIO pins read, its FIFO and CPUID put in front.
  const shared = rp.sio;
  const chip = { readUint32: shared.readUint32.bind(shared), writeUint32: shared.writeUint32.bind(shared) };
  const toCore0 = [];
  const toCore1 = [];
  const sio0 = new CoreSio(0, chip, chip, toCore0, toCore1);
  const sio1 = new CoreSio(1, chip, new shared.constructor(bus), toCore1, toCore0);
  sio0.core = core0;
  sio1.core = core1;
  sio0.peer = sio1;
  sio1.peer = sio0;
  shared.readUint32 = (offset) => sio0.readUint32(offset);
  shared.writeUint32 = (offset, value) => sio0.writeUint32(offset, value);
  bus.sio = sio1;

  // Every interrupt line reaches both NVICs; SIO_IRQ_PROCn only its own.
  rp.setInterrupt = (irq, value) => {
    if (irq !== SIO_IRQ_PROC[1]) core0.setInterrupt(irq, value);
    if (irq !== SIO_IRQ_PROC[0]) core1.setInterrupt(irq, value);
  };

  core1.off = false;
  core1.ns = 0;
  const reset = () => {
    core1.VTOR = 0;
    core1.reset(); // SP and PC from the boot ROM's vector table
    core1.waiting = false;
    core1.eventRegistered = false;
    core1.ns = rp.clock.nanosCounter;
  };
  const psm = rp.peripherals[PSM_PAGE];
  const psmWrite = psm.writeUint32.bind(psm);
  psm.writeUint32 = (offset, value) => {
    const was = psm.frceOff & PSM_PROC1;
    psmWrite(offset, value);
    if (offset !== PSM_FRCE_OFF) return;
    core1.off = (psm.frceOff & PSM_PROC1) !== 0;
    if (was && !core1.off) reset(); // out of reset: the boot ROM again
  };
  reset();
  return core1;
}
