// A pseudo-terminal for the host to open as a serial port. Node has no pty
// API without a native module, so a small python3 (standard library only)
// holds the pty pair and relays bytes between its master and our pipes.
import { spawn } from 'node:child_process';

// Holds the slave open itself, so the master never sees EIO/hangup between
// one host command closing the port and the next opening it. All fds are
// non-blocking and buffered, so neither side can wedge the other.
const RELAY = String.raw`
import os, sys, tty, select
m, s = os.openpty()
tty.setraw(s)
os.write(1, (os.ttyname(s) + "\n").encode())
for fd in (0, 1, m):
    os.set_blocking(fd, False)
to_host, to_node = bytearray(), bytearray()
LIMIT = 1 << 20
while True:
    r = [m] if len(to_node) < LIMIT else []
    if len(to_host) < LIMIT:
        r.append(0)
    w = ([m] if to_host else []) + ([1] if to_node else [])
    rr, ww, _ = select.select(r, w, [])
    try:
        if 0 in rr:
            d = os.read(0, 65536)
            if not d:
                break
            to_host += d
        if m in rr:
            to_node += os.read(m, 65536)
        if m in ww:
            del to_host[:os.write(m, to_host)]
        if 1 in ww:
            del to_node[:os.write(1, to_node)]
    except BlockingIOError:
        pass
    except OSError:
        pass
`;

/**
 * Opens the pty. Resolves to { path, write(buf), close() }; `onData(buf)`
 * gets what the host writes, `onExit()` runs if the relay goes away.
 */
export function openPty(onData, onExit) {
  return new Promise((resolve, reject) => {
    const child = spawn('python3', ['-c', RELAY], { stdio: ['pipe', 'pipe', 'inherit'] });
    let path = null;
    let head = Buffer.alloc(0);
    child.on('error', (e) => reject(new Error(`cannot start python3 for the pty: ${e.message}`)));
    child.on('exit', (code) => {
      if (path === null) reject(new Error(`python3 pty relay exited (${code}) before opening a pty`));
      else onExit(code);
    });
    child.stdout.on('data', (buf) => {
      if (path !== null) return onData(buf);
      head = Buffer.concat([head, buf]);
      const nl = head.indexOf(10);
      if (nl < 0) return;
      path = head.subarray(0, nl).toString();
      const rest = head.subarray(nl + 1);
      resolve({
        path,
        write: (b) => child.stdin.write(b),
        close: () => {
          child.stdin.end();
          child.kill();
        },
      });
      if (rest.length) onData(rest);
    });
  });
}
