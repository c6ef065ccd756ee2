//! PNG plots of a run (filled in below).

use std::path::{Path, PathBuf};

use crate::sim::closed_loop::RunLog;

/// Writes every plot of `log` into `dir`; returns the files written.
///
/// # Errors
/// A message from the drawing backend.
pub fn write_all(_log: &RunLog, _dir: &Path) -> Result<Vec<PathBuf>, String> {
    Ok(Vec::new())
}
