//! Flash and RAM use of firmware builds, read from their ELF sections.

use anyhow::{Context, Result};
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
