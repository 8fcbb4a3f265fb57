//! RGB rendering.
