//! SIGINT/SIGTERM as a flag the blocking loops poll between steps, so a stop always lands between
//! two whole steps or updates (and the learner can write its last checkpoint); and children that
//! die with the process that started them.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A stop flag set by a signal or by the process itself.
#[derive(Clone, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    pub fn new() -> Stop {
        Stop::default()
    }
    /// Asks every loop holding this flag to stop.
    pub fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Sets the flag on SIGINT or SIGTERM (spawned on the current tokio runtime).
    pub fn on_signals(&self) {
        let stop = self.clone();
        tokio::spawn(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut int), Ok(mut term)) =
                (signal(SignalKind::interrupt()), signal(SignalKind::terminate()))
            else {
                tracing::warn!("cannot install signal handlers; stop with ctl/stop");
                return;
            };
            tokio::select! {
                _ = int.recv() => tracing::info!("SIGINT: stopping"),
                _ = term.recv() => tracing::info!("SIGTERM: stopping"),
            }
            stop.set();
        });
    }
}

/// Makes the child that `command` starts get `signal` when the thread that starts it dies, however
/// it dies (`PR_SET_PDEATHSIG`; `kill -9` included); if this process is gone before the child has
/// set it, the child goes at once. Start the child from a thread that lives as long as the process
/// (the main thread, or a current-thread runtime's).
pub fn die_with_parent(command: &mut std::process::Command, signal: rustix::process::Signal) {
    use std::os::unix::process::CommandExt as _;
    let parent = rustix::process::getpid();
    // SAFETY: between fork and exec the closure makes only system calls (prctl, getppid, kill:
    // async-signal-safe) and allocates nothing.
    unsafe {
        command.pre_exec(move || {
            rustix::process::set_parent_process_death_signal(Some(signal))?;
            if rustix::process::getppid() != Some(parent) {
                rustix::process::kill_process(rustix::process::getpid(), signal)?;
            }
            Ok(())
        });
    }
}
