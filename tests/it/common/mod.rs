//! Test harness: real `stictiond` and `plantsim` processes, one iceoryx2 prefix per test, children
//! reaped and their shared-memory files removed on drop.
#![allow(dead_code)]

pub mod alloc;
pub mod plant;

pub use plant::RawPlant;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// `[daemon]` keys of a 10 ms tick daemon that calls a loop stale after 5 ticks without a sample.
pub const TICK_10MS: &str = "tick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0";
/// A sinusoid compensator, as a TOML inline table.
pub const SINUS: &str = "{ method = \"sinusoid\", amplitude = 2.0, omega = 1.0 }";
/// A knocker compensator, as a TOML inline table.
pub const KNOCKER: &str =
    "{ method = \"knocker\", amplitude = 2.5, pulse_width = 2, pulse_interval = 5 }";

/// One `[[loop]]` (id 1, FIC1) with the compensator `method` (a TOML inline table).
pub fn one_loop(method: &str) -> String {
    format!("[[loop]]\nid = 1\nname = \"FIC1\"\ncompensator = {method}\n")
}

/// The first loop of a status document.
pub fn loop0(s: &serde_json::Value) -> &serde_json::Value {
    &s["loops"][0]
}

/// Path of a built binary of this package.
pub fn bin(name: &str) -> &'static str {
    match name {
        "stictiond" => env!("CARGO_BIN_EXE_stictiond"),
        "plantsim" => env!("CARGO_BIN_EXE_plantsim"),
        "stictiond-gateway" => env!("CARGO_BIN_EXE_stictiond-gateway"),
        _ => panic!("unknown binary {name}"),
    }
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A child process that is killed and reaped when dropped.
pub struct Proc {
    pub child: Option<Child>,
    pub stderr_path: PathBuf,
}

impl Proc {
    pub fn pid(&self) -> i32 {
        self.child.as_ref().expect("running").id() as i32
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Waits for exit up to `timeout`; returns the exit code (None if killed by a signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let mut c = self.child.take().expect("running");
        let until = Instant::now() + timeout;
        loop {
            if let Some(st) = c.try_wait().unwrap() {
                return st.code();
            }
            if Instant::now() > until {
                let _ = c.kill();
                let _ = c.wait();
                panic!(
                    "process did not exit within {timeout:?}; stderr:\n{}",
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn is_running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| c.try_wait().unwrap().is_none())
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// One test's world: a temp dir and a unique iceoryx2 prefix.
pub struct Rig {
    pub dir: tempfile::TempDir,
    pub prefix: String,
    pub namespace: String,
}

impl Rig {
    pub fn new(tag: &str) -> Rig {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let prefix = format!("t{}_{}_{}_", std::process::id(), tag, n);
        Rig {
            dir: tempfile::tempdir().unwrap(),
            prefix,
            namespace: format!("{tag}{n}"),
        }
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Writes a daemon config: `config/stictiond.toml` with `[daemon]` and loops replaced.
    pub fn daemon_config(&self, name: &str, daemon_section: &str, loops: &str) -> PathBuf {
        let text = format!(
            "[daemon]\n{daemon_section}\n\n[ipc]\nnamespace = \"{}\"\nprefix = \"{}\"\n\n[log]\nlevel = \"info\"\n\n{loops}",
            self.namespace, self.prefix
        );
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    /// Writes a plant config: `base` (a file under config/) with `[hil]` and overrides applied.
    pub fn plant_config(
        &self,
        name: &str,
        base: &str,
        hil: &str,
        extra: &[(&str, &str, toml::Value)],
    ) -> PathBuf {
        let text = std::fs::read_to_string(root().join("config").join(base)).unwrap();
        let mut doc: toml::Table = toml::from_str(&text).unwrap();
        let mut hil_table: toml::Table = toml::from_str(hil).unwrap();
        hil_table.insert("namespace".into(), self.namespace.clone().into());
        hil_table.insert("prefix".into(), self.prefix.clone().into());
        doc.insert("hil".into(), toml::Value::Table(hil_table));
        for (section, key, value) in extra {
            doc.entry(section.to_string())
                .or_insert_with(|| toml::Value::Table(Default::default()))
                .as_table_mut()
                .unwrap()
                .insert(key.to_string(), value.clone());
        }
        let p = self.path(name);
        std::fs::write(&p, toml::to_string(&doc).unwrap()).unwrap();
        p
    }

    /// Starts `binary args...` with stderr captured to a file.
    pub fn spawn(&self, binary: &str, args: &[&str]) -> Proc {
        self.spawn_env(binary, args, &[])
    }

    /// [`Rig::spawn`] with extra environment variables.
    pub fn spawn_env(&self, binary: &str, args: &[&str], env: &[(&str, &str)]) -> Proc {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let stderr_path = self.path(&format!("{binary}-{n}.stderr"));
        let child = Command::new(bin(binary))
            .args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr_path).unwrap())
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .spawn()
            .unwrap();
        Proc {
            child: Some(child),
            stderr_path,
        }
    }

    /// Starts the daemon and waits until it answers `status`.
    pub fn start_daemon(&self, config: &Path) -> Proc {
        let mut p = self.spawn("stictiond", &["run", "--config", config.to_str().unwrap()]);
        let until = Instant::now() + Duration::from_secs(20);
        loop {
            assert!(
                p.is_running(),
                "daemon exited during start-up:\n{}",
                p.stderr()
            );
            if self.status(config).is_some() {
                return p;
            }
            assert!(
                Instant::now() < until,
                "daemon did not answer status:\n{}",
                p.stderr()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// `stictiond status --json` through the real CLI; None if the daemon does not answer.
    pub fn status(&self, config: &Path) -> Option<serde_json::Value> {
        let out = run(
            bin("stictiond"),
            &[
                "status",
                "--json",
                "--timeout",
                "1",
                "--config",
                config.to_str().unwrap(),
            ],
        );
        if !out.status.success() {
            return None;
        }
        serde_json::from_slice(&out.stdout).ok()
    }

    /// Polls status until `pred` holds (or panics after `timeout`).
    pub fn wait_status(
        &self,
        config: &Path,
        timeout: Duration,
        what: &str,
        pred: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let until = Instant::now() + timeout;
        let mut last = None;
        while Instant::now() < until {
            if let Some(s) = self.status(config) {
                if pred(&s) {
                    return s;
                }
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("timed out waiting for: {what}; last status: {last:#?}");
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        stictiond::ipc::remove_prefix_files(&self.prefix);
    }
}

/// Runs a command to completion.
pub fn run(binary: &str, args: &[&str]) -> Output {
    Command::new(binary)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// Reads a run CSV into rows of numbers (header skipped).
pub fn read_csv(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect()
}

/// Half peak-to-peak of column `col` over rows `from..`.
pub fn amplitude(rows: &[Vec<f64>], col: usize, from: usize) -> f64 {
    let v: Vec<f64> = rows[from.min(rows.len())..]
        .iter()
        .map(|r| r[col])
        .collect();
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    (hi - lo) / 2.0
}

/// Column indices of the run CSV.
pub mod col {
    pub const K: usize = 0;
    pub const PV: usize = 3;
    pub const OP: usize = 4;
    pub const FK: usize = 5;
    pub const U: usize = 6;
    pub const MV: usize = 7;
}

/// The `[[loop]]` entries for the paper cases, in order (ids 1..).
pub fn paper_loops(enable_at_seq: u64) -> String {
    let text = std::fs::read_to_string(root().join("config/paper.toml")).unwrap();
    let cfg: stictiond::config::SimConfig = stictiond::config::parse(&text, "paper.toml").unwrap();
    let mut s = String::new();
    for (i, case) in cfg.paper.unwrap().cases.iter().enumerate() {
        let method = toml::Value::try_from(&case.compensator)
            .unwrap()
            .to_string();
        s.push_str(&format!(
            "[[loop]]\nid = {}\nname = {:?}\nenable_at_seq = {enable_at_seq}\ncompensator = {method}\n\n",
            i + 1,
            case.label
        ));
    }
    s
}

impl Rig {
    /// After its source of samples (`what`) stopped at `stopped`: waits until the daemon calls the
    /// first loop stale, and checks the fail-safe: within 3 s, one more stale event than
    /// `stale_before`, no compensation and u = the last OP. Returns that status.
    pub fn expect_stale(
        &self,
        config: &Path,
        what: &str,
        stopped: Instant,
        stale_before: u64,
    ) -> serde_json::Value {
        let s = self.wait_status(config, Duration::from_secs(5), what, |s| {
            loop0(s)["quality"] == "stale_input"
        });
        assert!(
            stopped.elapsed() < Duration::from_secs(3),
            "{what}: stale only after {:?}",
            stopped.elapsed()
        );
        assert_eq!(
            loop0(&s)["stale_events"].as_u64().unwrap(),
            stale_before + 1,
            "{what}: one stale event"
        );
        assert_eq!(
            loop0(&s)["last_fk"],
            0.0,
            "{what}: stale means pass-through"
        );
        assert_eq!(
            loop0(&s)["last_u"],
            loop0(&s)["last_op"],
            "{what}: stale, u is the last OP"
        );
        s
    }
}

/// Runs `args` as user `nobody` with RLIMIT_RTPRIO and RLIMIT_MEMLOCK at 0 (no real-time rights),
/// or says why it cannot.
pub fn as_nobody(args: &[&str], stderr: Option<&Path>) -> Result<Command, String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not running as root, cannot switch to user nobody".into());
    }
    let setpriv = ["/usr/bin/setpriv", "/bin/setpriv"]
        .into_iter()
        .find(|p| Path::new(p).exists())
        .ok_or("setpriv (util-linux) is not installed")?;
    let mut c = Command::new(setpriv);
    c.args([
        "--reuid=nobody",
        "--regid=nogroup",
        "--clear-groups",
        "--inh-caps=-all",
        "--",
    ])
    .args(args)
    .stdin(Stdio::null())
    .env_remove("RUST_LOG")
    .env_remove("NOTIFY_SOCKET")
    .env_remove("WATCHDOG_USEC");
    match stderr {
        Some(p) => c.stderr(std::fs::File::create(p).unwrap()),
        None => c.stderr(Stdio::piped()),
    };
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        use std::os::unix::process::CommandExt;
        c.pre_exec(|| {
            let zero = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            for r in [libc::RLIMIT_RTPRIO, libc::RLIMIT_MEMLOCK] {
                if libc::setrlimit(r, &zero) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
    Ok(c)
}

/// Is `path` and every directory above it readable and searchable by others?
pub fn world_reachable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    path.ancestors().all(|p| {
        std::fs::metadata(p)
            .map(|m| m.permissions().mode() & 0o005 == 0o005)
            .unwrap_or(false)
    })
}
