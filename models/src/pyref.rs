//! Test helper: runs a script of `python/` in the reference venv with a JSON document on stdin and
//! returns the JSON document it prints. A missing venv fails the test with what to do.

/// Runs `python/<script>` with `input` on stdin; panics with the script's stderr on failure.
pub fn run(script: &str, input: &serde_json::Value) -> serde_json::Value {
    let body = serde_json::to_vec(input).unwrap();
    let out = gridworld::reference::run_script(script, &[], body).unwrap_or_else(|e| panic!("{e}"));
    serde_json::from_slice(&out).unwrap_or_else(|e| {
        panic!("python/{script} printed no JSON ({e}): {}", String::from_utf8_lossy(&out))
    })
}

/// Serialises tests that seed or draw from libtorch's global generator (model initialisation
/// included), so each sees the same stream whatever runs beside it.
pub fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}
