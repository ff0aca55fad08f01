//! `plantsim`: the plant simulator and offline tools of stictiond.

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use stictiond::cli::{fail, Failure};
use stictiond::config::{self, SimConfig, EXIT_CONFIG};
use stictiond::report::{AnalysedRun, RunOptions, RunParams};
use stictiond::valve::{ModelKind, Span, Valve};

/// Plant simulator and offline tools for stictiond: closed-loop simulation, the seed-paper
/// replication, valve replay of historian data, the hardware-in-the-loop plant, and the demo.
#[derive(Parser)]
#[command(name = "plantsim", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Output format of summaries.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Format {
    /// Aligned table for people.
    Table,
    /// JSON for scripts.
    Json,
}

#[derive(Subcommand)]
enum Command {
    /// Run the closed loop offline (SP → PI → OP → compensator → valve → process → PV).
    ///
    /// Example: plantsim simulate --config config/paper.toml --csv run.csv
    Simulate {
        /// Loop configuration (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Write every sample as CSV (k,t,sp,pv,op,fk,u,mv) to this file.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Summary format.
        #[arg(long, value_enum, default_value_t = Format::Table)]
        format: Format,
    },
    /// Replicate the seed paper's experiment and compare with its Table 1.
    ///
    /// Example: plantsim paper --config config/paper.toml
    Paper {
        /// Experiment configuration with [[paper.case]] entries.
        #[arg(long, short, default_value = "config/paper.toml")]
        config: PathBuf,
        /// Summary format.
        #[arg(long, value_enum, default_value_t = Format::Table)]
        format: Format,
        /// Also write the full replication report into this directory: report.html with figures
        /// of every case (PNG and SVG), our Table 1 beside the paper's, the stated choices, and
        /// each case's CSV with its configuration as a .toml sidecar.
        #[arg(long, value_name = "DIR")]
        report: Option<PathBuf>,
    },
    /// Draw figures and an HTML report of recorded runs.
    ///
    /// For every run CSV: time series of OP, u, MV and PV with the compensation switch-on marked,
    /// the valve phase plot MV vs OP, and PV vs OP; for two or more runs an overlay of OP, MV and PV.
    /// DIR/report.html holds the metrics and the parameters of every run. A run CSV needs columns
    /// t (or t_s), sp, pv, op; fk, u, mv are optional (plots that need a missing column are left
    /// out). Parameters come from --config or from a sidecar beside the CSV (run.csv → run.toml).
    ///
    /// Example: plantsim report none.csv knocker.csv --out report/
    Report {
        /// Run CSVs (as written by `plantsim simulate --csv`, or historian exports).
        #[arg(required = true, value_name = "RUN.csv")]
        runs: Vec<PathBuf>,
        /// Directory for report.html and the figures (created if missing).
        #[arg(long, short, value_name = "DIR")]
        out: PathBuf,
        /// Loop configuration that produced the runs: once for all runs, or once per run in the
        /// order of the runs. Overrides sidecars.
        #[arg(long, short, value_name = "FILE")]
        config: Vec<PathBuf>,
        /// Compensation switch-on time, s (default: from the configuration, else the first sample
        /// with fk != 0).
        #[arg(long, value_name = "SECONDS")]
        switch_on: Option<f64>,
        /// First sample (row index from 0) of the metrics window (default: from the
        /// configuration, else 0).
        #[arg(long, value_name = "SAMPLE")]
        window_start: Option<usize>,
        /// One past the last sample of the metrics window (default: from the configuration, else
        /// the end of the run).
        #[arg(long, value_name = "SAMPLE")]
        window_end: Option<usize>,
    },
    /// Run the plant side of a hardware-in-the-loop test over iceoryx2 (PI + valve + process per loop).
    ///
    /// Example: plantsim run --config config/plantsim.toml --csv hil.csv
    Run {
        /// Loop configuration (TOML) with its [hil] section.
        #[arg(long, short)]
        config: PathBuf,
        /// Record every sample as CSV (k,t,sp,pv,op,fk,u,mv); with several loops, one file per loop
        /// (`run.csv` → `run-<id>.csv`).
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Samples to run (default: run.samples from the config; 0 = until Ctrl-C).
        #[arg(long)]
        samples: Option<u64>,
        /// Summary format.
        #[arg(long, value_enum, default_value_t = Format::Table)]
        format: Format,
    },
    /// Diagnose loops from recorded data: oscillation, stiction verdict, apparent stiction and the
    /// compensator to try.
    ///
    /// Each FILE is CSV with a header naming t_s (or t), sp, pv and op — the stiction data set's
    /// files and `plantsim simulate --csv` runs alike; any sample time (the median step of t).
    /// With --evaluate DIR, every labelled, unflagged file of DIR/manifest.csv is diagnosed and
    /// scored per source (confusion matrix, balanced accuracy).
    ///
    /// Examples:
    ///   plantsim diagnose run.csv historian.csv
    ///   plantsim diagnose --evaluate ../shared/data
    ///   plantsim diagnose --evaluate ../shared/data --sources sacac,stictiongpt --per-file
    #[command(verbatim_doc_comment)]
    Diagnose {
        /// Loop CSV files.
        #[arg(required_unless_present = "evaluate")]
        files: Vec<PathBuf>,
        /// Loop dynamics. auto: the loop type in a manifest.csv beside the file if it lists the
        /// file (level loops integrating), otherwise unknown (shape test on both OP and PV, no
        /// loop-type–specific test).
        #[arg(long, value_enum, default_value_t = LoopTypeArg::Auto)]
        loop_type: LoopTypeArg,
        /// How the indices form the verdict (docs/diagnosis-history.md compares the designs).
        #[arg(long, value_enum, default_value_t = DesignArg::Shipped)]
        design: DesignArg,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Evaluate on a labelled data directory (with manifest.csv) instead of diagnosing FILEs.
        #[arg(long, value_name = "DIR", conflicts_with = "files")]
        evaluate: Option<PathBuf>,
        /// With --evaluate: also list every file's verdict and indices.
        #[arg(long, requires = "evaluate")]
        per_file: bool,
        /// With --evaluate: only these sources (comma-separated, e.g. sacac,stictiongpt); files of
        /// other sources are not read. Default: all.
        #[arg(long, requires = "evaluate", value_delimiter = ',')]
        sources: Vec<String>,
        /// Controller integral time Ti, s: enables Hägglund's load detector (IAE_lim = 2a/(2π/Ti),
        /// T_sup = 50 Ti, n_lim = 10), reported beside the verdict.
        #[arg(long)]
        ti: Option<f64>,
        /// PV range for Hägglund's detector (a = 1 % of it), PV units.
        #[arg(long, default_value_t = 100.0)]
        pv_span: f64,
    },
    /// Generate the labelled simulated corpus and train (or score) the learned verdict.
    ///
    /// Loops first..first+loops of corpus SEED are drawn, simulated with the project's plant and
    /// diagnosed (src/plant/corpus.rs documents the draws). With --train FILE: 5-fold
    /// cross-validation on the training part (index % 5 != 4) of the logistic model's L2 penalty
    /// and of the boosted trees' depth and rounds, the selection rule of docs/diagnosis.md
    /// (trees iff their CV balanced accuracy beats the logistic's by 0.02), refit, score on the
    /// held-out part (index % 5 == 4), write the model file. Without: score the committed model
    /// on the loops.
    ///
    /// Examples:
    ///   plantsim corpus --train src/core/diagnosis/model.json    # the committed model
    ///   plantsim corpus --seed 7 --loops 2000                    # a fresh corpus, frozen model
    #[command(verbatim_doc_comment)]
    Corpus {
        /// Corpus seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// First loop index.
        #[arg(long, default_value_t = 0)]
        first: u64,
        /// Number of loops.
        #[arg(long, default_value_t = 10_000)]
        loops: u64,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Train and write the model file here.
        #[arg(long, value_name = "FILE")]
        train: Option<PathBuf>,
        /// Score this model file instead of the committed one (without --train).
        #[arg(long, value_name = "FILE", conflicts_with = "train")]
        model: Option<PathBuf>,
        /// Corpus generator version: 1 = rounds 1-3, 2 = with the round-4 mechanisms
        /// (docs/diagnosis-history.md, round 4, branch corpus4).
        #[arg(long, default_value_t = stictiond::plant::corpus::CORPUS_VERSION)]
        corpus_version: u32,
        /// Write every loop (spec, gate, features, verdict) as JSON lines here.
        #[arg(long, value_name = "FILE")]
        rows: Option<PathBuf>,
        /// Also write every loop's record as DIR/corpus-SEED-INDEX.csv (t_s,sp,pv,op), for
        /// `plantsim diagnose`.
        #[arg(long, value_name = "DIR")]
        csv_dir: Option<PathBuf>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Replay a recorded OP series through a stiction model; writes k,x,y CSV to stdout.
    ///
    /// Example: plantsim valve --model choudhury --s 5 --j 4 --column op --input loop.csv
    Valve {
        /// Stiction model.
        #[arg(long, value_enum, default_value_t = ModelArg::Choudhury)]
        model: ModelArg,
        /// S: deadband + stickband, % of span.
        #[arg(long)]
        s: f64,
        /// J: slip jump, % of span.
        #[arg(long)]
        j: f64,
        /// Column of the OP series (default: the first column).
        #[arg(long)]
        column: Option<String>,
        /// Input CSV with a header line (default: stdin).
        #[arg(long)]
        input: Option<PathBuf>,
        /// Lower end of the valve span, %.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        span_min: f64,
        /// Upper end of the valve span, %.
        #[arg(long, default_value_t = 100.0)]
        span_max: f64,
    },
    /// Start the daemon (`stictiond run`) and the simulated plant (`plantsim run`) as two processes
    /// over iceoryx2, run the seed experiment at a 10 ms tick for none, knocker and sinusoid, and
    /// print the comparison (recordings and an HTML report with figures go to --out).
    ///
    /// Example: plantsim demo
    Demo {
        /// Experiment configuration (default: the built-in copy of config/paper.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Tick period of both processes, ms.
        #[arg(long, default_value_t = 10)]
        tick_ms: u64,
        /// Directory for the recordings (default: a new directory under the system temp dir).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The daemon binary (default: `stictiond` beside plantsim, else from PATH).
        #[arg(long, value_name = "PATH")]
        stictiond: Option<PathBuf>,
    },
    /// Validate a simulator configuration and print it with every default filled in.
    ///
    /// The output is itself a valid configuration (the same loop, every key written out). It holds
    /// no secret: the HIL client's OPC UA password lives in the file named by
    /// hil.gateway.opcua_password_file.
    ///
    /// Example: plantsim check-config config/plantsim.toml
    CheckConfig {
        /// Loop configuration (TOML).
        file: PathBuf,
    },
    /// Print a shell completion script for plantsim to stdout.
    ///
    /// Examples:
    ///   plantsim completions bash > /usr/share/bash-completion/completions/plantsim
    ///   plantsim completions zsh > /usr/share/zsh/vendor-completions/_plantsim
    ///   plantsim completions fish > /usr/share/fish/vendor_completions.d/plantsim.fish
    #[command(hide = true, verbatim_doc_comment)]
    Completions {
        /// Shell: bash, zsh, fish, elvish or powershell.
        #[arg(value_enum)]
        shell: stictiond::cli::Shell,
    },
    /// Write man pages (roff): plantsim.1 to stdout, or with --out every page into DIR.
    ///
    /// Examples:
    ///   plantsim man | man -l -
    ///   plantsim man --out /usr/share/man/man1
    #[command(hide = true, verbatim_doc_comment)]
    Man {
        /// Directory for plantsim.1 and plantsim-SUBCOMMAND.1 (created if missing).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum DesignArg {
    /// The shipped design.
    Shipped,
    /// Evidence score with the harmonic-coupling test.
    CouplingScore,
    /// (B) Evidence score with Choudhury et al.'s NGI/NLI test instead of the coupling test.
    NgiScore,
    /// (A) Choudhury et al.'s rule: nonlinear (NGI > 0.001, NLI > 0.01) and oscillating.
    Choudhury,
    /// The learned verdict (issue 15, shipped): band-pass oscillation detection, then the
    /// committed model trained on the simulated corpus (gradient-boosted trees since round 3).
    Learned,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum LoopTypeArg {
    /// From a manifest.csv beside the file, else unknown.
    Auto,
    /// Flow, pressure, temperature…
    SelfRegulating,
    /// Level.
    Integrating,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModelArg {
    Choudhury,
    Kano,
    He,
    Linear,
}

impl From<ModelArg> for ModelKind {
    fn from(m: ModelArg) -> Self {
        match m {
            ModelArg::Choudhury => ModelKind::Choudhury,
            ModelArg::Kano => ModelKind::Kano,
            ModelArg::He => ModelKind::He,
            ModelArg::Linear => ModelKind::Linear,
        }
    }
}

/// Through the shared `main_of`: SIGPIPE back to its default for the tools (`plantsim ... | head`
/// ends quietly), kept ignored for `plantsim run` (a systemd service: a closed log pipe never kills
/// it), failures printed as `plantsim: message`, queued log lines flushed.
fn main() -> ExitCode {
    let cli = Cli::parse();
    let long_running = matches!(cli.command, Command::Run { .. });
    stictiond::cli::main_of("plantsim", long_running, || run(cli))
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::CheckConfig { file } => {
            // No secret can be in it: a clear-text opcua_password is refused at load (the
            // password lives in hil.gateway.opcua_password_file).
            stictiond::cli::check_config_command::<SimConfig>(&file)
        }
        Command::Demo {
            config,
            tick_ms,
            out,
            stictiond,
        } => demo(config, tick_ms, out, stictiond),
        Command::Completions { shell } => {
            stictiond::cli::write_completions(Cli::command(), shell, &mut std::io::stdout());
            Ok(())
        }
        Command::Man { out } => stictiond::cli::man_command(Cli::command(), out.as_deref()),
        Command::Simulate {
            config,
            csv,
            format,
        } => simulate(&config, csv, format),
        Command::Paper {
            config,
            format,
            report,
        } => paper(&config, format, report),
        Command::Report {
            runs,
            out,
            config,
            switch_on,
            window_start,
            window_end,
        } => report(
            &runs,
            &out,
            &config,
            RunOptions {
                switch_on_s: switch_on,
                window_start,
                window_end,
            },
        ),
        Command::Run {
            config,
            csv,
            samples,
            format,
        } => hil(&config, csv, samples, format),
        Command::Diagnose {
            files,
            loop_type,
            design,
            json,
            evaluate,
            per_file,
            sources,
            ti,
            pv_span,
        } => diagnose(
            files,
            loop_type,
            design,
            json,
            evaluate.map(|dir| EvalArgs {
                dir,
                per_file,
                sources,
            }),
            ti,
            pv_span,
        ),
        Command::Corpus {
            seed,
            first,
            loops,
            threads,
            train,
            model,
            corpus_version,
            rows,
            csv_dir,
            json,
        } => {
            if !(1..=stictiond::plant::corpus::CORPUS_VERSION).contains(&corpus_version) {
                return Err(fail(format!("unknown corpus version {corpus_version}")));
            }
            if let Some(dir) = &csv_dir {
                write_corpus_csv(dir, seed, first, loops, corpus_version)?;
            }
            corpus(
                seed,
                first,
                loops,
                threads,
                (train, model),
                rows,
                json,
                corpus_version,
            )
        }
        Command::Valve {
            model,
            s,
            j,
            column,
            input,
            span_min,
            span_max,
        } => valve(model, s, j, column, input, span_min, span_max),
    }
}

/// `plantsim demo`: the daemon and the plant as two processes, then the comparison table.
fn demo(
    config: Option<PathBuf>,
    tick_ms: u64,
    out: Option<PathBuf>,
    stictiond: Option<PathBuf>,
) -> Result<(), Failure> {
    let daemon = stictiond::demo::find_stictiond(stictiond.as_deref());
    let report = stictiond::demo::run(config.as_deref(), tick_ms, out.as_deref(), &daemon)
        .map_err(|e| match e {
            stictiond::demo::DemoError::Config(c) => Failure::from(c),
            other => fail(other),
        })?;
    print!("{report}");
    Ok(())
}

/// `plantsim valve`: one stiction model replayed over a column of commands (a file or stdin).
fn valve(
    model: ModelArg,
    s: f64,
    j: f64,
    column: Option<String>,
    input: Option<PathBuf>,
    span_min: f64,
    span_max: f64,
) -> Result<(), Failure> {
    if !(s.is_finite() && s >= 0.0) {
        return Err(Failure {
            code: 2,
            message: format!("--s: must be >= 0, got {s}"),
        });
    }
    if !(j.is_finite() && j >= 0.0) {
        return Err(Failure {
            code: 2,
            message: format!("--j: must be >= 0, got {j}"),
        });
    }
    if !span_min.is_finite() || !span_max.is_finite() || span_min >= span_max {
        return Err(Failure {
            code: 2,
            message: "--span-max: must be greater than --span-min".into(),
        });
    }
    let mut valve = Valve::new(
        model.into(),
        s,
        j,
        Span {
            min: span_min,
            max: span_max,
        },
    );
    let stdout = std::io::stdout().lock();
    let result = match input {
        Some(path) => {
            let f =
                std::fs::File::open(&path).map_err(|e| fail(format!("{}: {e}", path.display())))?;
            stictiond::replay::replay(
                f,
                &path.display().to_string(),
                stdout,
                &mut valve,
                column.as_deref(),
            )
        }
        None => stictiond::replay::replay(
            std::io::stdin().lock(),
            "stdin",
            stdout,
            &mut valve,
            column.as_deref(),
        ),
    };
    result.map(|_| ()).map_err(fail)
}

fn simulate(path: &std::path::Path, csv: Option<PathBuf>, format: Format) -> Result<(), Failure> {
    let cfg: SimConfig = config::load(path)?;
    let samples = stictiond::sim::simulate(&cfg).map_err(fail)?;
    if let Some(csv) = csv {
        stictiond::report::write_samples_csv(&csv, &samples)?;
    }
    let metrics = stictiond::sim::Columns::from_samples(&samples).metrics(&cfg);
    match format {
        Format::Json => {
            let v = serde_json::json!({ "compensator": cfg.compensator, "metrics": metrics });
            println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
        }
        Format::Table => {
            let m = &metrics;
            println!("compensator      {}", cfg.compensator.name());
            println!(
                "window           samples [{}, {})",
                m.window.start, m.window.end
            );
            println!("OP amplitude     {:.4} %", m.op_amplitude);
            println!("MV amplitude     {:.4} %", m.mv_amplitude);
            println!("PV amplitude     {:.4}", m.pv_amplitude);
            match m.pv_period_s {
                Some(p) => println!("PV period        {p:.2} s"),
                None => println!("PV period        - (no oscillation in the window)"),
            }
            println!("IAE              {:.4}", m.iae);
            println!("ISE              {:.4}", m.ise);
            println!("valve travel     {:.3} %", m.valve_travel);
            println!("valve reversals  {}", m.valve_reversals);
        }
    }
    Ok(())
}

fn paper(path: &std::path::Path, format: Format, dir: Option<PathBuf>) -> Result<(), Failure> {
    let cfg: SimConfig = config::load(path)?;
    if cfg.paper.is_none() {
        return Err(Failure {
            code: EXIT_CONFIG as u8,
            message: format!(
                "config error: {}: paper: no [[paper.case]] entries to run",
                path.display()
            ),
        });
    }
    let (report, samples) = stictiond::paper::run_with_samples(&cfg).map_err(fail)?;
    if let Some(dir) = dir {
        let text =
            std::fs::read_to_string(path).map_err(|e| fail(format!("{}: {e}", path.display())))?;
        let out = stictiond::report::write_paper_report(
            &cfg,
            &path.display().to_string(),
            &text,
            &report,
            &samples,
            &dir,
        )?;
        eprintln!(
            "plantsim: wrote {} ({} figures, {} other files)",
            out.html.display(),
            out.figures.len(),
            out.files.len()
        );
    }
    match format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        ),
        Format::Table => print!("{}", stictiond::paper::format_table(&report)),
    }
    Ok(())
}

fn hil(
    path: &std::path::Path,
    csv: Option<PathBuf>,
    samples: Option<u64>,
    format: Format,
) -> Result<(), Failure> {
    let cfg: SimConfig = config::load(path)?;
    stictiond::logging::init("info", None);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = std::sync::Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed))
            .map_err(|e| fail(format!("installing the Ctrl-C handler: {e}")))?;
    }
    let samples = samples.unwrap_or(cfg.run.samples);
    let summary = stictiond::plant::run(&cfg, samples, csv.as_deref(), &stop).map_err(fail)?;
    match format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&summary).unwrap_or_default()
        ),
        Format::Table => {
            println!("samples  {}", summary.samples);
            println!(
                "{:>8} {:>10} {:>10} {:>16} {:>10}",
                "loop", "applied", "aged", "missing/old", "not good"
            );
            for (id, c) in &summary.loops {
                println!(
                    "{:>8} {:>10} {:>10} {:>16} {:>10}",
                    id, c.applied, c.aged, c.missing_or_old, c.not_good
                );
            }
            for f in &summary.csv {
                println!("recorded {f}");
            }
        }
    }
    Ok(())
}

fn report(
    runs: &[PathBuf],
    out: &std::path::Path,
    configs: &[PathBuf],
    opts: RunOptions,
) -> Result<(), Failure> {
    if configs.len() > 1 && configs.len() != runs.len() {
        return Err(Failure {
            code: 2,
            message: format!(
                "--config: given {} times for {} runs; give it once (for all runs) or once per run",
                configs.len(),
                runs.len()
            ),
        });
    }
    if let Some(s) = opts.switch_on_s {
        if !s.is_finite() {
            return Err(Failure {
                code: 2,
                message: format!("--switch-on: must be a finite time in seconds, got {s}"),
            });
        }
    }
    if let (Some(a), Some(b)) = (opts.window_start, opts.window_end) {
        if a >= b {
            return Err(Failure {
                code: 2,
                message: format!(
                    "--window-end: must be greater than --window-start ({a}), got {b}"
                ),
            });
        }
    }
    let mut analysed = Vec::with_capacity(runs.len());
    for (i, path) in runs.iter().enumerate() {
        let run = stictiond::report::read_run_csv(path)?;
        let config = configs.get(i).or(configs.first());
        let params = RunParams::find(path, config.map(PathBuf::as_path))?;
        if let Some(Err(e)) = params.as_ref().map(|p| &p.config) {
            eprintln!("plantsim: warning: {e} (shown as given; sample time, switch-on and window come from the data)");
        }
        analysed.push(AnalysedRun::new(run, params, &opts));
    }
    let written = stictiond::report::write_run_report(&analysed, out)?;
    eprintln!(
        "plantsim: wrote {} ({} figures)",
        written.html.display(),
        written.figures.len()
    );
    Ok(())
}

/// The `--evaluate` options of `plantsim diagnose`.
struct EvalArgs {
    dir: PathBuf,
    per_file: bool,
    sources: Vec<String>,
}

fn diagnose(
    files: Vec<PathBuf>,
    loop_type: LoopTypeArg,
    design: DesignArg,
    json: bool,
    evaluate: Option<EvalArgs>,
    ti: Option<f64>,
    pv_span: f64,
) -> Result<(), Failure> {
    use stictiond::diagnosis::{
        self, evaluate as eval, report, Design, DiagnosisConfig, LoopType, SHIPPED_DESIGN,
    };
    use stictiond::plant::dataset;
    let design = match design {
        DesignArg::Shipped => SHIPPED_DESIGN,
        DesignArg::CouplingScore => Design::CouplingScore,
        DesignArg::NgiScore => Design::NgiScore,
        DesignArg::Choudhury => Design::Choudhury,
        DesignArg::Learned => Design::Learned,
    };
    let forced = match loop_type {
        LoopTypeArg::Auto => None,
        LoopTypeArg::SelfRegulating => Some(LoopType::SelfRegulating),
        LoopTypeArg::Integrating => Some(LoopType::Integrating),
    };
    if let Some(t) = ti {
        if !(t.is_finite() && t > 0.0) {
            return Err(Failure {
                code: 2,
                message: format!("--ti: must be > 0, got {t}"),
            });
        }
    }
    if !(pv_span.is_finite() && pv_span > 0.0) {
        return Err(Failure {
            code: 2,
            message: format!("--pv-span: must be > 0, got {pv_span}"),
        });
    }
    if let Some(EvalArgs {
        dir,
        per_file,
        sources,
    }) = evaluate
    {
        let ev = dataset::evaluate_dir(&dir, forced, design, &sources, |f| {
            eprint!("\rdiagnosing {f:<70}")
        })
        .map_err(fail)?;
        eprint!("\r{:<90}\r", "");
        if json {
            println!("{}", serde_json::to_string_pretty(&ev).unwrap_or_default());
        } else {
            print!("{}", eval::format_report(&ev, per_file));
        }
        return Ok(());
    }
    let hagglund =
        ti.map(|t| stictiond::analysis::HagglundConfig::from_tuning(0.01 * pv_span, t, None));
    let mut out = Vec::new();
    for path in &files {
        let data = dataset::load_loop(path).map_err(Failure::from)?;
        let lt = forced
            .or_else(|| dataset::manifest_loop_type(path))
            .unwrap_or(LoopType::Unknown);
        let cfg = DiagnosisConfig {
            loop_type: lt,
            hagglund,
            ..DiagnosisConfig::with_design(design)
        };
        let d = diagnosis::diagnose(&data.sp, &data.pv, &data.op, data.sample_time, &cfg);
        out.push((path.display().to_string(), d));
    }
    if json {
        let v: Vec<_> = out
            .iter()
            .map(|(f, d)| serde_json::json!({ "file": f, "diagnosis": d }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        print!("{}", report::format_table(&out));
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn corpus(
    seed: u64,
    first: u64,
    loops: u64,
    threads: usize,
    (train, model_file): (Option<PathBuf>, Option<PathBuf>),
    rows_out: Option<PathBuf>,
    json: bool,
    version: u32,
) -> Result<(), Failure> {
    use stictiond::diagnosis::model::{Check, Model};
    use stictiond::plant::corpus;
    let committed = match &model_file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| fail(format!("{}: {e}", path.display())))?;
            Model::parse(&text).map_err(|e| fail(format!("{}: {e}", path.display())))?
        }
        None => Model::shipped().clone(),
    };
    let t0 = std::time::Instant::now();
    let (report, model, rows) = corpus::train_or_score(
        seed,
        first,
        loops,
        threads,
        train.is_some(),
        &committed,
        version,
    );
    let secs = t0.elapsed().as_secs_f64();
    if let Some(path) = &rows_out {
        let mut text = String::new();
        for r in &rows {
            text.push_str(&serde_json::to_string(r).unwrap_or_default());
            text.push('\n');
        }
        std::fs::write(path, text).map_err(|e| fail(format!("{}: {e}", path.display())))?;
    }
    if let Some(path) = &train {
        // Check loops: the first ten held-out loops, with the new model's probability.
        let mut ws = stictiond::diagnosis::Workspace::new(8000);
        ws.set_model(model.clone());
        let checks: Vec<Check> = rows
            .iter()
            .filter(|r| corpus::held_out(r))
            .take(10)
            .map(|r| {
                let again = corpus::diagnose_loop_version(seed, r.spec.index, &mut ws, version);
                Check {
                    seed,
                    index: r.spec.index,
                    probability: again.probability,
                }
            })
            .collect();
        let trained = serde_json::json!({
            "command": format!("plantsim corpus --seed {seed} --first {first} --loops {loops} --corpus-version {version} --train {}", path.display()),
            "training_part": "loops with index % 5 != 4",
            "held_out_part": "loops with index % 5 == 4",
            "kind": report.chosen_kind,
            "l2": report.chosen_l2,
            "boosted": report.chosen_boost,
            "rule": "boosted trees iff their best 5-fold CV balanced accuracy >= the logistic's + 0.02 (docs/diagnosis.md, round 3)",
        });
        std::fs::write(path, model.to_json_with(trained, &checks))
            .map_err(|e| fail(format!("{}: {e}", path.display())))?;
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        print!("{}", corpus::format_report(&report));
        println!("({secs:.1} s)");
    }
    Ok(())
}

fn write_corpus_csv(
    dir: &std::path::Path,
    seed: u64,
    first: u64,
    loops: u64,
    version: u32,
) -> Result<(), Failure> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(dir).map_err(|e| fail(format!("{}: {e}", dir.display())))?;
    for i in first..first + loops {
        let (spec, rec) = stictiond::plant::corpus::LoopSpec::draw_valid_version(seed, i, version);
        let mut text = String::from("t_s,sp,pv,op\n");
        for k in 0..rec.pv.len() {
            let _ = writeln!(
                text,
                "{},{},{},{}",
                k as f64 * spec.h,
                rec.sp[k],
                rec.pv[k],
                rec.op[k]
            );
        }
        let path = dir.join(format!("corpus-{seed}-{i}.csv"));
        std::fs::write(&path, text).map_err(|e| fail(format!("{}: {e}", path.display())))?;
    }
    Ok(())
}
