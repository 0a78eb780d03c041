// The real firmware on emulated boards, through chain.js --stdio.
import { after, test } from 'node:test';
import assert from 'node:assert/strict';
import { StdioChain, ENUMERATE, FLAG, MSG, PROTOCOL_VERSION, ackFrame, frames, missingImages } from './helpers.js';

after(() => StdioChain.stopAll());

const skip = missingImages() ?? false; // a string (the reason) skips
const BOOT_NS = 50e6; // every board's UARTs are up by then (the first heartbeat goes out at about 25 ms)
const BYTE_NS = 10e3; // 10 bit times at 1 Mbaud

/**
 * Boots, sends Enumerate, and runs frame by frame until EnumerateEnd (or
 * `limitNs`). Returns every reply record and the checked frames, each with
 * its arrival time; heartbeats are kept too.
 */
async function enumerate(chain, { kill = [], limitNs = 2e9, send = () => chain.send(ENUMERATE) } = {}) {
  const records = [await chain.run(BOOT_NS)];
  while (records[records.length - 1].now < BOOT_NS) records.push(await chain.run(BOOT_NS)); // 'R' stops at heartbeats too
  for (const k of kill) chain.kill(k);
  send();
  const got = [];
  let pending = Buffer.alloc(0);
  for (;;) {
    const r = await chain.run(records[records.length - 1].now + 100e6);
    records.push(r);
    const { frames: fs, rest } = frames(Buffer.concat([pending, r.bytes]));
    pending = Buffer.from(rest);
    // 'R' stops at each frame end, so a record ends at most one frame.
    assert.ok(fs.length <= 1, `one 'R' returned ${fs.length} frames`);
    for (const f of fs) {
      got.push({ ...f, at: r.now, wireBytes: r.bytes.length });
      // Acknowledged as the host's link layer does, or node 0 holds the rest.
      if (f.flags & FLAG.DATA) chain.send(ackFrame(1, (f.seq + 1) & 0xff));
    }
    if (got.some((f) => f.variant === MSG.ENUMERATE_END) || r.now >= limitNs) break;
  }
  return { records, got };
}

function nodeInfos(got) {
  return got
    .filter((f) => f.variant === MSG.NODE_INFO)
    .map((f) => {
      const m = f.msg; // variant, protocol (varint), id (varint), firmware[3], board (len + bytes), ...
      return { protocol: m[1], id: m[2], board: m.subarray(7, 7 + m[6]).toString() };
    });
}

function enumerateEnd(got) {
  const f = got.find((x) => x.variant === MSG.ENUMERATE_END);
  return f ? f.msg[1] : null;
}

for (const n of [1, 3]) {
  test(`${n} board(s) answer Enumerate with NodeInfo for each and EnumerateEnd`, { skip, timeout: 120e3 }, async () => {
    const chain = new StdioChain(n);
    const { got } = await enumerate(chain);
    const infos = nodeInfos(got);
    assert.deepEqual(
      infos.map((i) => i.id),
      [...Array(n).keys()],
    );
    for (const i of infos) {
      assert.equal(i.board, 'rp2040-pico');
      assert.equal(i.protocol, PROTOCOL_VERSION);
    }
    assert.equal(enumerateEnd(got), n);
    // Board 0's TX is paced: a frame ends no sooner than its bytes take on the wire after the last.
    const replies = got.filter((f) => f.flags & FLAG.DATA);
    for (let k = 1; k < replies.length; k++) {
      const gap = replies[k].at - replies[k - 1].at;
      assert.ok(gap >= replies[k].wireBytes * BYTE_NS, `frame ${k}: ${replies[k].wireBytes} bytes arrived ${gap} ns after the last`);
    }
    assert.ok((await chain.cycles(0)) > 0);
    assert.equal(await chain.quit(), 0);
    assert.doesNotMatch(chain.stderr, /fault|locked up|emulator error/);
  });
}

test("over board 0's own USB (its UART0 loose), 2 boards count themselves", { skip, timeout: 120e3 }, async () => {
  const chain = new StdioChain(2, ['--host-link', 'usb']);
  const { got } = await enumerate(chain);
  assert.deepEqual(
    nodeInfos(got).map((i) => i.id),
    [0, 1],
  );
  assert.equal(enumerateEnd(got), 2);
  assert.equal(await chain.quit(), 0);
  assert.doesNotMatch(chain.stderr, /fault|locked up|emulator error/);
});

test('a byte with a framing error right after a frame costs only its own frame', { skip, timeout: 120e3 }, async () => {
  // A resync delimiter first, so that the RX interrupt at the FIFO's
  // half-full level takes it and fifteen of Enumerate's sixteen bytes, and
  // the receive timeout then takes the last (the frame's end) and the bad
  // byte behind it in one read: the UART stops at the error and hands back
  // the good byte before it. Dropping both lost Enumerate with it.
  const chain = new StdioChain(1);
  const send = () => {
    chain.send(Buffer.concat([Buffer.alloc(1), ENUMERATE]));
    chain.sendFramingError(0x55);
  };
  const { got } = await enumerate(chain, { send, limitNs: BOOT_NS + 500e6 });
  assert.deepEqual(
    nodeInfos(got).map((i) => i.id),
    [0],
    'board 0 took the Enumerate sent once, though a bad byte followed its end',
  );
  assert.equal(enumerateEnd(got), 1);
  await chain.quit();
});

test('two runs give the same bytes at the same emulated times and the same cycles', { skip, timeout: 180e3 }, async () => {
  const once = async () => {
    const chain = new StdioChain(3);
    const { records } = await enumerate(chain);
    const cycles = [await chain.cycles(0), await chain.cycles(1), await chain.cycles(2)];
    await chain.quit();
    return { records: records.map((r) => [r.now, r.bytes.toString('hex')]), cycles };
  };
  const a = await once();
  const b = await once();
  assert.ok(a.records.length > 3);
  assert.deepEqual(b, a);
});

test('on noisy lines too, two runs give the same bytes at the same times and the same cycles', { skip, timeout: 180e3 }, async () => {
  // Raw records, not frames: the noise damages some, and this host does not
  // ask for them again.
  const once = async (noise = '0.01') => {
    const chain = new StdioChain(3, ['--noise', noise]);
    const records = [];
    const until = async (end) => {
      for (let now = 0; now < end; ) {
        const r = await chain.run(end);
        records.push([r.now, r.bytes.toString('hex')]);
        now = r.now;
      }
    };
    await until(BOOT_NS);
    chain.send(ENUMERATE);
    await until(BOOT_NS + 300e6);
    const cycles = [await chain.cycles(0), await chain.cycles(1), await chain.cycles(2)];
    await chain.quit();
    return { records, cycles };
  };
  const a = await once();
  const b = await once();
  assert.ok(a.records.filter(([, hex]) => hex.length > 0).length > 3);
  assert.deepEqual(b, a);
  assert.notDeepEqual((await once('0')).records, a.records, 'the noise hit something');
});

test("a board that loses power ('K') drops out of the count", { skip, timeout: 120e3 }, async () => {
  const chain = new StdioChain(3);
  const { got } = await enumerate(chain, { kill: [1] });
  assert.deepEqual(
    nodeInfos(got).map((i) => i.id),
    [0],
  );
  assert.equal(enumerateEnd(got), 1);
  const c1 = await chain.cycles(1);
  await chain.run(got[got.length - 1].at + 20e6);
  assert.equal(await chain.cycles(1), c1, 'a dead board is never stepped');
  assert.ok((await chain.cycles(2)) > 0);
  await chain.quit();
});

test("'R' with a deadline already past replies at once with the current time", { skip, timeout: 60e3 }, async () => {
  const chain = new StdioChain(1);
  const first = await chain.run(5e6);
  assert.equal(first.now, 5e6);
  const c = await chain.cycles(0);
  const again = await chain.run(1e6);
  assert.equal(again.now, 5e6);
  assert.equal(again.bytes.length, 0);
  assert.equal(await chain.cycles(0), c);
  await chain.quit();
});
