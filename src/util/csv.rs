//! Reading the CSV files users bring (joint tables, trajectories, sync and action lists)
//! through the `csv` crate: quoted fields (a name with a comma), a UTF-8 byte-order mark
//! (what spreadsheet programs write), CRLF line ends and blank lines all read as the user
//! means them. Cells are trimmed; the callers check the row lengths, so that an error names
//! the line.

use std::path::Path;

use anyhow::Result;

/// One row: its 1-based line in the file, and its trimmed cells.
pub struct Row {
    /// The line the row starts on (1-based), for messages.
    pub line: u64,
    /// The cells, trimmed.
    pub cells: Vec<String>,
}

/// Every non-empty row of `text` (the file `path`, for messages), the header included.
pub fn rows(path: &Path, text: &str) -> Result<Vec<Row>> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut out = Vec::new();
    let bytes = text.as_bytes();
    // Line ends counted so far: up to this byte, the line it starts (records come in order,
    // so each count continues the last instead of rescanning the file).
    let (mut counted_to, mut line_there) = (0usize, 1u64);
    for record in reader.records() {
        // A typed error naming the file, so that a reader wrapping this one does not name it
        // twice.
        let record = record.map_err(|e| {
            crate::error::FileError::malformed(path, anyhow::Error::new(e).context("not valid CSV"))
        })?;
        // The line from the record's byte offset. The reader places a record where the one
        // before it ended, before the line end and any blank lines, which are skipped here.
        let line = record.position().map_or(0, |p| {
            let mut at = (p.byte() as usize).clamp(counted_to, bytes.len());
            while at < bytes.len() && matches!(bytes[at], b'\r' | b'\n') {
                at += 1;
            }
            line_there += bytes[counted_to..at]
                .iter()
                .filter(|&&b| b == b'\n')
                .count() as u64;
            counted_to = at;
            line_there
        });
        let mut cells: Vec<String> = record.iter().map(str::to_string).collect();
        // A UTF-8 byte-order mark before the first cell, should the reader have kept it.
        if out.is_empty()
            && let Some(first) = cells.first_mut()
            && let Some(rest) = first.strip_prefix('\u{feff}')
        {
            *first = rest.trim().to_string();
        }
        if cells.iter().all(String::is_empty) {
            continue;
        }
        out.push(Row { line, cells });
    }
    Ok(out)
}

/// [`rows`] of the file at `path`.
pub fn read_rows(path: &Path) -> Result<Vec<Row>> {
    rows(path, &crate::error::read_text(path)?)
}

/// The CSV text of `records` (a header first), fields quoted where they need it.
pub fn format<I, R, S>(records: I) -> String
where
    I: IntoIterator<Item = R>,
    R: IntoIterator<Item = S>,
    S: AsRef<[u8]>,
{
    let mut w = csv::WriterBuilder::new()
        .flexible(true)
        .from_writer(Vec::new());
    for r in records {
        // Writing into memory cannot fail.
        w.write_record(r).expect("CSV into memory");
    }
    String::from_utf8(w.into_inner().expect("CSV into memory")).expect("UTF-8 cells")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_fields_bom_crlf_and_blank_lines_read_as_meant() {
        let text = "\u{feff}frame, name ,x\r\n\r\n1,\"a, b\",2.5\r\n2,\"say \"\"hi\"\"\",3\r\n";
        let r = rows(Path::new("t.csv"), text).unwrap();
        assert_eq!(r.len(), 3);
        assert_eq!(r[0].cells, ["frame", "name", "x"]);
        assert_eq!(r[1].cells, ["1", "a, b", "2.5"]);
        assert_eq!(r[2].cells, ["2", "say \"hi\"", "3"]);
        assert_eq!((r[0].line, r[1].line, r[2].line), (1, 3, 4));
    }

    #[test]
    fn written_text_reads_back() {
        let text = format([vec!["frame", "name"], vec!["0", "a, \"b\""]]);
        let r = rows(Path::new("t.csv"), &text).unwrap();
        assert_eq!(r[1].cells, ["0", "a, \"b\""]);
    }
}
