//! The board crates under firmware/boards, built on demand and measured.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Every board crate and the targets it is built for.
pub const BUILDS: [(&str, &str); 5] = [
    ("mps2", "thumbv6m-none-eabi"),
    ("mps2", "thumbv7m-none-eabi"),
    ("mps2", "thumbv7em-none-eabihf"),
    ("rp2040", "thumbv6m-none-eabi"),
    ("rp2350", "thumbv8m.main-none-eabihf"),
];

/// Where board `name`'s crate is (RAYCHAIN_BOARDS_DIR overrides the tree's).
pub fn dir(name: &str) -> PathBuf {
    let root = std::env::var_os("RAYCHAIN_BOARDS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware/boards"));
    root.join(name)
}

/// Is the Rust target installed? Says how to get it if not.
pub fn missing_target(target: &str) -> Option<String> {
    match Command::new("rustup").args(["target", "list", "--installed"]).output() {
        Ok(out) if String::from_utf8_lossy(&out.stdout).lines().any(|l| l.trim() == target) => None,
        Ok(_) => Some(format!(
            "the Rust target {target} is not installed (rustup target add {target})"
        )),
        Err(_) => Some("rustup is not available to check the thumb targets".into()),
    }
}

/// The firmware ELF of board `name` for `target`: built (or brought up to
/// date) by cargo in the board's crate, which is quick when nothing changed.
pub fn firmware(name: &str, target: &str) -> Result<PathBuf> {
    let dir = dir(name);
    let elf = dir
        .join("target")
        .join(target)
        .join("release")
        .join(format!("raychain-{name}"));
    if !dir.join("Cargo.toml").exists() {
        if elf.exists() {
            return Ok(elf);
        }
        bail!(
            "no {name} firmware: {} holds no board crate; pass --firmware ELF",
            dir.display()
        );
    }
    if !elf.exists() {
        eprintln!(
            "building the {name} firmware for {target} (cargo build --release in {}); later runs reuse it",
            dir.display()
        );
    }
    let mut cargo = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
    cargo
        .current_dir(&dir)
        .args(["build", "--release", "--quiet", "--target", target]);
    // Settings of an enclosing cargo run (such as `cargo test`) must not leak
    // into the firmware build.
    for (k, _) in std::env::vars_os() {
        let k = k.to_string_lossy();
        if (k.starts_with("CARGO_") && k != "CARGO_HOME") || k.starts_with("RUSTFLAGS") || k.starts_with("RUSTC_") {
            cargo.env_remove(k.as_ref());
        }
    }
    let out = cargo
        .output()
        .with_context(|| format!("running cargo to build the {name} firmware"))?;
    if !out.status.success() {
        bail!(
            "building the {name} firmware for {target} failed (in {}):\n{}",
            dir.display(),
            String::from_utf8_lossy(&out.stderr).trim_end()
        );
    }
    Ok(elf)
}
