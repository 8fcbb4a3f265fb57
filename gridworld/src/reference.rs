//! Where the Python reference packages live (SPEC §9). Only tests and benchmarks use this: the
//! simulation itself never calls Python.
//!
//! The set-up script (`scripts/setup`) makes a venv in the cache directory
//! (`$MINDBRIDGE_CACHE`, default `~/.cache/mindbridge`) and exports `MINDBRIDGE_PYTHON`.

use std::path::PathBuf;

/// The reference venv's Python, or an error that says how to create it.
pub fn python() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("MINDBRIDGE_PYTHON") {
        let p = PathBuf::from(p);
        return if p.exists() {
            Ok(p)
        } else {
            Err(format!("MINDBRIDGE_PYTHON={} does not exist: run scripts/setup", p.display()))
        };
    }
    let cache = std::env::var_os("MINDBRIDGE_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/mindbridge")))
        .ok_or("neither MINDBRIDGE_CACHE nor HOME is set")?;
    let p = cache.join("venv/bin/python");
    if p.exists() {
        Ok(p)
    } else {
        Err(format!(
            "the Python reference venv {} is missing: run scripts/setup (it installs minigrid and the other reference packages)",
            p.display()
        ))
    }
}

/// The repository's `python/` folder (reference scripts).
pub fn scripts_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../python")
}
