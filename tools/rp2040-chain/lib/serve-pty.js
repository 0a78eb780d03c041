// --pty mode: the chain free-runs behind a pseudo-terminal that the host
// opens as its serial port. Emulated time is not in lockstep with the host
// here: the chain runs as fast as the machine allows, which while rendering
// is a fraction of real time (the host's timeouts are wall time: give it
// generous ones if a chain is long). While the boards sleep it could run
// far ahead of real time; by default it never gets ahead of the wall clock,
// as real Picos would not, so the nodes' timeouts of the host (emulated
// time) never shrink in wall time, and an idle chain costs no CPU.
import { fstatSync } from 'node:fs';
import { performance } from 'node:perf_hooks';
import { openPty } from './pty.js';

const HEARTBEAT = 11; // protocol::Message::Heartbeat's postcard variant

/**
 * Frames in `out` other than heartbeats, by the first byte of each: a frame
 * starts after a 0x00; its COBS code is 1 if the message's first byte (the
 * variant) is 0, and otherwise the variant follows it. Heartbeats come and
 * go with time; the other frames are the chain's answers.
 */
function countReplies(out, prev) {
  let n = 0;
  for (let i = 0; i < out.length; i++) {
    if ((i === 0 ? prev : out[i - 1]) !== 0 || out[i] === 0) continue;
    const variant = out[i] === 1 ? 0 : out[i + 1];
    if (variant !== HEARTBEAT) n++; // a variant cut off at the chunk's end counts as a reply: rare, harmless for a trace
  }
  return n;
}

/**
 * Free-running behind a pty, no lockstep with the host.
 * @param {{verbose?:boolean, trace?:boolean, unthrottled?:boolean}} o
 *   unthrottled: let emulated time run ahead of the wall clock
 */
export async function servePty(chain, { verbose = false, trace = false, unthrottled = false } = {}) {
  const SLICE_MS = 10; // wall time between looks at the pty
  const STEP_NS = 100 * chain.quantum; // emulated time between looks at the wall clock
  let relay = null;
  let stopped = false;
  let replies = 0; // frames board 0 has sent the host other than heartbeats, for --trace
  let tail = 0; // the last byte sent the host: 0 if the next byte starts a frame
  const hex = (b) => b.toString('hex').replace(/(..)/g, '$1 ').trim();
  relay = await openPty(
    (buf) => {
      if (trace) {
        process.stderr.write(`trace ${(chain.now / 1e6).toFixed(3)} ms after ${replies} replies: host -> chain ${hex(buf)}\n`);
      }
      chain.send(buf);
    },
    () => {
      stopped = true;
    },
  );
  process.stdout.write(`pty ${relay.path}\n`);
  const REPORT_MS = 5000;
  const start = performance.now();
  let lastReport = start;
  let lastCycles = 0;
  // Emulated time and cycles so far, and cycles per wall second since the last report.
  const report = () => {
    const wall = performance.now();
    const cyc = chain.boards.map((b) => b.cycles);
    const total = cyc.reduce((a, b) => a + b, 0);
    const rate = (total - lastCycles) / ((wall - lastReport) / 1e3);
    process.stderr.write(
      `${(chain.now / 1e9).toFixed(4)} s emulated, ${((wall - start) / 1e3).toFixed(1)} s wall; ` +
        `cycles ${cyc.join(' ')}; ${(rate / 1e6).toFixed(1)} M cycles/s\n`,
    );
    lastReport = wall;
    lastCycles = total;
  };
  const quit = () => {
    stopped = true;
  };
  process.on('SIGINT', quit);
  process.on('SIGTERM', quit);
  // A parent that gave us a pipe for stdin and closed it (or died) wants us
  // gone; /dev/null or a terminal on stdin means nothing.
  if (fstatSync(0).isFIFO()) {
    process.stdin.on('end', quit);
    process.stdin.resume();
  }
  await new Promise((done) => {
    const slice = () => {
      if (stopped) return done();
      const until = performance.now() + SLICE_MS;
      let ahead = false;
      do {
        // Caught up with the wall clock to within a step: sleep, rather than
        // chase it in ever smaller steps.
        if (!unthrottled && chain.now + STEP_NS > (performance.now() - start) * 1e6) {
          ahead = true;
          break;
        }
        chain.run(chain.now + STEP_NS);
      } while (performance.now() < until);
      const out = chain.collect();
      if (out.length) {
        relay.write(out);
        replies += countReplies(out, tail);
        tail = out[out.length - 1];
      }
      if (verbose && performance.now() - lastReport > REPORT_MS) report();
      if (ahead) setTimeout(slice, 1);
      else setImmediate(slice);
    };
    slice();
  });
  relay.close();
  report();
  process.exit(0);
}
