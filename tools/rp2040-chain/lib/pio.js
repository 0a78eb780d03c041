// PIO0 of one emulated board, clocked in emulated time, and the pin wires
// between boards that its UART programs drive.
//
// rp2040js runs a PIO block on setTimeout, 1000 instructions a turn of the
// event loop, whatever the clock divider says and whatever an
// instruction's delay: time means nothing to it. Here the board's step
// loop drives it instead (`runTo`), one PIO cycle every divider's worth of
// nanoseconds, and each state machine executes an instruction only once
// the delay of its last one has passed (rp2040js counts `cycles` but does
// not wait for them). So a bit of a PIO UART lasts its 8 PIO cycles.
//
// While every enabled machine waits (a transmitter stalled on an empty
// FIFO, a receiver on its idle line), nothing can change until the core
// writes the PIO or an input pin changes: the clock jumps to whichever
// comes first instead of stepping through the wait.

import { GPIOPinState } from 'rp2040js';

const CTRL = 0x000;
const TXF0 = 0x010;
const TXF3 = 0x01c;
const RXF0 = 0x020;
const RXF3 = 0x02c;
const SM0_CLKDIV = 0x0c8;
const SM3_PINCTRL = 0x124;
const NS_PER_CYCLE = 8; // the system clock rp2040js counts, 125 MHz

export class PioClock {
  /** @param {import('rp2040js').RP2040} rp */
  constructor(rp) {
    this.rp = rp;
    this.pio = rp.pio[0];
    for (const p of rp.pio) p.run = () => {}; // not on the event loop: in emulated time, here
    this.periodNs = NS_PER_CYCLE;
    this.cycle = 0; // PIO cycles run
    this.nowNs = 0; // the time of the PIO cycle being run, for pin listeners
    this.nextNs = Infinity; // the next cycle to run; Infinity while parked and no input is due
    this.parked = true;
    this.inputs = []; // [ns, pin, value], in time order: what the wires bring to this board's pins
    this.inHead = 0;
    const clock = rp.clock;
    const write = this.pio.writeUint32.bind(this.pio);
    this.pio.writeUint32 = (offset, value) => {
      this.nowNs = clock.nanosCounter; // pins the core sets (SMx_INSTR) change now
      write(offset, value);
      // Enabled machines, their dividers, or a byte for a transmitter: run from now.
      if (offset === CTRL || (offset >= TXF0 && offset <= TXF3) || (offset >= SM0_CLKDIV && offset <= SM3_PINCTRL)) {
        this.wake(clock.nanosCounter);
      }
    };
    // A word taken from a receiver's FIFO makes room for one that waits to be pushed.
    const read = this.pio.readUint32.bind(this.pio);
    this.pio.readUint32 = (offset) => {
      const value = read(offset);
      if (offset >= RXF0 && offset <= RXF3) this.wake(clock.nanosCounter);
      return value;
    };
  }

  /** Something may have changed at `ns`: step the machines from the next PIO cycle on. */
  wake(ns) {
    const on = this.pio.machines.find((m) => m.enabled);
    if (on) {
      this.periodNs = (on.clockDivInt + on.clockDivFrac / 256 || 1) * NS_PER_CYCLE;
      // Running, the block keeps its cycle grid; parked, it starts again now.
      if (this.parked && ns < this.nextNs) this.nextNs = ns;
    }
    this.parked = !on;
    this.schedule();
  }

  /** The next thing to do: the next cycle (`cycleNs`), unless parked, or the next input. */
  schedule(cycleNs = this.nextNs) {
    const input = this.inHead < this.inputs.length ? this.inputs[this.inHead][0] : Infinity;
    const cycle = this.parked ? Infinity : cycleNs;
    this.nextNs = cycle < input ? cycle : input;
  }

  /**
   * A wire brings `value` to `pin` at `ns` (never earlier than the last one
   * it brought, nor before the quantum under way ends). Wires each bring
   * theirs in time order, but the host's spare port sends a byte's bits
   * ahead: kept in time order across them.
   */
  input(ns, pin, value) {
    const { inputs } = this;
    let at = inputs.length;
    while (at > this.inHead && inputs[at - 1][0] > ns) at--;
    inputs.splice(at, 0, [ns, pin, value]);
    if (ns < this.nextNs) this.nextNs = ns;
  }

  /** Runs every PIO cycle due by `t` ns, applying each input at its time. */
  runTo(t) {
    const { pio, inputs } = this;
    while (this.nextNs <= t) {
      const ns = this.nextNs;
      while (this.inHead < inputs.length && inputs[this.inHead][0] <= ns) {
        const [, pin, value] = inputs[this.inHead++];
        this.rp.gpio[pin].setInputValue(value);
      }
      if (this.inHead > 256) {
        inputs.splice(0, this.inHead);
        this.inHead = 0;
      }
      // An input that ended a machine's wait (rp2040js checks at once) runs the block from now.
      if (this.parked && pio.machines.some((m) => m.enabled && !m.waiting)) this.parked = false;
      if (this.parked) {
        this.schedule();
        continue;
      }
      this.nowNs = ns;
      let waiting = true;
      for (const m of pio.machines) {
        if (!m.enabled) continue;
        // An instruction once its predecessor's delay is over; a wait takes a cycle a try.
        while (m.cycles <= this.cycle) {
          m.step();
          if (m.waiting) {
            m.cycles = this.cycle + 1;
            break;
          }
        }
        if (!m.waiting) waiting = false;
      }
      pio.checkChangedPins();
      this.cycle++;
      if (waiting) this.parked = true;
      this.schedule(ns + this.periodNs);
    }
  }
}

/**
 * One pin of one board wired to a pin of another: each change of the
 * sender's output reaches the receiver's input `latencyNs` later. The
 * chain's lockstep needs the latency to be at least its quantum (a change
 * made in a quantum must not be due before that quantum ends); a byte time,
 * like the UART wires' (whose bytes arrive after their stop bit).
 */
export function wirePin(from, fromPin, to, toPin, latencyNs) {
  const gpio = from.rp.gpio[fromPin];
  // A pin not driven (an input, before the program takes it) leaves the
  // line to the receiver's pull-up: high, idle.
  gpio.addListener((state) => {
    if (!from.dead) to.pio.input(from.pio.nowNs + latencyNs, toPin, state !== GPIOPinState.Low);
  });
}
