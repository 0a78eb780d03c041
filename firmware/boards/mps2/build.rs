//! Puts memory.x on the linker path and names the board after the target.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap());
    fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    let target = env::var("TARGET").unwrap();
    let board = match target.as_str() {
        "thumbv6m-none-eabi" => "an385-m0",
        "thumbv7m-none-eabi" => "an385-m3",
        "thumbv7em-none-eabihf" => "an386-m4f",
        other => panic!("raychain-mps2 does not support target {other}"),
    };
    println!("cargo:rustc-env=RAYCHAIN_BOARD={board}");
}
