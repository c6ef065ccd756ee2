//! A scratch folder per test, removed when dropped, and the built `kestrel`
//! binary run as a user runs it; shared by the tests that need them
//! (`mod scratch;`).
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// A fresh folder for one test in the system's temporary folder, named after
/// the test binary, the process and `test`; removed when dropped.
pub struct Scratch(pub PathBuf);

impl Scratch {
    /// Makes the folder (emptied if an earlier run left it).
    pub fn new(test: &str) -> Self {
        let name = format!("kestrel-{}-{}-{test}", env!("CARGO_CRATE_NAME"), std::process::id());
        let dir = std::env::temp_dir().join(name);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    /// `name` inside the folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// Writes `text` to `name` inside the folder and returns its path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.path(name);
        std::fs::write(&path, text).unwrap();
        path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs the built `kestrel` binary with `args`.
pub fn kestrel(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kestrel")).args(args).output().expect("the kestrel binary runs")
}
