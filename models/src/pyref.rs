//! Test helper: runs a script of `python/` in the reference venv with a JSON document on stdin and
//! returns the JSON document it prints. A missing venv fails the test with what to do.

use std::io::Write;
use std::process::{Command, Stdio};

/// Runs `python/<script>` with `input` on stdin; panics with the script's stderr on failure.
pub fn run(script: &str, input: &serde_json::Value) -> serde_json::Value {
    let python = gridworld::reference::python().unwrap_or_else(|e| panic!("{e}"));
    let path = gridworld::reference::scripts_dir().join(script);
    let mut child = Command::new(&python)
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e} (run scripts/setup)", python.display()));
    let body = serde_json::to_vec(input).unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(&body));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "python/{script} failed (run scripts/setup?):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("python/{script} printed no JSON ({e}): {}", String::from_utf8_lossy(&out.stdout))
    })
}

/// Serialises tests that seed or draw from libtorch's global generator (model initialisation
/// included), so each sees the same stream whatever runs beside it.
pub fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}
