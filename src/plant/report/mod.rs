//! Pictures and reports of runs: figures like the seed paper's (time series, phase plots, overlays)
//! as PNG and SVG, and a self-contained `report.html` with the metrics and parameters of every run.
//!
//! * [`read_run_csv`] reads a recorded run (the CSV of `plantsim simulate --csv`, or a historian
//!   export with at least `t`, `sp`, `pv`, `op`); errors name the line and the column.
//! * [`AnalysedRun::new`] settles what the report says about a run: its parameters (sidecar or
//!   `--config`), sample time, compensation switch-on, metrics window and [`Metrics`].
//! * [`write_run_report`] draws the figures of a set of runs and writes `report.html`;
//!   [`write_paper_report`] does the same for the seed-paper replication, with Table 1 beside ours.
//!
//! Fonts: the figures use DejaVu Sans embedded in the binary (`assets/DejaVuSans.ttf`, Bitstream Vera
//! licence), so drawing never looks up a system font.

mod html;
mod plot;
mod run;

pub use plot::{register_fonts, FONT_FAMILY};
pub use run::{parse_run_csv, read_run_csv, write_samples_csv, Run, REQUIRED_COLUMNS};

use crate::analysis::{Metrics, Window};
use crate::compensator::Method;
use crate::config::{ProcessKind, SimConfig};
use crate::csv_table::CsvError;
use crate::paper::PaperReport;
use crate::sim::Sample;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a report could not be made.
#[derive(Debug, Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        reason: String,
    },
    /// The run CSV could not be read or has a bad value (the message names file, line, column).
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// Fewer than two data rows.
    #[error("{path}: {samples} data row(s); a run needs at least 2")]
    TooShort {
        /// The file.
        path: String,
        /// Data rows found.
        samples: usize,
    },
    /// A figure could not be drawn.
    #[error("{path}: cannot draw figure: {reason}")]
    Plot {
        /// The figure file.
        path: String,
        /// The drawing error.
        reason: String,
    },
}

/// Exit code for a run CSV that cannot be used (sysexits `EX_DATAERR`).
pub const EXIT_DATA: i32 = 65;

impl From<ReportError> for stictiond_shell::cli::Failure {
    fn from(e: ReportError) -> Self {
        let code = if e.is_data_error() {
            EXIT_DATA as u8
        } else {
            1
        };
        stictiond_shell::cli::Failure::new(code, e)
    }
}

impl ReportError {
    /// True if the error is about the content of a run CSV (not I/O or drawing).
    pub(crate) fn is_data_error(&self) -> bool {
        matches!(
            self,
            ReportError::Csv(e) if !matches!(e, CsvError::Io { .. })
        ) || matches!(self, ReportError::TooShort { .. })
    }
}

/// The parameters that produced a run, as given (a sidecar TOML beside the CSV, `--config`, or the
/// paper configuration of a case).
#[derive(Debug, Clone)]
pub struct RunParams {
    /// Where the parameters came from (a path, or "case X of paper.toml").
    pub origin: String,
    /// The text as given, shown verbatim in the report.
    pub text: String,
    /// The text parsed as a loop configuration, or why it is not one.
    pub config: Result<SimConfig, String>,
}

impl RunParams {
    /// Reads `path` and tries to parse it as a [`SimConfig`]; only a read failure is an error.
    pub fn load(path: &Path) -> Result<RunParams, ReportError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ReportError::Io {
            path: origin.clone(),
            reason: e.to_string(),
        })?;
        let config = crate::config::parse::<SimConfig>(&text, &origin).map_err(|e| e.to_string());
        Ok(RunParams {
            origin,
            text,
            config,
        })
    }

    /// Parameters of a simulated run with configuration `cfg` (the text is `cfg` as TOML).
    pub(crate) fn from_config(origin: &str, cfg: &SimConfig) -> RunParams {
        RunParams {
            origin: origin.to_string(),
            text: toml::to_string(cfg).unwrap_or_else(|e| format!("# not serialisable: {e}")),
            config: Ok(cfg.clone()),
        }
    }

    /// The sidecar of a run CSV: the file with the same stem and extension `.toml` beside it
    /// (`run.csv` → `run.toml`).
    pub fn sidecar_path(csv: &Path) -> PathBuf {
        csv.with_extension("toml")
    }

    /// The parameters of the run in `csv`: `config` if given, else its sidecar if there is one.
    pub fn find(csv: &Path, config: Option<&Path>) -> Result<Option<RunParams>, ReportError> {
        match config {
            Some(c) => RunParams::load(c).map(Some),
            None => {
                let side = RunParams::sidecar_path(csv);
                if side.is_file() {
                    RunParams::load(&side).map(Some)
                } else {
                    Ok(None)
                }
            }
        }
    }
}

/// Settings of `plantsim report` that override what the run's parameters say.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunOptions {
    /// Compensation switch-on time, s (default: the configuration's `run.switch_on_sample` for a
    /// compensated run, else the first sample with f_k ≠ 0).
    pub switch_on_s: Option<f64>,
    /// First sample of the metrics window (default: the configuration's, else 0).
    pub window_start: Option<usize>,
    /// One past the last sample of the metrics window (default: the configuration's, else the end).
    pub window_end: Option<usize>,
}

/// Where a report value came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Provenance {
    /// Given on the command line.
    Option,
    /// From the run's configuration.
    Config,
    /// Found in the data (time spacing, first f_k ≠ 0, whole run).
    Data,
}

impl Provenance {
    /// Words for the report.
    pub(crate) fn describe(self) -> &'static str {
        match self {
            Provenance::Option => "command-line option",
            Provenance::Config => "configuration",
            Provenance::Data => "data",
        }
    }
}

/// The moment compensation was switched on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwitchOn {
    /// First sample with compensation (index into the run).
    pub index: usize,
    /// Its time, s.
    pub t: f64,
    /// How it was found.
    pub from: Provenance,
}

/// A run with everything the report says about it.
#[derive(Debug, Clone)]
pub struct AnalysedRun {
    /// The data.
    pub run: Run,
    /// The parameters that produced it, if known.
    pub params: Option<RunParams>,
    /// Sample time h, s.
    pub sample_time: f64,
    /// Where `sample_time` came from.
    pub sample_time_from: Provenance,
    /// Compensation switch-on, if any.
    pub switch_on: Option<SwitchOn>,
    /// Where the metrics window came from.
    pub window_from: Provenance,
    /// Metrics over the window. Without an `mv` column, the MV amplitude, valve travel and
    /// reversals are meaningless and the report leaves them out (see [`AnalysedRun::has_mv`]).
    pub metrics: Metrics,
}

impl AnalysedRun {
    /// Settles sample time, switch-on and window (options over configuration over data) and
    /// computes the metrics.
    pub fn new(run: Run, params: Option<RunParams>, opts: &RunOptions) -> AnalysedRun {
        let cfg = params.as_ref().and_then(|p| p.config.as_ref().ok());
        let (sample_time, sample_time_from) = match cfg {
            Some(c) => (c.run.sample_time, Provenance::Config),
            None => (run.sample_time().unwrap_or(1.0), Provenance::Data),
        };
        let at_time = |s: f64| run.t.iter().position(|&t| t >= s);
        let switch_on = if let Some(s) = opts.switch_on_s {
            Some(SwitchOn {
                index: at_time(s).unwrap_or(run.len()),
                t: s,
                from: Provenance::Option,
            })
        } else if let Some(c) = cfg.filter(|c| c.compensator != Method::None) {
            let i = c.run.switch_on_sample as usize;
            (i < run.len()).then(|| SwitchOn {
                index: i,
                t: run.t[i],
                from: Provenance::Config,
            })
        } else {
            run.first_compensated().map(|i| SwitchOn {
                index: i,
                t: run.t[i],
                from: Provenance::Data,
            })
        };
        let cfg_window = cfg.map(|c| Window {
            start: c.metrics.window_start as usize,
            end: c.metrics.window_end.map_or(run.len(), |e| e as usize),
        });
        let window_from = if opts.window_start.is_some() || opts.window_end.is_some() {
            Provenance::Option
        } else if cfg_window.is_some() {
            Provenance::Config
        } else {
            Provenance::Data
        };
        let base = cfg_window.unwrap_or(Window {
            start: 0,
            end: run.len(),
        });
        let window = Window {
            start: opts.window_start.unwrap_or(base.start),
            end: opts.window_end.unwrap_or(base.end),
        };
        let mv = run.mv.as_deref().unwrap_or(&run.op);
        let metrics = Metrics::compute(&run.sp, &run.pv, &run.op, mv, window, sample_time);
        AnalysedRun {
            run,
            params,
            sample_time,
            sample_time_from,
            switch_on,
            window_from,
            metrics,
        }
    }

    /// True if the run recorded the stem position (MV-based metrics and plots are meaningful).
    pub(crate) fn has_mv(&self) -> bool {
        self.run.mv.is_some()
    }

    /// The parsed loop configuration, if the parameters are one.
    pub fn config(&self) -> Option<&SimConfig> {
        self.params.as_ref().and_then(|p| p.config.as_ref().ok())
    }

    /// The parameters that matter for the figures: compensator, valve, loop and sample time, or,
    /// without a configuration, the file, samples and sample time.
    pub(crate) fn parameter_parts(&self) -> Vec<String> {
        let h = format!("h = {} s", num(self.sample_time));
        match self.config() {
            Some(c) => vec![
                describe_method(&c.compensator),
                describe_valve(c),
                describe_loop(c),
                h,
            ],
            None => vec![
                self.run.source.clone(),
                format!("{} samples", self.run.len()),
                h,
            ],
        }
    }

    /// [`AnalysedRun::parameter_parts`] on one line, separated by " · ".
    pub(crate) fn parameter_line(&self) -> String {
        self.parameter_parts().join(" · ")
    }
}

/// Formats a number compactly (up to 4 significant decimals, no trailing zeros).
pub(crate) fn num(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// The compensator in words, e.g. "knocker a = 2.5 %, τ = 2 h, h_k = 5 h".
pub(crate) fn describe_method(m: &Method) -> String {
    match m {
        Method::None => "no compensation".into(),
        Method::Knocker {
            amplitude,
            pulse_width,
            pulse_interval,
        } => format!(
            "knocker a = {} %, τ = {pulse_width} h, h_k = {pulse_interval} h",
            num(*amplitude)
        ),
        Method::Sinusoid { amplitude, .. } => match m.omega() {
            Some(w) => format!("sinusoid A = {} %, ω = {} rad/s", num(*amplitude), num(w)),
            None => format!("sinusoid A = {} %", num(*amplitude)),
        },
        Method::ConstantReinforcement { amplitude } => {
            format!("constant reinforcement a = {} %", num(*amplitude))
        }
    }
}

/// The valve in words, e.g. "Choudhury valve S = 5 %, J = 4 %".
pub(crate) fn describe_valve(c: &SimConfig) -> String {
    let name = c.valve.model.name();
    let mut chars = name.chars();
    let name: String = chars
        .next()
        .map(|f| f.to_uppercase().chain(chars).collect())
        .unwrap_or_default();
    format!(
        "{name} valve S = {} %, J = {} %",
        num(c.valve.s),
        num(c.valve.j)
    )
}

/// Process and controller in words, e.g. "G_p = 3 e^(-10 s)/(10 s + 1), PI Kc = 0.2, Ti = 10 s".
pub(crate) fn describe_loop(c: &SimConfig) -> String {
    let p = &c.process;
    let gp = match p.kind {
        ProcessKind::Fopdt => format!(
            "G_p = {} e^(-{} s)/({} s + 1)",
            num(p.gain),
            num(p.dead_time),
            num(p.time_constant)
        ),
        ProcessKind::Integrating => {
            format!("G_p = {} e^(-{} s)/s", num(p.gain), num(p.dead_time))
        }
    };
    format!(
        "{gp}, PI Kc = {}, Ti = {} s",
        num(c.controller.kc),
        num(c.controller.ti)
    )
}

/// One figure written as PNG and SVG.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Figure {
    /// What it shows (the caption in the report).
    pub caption: String,
    /// PNG file name, relative to the report directory.
    pub png: String,
    /// SVG file name, relative to the report directory.
    pub svg: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

/// What a report wrote.
#[derive(Debug, Clone)]
pub struct ReportOutput {
    /// The HTML file.
    pub html: PathBuf,
    /// Every figure, in report order.
    pub figures: Vec<Figure>,
    /// Other files written (CSVs, sidecars, tables), relative to the report directory.
    pub files: Vec<String>,
}

/// A file-name stem made of `name`: lower-case letters, digits and single dashes.
pub fn slug(name: &str) -> String {
    let mut s = String::new();
    for c in name.chars() {
        if c.is_ascii_alphanumeric() {
            s.push(c.to_ascii_lowercase());
        } else if !s.ends_with('-') && !s.is_empty() {
            s.push('-');
        }
    }
    let s = s.trim_end_matches('-').to_string();
    if s.is_empty() {
        "run".into()
    } else {
        s
    }
}

/// Distinct stems for `names` (a repeated slug gets `-2`, `-3`, …).
fn unique_stems<'a>(names: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for n in names {
        let base = slug(n);
        let mut stem = base.clone();
        let mut k = 2;
        while out.contains(&stem) {
            stem = format!("{base}-{k}");
            k += 1;
        }
        out.push(stem);
    }
    out
}

fn create_dir(dir: &Path) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| ReportError::Io {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })
}

fn write_file(path: &Path, text: &str) -> Result<(), ReportError> {
    std::fs::write(path, text).map_err(|e| ReportError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// The figures of one run: time series, OP–MV and PV–OP phase plots (those whose columns exist).
fn run_figures(r: &AnalysedRun, dir: &Path, stem: &str) -> Result<Vec<Figure>, ReportError> {
    let mut figs = vec![plot::time_series(r, dir, stem)?];
    if r.has_mv() {
        figs.push(plot::phase_op_mv(r, dir, stem)?);
    }
    figs.push(plot::phase_op_pv(r, dir, stem)?);
    Ok(figs)
}

/// Draws the figures of `runs` into `dir` (created if needed) and writes `dir/report.html`: per run
/// the time series, OP–MV and PV–OP plots, metrics and parameters; for two or more runs an overlay
/// comparison of OP, MV and PV.
pub fn write_run_report(runs: &[AnalysedRun], dir: &Path) -> Result<ReportOutput, ReportError> {
    create_dir(dir)?;
    let stems = unique_stems(runs.iter().map(|r| r.run.name.as_str()));
    let mut sections = Vec::with_capacity(runs.len());
    let mut figures = Vec::new();
    for (r, stem) in runs.iter().zip(&stems) {
        let figs = run_figures(r, dir, stem)?;
        figures.extend(figs.iter().cloned());
        sections.push(html::RunSection {
            run: r,
            anchor: stem.clone(),
            figures: figs,
            csv: None,
        });
    }
    let comparison = if runs.len() >= 2 {
        let refs: Vec<&AnalysedRun> = runs.iter().collect();
        let f = plot::comparison(&refs, dir, "compare", "all runs")?;
        figures.push(f.clone());
        Some(f)
    } else {
        None
    };
    let page = html::run_report(&sections, comparison.as_ref());
    let html_path = dir.join("report.html");
    write_file(&html_path, &page)?;
    Ok(ReportOutput {
        html: html_path,
        figures,
        files: Vec::new(),
    })
}

/// Writes the seed-paper replication report into `dir`: per case its CSV (with a `.toml` sidecar of
/// the case's configuration) and figures, a comparison of each compensated case with the
/// uncompensated one (the paper's Fig. 7/9 (e)–(g)), our Table 1 beside the paper's (also as
/// `table1.txt`), and the stated choices. `samples[i]` is the run of `report.cases[i]`;
/// `config_origin`/`config_text` name and hold the experiment configuration.
pub fn write_paper_report(
    cfg: &SimConfig,
    config_origin: &str,
    config_text: &str,
    report: &PaperReport,
    samples: &[Vec<Sample>],
    dir: &Path,
) -> Result<ReportOutput, ReportError> {
    create_dir(dir)?;
    let cases = cfg
        .paper
        .as_ref()
        .map(|p| p.cases.as_slice())
        .unwrap_or(&[]);
    let stems = unique_stems(report.cases.iter().map(|c| c.label.as_str()));
    let mut files = Vec::new();
    let mut analysed = Vec::with_capacity(report.cases.len());
    for ((case, s), stem) in cases.iter().zip(samples).zip(&stems) {
        let mut c = cfg.clone();
        c.compensator = case.compensator.clone();
        c.paper = None;
        let csv = format!("{stem}.csv");
        write_samples_csv(&dir.join(&csv), s)?;
        let params =
            RunParams::from_config(&format!("case \"{}\" of {config_origin}", case.label), &c);
        let sidecar = format!("{stem}.toml");
        write_file(&dir.join(&sidecar), &params.text)?;
        files.push(csv);
        files.push(sidecar);
        let run = Run::from_samples(&case.label, &format!("{stem}.csv"), s);
        analysed.push(AnalysedRun::new(run, Some(params), &RunOptions::default()));
    }
    let mut figures = Vec::new();
    let mut sections = Vec::with_capacity(analysed.len());
    for (r, stem) in analysed.iter().zip(&stems) {
        let figs = run_figures(r, dir, stem)?;
        figures.extend(figs.iter().cloned());
        sections.push(html::RunSection {
            run: r,
            anchor: stem.clone(),
            figures: figs,
            csv: Some(format!("{stem}.csv")),
        });
    }
    let baseline = report
        .cases
        .iter()
        .position(|c| c.paper_row == crate::config::PaperRow::None);
    let mut comparisons = Vec::new();
    if let Some(b) = baseline {
        for (i, r) in analysed.iter().enumerate() {
            if i == b {
                continue;
            }
            let f = plot::comparison(
                &[&analysed[b], r],
                dir,
                &format!("compare-{}", stems[i]),
                &format!("{} vs {}", analysed[b].run.name, r.run.name),
            )?;
            figures.push(f.clone());
            comparisons.push(f);
        }
    }
    let table = crate::paper::format_table(report);
    write_file(&dir.join("table1.txt"), &table)?;
    files.push("table1.txt".into());
    let page = html::paper_report(
        cfg,
        config_origin,
        config_text,
        report,
        &sections,
        &comparisons,
    );
    let html_path = dir.join("report.html");
    write_file(&html_path, &page)?;
    Ok(ReportOutput {
        html: html_path,
        figures,
        files,
    })
}
