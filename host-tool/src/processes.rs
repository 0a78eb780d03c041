//! Child processes that stand for boards (QEMU, the RP2040 chain): they
//! stop when raychain is interrupted, and (through the parent-death
//! signal) even when raychain is killed.

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Mutex, Once};

/// Whether `program` is on the PATH: it runs with `--version`.
pub fn installed(program: &str) -> bool {
    Command::new(program)
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}

/// PIDs and folders to clean up if raychain is interrupted.
static RUNNING: Mutex<Vec<(u32, PathBuf)>> = Mutex::new(Vec::new());

/// Asks for `cmd`'s child to be killed when raychain dies, however it dies.
pub fn die_with_parent(cmd: &mut Command) {
    // SAFETY: prctl is async-signal-safe; it only asks for SIGKILL when we die.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
}

/// Kills `pid` and removes `dir` on Ctrl-C.
pub fn register(pid: u32, dir: PathBuf) {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = ctrlc::set_handler(|| {
            stop_all();
            eprintln!("\nraychain: interrupted; stopped the emulated boards");
            std::process::exit(130);
        });
    });
    if let Ok(mut running) = RUNNING.lock() {
        running.push((pid, dir));
    }
}

/// Kills every child registered and removes its folder: raychain is
/// about to exit without unwinding.
pub fn stop_all() {
    for (pid, dir) in RUNNING.lock().map(|g| g.clone()).unwrap_or_default() {
        // SAFETY: kill(2) on a child we started; a stale pid is harmless here.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// `pids` have been stopped and reaped.
pub fn unregister(pids: &[u32]) {
    if let Ok(mut running) = RUNNING.lock() {
        running.retain(|(pid, _)| !pids.contains(pid));
    }
}
