//! The build script of the boards whose build needs no more than this
//! (`build = "../common/board-build.rs"` in their Cargo.toml): puts the
//! board's memory.x on the linker path, where cortex-m-rt's link.x looks
//! for it, and rebuilds when the link rate, baked in, changes.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap());
    fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=RAYCHAIN_BAUD");
}
