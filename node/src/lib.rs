//! Process plumbing shared by the `actor` and `learner` binaries: Zenoh session set-up and its
//! security, the Prometheus endpoint, logging, shutdown signals and the build's git revision. No
//! learning math lives here (that is `models`), no message layout (that is `proto`) and no
//! configuration schema (that is `config`): the transport links Zenoh, never libtorch.

pub mod logging;
pub mod metrics;
pub mod net;
pub mod security;
pub mod shutdown;
pub mod status;

/// The git revision this binary was built from (`git describe --always`, 12-digit hash), stamped
/// at build time so a deployed binary names its source; "unknown" when built outside a checkout.
pub const GIT_REVISION: &str =
    git_version::git_version!(args = ["--always", "--abbrev=12", "--exclude=*"], fallback = "unknown");
