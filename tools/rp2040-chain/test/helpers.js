// Shared by the tests: where the images are, a driver for chain.js --stdio,
// and the wire's framing (COBS over message, link trailer and CRC-32C), to
// check what the boards send and to acknowledge it as the host does.
import { spawn } from 'node:child_process';
import { existsSync, readFileSync } from 'node:fs';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
export const TOOL = resolve(here, '..');
export const CHAIN_JS = join(TOOL, 'chain.js');
const ROOT = resolve(TOOL, '..', '..');
export const ELF =
  process.env.RAYCHAIN_RP2040_ELF ?? join(ROOT, 'firmware/boards/rp2040/target/thumbv6m-none-eabi/release/raychain-rp2040');
// The second core's test image (firmware/boards/rp2040/examples/core1.rs).
export const CORE1_ELF = join(ROOT, 'firmware/boards/rp2040/target/thumbv6m-none-eabi/release/examples/core1');
// Never part of the project: the shared copy next to it (see /work/shared/rp2040/README.md).
export const BOOTROM = process.env.RAYCHAIN_RP2040_BOOTROM ?? resolve(ROOT, '..', 'shared/rp2040/bootrom-b1.bin');

/**
 * Why the firmware tests cannot run here, or null if they can. With
 * RAYCHAIN_REQUIRE_RP2040 set (as .ci/run sets it) a missing image is an
 * error, not a skip.
 */
export function missingImages() {
  let why = null;
  if (!existsSync(ELF)) why = `no firmware ELF at ${ELF} (cd firmware/boards/rp2040 && cargo build --release)`;
  else if (!existsSync(BOOTROM)) why = `no boot ROM at ${BOOTROM} (set RAYCHAIN_RP2040_BOOTROM)`;
  if (why && process.env.RAYCHAIN_REQUIRE_RP2040) throw new Error(`RAYCHAIN_REQUIRE_RP2040 is set but ${why}`);
  return why;
}

export const MSG = { ENUMERATE: 0, NODE_INFO: 1, ENUMERATE_END: 2, HEARTBEAT: 11 };

// protocol/src/arq.rs's trailer flags.
export const FLAG = { DATA: 1, SYN: 2, ACK: 4, NAK: 8 };

// The postcard bytes of the Enumerate `raychain scan` sends (next_id 0,
// protocol 2, heartbeat 100 ms, timeout 2000 ms, 2 slots).
const ENUMERATE_MSG = Buffer.from('00000264d00f02', 'hex');

/** A frame: COBS(message ++ trailer [flags, seq, ack] ++ CRC-32C) 0x00. */
export function frame(msg, flags, seq, ack) {
  const raw = Buffer.concat([msg, Buffer.from([flags, seq, ack])]);
  const crc = Buffer.alloc(4);
  crc.writeUInt32LE(crc32c(raw));
  return Buffer.concat([cobsEncode(Buffer.concat([raw, crc])), Buffer.from([0])]);
}

/** The host's bare acknowledgement: it has sent `next` frames, and expects `ack`. */
export function ackFrame(next, ack) {
  return frame(Buffer.from([MSG.HEARTBEAT]), FLAG.ACK, next, ack);
}

/** COBS-encodes `bytes` (no delimiter). */
function cobsEncode(bytes) {
  const out = [0];
  let code = 0;
  for (const b of bytes) {
    if (b !== 0) out.push(b);
    if (b === 0 || out.length - code === 0xff) {
      out[code] = out.length - code;
      code = out.length;
      out.push(0);
    }
  }
  out[code] = out.length - code;
  return Buffer.from(out);
}

// The protocol version the firmware answers with, read from the one
// definition of the wire, so a bump there needs no edit here.
export const PROTOCOL_VERSION = Number(
  /pub const PROTOCOL_VERSION: u16 = (\d+);/.exec(readFileSync(join(ROOT, 'protocol/src/message.rs'), 'utf8'))[1],
);

/** A running chain.js --stdio, driven one record at a time. */
export class StdioChain {
  /** Every chain still running: a failed test must not leave one holding the runner open. */
  static running = new Set();

  static stopAll() {
    for (const c of StdioChain.running) c.proc.kill('SIGKILL');
    StdioChain.running.clear();
  }

  constructor(boards, extraArgs = []) {
    this.proc = spawn(process.execPath, [CHAIN_JS, '--elf', ELF, '--bootrom', BOOTROM, '--boards', String(boards), '--stdio', ...extraArgs], {
      stdio: ['pipe', 'pipe', 'pipe'],
    });
    this.buf = Buffer.alloc(0);
    this.waiters = [];
    this.stderr = '';
    this.proc.stdout.on('data', (d) => {
      this.buf = Buffer.concat([this.buf, d]);
      this.wake();
    });
    this.proc.stderr.on('data', (d) => (this.stderr += d));
    this.exited = new Promise((done) => this.proc.on('exit', (code) => done(code)));
    StdioChain.running.add(this);
    this.proc.on('exit', () => StdioChain.running.delete(this));
  }
  wake() {
    const w = this.waiters;
    this.waiters = [];
    w.forEach((f) => f());
  }
  async bytes(n) {
    while (this.buf.length < n) await new Promise((f) => this.waiters.push(f));
    const out = this.buf.subarray(0, n);
    this.buf = this.buf.subarray(n);
    return out;
  }
  send(bytes) {
    const head = Buffer.alloc(5);
    head[0] = 0x53; // 'S'
    head.writeUInt32LE(bytes.length, 1);
    this.proc.stdin.write(Buffer.concat([head, bytes]));
  }
  /** 'T': bytes into the host's spare port. */
  sendSpare(bytes) {
    const head = Buffer.alloc(5);
    head[0] = 0x54; // 'T'
    head.writeUInt32LE(bytes.length, 1);
    this.proc.stdin.write(Buffer.concat([head, bytes]));
  }
  /** 'R': resolves to { now, bytes, spare }. */
  async run(deadlineNs) {
    const rec = Buffer.alloc(9);
    rec[0] = 0x52; // 'R'
    rec.writeBigUInt64LE(BigInt(deadlineNs), 1);
    this.proc.stdin.write(rec);
    const head = await this.bytes(13);
    if (head[0] !== 0x4f) throw new Error(`expected 'O', got 0x${head[0].toString(16)}`);
    const now = Number(head.readBigUInt64LE(1));
    const bytes = Buffer.from(await this.bytes(head.readUInt32LE(9)));
    const spare = Buffer.from(await this.bytes((await this.bytes(4)).readUInt32LE(0)));
    return { now, bytes, spare };
  }
  /** 'F': one byte into board 0 with a framing error. */
  sendFramingError(byte) {
    this.proc.stdin.write(Buffer.from([0x46, byte])); // 'F'
  }
  kill(board) {
    this.proc.stdin.write(Buffer.from([0x4b, board])); // 'K'
  }
  async cycles(board) {
    this.proc.stdin.write(Buffer.from([0x43, board])); // 'C'
    const rec = await this.bytes(9);
    if (rec[0] !== 0x63) throw new Error(`expected 'c', got 0x${rec[0].toString(16)}`);
    return Number(rec.readBigUInt64LE(1));
  }
  async quit() {
    this.proc.stdin.end(Buffer.from([0x51])); // 'Q'
    return this.exited;
  }
}

/** COBS-decodes one frame (without its 0x00); null if malformed. */
export function cobsDecode(frame) {
  const out = [];
  let i = 0;
  while (i < frame.length) {
    const code = frame[i++];
    if (code === 0 || i + code - 1 > frame.length) return null;
    for (let k = 1; k < code; k++) out.push(frame[i++]);
    if (code < 0xff && i < frame.length) out.push(0);
  }
  return Buffer.from(out);
}

const CRC_TABLE = (() => {
  const t = new Uint32Array(256);
  for (let n = 0; n < 256; n++) {
    let c = n;
    for (let k = 0; k < 8; k++) c = c & 1 ? (c >>> 1) ^ 0x82f63b78 : c >>> 1;
    t[n] = c >>> 0;
  }
  return t;
})();

export function crc32c(bytes) {
  let c = 0xffffffff;
  for (const b of bytes) c = CRC_TABLE[(c ^ b) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

/**
 * Splits a byte stream into checked messages: { msg, variant, flags, seq }
 * for each frame whose CRC-32C (little endian, after the message and the
 * trailer) is right; throws on a damaged one. A trailing partial frame is
 * returned as `rest`.
 */
export function frames(bytes) {
  const out = [];
  let start = 0;
  for (let i = 0; i < bytes.length; i++) {
    if (bytes[i] !== 0) continue;
    const raw = cobsDecode(bytes.subarray(start, i));
    start = i + 1;
    if (raw === null || raw.length < 8) throw new Error(`malformed frame ending at byte ${i}`);
    const checked = raw.subarray(0, raw.length - 4);
    if (crc32c(checked) !== raw.readUInt32LE(raw.length - 4)) throw new Error(`bad CRC-32C in frame ending at byte ${i}`);
    const msg = checked.subarray(0, checked.length - 3);
    const [flags, seq] = checked.subarray(checked.length - 3);
    out.push({ msg, variant: msg[0], flags, seq });
  }
  return { frames: out, rest: bytes.subarray(start) };
}

// The host's first frame: data number 0 of a fresh link.
export const ENUMERATE = frame(ENUMERATE_MSG, FLAG.DATA | FLAG.SYN, 0, 0);
