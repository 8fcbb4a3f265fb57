//! How the experiment's tables are written (`summary.csv`, `seeds.csv`, `stats.csv`): the header
//! line, one serde row per record in the header's column order, the file replaced atomically.

use std::path::Path;

use anyhow::Context;
use serde::Serialize;

/// Writes `header` (comma-separated column names) and `rows` to `path`, replacing it atomically.
pub fn write_rows<R: Serialize>(
    path: &Path,
    header: &str,
    rows: impl IntoIterator<Item = R>,
) -> anyhow::Result<()> {
    let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
    w.write_record(header.split(','))?;
    for row in rows {
        w.serialize(row)?;
    }
    let bytes = w.into_inner().with_context(|| format!("encoding {}", path.display()))?;
    fsio::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}
