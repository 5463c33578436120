//! Shared by the fuzz targets: a per-process scratch file for readers that take a path.

use std::path::PathBuf;

/// Writes `bytes` to this process's scratch file with extension `ext` (under /dev/shm when it exists) and
/// returns its path; the readers under test take paths, as users call them.
pub fn scratch(ext: &str, bytes: &[u8]) -> PathBuf {
    let dir = if std::path::Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
    let path = dir.join(format!("posemble-fuzz-{}.{ext}", std::process::id()));
    std::fs::write(&path, bytes).expect("scratch file");
    path
}
