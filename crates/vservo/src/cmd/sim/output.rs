//! Writing the CSV and JSON behind the plots.

use std::io::Write as _;
use std::path::Path;

use anyhow::Context as _;

/// Writes a CSV with a header row and one row per sample; `columns[i][k]` is column i, row k.
pub fn write_csv(path: &Path, header: &[&str], columns: &[&[f64]]) -> anyhow::Result<()> {
    assert_eq!(header.len(), columns.len(), "one header per column");
    let rows = columns.first().map_or(0, |c| c.len());
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(w, "{}", header.join(","))?;
    for k in 0..rows {
        let mut first = true;
        for c in columns {
            if !first {
                w.write_all(b",")?;
            }
            first = false;
            let v = c[k];
            if v.is_finite() {
                write!(w, "{v:e}")?;
            }
        }
        w.write_all(b"\n")?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes `value` as pretty JSON.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
