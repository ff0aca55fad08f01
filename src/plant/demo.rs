//! `plantsim demo`: the daemon (`stictiond run`) and the simulated plant (`plantsim run`) as two
//! processes over iceoryx2, running the seed experiment for every paper case at once (one loop per
//! case), then a comparison table.

use crate::analysis::Metrics;
use crate::config::{self, ConfigError, HilMode, PaperCase, SimConfig};
use crate::paper::table1;
use crate::sim::{simulate, Columns};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use thiserror::Error;

/// The built-in experiment (a copy of `config/paper.toml`), so the demo runs from any directory.
pub(crate) const PAPER_TOML: &str = include_str!("../../config/paper.toml");

/// Why the demo failed.
#[derive(Debug, Error)]
pub enum DemoError {
    /// The experiment configuration.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// Starting or talking to a process, or files.
    #[error("{0}")]
    Run(String),
}

fn run_err(e: impl std::fmt::Display) -> DemoError {
    DemoError::Run(e.to_string())
}

/// Kills and reaps a child on drop, so no process outlives the demo.
struct Reaped(Option<Child>);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The daemon configuration that serves one loop per paper case.
pub(crate) fn daemon_config_for(cfg: &SimConfig, tick_ms: u64, prefix: &str) -> String {
    let mut s = format!(
        "[daemon]\ntick_period_ms = {tick_ms}\ntrigger = \"event\"\nstale_ticks = 5\nsummary_interval_s = 0\n\n[ipc]\nnamespace = \"{}\"\nprefix = \"{prefix}\"\n\n[log]\nlevel = \"error\"\n",
        cfg.hil.namespace
    );
    let cases = cfg
        .paper
        .as_ref()
        .map(|p| p.cases.as_slice())
        .unwrap_or(&[]);
    for (i, case) in cases.iter().enumerate() {
        let method = toml::Value::try_from(&case.compensator)
            .map(|v| v.to_string())
            .unwrap_or_default();
        let _ = write!(
            s,
            "\n[[loop]]\nid = {}\nname = {:?}\nsample_time = {}\nspan_min = {}\nspan_max = {}\nenable_at_seq = {}\ncompensator = {}\n",
            cfg.run.loop_id + i as u32,
            case.label,
            cfg.run.sample_time,
            cfg.valve.span_min,
            cfg.valve.span_max,
            cfg.run.switch_on_sample,
            method
        );
    }
    s
}

/// The `stictiond` binary the demo starts: `explicit` if given, else the one beside the running
/// executable (`target/release/`, or the install's bin directory), else `stictiond` from `PATH`.
pub fn find_stictiond(explicit: Option<&Path>) -> std::path::PathBuf {
    if let Some(p) = explicit {
        return p.to_path_buf();
    }
    std::env::current_exe()
        .ok()
        .map(|exe| exe.with_file_name("stictiond"))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| "stictiond".into())
}

/// Runs the demo with the daemon binary `stictiond` (the plant is this executable's `run`, i.e.
/// `plantsim run`) and returns the printed report.
pub fn run(
    config_path: Option<&Path>,
    tick_ms: u64,
    out: Option<&Path>,
    stictiond: &Path,
) -> Result<String, DemoError> {
    let (mut cfg, text) = load_experiment(config_path)?;
    let cases = cfg.paper.clone().map(|p| p.cases).unwrap_or_default();
    if cases.is_empty() {
        return Err(DemoError::Run(
            "the experiment has no [[paper.case]] entries".into(),
        ));
    }
    let dir = match out {
        Some(d) => d.to_path_buf(),
        None => std::env::temp_dir().join(format!("stictiond-demo-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).map_err(|e| run_err(format!("{}: {e}", dir.display())))?;
    let prefix = format!("demo{}_", std::process::id());
    cfg.hil.mode = HilMode::FreeRunning;
    cfg.hil.tick_ms = tick_ms;
    cfg.hil.loops = cases.len() as u32;
    cfg.hil.prefix = Some(prefix.clone());
    let (daemon_toml, plant_toml) = write_configs(&cfg, &text, &dir, tick_ms, &prefix)?;

    // Before the daemon starts: a failure here must not leave a daemon to kill.
    let plantsim = std::env::current_exe().map_err(run_err)?;
    let started = Instant::now();
    let mut daemon = start_daemon(stictiond, &daemon_toml, &cfg, &prefix)?;
    let csv = dir.join("run.csv");
    run_plant(&plantsim, &plant_toml, &csv)?;
    stop_daemon(&mut daemon)?;
    let elapsed = started.elapsed().as_secs_f64();
    crate::ipc::remove_prefix_files(&prefix);
    compare(&cfg, &cases, &csv, &dir, tick_ms, elapsed)
}

/// The experiment at `config_path` (or the built-in one) and its text.
fn load_experiment(config_path: Option<&Path>) -> Result<(SimConfig, String), DemoError> {
    Ok(match config_path {
        Some(p) => (
            config::load(p)?,
            std::fs::read_to_string(p).map_err(run_err)?,
        ),
        None => (
            config::parse(PAPER_TOML, "built-in config/paper.toml")?,
            PAPER_TOML.to_string(),
        ),
    })
}

/// Writes the daemon's and the plant's configuration into `dir`; returns their paths.
fn write_configs(
    cfg: &SimConfig,
    text: &str,
    dir: &Path,
    tick_ms: u64,
    prefix: &str,
) -> Result<(PathBuf, PathBuf), DemoError> {
    let daemon_toml = dir.join("stictiond.toml");
    std::fs::write(&daemon_toml, daemon_config_for(cfg, tick_ms, prefix)).map_err(run_err)?;
    // The plant config: the experiment with its [hil] section replaced.
    let mut plant_doc: toml::Table = toml::from_str(text).map_err(run_err)?;
    plant_doc.insert(
        "hil".into(),
        toml::Value::try_from(&cfg.hil).map_err(run_err)?,
    );
    let plant_toml = dir.join("plantsim.toml");
    std::fs::write(&plant_toml, toml::to_string(&plant_doc).map_err(run_err)?).map_err(run_err)?;
    Ok((daemon_toml, plant_toml))
}

/// Starts `stictiond run` and waits until it answers status: ports open, first tick done.
fn start_daemon(
    stictiond: &Path,
    daemon_toml: &Path,
    cfg: &SimConfig,
    prefix: &str,
) -> Result<Reaped, DemoError> {
    let mut daemon = Reaped(Some(
        Command::new(stictiond)
            .args(["run", "--config"])
            .arg(daemon_toml)
            .stdin(Stdio::null())
            .spawn()
            .map_err(|e| {
                run_err(format!(
                    "starting the daemon {}: {e} (build both binaries: cargo build --release; or name it with --stictiond)",
                    stictiond.display()
                ))
            })?,
    ));
    let channel = crate::ipc::Channel::new(&cfg.hil.namespace, Some(prefix)).map_err(run_err)?;
    let up_by = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(child) = &mut daemon.0 {
            if let Some(status) = child.try_wait().map_err(run_err)? {
                daemon.0 = None;
                return Err(DemoError::Run(format!(
                    "stictiond run exited during start-up with {status}"
                )));
            }
        }
        match crate::daemon::control::request(
            &channel,
            crate::ipc::request_kind::STATUS,
            "",
            Duration::from_millis(500),
        ) {
            Ok(_) => return Ok(daemon),
            Err(e) if Instant::now() >= up_by => {
                return Err(run_err(format!("daemon did not come up: {e}")))
            }
            Err(_) => {}
        }
    }
}

/// Runs the plant, a second process too: `plantsim run` (`plantsim`, this executable), recording
/// to `csv`.
fn run_plant(plantsim: &Path, plant_toml: &Path, csv: &Path) -> Result<(), DemoError> {
    let plant = Command::new(plantsim)
        // Warnings only: its info lines would land in the middle of the report.
        .env("RUST_LOG", "warn")
        .args(["run", "--config"])
        .arg(plant_toml)
        .arg("--csv")
        .arg(csv)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .status()
        .map_err(|e| run_err(format!("starting the plant process: {e}")))?;
    if !plant.success() {
        return Err(DemoError::Run(format!("the plant process failed: {plant}")));
    }
    Ok(())
}

/// Stops the daemon cleanly (SIGTERM → final bypass command, exit 0).
fn stop_daemon(daemon: &mut Reaped) -> Result<(), DemoError> {
    if let Some(child) = &mut daemon.0 {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        let status = child.wait().map_err(run_err)?;
        daemon.0 = None;
        if !status.success() {
            return Err(DemoError::Run(format!(
                "stictiond run exited with {status}"
            )));
        }
    }
    Ok(())
}

/// The comparison table (HIL against the offline simulation and the paper, one row per case)
/// and the run report of the recorded CSVs.
fn compare(
    cfg: &SimConfig,
    cases: &[PaperCase],
    csv: &Path,
    dir: &Path,
    tick_ms: u64,
    elapsed: f64,
) -> Result<String, DemoError> {
    let mut report = String::new();
    let _ = writeln!(
        report,
        "plantsim demo: daemon and plant as two processes over iceoryx2, {} loops, plant ticking every {} ms,\n\
         daemon woken by each OP sample (event trigger, {} ms deadline); {} samples each ({:.1} s)\n",
        cases.len(),
        tick_ms,
        tick_ms,
        cfg.run.samples,
        elapsed
    );
    let _ = writeln!(
        report,
        "{:<18} {:>9} {:>9} {:>9} {:>8} {:>9} {:>8} | {:>9} {:>9} | {:>9}",
        "case",
        "PV amp",
        "MV amp",
        "OP amp",
        "T [s]",
        "travel",
        "revs",
        "PV sim",
        "travel sim",
        "PV paper"
    );
    let mut analysed = Vec::with_capacity(cases.len());
    for (i, case) in cases.iter().enumerate() {
        let id = cfg.run.loop_id + i as u32;
        let path = crate::csv_path_for(csv, id, cases.len() as u32);
        let run = crate::report::read_run_csv(&path).map_err(run_err)?;
        analysed.push(compare_case(cfg, case, run, &mut report)?);
    }
    let report_dir = dir.join("report");
    let written = crate::report::write_run_report(&analysed, &report_dir).map_err(run_err)?;
    let _ = writeln!(
        report,
        "\nHIL columns from the recorded CSVs; 'sim' is `plantsim simulate` of the same case (lock-step HIL equals it bit for bit;\n\
         here the plant runs on its own clock, so a late command adds a sample of delay now and then). Window: samples [{}, {}).\nRecordings and configs: {}\nReport ({} figures): {}",
        cfg.metrics.window_start,
        cfg.metrics.window_end.unwrap_or(cfg.run.samples),
        dir.display(),
        written.figures.len(),
        written.html.display()
    );
    Ok(report)
}

/// One case's row of the table: the recorded `run` against the offline simulation of the case;
/// returns the run analysed for the report.
fn compare_case(
    cfg: &SimConfig,
    case: &PaperCase,
    mut run: crate::report::Run,
    report: &mut String,
) -> Result<crate::report::AnalysedRun, DemoError> {
    let hil = metrics_of_run(&run, cfg)?;
    let mut offline_cfg = cfg.clone();
    offline_cfg.compensator = case.compensator.clone();
    run.name = format!("HIL {}", case.label);
    let params = crate::report::RunParams::from_config(
        &format!("case {:?} of the demo", case.label),
        &offline_cfg,
    );
    let analysed =
        crate::report::AnalysedRun::new(run, Some(params), &crate::report::RunOptions::default());
    let offline =
        Columns::from_samples(&simulate(&offline_cfg).map_err(run_err)?).metrics(&offline_cfg);
    let _ = writeln!(
        report,
        "{:<18} {:>9.3} {:>9.3} {:>9.3} {:>8} {:>9.1} {:>8} | {:>9.3} {:>10.1} | {:>9.4}",
        case.label,
        hil.pv_amplitude,
        hil.mv_amplitude,
        hil.op_amplitude,
        hil.pv_period_s
            .map(|p| format!("{p:.1}"))
            .unwrap_or_else(|| "-".into()),
        hil.valve_travel,
        hil.valve_reversals,
        offline.pv_amplitude,
        offline.valve_travel,
        table1(case.paper_row).pv
    );
    Ok(analysed)
}

/// The metrics of a recorded HIL run (read with the report's reader) over `cfg`'s window.
fn metrics_of_run(run: &crate::report::Run, cfg: &SimConfig) -> Result<Metrics, DemoError> {
    let mv = run
        .mv
        .clone()
        .ok_or_else(|| run_err(format!("{}: no column \"mv\"", run.source)))?;
    let cols = Columns {
        sp: run.sp.clone(),
        pv: run.pv.clone(),
        op: run.op.clone(),
        mv,
    };
    Ok(cols.metrics(cfg))
}
