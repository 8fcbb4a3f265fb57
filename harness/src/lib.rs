//! The harness: the one crate that depends on both the actor and the learner, for what runs them
//! in one process, and for what reads many runs at once. [`serial`] is serial mode (the `mbserial`
//! binary), the deterministic one-process twin of a distributed run; `mbbench` is the system
//! benchmark; [`experiment`] summarises an experiment's runs into Fig. 2(b) (the `mbexperiment`
//! binary), with the statistics in [`stats`]; [`peer`] runs the main job against Stable-Baselines3
//! (`mbbench --only peer`); [`shift_figure`] draws Fig. 2(a), one perspective
//! shift with all its intermediates (`mbexperiment shift`); [`pipeline`] runs an experiment end
//! to end (`mbexperiment run`, `scripts/experiment`); [`run_tables`] prints one run's tables
//! (`mbexperiment summarize-run`, `scripts/summarize-run`).

pub mod experiment;
pub mod peer;
pub mod pipeline;
pub mod run_tables;
pub mod serial;
pub mod shift_figure;
pub mod stats;
