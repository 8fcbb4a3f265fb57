//! SIGINT/SIGTERM as a flag the blocking loops poll between steps, so a stop always lands between
//! two whole steps or updates (and the learner can write its last checkpoint).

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
