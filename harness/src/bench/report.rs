//! The report sink: the markdown tables (stdout, or stderr with `--json -`) and, with `--json`,
//! one JSON object per measurement per line. Every part writes its table lines with [`say!`] and
//! its JSON rows with [`Report::record`]; which stream gets which is decided here once.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::Context;

/// One line of the tables (`say!(rep)`: an empty one).
macro_rules! say {
    ($rep:expr) => { $rep.line(format_args!("")) };
    ($rep:expr, $($arg:tt)*) => { $rep.line(format_args!($($arg)*)) };
}
pub(crate) use say;

/// Where the results go: the markdown tables, and with `--json` one JSON object per measurement
/// per line (see the module doc).
pub struct Report {
    tables: Box<dyn Write>,
    /// The JSON lines' sink and its name for error messages.
    json: Option<(Box<dyn Write>, String)>,
}

impl Report {
    /// Tables to stdout and JSON lines to `json` (none without it; `-`: JSON lines to stdout and
    /// the tables to stderr).
    pub fn open(json: Option<&Path>) -> anyhow::Result<Report> {
        let stdout = || Box::new(std::io::stdout()) as Box<dyn Write>;
        Ok(match json {
            None => Report { tables: stdout(), json: None },
            Some(p) if p == Path::new("-") => {
                Report { tables: Box::new(std::io::stderr()), json: Some((stdout(), "stdout".into())) }
            }
            Some(p) => {
                let f =
                    File::create(p).with_context(|| format!("creating the --json file {}", p.display()))?;
                Report {
                    tables: stdout(),
                    json: Some((Box::new(BufWriter::new(f)), p.display().to_string())),
                }
            }
        })
    }

    /// Writes one line of the tables; panics if the output is gone, as `println!` does.
    pub fn line(&mut self, text: std::fmt::Arguments) {
        writeln!(self.tables, "{text}").expect("writing the tables");
    }

    /// Writes one JSON line (with `--json`; otherwise nothing).
    pub fn record(&mut self, v: serde_json::Value) -> anyhow::Result<()> {
        if let Some((w, name)) = &mut self.json {
            writeln!(w, "{v}").with_context(|| format!("writing a JSON line to {name}"))?;
        }
        Ok(())
    }

    /// Flushes both sinks.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.tables.flush().context("flushing the tables")?;
        if let Some((w, name)) = &mut self.json {
            w.flush().with_context(|| format!("flushing the JSON lines to {name}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_lines_go_to_the_named_file_one_object_a_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rows.jsonl");
        let mut rep = Report::open(Some(&path)).unwrap();
        rep.record(serde_json::json!({"part": "machine", "nproc": 2})).unwrap();
        rep.record(serde_json::json!({"part": "end", "load_avg": [0.5]})).unwrap();
        rep.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "{\"nproc\":2,\"part\":\"machine\"}\n{\"load_avg\":[0.5],\"part\":\"end\"}\n");
        // without --json, records go nowhere
        let mut rep = Report::open(None).unwrap();
        rep.record(serde_json::json!({"part": "end"})).unwrap();
        assert!(Report::open(Some(&dir.path().join("missing/rows.jsonl"))).is_err());
    }
}
