//! `tracing` set-up: human-readable lines on stderr by default, JSON lines with `--log-json`;
//! the level from `RUST_LOG` (default `info`, with Zenoh's own chatter at `warn`). Beside it, with
//! its own filter, the layer that counts what Zenoh refuses (`security::RefusalLayer`), so refusals
//! are counted and logged whatever `RUST_LOG` says.

use tracing_subscriber::filter::Targets;
use tracing_subscriber::prelude::*;
use tracing_subscriber::{EnvFilter, Layer, fmt};

use crate::security::{REFUSAL_TARGETS, RefusalLayer};

/// Installs the global subscriber once (later calls are ignored).
pub fn init(json: bool) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    let text = fmt::layer().with_writer(std::io::stderr);
    let human: Box<dyn Layer<_> + Send + Sync> =
        if json { text.json().with_filter(filter).boxed() } else { text.with_filter(filter).boxed() };
    let refusals = RefusalLayer::default().with_filter(Targets::new().with_targets(REFUSAL_TARGETS));
    let _ = tracing_subscriber::registry().with(human).with(refusals).try_init();
}
