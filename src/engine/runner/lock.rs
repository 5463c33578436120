//! The run folder's lock: one run per `--out` at a time.
//!
//! `OUT/run.lock` is created with `create_new` (atomic: of two runs starting together exactly one gets it) and
//! holds the owner's pid; it is removed when the run ends, on success or error (the guard's `Drop`, which also
//! runs while a panic unwinds). A lock left by a killed run is **stale** when its pid is not a live process
//! (`/proc/PID`, on systems that have /proc): it is then taken over. Where liveness cannot be told (no /proc, an
//! unreadable lock), or the pid is alive (possibly a reused pid), the run is refused with an error naming the lock
//! file: delete it if no run is active.

use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The lock file's name inside the run folder.
pub const LOCK_FILE: &str = "run.lock";

/// Held while a run writes to its folder; removes the lock file when dropped.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether `pid` is a live process: Some(answer) where /proc exists, None where it cannot be told.
fn pid_alive(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return None;
    }
    Some(proc.join(pid.to_string()).exists())
}

fn create(path: &Path) -> std::io::Result<RunLock> {
    let mut f = std::fs::OpenOptions::new().write(true).create_new(true).open(path)?;
    let lock = RunLock { path: path.to_path_buf() };
    writeln!(f, "{}", std::process::id())?;
    f.sync_all()?;
    Ok(lock)
}

/// Takes `out/run.lock`, or errors when another live run holds it (see the module doc for stale locks).
pub fn take(out: &Path) -> Result<RunLock> {
    let path = out.join(LOCK_FILE);
    for attempt in 0..2 {
        match create(&path) {
            Ok(l) => return Ok(l),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt == 0 => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => break,
            Err(e) => return Err(Error::io(&path, e)),
        }
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let pid = text.trim().parse::<u32>().ok();
        let stale = match pid {
            Some(p) if p == std::process::id() => false,
            Some(p) => pid_alive(p) == Some(false),
            None => false,
        };
        if !stale {
            let who = pid.map_or("an unreadable pid".to_string(), |p| format!("pid {p}"));
            return Err(Error::invalid(
                path.display().to_string(),
                format!(
                    "another run ({who}) is writing to this folder: wait for it, pass another --out, or delete the \
                     lock file if no run is active"
                ),
            ));
        }
        std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
    }
    Err(Error::invalid(path.display().to_string(), "another run took this folder's lock at the same time"))
}
