// Reading the two images a board needs: the boot ROM and the firmware ELF.
// Errors are thrown as ImageError naming the file, so the CLI can say which
// file is wrong and exit 2.
import { readFileSync } from 'node:fs';

export const FLASH_BASE = 0x10000000;
export const FLASH_SIZE = 16 * 1024 * 1024; // rp2040js's flash array
export const SRAM_BASE = 0x20000000;
export const SRAM_SIZE = 264 * 1024;
const BOOTROM_BYTES = 16 * 1024;

export class ImageError extends Error {}

function readFile(path, what) {
  try {
    return readFileSync(path);
  } catch (e) {
    throw new ImageError(`${what} ${path}: ${e.code === 'ENOENT' ? 'no such file' : e.message}`);
  }
}

/** The 16 KiB boot ROM as the Uint32Array rp2040js loads (little endian words). */
export function readBootrom(path) {
  const buf = readFile(path, 'boot ROM');
  if (buf.length !== BOOTROM_BYTES) {
    throw new ImageError(`boot ROM ${path}: ${buf.length} bytes, expected ${BOOTROM_BYTES} (the RP2040 B1 ROM image)`);
  }
  const words = new Uint32Array(BOOTROM_BYTES / 4);
  for (let i = 0; i < words.length; i++) words[i] = buf.readUInt32LE(i * 4);
  return words;
}

/** A 32-bit little-endian ARM ELF's bytes, and how to say what is wrong with it. */
function readArmElf(path) {
  const buf = readFile(path, 'firmware ELF');
  const bad = (why) => new ImageError(`firmware ELF ${path}: ${why}`);
  if (buf.length < 52 || buf.readUInt32BE(0) !== 0x7f454c46) throw bad('not an ELF file');
  if (buf[4] !== 1) throw bad('not a 32-bit ELF');
  if (buf[5] !== 1) throw bad('not little endian');
  if (buf.readUInt16LE(18) !== 40) throw bad('not an ARM ELF (e_machine is not EM_ARM)');
  return { buf, bad };
}

/**
 * The loadable parts of a 32-bit little-endian ARM ELF: every PT_LOAD with
 * bytes in the file, placed by its physical (load) address, which is where
 * the image sits in flash (.data's p_vaddr is in RAM; its p_paddr in flash).
 */
export function readElf(path) {
  const { buf, bad } = readArmElf(path);
  const phoff = buf.readUInt32LE(28);
  const phentsize = buf.readUInt16LE(42);
  const phnum = buf.readUInt16LE(44);
  if (phentsize < 32 || phoff + phnum * phentsize > buf.length) throw bad('program headers out of the file');
  const segments = [];
  for (let i = 0; i < phnum; i++) {
    const h = phoff + i * phentsize;
    const type = buf.readUInt32LE(h);
    const offset = buf.readUInt32LE(h + 4);
    const paddr = buf.readUInt32LE(h + 12);
    const filesz = buf.readUInt32LE(h + 16);
    if (type !== 1 || filesz === 0) continue; // PT_LOAD with file bytes only
    if (offset + filesz > buf.length) throw bad(`segment ${i} runs past the end of the file`);
    const inFlash = paddr >= FLASH_BASE && paddr + filesz <= FLASH_BASE + FLASH_SIZE;
    const inSram = paddr >= SRAM_BASE && paddr + filesz <= SRAM_BASE + SRAM_SIZE;
    if (!inFlash && !inSram) throw bad(`segment ${i} at 0x${paddr.toString(16)} is outside flash and SRAM`);
    segments.push({ paddr, data: buf.subarray(offset, offset + filesz) });
  }
  if (!segments.some((s) => s.paddr === FLASH_BASE)) {
    throw bad('nothing loads at 0x10000000 (no boot2): not an RP2040 flash image');
  }
  return segments;
}

/** Copies the segments into one rp2040js RP2040's flash (or SRAM). */
export function loadSegments(rp2040, segments) {
  for (const { paddr, data } of segments) {
    if (paddr >= SRAM_BASE) rp2040.sram.set(data, paddr - SRAM_BASE);
    else rp2040.flash.set(data, paddr - FLASH_BASE);
  }
}

/** Rust's legacy mangling (`_ZN…E`) made readable; other names as they are. */
export function demangle(name) {
  if (!name.startsWith('_ZN')) return name;
  const parts = [];
  let i = 3;
  while (i < name.length && name[i] !== 'E') {
    const m = /^\d+/.exec(name.slice(i));
    if (!m) return name;
    i += m[0].length;
    parts.push(name.slice(i, i + Number(m[0])));
    i += Number(m[0]);
  }
  if (parts.length > 1 && /^h[0-9a-f]{16}$/.test(parts[parts.length - 1])) parts.pop();
  const escapes = { LT: '<', GT: '>', C: ',', RF: '&', BP: '*', SP: '@', u20: ' ', u27: "'", u7b: '{', u7d: '}', u5b: '[', u5d: ']', u3b: ';', u7e: '~', u21: '!', u3d: '=' };
  return parts
    .map((p) => p.replace(/^_\$/, '$').replace(/\$([A-Za-z0-9]+)\$/g, (all, e) => escapes[e] ?? all).replace(/\.\./g, '::'))
    .join('::');
}

/** The function symbols of a 32-bit ARM ELF, by address (Thumb bit cleared), demangled. */
export function readSymbols(path) {
  const { buf, bad } = readArmElf(path);
  const shoff = buf.readUInt32LE(32);
  const shentsize = buf.readUInt16LE(46);
  const shnum = buf.readUInt16LE(48);
  if (shentsize < 40 || shoff + shnum * shentsize > buf.length) throw bad('section headers out of the file');
  const section = (i) => {
    const h = shoff + i * shentsize;
    return { type: buf.readUInt32LE(h + 4), offset: buf.readUInt32LE(h + 16), size: buf.readUInt32LE(h + 20), link: buf.readUInt32LE(h + 24) };
  };
  const symbols = [];
  for (let i = 0; i < shnum; i++) {
    const symtab = section(i);
    if (symtab.type !== 2) continue; // SHT_SYMTAB
    const strtab = section(symtab.link);
    for (let s = symtab.offset; s + 16 <= symtab.offset + symtab.size; s += 16) {
      if ((buf[s + 12] & 0xf) !== 2) continue; // STT_FUNC
      const start = strtab.offset + buf.readUInt32LE(s);
      const end = buf.indexOf(0, start);
      symbols.push({ addr: buf.readUInt32LE(s + 4) & ~1, size: buf.readUInt32LE(s + 8), name: demangle(buf.toString('latin1', start, end)) });
    }
  }
  if (symbols.length === 0) throw bad('no function symbols (stripped?)');
  return symbols.sort((a, b) => a.addr - b.addr);
}
