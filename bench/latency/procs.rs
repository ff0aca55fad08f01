//! The real `stictiond` and `plantsim` processes: configuration, start, status, stop.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};
use stictiond::daemon::status::Summary;

/// Environment variable naming the directory of the `stictiond` and `plantsim` binaries to
/// measure (bench/run.sh: `target/production`, the profile `make install` ships); unset: the
/// binaries cargo built for this bench (`release` settings).
pub const BINDIR_ENV: &str = "STICTIOND_BENCH_BINDIR";

/// Path of the binary `name` to measure: under [`BINDIR_ENV`] if set, else cargo's `default`.
fn binary(name: &str, default: &str) -> String {
    match std::env::var_os(BINDIR_ENV) {
        Some(d) => Path::new(&d).join(name).to_string_lossy().into_owned(),
        None => default.to_string(),
    }
}

/// The daemon binary measured.
pub fn stictiond() -> String {
    binary("stictiond", env!("CARGO_BIN_EXE_stictiond"))
}

/// The plant simulator binary measured.
pub fn plantsim() -> String {
    binary("plantsim", env!("CARGO_BIN_EXE_plantsim"))
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A fresh iceoryx2 prefix and namespace for one run (removed again when the run ends).
pub fn fresh_names(tag: &str) -> (String, String) {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    (
        format!("bl{}_{tag}{n}_", std::process::id()),
        format!("bench{tag}{n}"),
    )
}

/// The compensator of loop `i` (all four methods in turn; loop 0 gets the knocker of
/// config/plantsim.toml).
pub fn method_of(i: usize) -> &'static str {
    [
        r#"{ method = "knocker", amplitude = 2.5, pulse_width = 2, pulse_interval = 5 }"#,
        r#"{ method = "sinusoid", amplitude = 10.0, multiplier = 8.0, period = 40.0 }"#,
        r#"{ method = "constant_reinforcement", amplitude = 2.5 }"#,
        r#"{ method = "none" }"#,
    ][i % 4]
}

/// What a daemon run is configured with.
#[derive(Debug, Clone)]
pub struct DaemonOpts {
    /// `daemon.tick_period_ms`.
    pub period_ms: f64,
    /// `daemon.trigger`: "tick" or "event".
    pub trigger: &'static str,
    /// `realtime.priority` (0 = SCHED_OTHER).
    pub priority: u8,
    /// `realtime.cpu`.
    pub cpu: Option<usize>,
    /// `realtime.mlock`.
    pub mlock: bool,
    /// Number of loops (ids 1..=loops).
    pub loops: usize,
    /// `realtime.cpu_dma_latency_us` (None: not set).
    pub cpu_dma_latency_us: Option<u32>,
}

impl DaemonOpts {
    /// The `[daemon]` and `[realtime]` sections, as in the config file.
    pub fn sections(&self) -> String {
        let cpu = self.cpu.map(|c| format!("cpu = {c}\n")).unwrap_or_default();
        let qos = self
            .cpu_dma_latency_us
            .map(|us| format!("cpu_dma_latency_us = {us}\n"))
            .unwrap_or_default();
        format!(
            "[daemon]\ntick_period_ms = {}\ntrigger = \"{}\"\nstale_ticks = 3\nsummary_interval_s = 0\nevent_log_interval_s = 3600\n\n[realtime]\npriority = {}\n{cpu}mlock = {}\n{qos}",
            self.period_ms, self.trigger, self.priority, self.mlock
        )
    }

    /// One line for the report (the loop count left out when 0).
    pub fn short(&self) -> String {
        let s = format!(
            "tick_period_ms = {}, trigger = \"{}\", priority = {}, cpu = {}, mlock = {}",
            self.period_ms,
            self.trigger,
            self.priority,
            self.cpu
                .map(|c| c.to_string())
                .unwrap_or_else(|| "none".into()),
            self.mlock
        );
        let s = match self.cpu_dma_latency_us {
            Some(us) => format!("{s}, cpu_dma_latency_us = {us}"),
            None => s,
        };
        match self.loops {
            0 => s,
            1 => format!("{s}, 1 loop"),
            n => format!("{s}, {n} loops"),
        }
    }

    fn toml(&self, namespace: &str, prefix: &str) -> String {
        let mut t = self.sections();
        t.push_str(&format!(
            "\n[ipc]\nnamespace = \"{namespace}\"\nprefix = \"{prefix}\"\n\n[log]\nlevel = \"info\"\n"
        ));
        for i in 0..self.loops {
            t.push_str(&format!(
                "\n[[loop]]\nid = {}\ncompensator = {}\n",
                i + 1,
                method_of(i)
            ));
        }
        t
    }
}

/// A running `stictiond run`; stopped (SIGTERM, then SIGKILL) and its shared memory removed on drop.
pub struct Daemon {
    child: Option<Child>,
    config: PathBuf,
    stderr: PathBuf,
    prefix: String,
}

impl Daemon {
    /// Writes the configuration into `dir` and starts the daemon; returns once it logged that its
    /// ports are open and its first tick ran.
    pub fn start(
        dir: &Path,
        opts: &DaemonOpts,
        namespace: &str,
        prefix: &str,
    ) -> Result<Daemon, String> {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let config = dir.join(format!("stictiond-{n}.toml"));
        std::fs::write(&config, opts.toml(namespace, prefix)).map_err(|e| e.to_string())?;
        let stderr = dir.join(format!("stictiond-{n}.stderr"));
        let child = Command::new(stictiond())
            .args(["run", "--config"])
            .arg(&config)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr).map_err(|e| e.to_string())?)
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("RUST_LOG")
            .env_remove(stictiond::ipc::PREFIX_ENV)
            .spawn()
            .map_err(|e| format!("starting {}: {e}", stictiond()))?;
        let mut d = Daemon {
            child: Some(child),
            config,
            stderr,
            prefix: prefix.to_string(),
        };
        let until = Instant::now() + Duration::from_secs(30);
        loop {
            if d.log().contains("ready: ports open") {
                return Ok(d);
            }
            let exited = d
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten())
                .is_some();
            if exited || Instant::now() > until {
                return Err(format!("stictiond did not become ready:\n{}", d.log()));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }

    /// Its log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// `stictiond status --json` through the real CLI, run on [`crate::OTHER_CPU`]: the client's
    /// start-up (an iceoryx2 node, tens of ms of CPU) must not land on the measured tick's CPU,
    /// which the scheduler would pick whenever the other one is busy. cyclictest has no such
    /// client; left unpinned, it put SCHED_OTHER ticks behind it in the "busy loop on the other
    /// CPU" setting only.
    pub fn status(&self) -> Result<Value, String> {
        let mut cmd = Command::new(stictiond());
        cmd.args(["status", "--json", "--timeout", "3", "--config"])
            .arg(&self.config)
            .stdin(Stdio::null());
        pin_to(&mut cmd, crate::OTHER_CPU);
        let out = cmd.output().map_err(|e| e.to_string())?;
        if !out.status.success() {
            return Err(format!(
                "stictiond status failed: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
    }

    /// Waits until the status snapshot shows at least `ticks` ticks (first look after `first`).
    pub fn status_after_ticks(&self, ticks: u64, first: Duration) -> Result<Value, String> {
        std::thread::sleep(first);
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let s = self.status()?;
            if s["tick"]["ticks"].as_u64().unwrap_or(0) >= ticks || Instant::now() > until {
                return Ok(s);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// SIGTERM, wait for the exit (SIGKILL after 10 s); returns the log.
    pub fn stop(mut self) -> String {
        self.terminate();
        self.log()
    }

    fn terminate(&mut self) {
        if let Some(mut c) = self.child.take() {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
            let until = Instant::now() + Duration::from_secs(10);
            while Instant::now() < until {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        stictiond::ipc::remove_prefix_files(&self.prefix);
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.terminate();
    }
}

/// A percentile summary from the status JSON (`latency`, `exec`, `op_to_cmd`).
pub fn summary(v: &Value) -> Summary {
    let u = |k: &str| v[k].as_u64().unwrap_or(0);
    Summary {
        count: u("count"),
        min_ns: u("min_ns"),
        avg_ns: v["avg_ns"].as_f64().unwrap_or(f64::NAN),
        p50_ns: u("p50_ns"),
        p99_ns: u("p99_ns"),
        p999_ns: u("p999_ns"),
        max_ns: u("max_ns"),
    }
}

/// A running `plantsim run` (free-running, `loops` loops in one batch), pinned to one CPU.
pub struct Plant {
    child: Option<Child>,
    stdout: Option<ChildStdout>,
    stderr: PathBuf,
}

impl Plant {
    /// Starts the plant of `config/plantsim.toml` with `[hil]` set to free-running at `tick_ms`
    /// with `loops` loops, until stopped.
    pub fn start(
        dir: &Path,
        tick_ms: u64,
        loops: usize,
        cpu: Option<usize>,
        namespace: &str,
        prefix: &str,
    ) -> Result<Plant, String> {
        let base =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/plantsim.toml"))
                .map_err(|e| e.to_string())?;
        let mut doc: toml::Table = toml::from_str(&base).map_err(|e| e.to_string())?;
        let hil: toml::Table = toml::from_str(&format!(
            "mode = \"free_running\"\ntick_ms = {tick_ms}\ncommand_max_age = 3\nnamespace = \"{namespace}\"\nprefix = \"{prefix}\"\nloops = {loops}\n"
        ))
        .map_err(|e| e.to_string())?;
        doc.insert("hil".into(), toml::Value::Table(hil));
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let config = dir.join(format!("plantsim-{n}.toml"));
        std::fs::write(&config, toml::to_string(&doc).map_err(|e| e.to_string())?)
            .map_err(|e| e.to_string())?;
        let stderr = dir.join(format!("plantsim-{n}.stderr"));
        let mut cmd = Command::new(plantsim());
        cmd.args(["run", "--samples", "0", "--format", "json", "--config"])
            .arg(&config)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).map_err(|e| e.to_string())?)
            .env_remove("RUST_LOG")
            .env_remove(stictiond::ipc::PREFIX_ENV);
        if let Some(cpu) = cpu {
            pin_to(&mut cmd, cpu);
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("starting {}: {e}", plantsim()))?;
        let stdout = child.stdout.take();
        Ok(Plant {
            child: Some(child),
            stdout,
            stderr,
        })
    }

    /// SIGTERM; returns its JSON summary (samples, per-loop command counters).
    pub fn stop(mut self) -> Result<Value, String> {
        let Some(mut c) = self.child.take() else {
            return Err("not running".into());
        };
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        let mut text = String::new();
        if let Some(out) = self.stdout.take() {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                text.push_str(&line);
                text.push('\n');
            }
        }
        let _ = c.wait();
        serde_json::from_str(&text).map_err(|e| {
            format!(
                "plantsim summary: {e}: {text}\n{}",
                std::fs::read_to_string(&self.stderr).unwrap_or_default()
            )
        })
    }
}

impl Drop for Plant {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Makes the process `cmd` starts run on `cpu` only (set between fork and exec).
fn pin_to(cmd: &mut Command, cpu: usize) {
    // SAFETY: sched_setaffinity is async-signal-safe; the cpu_set_t is ours.
    unsafe {
        cmd.pre_exec(move || {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            Ok(())
        });
    }
}
