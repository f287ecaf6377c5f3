//! Every library crate packages alone: what its sources compile in with `include_bytes!` or
//! `include_str!` lies inside its own folder (a file outside would be missing from the
//! package), and exists. `.ci/run` packages the crates too; this is the part of it that
//! `cargo package --no-verify` does not check. The CLI is not packaged: its demo compiles in two
//! of data/objects' meshes.

use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The paths of `include_bytes!("…")` and `include_str!("…")` in `source`.
fn included(source: &str) -> Vec<String> {
    let mut paths = Vec::new();
    for mac in ["include_bytes!(\"", "include_str!(\""] {
        for (at, _) in source.match_indices(mac) {
            let rest = &source[at + mac.len()..];
            if let Some(end) = rest.find('"') {
                paths.push(rest[..end].to_string());
            }
        }
    }
    paths
}

#[test]
fn library_crates_compile_in_only_their_own_files() {
    let crates = Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates");
    let mut checked = 0;
    for entry in std::fs::read_dir(&crates).unwrap() {
        let dir = entry.unwrap().path().canonicalize().unwrap();
        if dir.file_name().is_some_and(|n| n == "cli") || !dir.join("Cargo.toml").is_file() {
            continue;
        }
        let mut files = Vec::new();
        for sub in ["src", "examples", "benches"] {
            if dir.join(sub).is_dir() {
                rust_files(&dir.join(sub), &mut files);
            }
        }
        for file in files {
            let source = std::fs::read_to_string(&file).unwrap();
            for p in included(&source) {
                let target = file.parent().unwrap().join(&p);
                let resolved = target
                    .canonicalize()
                    .unwrap_or_else(|_| panic!("{} includes '{p}', which does not exist", file.display()));
                assert!(
                    resolved.starts_with(&dir),
                    "{} includes '{p}', outside its crate {}: it would be missing from the package",
                    file.display(),
                    dir.display()
                );
                checked += 1;
            }
        }
    }
    // The hand, the regions, the three networks and the README doc tests at least.
    assert!(
        checked >= 15,
        "only {checked} includes found: is the scan looking in the right place?"
    );
}

#[test]
fn the_scan_finds_both_macros() {
    let source = r#"const A: &[u8] = include_bytes!("../data/a.bin"); let s = include_str!("b.json");"#;
    assert_eq!(included(source), ["../data/a.bin", "b.json"]);
}
