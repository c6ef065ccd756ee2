//! `data/benchmark/` is a copy of the benchmark shared with the anchors
//! (`../shared/benchmark/` beside this crate, when present): every file
//! there must be byte-identical here, or the two sides solve different
//! problems.

use std::path::{Path, PathBuf};

/// Files under `dir`, recursively, relative to `dir`, sorted.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let entries = std::fs::read_dir(dir.join(&rel)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(&rel).display()));
        for entry in entries {
            let entry = entry.unwrap();
            let rel = rel.join(entry.file_name());
            if entry.file_type().unwrap().is_dir() { stack.push(rel) } else { out.push(rel) }
        }
    }
    out.sort();
    out
}

/// Compares `shared/quadrotor.toml`, `shared/constrained.toml` and `shared/reference/**` with the same
/// paths under `local`: `None` if `shared` does not exist, otherwise the
/// number of files compared or the list of differences.
fn compare(shared: &Path, local: &Path) -> Option<Result<usize, Vec<String>>> {
    if !shared.is_dir() {
        return None;
    }
    let mut rels = vec![PathBuf::from("quadrotor.toml"), PathBuf::from("constrained.toml")];
    rels.extend(files(&shared.join("reference")).into_iter().map(|r| Path::new("reference").join(r)));
    let mut differ = Vec::new();
    for rel in &rels {
        let theirs = std::fs::read(shared.join(rel)).unwrap_or_else(|e| panic!("{}: {e}", shared.join(rel).display()));
        match std::fs::read(local.join(rel)) {
            Ok(ours) if ours == theirs => {}
            Ok(_) => differ.push(format!("{} differs", rel.display())),
            Err(e) => differ.push(format!("{} missing here ({e})", rel.display())),
        }
    }
    Some(if differ.is_empty() { Ok(rels.len()) } else { Err(differ) })
}

#[test]
fn shared_benchmark_files_are_identical() {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let shared = manifest.parent().expect("the crate has a parent directory").join("shared/benchmark");
    match compare(&shared, &manifest.join("data/benchmark")) {
        None => println!("skipped: ../shared not present"),
        Some(Ok(n)) => println!("{n} files identical to {}", shared.display()),
        Some(Err(differ)) => {
            panic!("data/benchmark/ is out of sync with {}:\n  {}", shared.display(), differ.join("\n  "))
        }
    }
}

/// The comparison itself, on scratch directories: absent, equal, differing.
#[test]
fn comparison_detects_differences() {
    let root = std::env::temp_dir().join(format!("kestrel-shared-{}", std::process::id()));
    let (shared, local) = (root.join("shared"), root.join("local"));
    assert!(compare(&shared, &local).is_none());
    for dir in [&shared, &local] {
        std::fs::create_dir_all(dir.join("reference/sub")).unwrap();
        std::fs::write(dir.join("quadrotor.toml"), "a = 1\n").unwrap();
        std::fs::write(dir.join("constrained.toml"), "b = 1\n").unwrap();
        std::fs::write(dir.join("reference/x.json"), "{}").unwrap();
    }
    assert_eq!(compare(&shared, &local), Some(Ok(3)));
    std::fs::write(shared.join("reference/sub/y.json"), "[]").unwrap();
    std::fs::write(local.join("quadrotor.toml"), "a = 2\n").unwrap();
    let result = compare(&shared, &local);
    std::fs::remove_dir_all(&root).unwrap();
    let differ = result.unwrap().unwrap_err();
    assert_eq!(differ.len(), 2, "{differ:?}");
    assert_eq!(differ[0], "quadrotor.toml differs");
    assert!(differ[1].starts_with("reference/sub/y.json missing here"), "{differ:?}");
}
