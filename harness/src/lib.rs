//! The harness: the one crate that depends on both the actor and the learner, for what runs them
//! in one process, and for what reads many runs at once. [`serial`] is serial mode (the `mbserial`
//! binary), the deterministic one-process twin of a distributed run; [`bench`] is the system
//! benchmark (the `mbbench` binary: transport, actor inference, learner updates, memory, and the
//! main job against Stable-Baselines3 in [`bench::peer`]); [`experiment`] summarises an
//! experiment's runs into Fig. 2(b) (the `mbexperiment` binary), arm by arm ([`arm`]: a condition
//! and its context), with the statistics in [`stats`] and the paired tests between arms
//! (`stats.csv`) in [`paired`]; [`shift_figure`] draws Fig. 2(a), one perspective shift with all
//! its intermediates (`mbexperiment shift`); [`pipeline`] runs an experiment end to end
//! (`mbexperiment run`, `scripts/experiment`); [`run_tables`] prints one run's tables
//! (`mbexperiment summarize-run`, `scripts/summarize-run`).

pub mod arm;
pub mod bench;
pub mod csv_file;
pub mod experiment;
pub mod paired;
pub mod pipeline;
pub mod run_tables;
pub mod serial;
pub mod shift_figure;
pub mod stats;
