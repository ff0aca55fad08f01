//! A recorded run in column form, read from a run CSV or built from simulated samples.

use super::ReportError;
use crate::csv_table::{Column, CsvTable};
use crate::sim::{Sample, CSV_HEADER};
use std::io::Write;
use std::path::Path;

/// One recorded run, column by column. `t`, `sp`, `pv` and `op` are always there; the valve-side
/// columns are optional because historian exports often lack them.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// Display name (the file stem, or a case label).
    pub name: String,
    /// Where the run came from (a file path, or a description such as "simulated").
    pub source: String,
    /// Process time, s.
    pub t: Vec<f64>,
    /// Setpoint, PV units.
    pub sp: Vec<f64>,
    /// Process variable, PV units.
    pub pv: Vec<f64>,
    /// Controller output, %.
    pub op: Vec<f64>,
    /// Compensation term f_k, %, if recorded.
    pub fk: Option<Vec<f64>>,
    /// Valve command u = OP + f_k, %, if recorded.
    pub u: Option<Vec<f64>>,
    /// Valve stem position, %, if recorded.
    pub mv: Option<Vec<f64>>,
}

/// The columns a run CSV must have (`t` may also be spelled `t_s` or `time`).
pub const REQUIRED_COLUMNS: [&str; 4] = ["t", "sp", "pv", "op"];

/// Accepted spellings of the time column, in order of preference.
const TIME_NAMES: [&str; 3] = ["t", "t_s", "time"];

impl Run {
    /// Builds a run from simulated samples (all columns present).
    pub fn from_samples(name: &str, source: &str, samples: &[Sample]) -> Run {
        let col = |f: fn(&Sample) -> f64| samples.iter().map(f).collect::<Vec<f64>>();
        Run {
            name: name.to_string(),
            source: source.to_string(),
            t: col(|s| s.t),
            sp: col(|s| s.sp),
            pv: col(|s| s.pv),
            op: col(|s| s.op),
            fk: Some(col(|s| s.fk)),
            u: Some(col(|s| s.u)),
            mv: Some(col(|s| s.mv)),
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True if the run has no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The sample time estimated from the time column: the median spacing of `t`, s
    /// (`None` with fewer than two samples).
    pub(crate) fn sample_time(&self) -> Option<f64> {
        if self.t.len() < 2 {
            return None;
        }
        let mut dt: Vec<f64> = self.t.windows(2).map(|w| w[1] - w[0]).collect();
        dt.sort_by(f64::total_cmp);
        Some(dt[dt.len() / 2])
    }

    /// Index of the first sample with a non-zero compensation term, if `fk` was recorded.
    pub(crate) fn first_compensated(&self) -> Option<usize> {
        self.fk.as_ref()?.iter().position(|&f| f != 0.0)
    }

    /// True if the valve command differs from OP somewhere (there is something to compensate with).
    pub(crate) fn u_differs_from_op(&self) -> bool {
        self.u
            .as_ref()
            .is_some_and(|u| u.iter().zip(&self.op).any(|(a, b)| a != b))
    }

    /// The names of the columns present, in CSV order.
    pub(crate) fn columns(&self) -> Vec<&'static str> {
        let mut c = vec!["t", "sp", "pv", "op"];
        if self.fk.is_some() {
            c.push("fk");
        }
        if self.u.is_some() {
            c.push("u");
        }
        if self.mv.is_some() {
            c.push("mv");
        }
        c
    }
}

/// Reads a run CSV from `path`; the run is named after the file stem.
pub fn read_run_csv(path: &Path) -> Result<Run, ReportError> {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    run_of(CsvTable::open(path)?, &name)
}

/// Parses run CSV text with the one CSV reader ([`crate::csv_table`]: columns found by name,
/// case-insensitive, extra columns ignored, quoted fields, blank lines skipped). `origin` names the
/// source in error messages, `name` becomes [`Run::name`].
///
/// Required: `t` (or `t_s`, `time`), `sp`, `pv`, `op`; optional: `fk`, `u`, `mv`. Every value must be
/// a finite number and `t` must increase; errors name the line (1-based, the header is line 1) and
/// the column.
pub fn parse_run_csv(text: &str, origin: &str, name: &str) -> Result<Run, ReportError> {
    run_of(CsvTable::from_reader(text.as_bytes(), origin)?, name)
}

fn run_of<R: std::io::Read>(mut table: CsvTable<R>, name: &str) -> Result<Run, ReportError> {
    let mut wanted = vec![table.column(&TIME_NAMES)?];
    for c in &REQUIRED_COLUMNS[1..] {
        wanted.push(table.column(&[c])?);
    }
    let optional: Vec<(&str, Column)> = ["fk", "u", "mv"]
        .into_iter()
        .filter_map(|c| table.find(&[c]).map(|col| (c, col)))
        .collect();
    wanted.extend(optional.iter().map(|(_, col)| col.clone()));
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); wanted.len()];
    while table.next_record()? {
        for (c, col) in wanted.iter().zip(cols.iter_mut()) {
            col.push(table.number(c)?);
        }
        let t = &cols[0];
        if let [.., prev, v] = t[..] {
            if v <= prev {
                let reason = format!("does not increase (previous time {prev})");
                return Err(table.bad_value(&wanted[0], &reason).into());
            }
        }
    }
    if cols[0].len() < 2 {
        return Err(ReportError::TooShort {
            path: table.path().to_string(),
            samples: cols[0].len(),
        });
    }
    let mut cols = cols.into_iter();
    let mut next = || cols.next().unwrap_or_default();
    let (t, sp, pv, op) = (next(), next(), next(), next());
    let mut run = Run {
        name: name.to_string(),
        source: table.path().to_string(),
        t,
        sp,
        pv,
        op,
        fk: None,
        u: None,
        mv: None,
    };
    for ((cname, _), col) in optional.iter().zip(cols) {
        match *cname {
            "fk" => run.fk = Some(col),
            "u" => run.u = Some(col),
            _ => run.mv = Some(col),
        }
    }
    Ok(run)
}

/// Writes simulated samples as a run CSV (header [`CSV_HEADER`], one row per sample).
pub fn write_samples_csv(path: &Path, samples: &[Sample]) -> Result<(), ReportError> {
    let io = |e: std::io::Error| ReportError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    writeln!(w, "{CSV_HEADER}").map_err(io)?;
    for s in samples {
        s.write_csv(&mut w).map_err(io)?;
    }
    w.flush().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Run, ReportError> {
        parse_run_csv(text, "run.csv", "run")
    }

    #[test]
    fn reads_the_simulate_csv() {
        let r =
            parse("k,t,sp,pv,op,fk,u,mv\n0,0,0,1,50,0,50,50\n1,1,0,2,51,0.5,51.5,50\n").unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r.pv, vec![1.0, 2.0]);
        assert_eq!(r.u.as_deref(), Some(&[50.0, 51.5][..]));
        assert_eq!(r.first_compensated(), Some(1));
        assert_eq!(r.sample_time(), Some(1.0));
        assert!(r.u_differs_from_op());
    }

    #[test]
    fn reads_a_historian_export_with_quotes_extra_columns_and_t_s() {
        let r = parse("\"T_S\",\"quality\",\"OP\",\"PV\",\"SP\"\r\n0.5,good,50,1,0\r\n1.0,good,51,2,0\r\n\r\n")
            .unwrap();
        assert_eq!(r.t, vec![0.5, 1.0]);
        assert_eq!(r.op, vec![50.0, 51.0]);
        assert_eq!(r.sp, vec![0.0, 0.0]);
        assert!(r.mv.is_none() && r.u.is_none() && r.fk.is_none());
        assert_eq!(r.columns(), vec!["t", "sp", "pv", "op"]);
    }

    #[test]
    fn missing_column_names_the_column_and_header_line() {
        let e = parse("k,t,sp,op\n0,0,0,50\n1,1,0,50\n").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("run.csv:1: missing required column \"pv\""),
            "{msg}"
        );
        assert!(msg.contains("header: \"k,t,sp,op\""), "{msg}");
        let e = parse("k,sp,pv,op\n0,0,0,50\n").unwrap_err();
        assert!(
            e.to_string().contains("missing required column \"t\""),
            "{e}"
        );
    }

    #[test]
    fn non_numeric_value_names_line_and_column() {
        let e = parse("t,sp,pv,op\n0,0,1,50\n1,0,abc,50\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.csv:3: column \"pv\": \"abc\" is not a number"
        );
        assert!(e.is_data_error());
    }

    #[test]
    fn empty_and_non_finite_values_are_errors() {
        let e = parse("t,sp,pv,op\n0,0,1,50\n1,0,2,\n").unwrap_err();
        assert_eq!(e.to_string(), "run.csv:3: column \"op\": \"\" is empty");
        let e = parse("t,sp,pv,op\n0,0,NaN,50\n1,0,2,50\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.csv:2: column \"pv\": \"NaN\" is not a finite number"
        );
    }

    #[test]
    fn short_row_names_the_line() {
        let e = parse("t,sp,pv,op\n0,0,1,50\n1,0,2\n").unwrap_err();
        assert_eq!(e.to_string(), "run.csv:3: 3 fields, but the header has 4");
    }

    #[test]
    fn time_must_increase() {
        let e = parse("t,sp,pv,op\n0,0,1,50\n1,0,2,50\n1,0,2,50\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.csv:4: column \"t\": \"1\" does not increase (previous time 1)"
        );
    }

    #[test]
    fn empty_file_and_single_row_are_errors() {
        assert!(matches!(
            parse("\n\n"),
            Err(ReportError::Csv(crate::csv_table::CsvError::Empty { .. }))
        ));
        let e = parse("t,sp,pv,op\n0,0,1,50\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.csv: 1 data row(s); a run needs at least 2"
        );
    }

    #[test]
    fn csv_round_trip_of_samples() {
        let samples: Vec<Sample> = (0..3)
            .map(|k| Sample {
                k,
                t: k as f64 * 0.5,
                sp: 0.0,
                pv: 0.1 * k as f64,
                op: 50.0 + k as f64,
                fk: 0.0,
                u: 50.0 + k as f64,
                mv: 50.0,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.csv");
        write_samples_csv(&p, &samples).unwrap();
        let r = read_run_csv(&p).unwrap();
        assert_eq!(
            r,
            Run::from_samples("x", &p.display().to_string(), &samples)
        );
    }
}
