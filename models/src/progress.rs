//! Progress lines for long offline stages (phase 1: data collection, world model, bridge, the
//! held-out report), on stderr every few seconds of wall time, as the learner's phase 2 prints its
//! own: the stage, items done of the total, a smoothed loss, the rate and the stage's ETA.
//!
//! Time-based rather than every N updates, so that a slow machine and a fast one both show a line
//! every few seconds and neither floods the log.

use std::time::{Duration, Instant};

/// One stage's progress meter. `every` of zero (or a non-finite value) prints nothing.
pub struct Progress {
    stage: &'static str,
    unit: &'static str,
    total: usize,
    every: Option<Duration>,
    started: Instant,
    last: Instant,
    /// Exponential moving average of the loss (weight 0.05 on each new value).
    loss: Option<f64>,
}

impl Progress {
    /// A meter for `total` `unit`s (e.g. "updates") of `stage`, printing every `every_s` seconds.
    pub fn new(stage: &'static str, unit: &'static str, total: usize, every_s: f64) -> Progress {
        let now = Instant::now();
        let every = (every_s.is_finite() && every_s > 0.0).then(|| Duration::from_secs_f64(every_s));
        Progress { stage, unit, total, every, started: now, last: now, loss: None }
    }

    /// Records that `done` units are done, with this unit's loss if the stage has one, and prints
    /// a line when `every` has passed since the last. `detail` is only evaluated then.
    pub fn tick(&mut self, done: usize, loss: Option<f64>, detail: impl FnOnce() -> String) {
        if let Some(l) = loss.filter(|l| l.is_finite()) {
            self.loss = Some(self.loss.map_or(l, |m| 0.95 * m + 0.05 * l));
        }
        let Some(every) = self.every else { return };
        if self.last.elapsed() < every {
            return;
        }
        self.last = Instant::now();
        eprintln!("{}", self.line(done, &detail()));
    }

    /// The stage's closing line (when printing at all): units done and the wall time.
    pub fn finish(&self, done: usize) {
        if self.every.is_some() {
            let secs = self.started.elapsed().as_secs_f64();
            let loss = self.loss.map_or(String::new(), |l| format!(" | loss {l:.4}"));
            eprintln!(
                "[phase 1] {} done: {done} {} in {secs:.0} s ({:.1}/s){loss}",
                self.stage,
                self.unit,
                done as f64 / secs.max(1e-9)
            );
        }
    }

    fn line(&self, done: usize, detail: &str) -> String {
        let secs = self.started.elapsed().as_secs_f64();
        let rate = done as f64 / secs.max(1e-9);
        let eta = if done > 0 { self.total.saturating_sub(done) as f64 / rate } else { f64::NAN };
        let loss = self.loss.map_or(String::new(), |l| format!(" | loss {l:.4}"));
        let detail = if detail.is_empty() { String::new() } else { format!(" | {detail}") };
        format!(
            "[phase 1 {secs:>5.0}s] {} {done}/{} {} | {rate:.1}/s | ETA {}{loss}{detail}",
            self.stage,
            self.total,
            self.unit,
            clock(eta)
        )
    }
}

/// `m:ss`, or `?` before the rate is known.
fn clock(secs: f64) -> String {
    if !secs.is_finite() {
        return "?".into();
    }
    let s = secs.round() as u64;
    format!("{}:{:02}", s / 60, s % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_names_stage_count_rate_eta_and_smoothed_loss() {
        let mut p = Progress::new("world model", "updates", 100, 0.0);
        p.tick(1, Some(1.0), || unreachable!("every 0 prints nothing"));
        p.tick(2, Some(3.0), String::new);
        assert!((p.loss.unwrap() - 1.1).abs() < 1e-12, "EMA 0.95·1 + 0.05·3");
        let line = p.line(50, "tau 0.5");
        assert!(line.contains("world model 50/100 updates"), "{line}");
        assert!(
            line.contains("ETA ") && line.contains("loss 1.1000") && line.ends_with("| tau 0.5"),
            "{line}"
        );
        assert_eq!(clock(125.0), "2:05");
        assert_eq!(clock(f64::NAN), "?");
    }
}
