// The PC's end of board 0's own USB port, as Linux's cdc-acm driver would
// be: rp2040js's USBCDC enumerates the firmware's CDC-ACM device; this then
// opens the port and moves bytes over its bulk endpoints at full-speed bus
// timing. Two things rp2040js leaves out are put in here:
// - it completes every packet 10 µs after the firmware arms it, whatever
//   its size, and answers an armed OUT endpoint with an empty packet when
//   it has nothing to send; here each packet takes its bus time, in turn,
//   and an OUT endpoint waits (a NAK, to the device) until there is data;
// - its SET_CONTROL_LINE_STATE goes to the device, where CDC-ACM (and
//   usbd-serial) expects it addressed to the interface, so the firmware
//   never saw DTR; this sends it to the interface, as cdc-acm does on open.
import { USBCDC, createSetupPacket, DataDirection, SetupType, SetupRecipient } from 'rp2040js';

const BIT_NS = 1e9 / 12e6; // full speed: 12 Mbit/s
const MAX_PACKET = 64;
const SET_CONTROL_LINE_STATE = 0x22;
const DTR_RTS = 3;
const COMM_INTERFACE = 0;
// Device-side buffer-control registers in the USB DPRAM (RP2040 datasheet 4.1.4).
const EP0_IN_BUFFER_CONTROL = 0x80;
const EP15_OUT_BUFFER_CONTROL = 0xfc;
const AVAILABLE = 1 << 10;
const LENGTH = 0x3ff;
const OPEN_AFTER_NS = 100_000; // after the enumeration's last request has been handled

/**
 * Bus time of one bulk transaction carrying `n` bytes: the token packet
 * (35 bits with sync and end of packet), the data packet (sync, PID, the
 * bytes, CRC16, EOP: 43 + 8n bits), the handshake (19) and two
 * turnarounds of 8 bit times, every bit stuffed at the worst rate (one in
 * six). 64 bytes: 60 µs, 1.07 MB/s, under the 1.22 MB/s of 19 packets a
 * frame that full speed allows at best.
 */
export function packetNs(n) {
  const bits = 35 + 43 + 8 * n + 19 + 16;
  return Math.round(((bits * 7) / 6) * BIT_NS);
}

export class UsbHost {
  /**
   * @param {import('rp2040js').RP2040} rp board 0's chip
   * @param {(bytes: Uint8Array) => void} onData what the device sends the PC
   */
  constructor(rp, onData) {
    const usb = rp.usbCtrl;
    this.usb = usb;
    this.clock = rp.clock;
    this.cdc = new USBCDC(usb);
    this.open = false;
    this.pending = []; // bytes for the device, oldest first
    this.armed = new Map(); // OUT endpoint -> its armed buffer's size, while it waits for data
    this.busFreeAt = 0; // ns: when the bus can start its next transaction
    this.sent = 0; // bytes the device took
    this.received = 0; // bytes the PC got
    this.cdc.onSerialData = (bytes) => {
      this.received += bytes.length;
      onData(bytes);
    };
    const openAlarm = this.clock.createAlarm(() => this.openPort());
    this.cdc.onDeviceConnected = () => openAlarm.schedule(OPEN_AFTER_NS);
    const enumerationRead = usb.onEndpointRead;
    // The firmware arms its data OUT endpoint before enumeration has told
    // which endpoint that is: every OUT buffer but EP0's is kept.
    usb.onEndpointRead = (endpoint, size) => {
      if (endpoint === 0) return enumerationRead(endpoint, size);
      this.armed.set(endpoint, size);
      this.feed();
    };
    // An IN buffer armed on the data endpoint completes after its bus time.
    const dpramUpdated = usb.DPRAMUpdated.bind(usb);
    const quick = usb.writeDelayMicroseconds;
    usb.DPRAMUpdated = (offset, value) => {
      let delayUs = quick;
      if (value & AVAILABLE && offset >= EP0_IN_BUFFER_CONTROL && offset <= EP15_OUT_BUFFER_CONTROL) {
        const endpoint = (offset - EP0_IN_BUFFER_CONTROL) >> 3;
        const out = (offset & 4) !== 0;
        if (!out && endpoint === this.cdc.inEndpoint) delayUs = this.busSlot(value & LENGTH) / 1000;
      }
      usb.writeDelayMicroseconds = delayUs;
      dpramUpdated(offset, value);
    };
  }

  /** The PC opens the port: DTR and RTS to the communication interface. */
  openPort() {
    this.usb.sendSetupPacket(
      createSetupPacket({
        dataDirection: DataDirection.HostToDevice,
        type: SetupType.Class,
        recipient: SetupRecipient.Interface,
        bRequest: SET_CONTROL_LINE_STATE,
        wValue: DTR_RTS,
        wIndex: COMM_INTERFACE,
        wLength: 0,
      }),
    );
    this.open = true;
    this.feed();
  }

  /** Bytes for the device, after any still waiting. */
  send(bytes) {
    for (const b of bytes) this.pending.push(b);
    this.feed();
  }

  /** Gives a waiting OUT buffer the next packet, once the port is open. */
  feed() {
    const endpoint = this.cdc.outEndpoint;
    const size = this.armed.get(endpoint);
    if (!this.open || !size || this.pending.length === 0) return;
    const n = Math.min(size, MAX_PACKET, this.pending.length);
    const packet = Uint8Array.from(this.pending.splice(0, n));
    this.armed.delete(endpoint);
    this.sent += n;
    this.usb.endpointReadDone(endpoint, packet, this.busSlot(n) / 1000);
  }

  /** Ns from now until a transaction of `n` bytes, queued behind the others, has ended. */
  busSlot(n) {
    const now = this.clock.nanosCounter;
    const start = Math.max(now, this.busFreeAt);
    this.busFreeAt = start + packetNs(n);
    return this.busFreeAt - now;
  }
}
