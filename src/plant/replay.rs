//! Valve replay: a recorded OP series through a stiction model (`plantsim valve`).

use crate::csv_table::{CsvError, CsvTable};
use crate::valve::{StictionModel, Valve};
use std::io::{Read, Write};
use thiserror::Error;

/// Why a replay failed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// Writing failed.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The input could not be read, or a value is not a finite number (the message names the
    /// input, the line and the column).
    #[error(transparent)]
    Csv(#[from] CsvError),
}

/// Reads CSV from `input` (named `origin` in errors, such as a path or "stdin") with the one CSV
/// reader ([`crate::csv_table`]), passes column `column` (default: the first) through `valve`, and
/// writes `k,x,y` rows to `out`. Returns the number of rows written. Row k = 0 holds the initial
/// output.
pub fn replay<R: Read, W: Write>(
    input: R,
    origin: &str,
    out: W,
    valve: &mut Valve,
    column: Option<&str>,
) -> Result<u64, ReplayError> {
    let mut table = CsvTable::from_reader(input, origin)?;
    let col = match column {
        Some(name) => table.column(&[name])?,
        None => table.column(&[table.header()[0].as_str()])?,
    };
    let mut out = std::io::BufWriter::with_capacity(1 << 16, out);
    out.write_all(b"k,x,y\n")?;
    let mut k = 0u64;
    // One reused row buffer (and the table's one record): no allocation per row.
    let mut buf = String::with_capacity(64);
    while table.next_record()? {
        let x = table.number(&col)?;
        let y = valve.step(x);
        buf.clear();
        use std::fmt::Write as _;
        let _ = writeln!(buf, "{k},{x},{y}");
        out.write_all(buf.as_bytes())?;
        k += 1;
    }
    out.flush()?;
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::valve::{ModelKind, Span};

    fn valve() -> Valve {
        Valve::new(ModelKind::Choudhury, 5.0, 4.0, Span::default())
    }

    #[test]
    fn replays_named_column() {
        let input = "t,op\n0,50\n1,51\n2,60\n";
        let mut out = Vec::new();
        let n = replay(
            input.as_bytes(),
            "in.csv",
            &mut out,
            &mut valve(),
            Some("op"),
        )
        .unwrap();
        assert_eq!(n, 3);
        let text = String::from_utf8(out).unwrap();
        let rows: Vec<&str> = text.lines().collect();
        assert_eq!(rows[0], "k,x,y");
        assert_eq!(rows[1], "0,50,50");
        assert_eq!(rows.len(), 4);
    }

    #[test]
    fn errors_name_line_and_column() {
        let run = |text: &str, column| {
            replay(text.as_bytes(), "in.csv", Vec::new(), &mut valve(), column)
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            run("t,op\n0,50\n1,abc\n", Some("op")),
            "in.csv:3: column \"op\": \"abc\" is not a number"
        );
        assert_eq!(
            run("op,t\n50,0\ninf,1\n", None),
            "in.csv:3: column \"op\": \"inf\" is not a finite number"
        );
        assert_eq!(
            run("t,op\n0\n", Some("op")),
            "in.csv:2: 1 fields, but the header has 2"
        );
        assert!(run("t,op\n", Some("mv")).starts_with("in.csv:1: missing required column \"mv\""));
        assert!(matches!(
            replay("".as_bytes(), "in.csv", Vec::new(), &mut valve(), None).unwrap_err(),
            ReplayError::Csv(CsvError::Empty { .. })
        ));
    }
}
