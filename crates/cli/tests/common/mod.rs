//! Helpers the command-line tests share.

use std::path::{Path, PathBuf};
use std::sync::Once;

/// This test process's folder `TMP/grasptta-<what>-<pid>`. The first call removes the folders
/// that finished test processes of the same kind left (each run leaves about 100 MB), where
/// `/proc` says which processes still run.
pub fn scratch(what: &str) -> PathBuf {
    static CLEAN: Once = Once::new();
    let base = std::env::temp_dir();
    let prefix = format!("grasptta-{what}-");
    CLEAN.call_once(|| {
        if !Path::new("/proc/self").exists() {
            return;
        }
        for entry in std::fs::read_dir(&base).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Some(pid) = name.strip_prefix(&prefix).and_then(|p| p.parse::<u32>().ok()) else {
                continue;
            };
            if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
                std::fs::remove_dir_all(entry.path()).ok();
            }
        }
    });
    let dir = base.join(format!("{prefix}{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
