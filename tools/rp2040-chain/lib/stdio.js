// The lockstep record protocol on stdin/stdout (integers little endian):
//
//   host -> chain                      chain -> host
//   'S' u32 len, len bytes             (nothing)
//   'T' u32 len, len bytes             (nothing)
//   'R' u64 deadline_ns                'O' u64 now_ns, u32 len, len bytes,
//                                          u32 len2, len2 bytes
//   'K' u8 board                       (nothing)
//   'F' u8 byte                        (nothing)
//   'C' u8 board                       'c' u64 cycles
//   'Q' or end of input: exit 0
//
// 'S' is for board 0 (the host's port), 'T' for board 1's up spare link
// (the host's spare port, with --bypass); 'O' brings what each sent the
// host, board 0's first. 'F' sends board 0 one byte whose stop bit the
// line hits: it arrives with a framing error (lib/wire.js). Nothing else is
// written to stdout; diagnostics go to stderr.

class ProtocolError extends Error {}

/** Pulls exact byte counts out of an async stream of Buffers. */
class Reader {
  constructor(stream) {
    this.it = stream[Symbol.asyncIterator]();
    this.buf = Buffer.alloc(0);
  }
  /** Resolves to n bytes, or null at a clean end of input before any of them. */
  async take(n) {
    while (this.buf.length < n) {
      const { value, done } = await this.it.next();
      if (done) {
        if (this.buf.length === 0) return null;
        throw new ProtocolError(`input ended inside a record (${this.buf.length} of ${n} bytes)`);
      }
      this.buf = this.buf.length ? Buffer.concat([this.buf, value]) : value;
    }
    const out = this.buf.subarray(0, n);
    this.buf = this.buf.subarray(n);
    return out;
  }
  async need(n) {
    const b = await this.take(n);
    if (b === null) throw new ProtocolError('input ended inside a record');
    return b;
  }
}

export async function serveStdio(chain, input, output) {
  const r = new Reader(input);
  const send = (buf) => output.write(buf);
  const boardArg = (b, what) => {
    const i = b[0];
    if (i >= chain.boards.length) {
      process.stderr.write(`'${what}' names board ${i}, but the chain has ${chain.boards.length}\n`);
      return null;
    }
    return i;
  };
  for (;;) {
    const t = await r.take(1);
    if (t === null) break;
    const type = String.fromCharCode(t[0]);
    if (type === 'S') {
      const len = (await r.need(4)).readUInt32LE(0);
      chain.send(await r.need(len));
    } else if (type === 'T') {
      const len = (await r.need(4)).readUInt32LE(0);
      chain.sendSpare(await r.need(len));
    } else if (type === 'R') {
      const deadline = Number((await r.need(8)).readBigUInt64LE(0));
      chain.run(deadline, true);
      const bytes = chain.collect();
      const spare = chain.collectSpare();
      const head = Buffer.alloc(13);
      head[0] = 0x4f; // 'O'
      head.writeBigUInt64LE(BigInt(chain.now), 1);
      head.writeUInt32LE(bytes.length, 9);
      const len2 = Buffer.alloc(4);
      len2.writeUInt32LE(spare.length, 0);
      send(Buffer.concat([head, bytes, len2, spare]));
    } else if (type === 'F') {
      const byte = (await r.need(1))[0];
      if (chain.usb) throw new ProtocolError("'F' needs the host on board 0's UART0, not its USB (--host-link usb)");
      chain.sendFramingError(byte);
    } else if (type === 'K') {
      const i = boardArg(await r.need(1), 'K');
      if (i !== null) chain.kill(i);
    } else if (type === 'C') {
      const i = boardArg(await r.need(1), 'C');
      const rec = Buffer.alloc(9);
      rec[0] = 0x63; // 'c'
      rec.writeBigUInt64LE(BigInt(i === null ? 0 : chain.boards[i].cycles), 1);
      send(rec);
    } else if (type === 'Q') {
      break;
    } else {
      throw new ProtocolError(`unknown record type 0x${t[0].toString(16)}`);
    }
  }
  await new Promise((done) => (output.writableLength ? output.once('drain', done) : done()));
  process.exit(0);
}

export { ProtocolError };
