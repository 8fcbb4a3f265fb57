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

/// The repository's `python/` folder (reference scripts): the one above the current directory
/// (a checkout run from inside it), else the one this crate was compiled in. The compile-time path
/// alone goes stale when one cargo target directory serves several clones (`~/.cache/mindbridge`).
pub fn scripts_dir() -> PathBuf {
    let marker = |d: &std::path::Path| d.join("python/requirements.txt").is_file();
    std::env::current_dir()
        .ok()
        .and_then(|cwd| cwd.ancestors().find(|d| marker(d)).map(|d| d.join("python")))
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../python"))
}

/// Runs `python/<script> args…` in the reference venv with `input` on stdin and returns its
/// stdout; the error carries the script's stderr and says how to set the venv up.
pub fn run_script(script: &str, args: &[&str], input: Vec<u8>) -> Result<Vec<u8>, String> {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let python = python()?;
    let path = scripts_dir().join(script);
    let mut child = Command::new(&python)
        .arg(&path)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start {}: {e} (run scripts/setup)", python.display()))?;
    let mut stdin = child.stdin.take().expect("piped stdin");
    // write from another thread so a script that prints while reading cannot deadlock us
    let writer = std::thread::spawn(move || stdin.write_all(&input));
    let out = child.wait_with_output().map_err(|e| format!("waiting for python/{script}: {e}"))?;
    let written = writer.join().expect("writer thread");
    if !out.status.success() {
        return Err(format!(
            "python/{script} failed ({}; run scripts/setup?):\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    written.map_err(|e| format!("writing to python/{script}: {e}"))?;
    Ok(out.stdout)
}
