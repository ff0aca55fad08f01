//! Latency, jitter and scaling of the real daemon on this machine, each beside its reference
//! measured in the same invocation: `bench/run.sh` (or `cargo bench --bench latency -- --out FILE`).
//!
//! 1. Wake-up latency of the tick thread (`stictiond run`, trigger = "tick", read back with
//!    `stictiond status --json`) beside cyclictest with the same period, policy, priority, CPU and
//!    mlock: SCHED_OTHER and SCHED_FIFO, the other CPU idle or busy, and a busy loop on the tick's
//!    own CPU; and a short run at the production period of 1 s.
//! 2. Tick execution time, and the OP → command → plant round trip with the daemon in
//!    trigger = "event", beside a raw iceoryx2 echo of the same payloads through the same services.
//! 3. Scaling: 1 … 10 000 loops in one daemon fed by `plantsim run`: execution time, CPU, memory.
//! 4. Per-sample compute: `cargo bench --bench core`, whose output `bench/run.sh` passes in.
//!
//! It checks nothing: it writes a report. Targets are compared and stated, never enforced.
//! Child roles of this same binary: `--role busy --cpu N` (load), `--role echo ...` (raw echo).

mod cyclic;
mod hot;
mod procs;
mod report;
mod rtt;
mod sys;

use procs::{Daemon, DaemonOpts, Plant};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use stictiond::daemon::status::Summary;

/// The CPU the tick thread (and cyclictest's thread, and the responders) run on.
pub const TICK_CPU: usize = 1;
/// The other CPU: load, plant, cyclictest's printing thread.
pub const OTHER_CPU: usize = 0;
/// SCHED_FIFO priority used throughout.
pub const FIFO_PRIORITY: u8 = 80;
/// Loop counts of the scaling runs.
pub const SCALE_LOOPS: [usize; 5] = [1, 10, 100, 1000, 10_000];
/// Tick period of the scaling runs, ms.
pub const SCALE_PERIOD_MS: u64 = 10;

/// Where another process sits while a wake-up latency run is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadKind {
    /// Nothing of ours (other users' processes may run: see the CPU columns).
    Idle,
    /// A busy loop pinned to the other CPU.
    OtherCpu,
    /// A busy loop pinned to the tick's own CPU.
    SameCpu,
}

impl LoadKind {
    /// Name in the report.
    pub fn name(self) -> &'static str {
        match self {
            LoadKind::Idle => "other CPU idle",
            LoadKind::OtherCpu => "busy loop on the other CPU",
            LoadKind::SameCpu => "busy loop on the same CPU",
        }
    }
}

/// Sizes of the runs.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Ticks (and cyclictest loops) per wake-up latency round at 1 ms.
    pub wake_ticks: u64,
    /// Rounds per 1 ms wake-up setting (each: one daemon run and one cyclictest run).
    pub wake_rounds: u32,
    /// Ticks per run at the production period of 1 s.
    pub slow_ticks: u64,
    /// Round trips per round-trip run.
    pub rtt_rounds: u64,
    /// Measured seconds per scaling run.
    pub scale_seconds: u64,
    /// Which parts run.
    pub parts: Vec<String>,
}

impl Plan {
    fn has(&self, part: &str) -> bool {
        self.parts.iter().any(|p| p == part)
    }
}

/// One side of a wake-up latency comparison.
#[derive(Debug, Clone, Default)]
pub struct Side {
    /// Latency, ns.
    pub latency: Summary,
    /// Overruns (daemon: tick ended after the next deadline; cyclictest: woke more than one
    /// period late).
    pub overruns: u64,
    /// Periods skipped (daemon only).
    pub missed: u64,
    /// CPU use during the run, per CPU.
    pub cpu: sys::CpuUse,
    /// 1-minute load average at the end.
    pub load1: f64,
}

/// One wake-up latency comparison.
#[derive(Debug, Clone)]
pub struct WakeResult {
    /// Period, ms.
    pub period_ms: f64,
    /// SCHED_FIFO priority (0 = SCHED_OTHER).
    pub priority: u8,
    /// Load.
    pub load: LoadKind,
    /// /dev/cpu_dma_latency held at 0 during both runs.
    pub pm_qos: bool,
    /// The daemon.
    pub daemon: Side,
    /// Ticks the daemon ran.
    pub daemon_ticks: u64,
    /// The daemon's latency in its first status snapshot, right after start-up.
    pub daemon_startup: Summary,
    /// Which round of its setting this is (1 = first; the 1 s runs have one round).
    pub repeat: u32,
    /// Its execution time, ns.
    pub daemon_exec: Summary,
    /// Its memory at the end.
    pub daemon_mem: Option<sys::Memory>,
    /// What the daemon said about its real-time settings.
    pub realtime: Vec<String>,
    /// The daemon's settings.
    pub opts: DaemonOpts,
    /// cyclictest.
    pub cyc: Side,
    /// Its command line.
    pub cyc_command: String,
    /// Whether both ran at the same time (1 s period only).
    pub concurrent: bool,
}

/// One round-trip comparison.
#[derive(Debug, Clone)]
pub struct RttResult {
    /// Name of the setting.
    pub setting: &'static str,
    /// Plant thread: priority, CPU.
    pub plant_sched: (u8, Option<usize>),
    /// Responder: priority, CPU, mlock.
    pub responder_sched: (u8, Option<usize>, bool),
    /// Through the daemon.
    pub daemon: Summary,
    /// Timeouts through the daemon.
    pub daemon_timeouts: u64,
    /// The daemon's execution time (wake → command published), ns.
    pub daemon_exec: Summary,
    /// The daemon's OP timestamp → command published, ns.
    pub daemon_op_to_cmd: Summary,
    /// Daemon CPU per round trip, ns.
    pub daemon_cpu_per_round: f64,
    /// The daemon's settings.
    pub opts: DaemonOpts,
    /// Through the raw echo.
    pub raw: Summary,
    /// Timeouts through the echo.
    pub raw_timeouts: u64,
    /// Echo CPU per round trip, ns.
    pub raw_cpu_per_round: f64,
    /// Rounds and period.
    pub rounds: u64,
}

/// One scaling point.
#[derive(Debug, Clone)]
pub struct ScaleResult {
    /// Loops.
    pub loops: usize,
    /// Execution time, ns (whole run).
    pub exec: Summary,
    /// Ticks in the measured window.
    pub ticks: u64,
    /// Overruns over the whole run.
    pub overruns: u64,
    /// Daemon CPU (user + system, all threads) in the window, % of one CPU.
    pub cpu_pct: f64,
    /// Daemon CPU per tick in the window, ns.
    pub cpu_per_tick_ns: f64,
    /// CPU per thread name in the window (schedstat), ns per tick.
    pub thread_cpu_per_tick_ns: Vec<(String, f64)>,
    /// Memory at the end.
    pub mem: Option<sys::Memory>,
    /// Share of plant samples that got a good command applied, %.
    pub applied_pct: f64,
    /// The daemon's settings.
    pub opts: DaemonOpts,
}

/// Everything one invocation measured.
pub struct Results {
    /// The machine.
    pub machine: sys::Machine,
    /// Sizes.
    pub plan: Plan,
    /// Start (UTC, as `date` prints it).
    pub started: String,
    /// `git describe --always --dirty` of the measured tree.
    pub commit: String,
    /// The daemon binary measured.
    pub binary: String,
    /// Duration of the whole invocation, s.
    pub seconds: f64,
    /// Load average at the start and the end.
    pub load: (f64, f64),
    /// Wake-up latency runs.
    pub wake: Vec<WakeResult>,
    /// Round trips.
    pub rtt: Vec<RttResult>,
    /// Scaling.
    pub scale: Vec<ScaleResult>,
    /// The tick's work in-process, hot and after sleeps.
    pub hot: Vec<hot::HotResult>,
    /// `cargo bench --bench core` output of this invocation, if given.
    pub core: Option<String>,
    /// `cargo test --release --test no_alloc` output of this invocation, if given.
    pub no_alloc: Option<String>,
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    match arg("--role").as_deref() {
        Some("busy") => sys::busy_main(
            arg("--cpu")
                .and_then(|c| c.parse().ok())
                .unwrap_or(OTHER_CPU),
        ),
        Some("echo") => rtt::echo_main(&args),
        Some(r) => {
            eprintln!("unknown role {r}");
            std::process::exit(2)
        }
        None => {}
    }
    let quick = args.iter().any(|a| a == "--quick");
    let out = arg("--out").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(if quick {
            concat!(env!("CARGO_MANIFEST_DIR"), "/target/bench-latency-quick.md")
        } else {
            concat!(env!("CARGO_MANIFEST_DIR"), "/bench/RESULTS.md")
        })
    });
    let plan = Plan {
        wake_ticks: if quick { 1000 } else { 3000 },
        wake_rounds: if quick { 2 } else { 5 },
        slow_ticks: if quick { 3 } else { 30 },
        rtt_rounds: if quick { 1000 } else { 10_000 },
        scale_seconds: if quick { 2 } else { 10 },
        parts: arg("--only")
            .unwrap_or_else(|| "wake,slow,rtt,hot,scale".into())
            .split(',')
            .map(str::to_string)
            .collect(),
    };
    let read = |k: &str| arg(k).and_then(|p| std::fs::read_to_string(p).ok());
    let (core, no_alloc) = (read("--core-output"), read("--no-alloc-output"));
    match run(plan, core, no_alloc) {
        Ok(results) => {
            let section = report::section(&results);
            if let Err(e) = report::merge_into(&out, &section) {
                eprintln!("bench latency: writing {}: {e}", out.display());
                std::process::exit(1);
            }
            println!("{section}");
            eprintln!("bench latency: wrote {}", out.display());
        }
        Err(e) => {
            eprintln!("bench latency: {e}");
            std::process::exit(1);
        }
    }
}

fn progress(what: &str) {
    eprintln!(
        "[{}] {what} (load {:.2})",
        sys::command_output("date", &["-u", "+%H:%M:%S"]),
        sys::load1()
    );
}

fn run(plan: Plan, core: Option<String>, no_alloc: Option<String>) -> Result<Results, String> {
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
        return Err("needs 2 CPUs (the tick on CPU 1, load and plant on CPU 0)".into());
    }
    let started_at = Instant::now();
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let mut r = Results {
        machine: sys::machine(),
        started: sys::command_output("date", &["-u", "+%Y-%m-%d %H:%M:%S UTC"]),
        commit: sys::command_output(
            "git",
            &[
                "-C",
                env!("CARGO_MANIFEST_DIR"),
                "describe",
                "--always",
                "--dirty",
            ],
        ),
        binary: procs::stictiond(),
        load: (sys::load1(), f64::NAN),
        plan: plan.clone(),
        seconds: 0.0,
        wake: Vec::new(),
        rtt: Vec::new(),
        scale: Vec::new(),
        hot: Vec::new(),
        core,
        no_alloc,
    };
    if plan.has("wake") {
        // Each 1 ms setting runs as `wake_rounds` short rounds, the daemon and cyclictest one
        // after the other, alternating which goes first (D C, C D, D C, ...). On a shared machine
        // the background changes from minute to minute; short interleaved rounds expose both sides
        // to the same background, and the spread of the per-round ratios shows how far one run
        // can be trusted.
        let mut settings: Vec<(u8, LoadKind, bool)> = Vec::new();
        for load in [LoadKind::Idle, LoadKind::OtherCpu, LoadKind::SameCpu] {
            for priority in [0, FIFO_PRIORITY] {
                settings.push((priority, load, false));
            }
        }
        settings.push((FIFO_PRIORITY, LoadKind::Idle, true));
        for (priority, load, pm_qos) in settings {
            for round in 1..=plan.wake_rounds {
                progress(&format!(
                    "wake-up latency at 1 ms, priority {priority}, {}{}, round {round}/{}",
                    load.name(),
                    if pm_qos { ", PM QoS 0" } else { "" },
                    plan.wake_rounds
                ));
                let mut w = wake(dir.path(), &plan, priority, load, pm_qos, round % 2 == 1)?;
                w.repeat = round;
                r.wake.push(w);
            }
        }
    }
    if plan.has("slow") {
        for priority in [0, FIFO_PRIORITY] {
            progress(&format!("wake-up latency at 1 s, priority {priority}"));
            r.wake.push(wake_slow(dir.path(), &plan, priority)?);
        }
    }
    if plan.has("rtt") {
        for (setting, plant, responder) in [
            (
                "SCHED_OTHER, no affinity, no mlock",
                (0, None),
                (0, None, false),
            ),
            (
                "SCHED_FIFO 80, responder on CPU 1, plant on CPU 0, mlock",
                (FIFO_PRIORITY, Some(OTHER_CPU)),
                (FIFO_PRIORITY, Some(TICK_CPU), true),
            ),
        ] {
            progress(&format!("round trip, {setting}"));
            r.rtt
                .push(round_trip(dir.path(), &plan, setting, plant, responder)?);
        }
    }
    if plan.has("hot") {
        let n = if plan.rtt_rounds < 10_000 { 10 } else { 1 };
        for (loops, ticks, sleep_ns) in [
            (1, 20_000 / n, 0),
            (1, 3000 / n, 1_000_000),
            (10_000, 1000 / n, 0),
            (10_000, 300 / n, SCALE_PERIOD_MS * 1_000_000),
        ] {
            progress(&format!(
                "tick work in-process, {loops} loops, sleep {sleep_ns} ns"
            ));
            r.hot
                .push(hot::run(loops, ticks, sleep_ns, FIFO_PRIORITY, TICK_CPU)?);
        }
    }
    if plan.has("scale") {
        for loops in SCALE_LOOPS {
            progress(&format!("scaling, {loops} loops"));
            r.scale.push(scale(dir.path(), &plan, loops, None)?);
        }
        // One loop again with the daemon holding /dev/cpu_dma_latency at 0: the CPUs do not
        // halt between ticks, so the tick does not start from cold caches.
        progress("scaling, 1 loop, realtime.cpu_dma_latency_us = 0");
        r.scale.push(scale(dir.path(), &plan, 1, Some(0))?);
    }
    r.load.1 = sys::load1();
    r.seconds = started_at.elapsed().as_secs_f64();
    Ok(r)
}

/// Runs `f` and returns its value with the CPU use and load average over it.
fn measured<T>(f: impl FnOnce() -> Result<T, String>) -> Result<(T, sys::CpuUse, f64), String> {
    let a = sys::cpu_times();
    let v = f()?;
    let b = sys::cpu_times();
    Ok((v, sys::cpu_use(&a, &b), sys::load1()))
}

struct DaemonWake {
    side: Side,
    startup: Summary,
    ticks: u64,
    exec: Summary,
    mem: Option<sys::Memory>,
    realtime: Vec<String>,
}

fn daemon_side(status: &serde_json::Value) -> (Side, u64, Summary, Vec<String>) {
    let tick = &status["tick"];
    (
        Side {
            latency: procs::summary(&status["latency"]),
            overruns: tick["overruns"].as_u64().unwrap_or(0),
            missed: tick["missed_periods"].as_u64().unwrap_or(0),
            ..Default::default()
        },
        tick["ticks"].as_u64().unwrap_or(0),
        procs::summary(&status["exec"]),
        status["realtime"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default(),
    )
}

fn wake(
    dir: &std::path::Path,
    plan: &Plan,
    priority: u8,
    load: LoadKind,
    pm_qos: bool,
    daemon_first: bool,
) -> Result<WakeResult, String> {
    let period_ms = 1.0;
    let _qos = if pm_qos {
        Some(sys::PmQos::zero()?)
    } else {
        None
    };
    let _load = match load {
        LoadKind::Idle => None,
        LoadKind::OtherCpu => Some(sys::Load::start(OTHER_CPU)?),
        LoadKind::SameCpu => Some(sys::Load::start(TICK_CPU)?),
    };
    let opts = DaemonOpts {
        period_ms,
        trigger: "tick",
        priority,
        cpu: Some(TICK_CPU),
        mlock: true,
        loops: 1,
        cpu_dma_latency_us: None,
    };
    let ticks = plan.wake_ticks;
    let run_daemon = || -> Result<DaemonWake, String> {
        let ((status, early, mem), cpu, load1) = measured(|| {
            let (prefix, ns) = procs::fresh_names("w");
            let d = Daemon::start(dir, &opts, &ns, &prefix)?;
            let early = d.status()?;
            let wait = Duration::from_secs_f64(ticks as f64 * period_ms / 1e3 + 0.15);
            let s = d.status_after_ticks(ticks, wait)?;
            let mem = sys::memory(d.pid());
            d.stop();
            Ok((s, early, mem))
        })?;
        let (mut side, n, exec, realtime) = daemon_side(&status);
        side.cpu = cpu;
        side.load1 = load1;
        Ok(DaemonWake {
            side,
            startup: procs::summary(&early["latency"]),
            ticks: n,
            exec,
            mem,
            realtime,
        })
    };
    let cyc_opts = cyclic::CycOpts {
        interval_us: (period_ms * 1e3) as u64,
        loops: ticks,
        priority,
        cpu: TICK_CPU,
        main_cpu: OTHER_CPU,
        mlock: true,
    };
    let run_cyc = || -> Result<Side, String> {
        let (c, cpu, load1) = measured(|| cyclic::run(&cyc_opts))?;
        Ok(Side {
            latency: Summary::of(&c.hist),
            overruns: c.late_by_a_period,
            cpu,
            load1,
            ..Default::default()
        })
    };
    let (d, cyc) = if daemon_first {
        let d = run_daemon()?;
        (d, run_cyc()?)
    } else {
        let c = run_cyc()?;
        (run_daemon()?, c)
    };
    Ok(WakeResult {
        period_ms,
        priority,
        load,
        pm_qos,
        daemon: d.side,
        daemon_ticks: d.ticks,
        daemon_startup: d.startup,
        repeat: 1,
        daemon_exec: d.exec,
        daemon_mem: d.mem,
        realtime: d.realtime,
        opts,
        cyc,
        cyc_command: cyc_opts.command_line(),
        concurrent: false,
    })
}

/// The production period, 1 s: the daemon and cyclictest at the same time on the same CPU, half a
/// period apart (each is busy for microseconds per second, so they do not meet).
fn wake_slow(dir: &std::path::Path, plan: &Plan, priority: u8) -> Result<WakeResult, String> {
    let opts = DaemonOpts {
        period_ms: 1000.0,
        trigger: "tick",
        priority,
        cpu: Some(TICK_CPU),
        mlock: true,
        loops: 1,
        cpu_dma_latency_us: None,
    };
    let cyc_opts = cyclic::CycOpts {
        interval_us: 1_000_000,
        loops: plan.slow_ticks,
        priority,
        cpu: TICK_CPU,
        main_cpu: OTHER_CPU,
        mlock: true,
    };
    let ((status, early, mem, c), cpu, load1) = measured(|| {
        let (prefix, ns) = procs::fresh_names("s");
        let d = Daemon::start(dir, &opts, &ns, &prefix)?;
        let early = d.status()?;
        std::thread::sleep(Duration::from_millis(450));
        let c = cyclic::run(&cyc_opts)?;
        let s = d.status_after_ticks(plan.slow_ticks, Duration::ZERO)?;
        let mem = sys::memory(d.pid());
        d.stop();
        Ok((s, early, mem, c))
    })?;
    let (mut side, n, exec, realtime) = daemon_side(&status);
    side.cpu = cpu.clone();
    side.load1 = load1;
    Ok(WakeResult {
        period_ms: 1000.0,
        priority,
        load: LoadKind::Idle,
        pm_qos: false,
        daemon: side,
        daemon_ticks: n,
        daemon_startup: procs::summary(&early["latency"]),
        repeat: 1,
        daemon_exec: exec,
        daemon_mem: mem,
        realtime,
        opts,
        cyc: Side {
            latency: Summary::of(&c.hist),
            overruns: c.late_by_a_period,
            cpu,
            load1,
            ..Default::default()
        },
        cyc_command: cyc_opts.command_line(),
        concurrent: true,
    })
}

fn round_trip(
    dir: &std::path::Path,
    plan: &Plan,
    setting: &'static str,
    plant: (u8, Option<usize>),
    responder: (u8, Option<usize>, bool),
) -> Result<RttResult, String> {
    let ping_opts = |namespace: String, prefix: String| rtt::PingOpts {
        namespace,
        prefix,
        rounds: plan.rtt_rounds,
        period_ns: 1_000_000,
        priority: plant.0,
        cpu: plant.1,
        mlock: responder.2,
    };
    let opts = DaemonOpts {
        // The deadline of event mode: far beyond the 1 ms between OP batches.
        period_ms: 1000.0,
        trigger: "event",
        priority: responder.0,
        cpu: responder.1,
        mlock: responder.2,
        loops: 1,
        cpu_dma_latency_us: None,
    };
    // Through the daemon.
    let (prefix, ns) = procs::fresh_names("r");
    let d = Daemon::start(dir, &opts, &ns, &prefix)?;
    let c0 = sys::process_cpu_ns(d.pid()).unwrap_or(0);
    let via_daemon = rtt::ping(&ping_opts(ns, prefix))?;
    let c1 = sys::process_cpu_ns(d.pid()).unwrap_or(0);
    let status = d.status()?;
    d.stop();
    // Through the raw echo.
    let (prefix, ns) = procs::fresh_names("e");
    let echo = rtt::Echo::start(&ns, &prefix, responder.0, responder.1, responder.2)?;
    let e0 = sys::process_cpu_ns(echo.pid()).unwrap_or(0);
    let via_echo = rtt::ping(&ping_opts(ns, prefix))?;
    let e1 = sys::process_cpu_ns(echo.pid()).unwrap_or(0);
    drop(echo);
    let rounds = plan.rtt_rounds.max(1) as f64;
    Ok(RttResult {
        setting,
        plant_sched: plant,
        responder_sched: responder,
        daemon: Summary::of(&via_daemon.hist),
        daemon_timeouts: via_daemon.timeouts,
        daemon_exec: procs::summary(&status["exec"]),
        daemon_op_to_cmd: procs::summary(&status["op_to_cmd"]),
        daemon_cpu_per_round: (c1 - c0) as f64 / rounds,
        opts,
        raw: Summary::of(&via_echo.hist),
        raw_timeouts: via_echo.timeouts,
        raw_cpu_per_round: (e1 - e0) as f64 / rounds,
        rounds: plan.rtt_rounds,
    })
}

fn scale(
    dir: &std::path::Path,
    plan: &Plan,
    loops: usize,
    cpu_dma_latency_us: Option<u32>,
) -> Result<ScaleResult, String> {
    let opts = DaemonOpts {
        period_ms: SCALE_PERIOD_MS as f64,
        trigger: "tick",
        priority: FIFO_PRIORITY,
        cpu: Some(TICK_CPU),
        mlock: false,
        loops,
        cpu_dma_latency_us,
    };
    let (prefix, ns) = procs::fresh_names("n");
    // The plant first, so every tick of the daemon has its OP batch to read.
    let plant = Plant::start(dir, SCALE_PERIOD_MS, loops, Some(OTHER_CPU), &ns, &prefix)?;
    std::thread::sleep(Duration::from_millis(300));
    let d = Daemon::start(dir, &opts, &ns, &prefix)?;
    std::thread::sleep(Duration::from_secs(2));
    let s0 = d.status()?;
    let (c0, w0) = (sys::process_cpu_ns(d.pid()).unwrap_or(0), Instant::now());
    let t0 = sys::thread_cpu_ns(d.pid());
    std::thread::sleep(Duration::from_secs(plan.scale_seconds));
    let (c1, w1) = (sys::process_cpu_ns(d.pid()).unwrap_or(0), Instant::now());
    let t1 = sys::thread_cpu_ns(d.pid());
    let mem = sys::memory(d.pid());
    let s1 = d.status()?;
    let p = plant.stop()?;
    d.stop();
    let ticks = |s: &serde_json::Value| s["tick"]["ticks"].as_u64().unwrap_or(0);
    let window_ticks = ticks(&s1).saturating_sub(ticks(&s0));
    let cpu_ns = c1.saturating_sub(c0) as f64;
    let (mut applied, mut all) = (0u64, 0u64);
    for l in p["loops"].as_array().into_iter().flatten() {
        let c = &l[1];
        let get = |k: &str| c[k].as_u64().unwrap_or(0);
        applied += get("applied");
        all += get("applied") + get("missing_or_old") + get("not_good");
    }
    Ok(ScaleResult {
        loops,
        exec: procs::summary(&s1["exec"]),
        ticks: window_ticks,
        overruns: s1["tick"]["overruns"].as_u64().unwrap_or(0),
        cpu_pct: 100.0 * cpu_ns / (w1 - w0).as_nanos().max(1) as f64,
        cpu_per_tick_ns: cpu_ns / window_ticks.max(1) as f64,
        thread_cpu_per_tick_ns: t1
            .iter()
            .map(|(name, b)| {
                let a = t0.iter().find(|(n, _)| n == name).map_or(0, |x| x.1);
                (
                    name.clone(),
                    b.saturating_sub(a) as f64 / window_ticks.max(1) as f64,
                )
            })
            .collect(),
        mem,
        applied_pct: 100.0 * applied as f64 / all.max(1) as f64,
        opts,
    })
}
