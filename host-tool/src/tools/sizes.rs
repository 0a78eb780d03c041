//! Flash and RAM use of firmware builds, read from their ELF sections, and
//! `raychain sizes`: every build against the RP2040's, the smallest chip
//! targeted.

use crate::out;
use anyhow::{bail, Context, Result};
use object::{Object, ObjectSection, SectionFlags};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footprint {
    /// Code, read-only data and the initial values of `.data`.
    pub flash: u64,
    /// Statically allocated RAM: `.data`, `.bss` and `.uninit`. The stack
    /// comes on top; the node itself is a static, so only call frames remain.
    pub ram: u64,
}

const SHF_ALLOC: u64 = 0x2;
const SHF_WRITE: u64 = 0x1;

pub fn footprint(elf: &Path) -> Result<Footprint> {
    let data = std::fs::read(elf).with_context(|| format!("reading {}", elf.display()))?;
    let file = object::File::parse(&*data).with_context(|| format!("{}: not an ELF file", elf.display()))?;
    let mut fp = Footprint { flash: 0, ram: 0 };
    for s in file.sections() {
        let SectionFlags::Elf { sh_flags } = s.flags() else {
            continue;
        };
        if sh_flags & SHF_ALLOC == 0 || s.size() == 0 {
            continue;
        }
        let is_nobits =
            s.kind() == object::SectionKind::UninitializedData || s.kind() == object::SectionKind::UninitializedTls;
        if sh_flags & SHF_WRITE != 0 {
            fp.ram += s.size();
            if !is_nobits {
                // .data is stored in flash and copied to RAM at boot.
                fp.flash += s.size();
            }
        } else {
            fp.flash += s.size();
        }
    }
    Ok(fp)
}

/// The RP2040's flash (the Pico's 2 MiB chip) and RAM.
pub const RP2040_FLASH: u64 = 2 * 1024 * 1024;
pub const RP2040_RAM: u64 = 264 * 1024;

/// Builds every board for its targets and prints flash and RAM use against
/// the RP2040's; fails if a build does not fit.
pub fn print_table() -> Result<()> {
    out!(
        "{:<30} {:>12} {:>12}   (RP2040: {} KiB flash, {} KiB RAM)",
        "build",
        "flash",
        "static RAM",
        RP2040_FLASH / 1024,
        RP2040_RAM / 1024
    );
    for (board, target) in crate::boards::BUILDS {
        let elf = crate::boards::firmware(board, target)?;
        let fp = footprint(&elf)?;
        out!(
            "{:<30} {:>8.1} KiB {:>8.1} KiB   {:.1}% / {:.1}%",
            format!("{board} {target}"),
            fp.flash as f64 / 1024.0,
            fp.ram as f64 / 1024.0,
            fp.flash as f64 * 100.0 / RP2040_FLASH as f64,
            fp.ram as f64 * 100.0 / RP2040_RAM as f64
        );
        if fp.flash > RP2040_FLASH || fp.ram > RP2040_RAM {
            bail!("{board} {target} does not fit an RP2040");
        }
    }
    // Measured on the host: the 32-bit targets' layout is the same bytes
    // with narrower counters, so this is an upper bound.
    let links = firmware::node::LINKS;
    let arq = firmware::node::ARQ_BYTES;
    out!(
        "of the static RAM, link ARQ (queue, window, outgoing frame, decoder): {links} links x {:.1} KiB = {:.1} KiB",
        arq as f64 / 1024.0,
        (links * arq) as f64 / 1024.0
    );
    Ok(())
}
