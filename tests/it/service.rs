//! Running the daemon for real: the systemd notify protocol (READY, WATCHDOG from the tick thread,
//! RELOADING, STOPPING) against a notify socket the test owns, a main thread that sleeps until it
//! is needed, housekeeping threads off the tick's CPU, real-time settings refused to an
//! unprivileged user, and the log format journald gets.

use crate::common::*;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A daemon config with one loop, the rig's namespace and prefix, and the given sections.
fn config(rig: &Rig, name: &str, daemon: &str, rest: &str) -> PathBuf {
    let text = format!(
        "[daemon]\n{daemon}\n\n[ipc]\nnamespace = \"{}\"\nprefix = \"{}\"\n\n{rest}\n\n[[loop]]\nid = 1\nname = \"FIC1\"\ncompensator = {{ method = \"sinusoid\", amplitude = 2.0, omega = 1.0 }}\n",
        rig.namespace, rig.prefix
    );
    let p = rig.path(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The receiving end of `NOTIFY_SOCKET`: a datagram socket bound to a path in the rig.
struct NotifySocket {
    sock: UnixDatagram,
    path: PathBuf,
    /// Every message received so far, with its arrival time.
    log: Vec<(Instant, String)>,
}

impl NotifySocket {
    fn new(rig: &Rig) -> NotifySocket {
        let path = rig.path("notify.sock");
        let sock = UnixDatagram::bind(&path).unwrap();
        NotifySocket {
            sock,
            path,
            log: Vec::new(),
        }
    }

    /// The next datagram's lines within `timeout`, or None.
    fn recv(&mut self, timeout: Duration) -> Option<Vec<String>> {
        self.sock
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))
            .unwrap();
        let mut buf = [0u8; 4096];
        match self.sock.recv(&mut buf) {
            Ok(n) => {
                let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                let lines: Vec<String> = text.lines().map(str::to_string).collect();
                for l in &lines {
                    self.log.push((Instant::now(), l.clone()));
                }
                Some(lines)
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            // A signal for another test in this binary interrupted the wait: no datagram, the
            // caller waits on with the time it has left.
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Some(Vec::new()),
            Err(e) => panic!("notify socket: {e}"),
        }
    }

    /// Receives until a message contains `line` (true) or `timeout` passes (false).
    fn wait_for(&mut self, line: &str, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            if let Some(lines) = self.recv(left) {
                if lines.iter().any(|l| l == line) {
                    return true;
                }
            }
        }
        false
    }

    /// Reads and logs every datagram already queued, without waiting; returns how many lines.
    fn drain(&mut self) -> usize {
        self.sock.set_nonblocking(true).unwrap();
        let from = self.log.len();
        let mut buf = [0u8; 4096];
        loop {
            match self.sock.recv(&mut buf) {
                Ok(n) => {
                    let now = Instant::now();
                    for l in String::from_utf8_lossy(&buf[..n]).lines() {
                        self.log.push((now, l.to_string()));
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => panic!("notify socket: {e}"),
            }
        }
        self.sock.set_nonblocking(false).unwrap();
        self.log.len() - from
    }

    /// Every message received during the next `span`.
    fn collect(&mut self, span: Duration) -> Vec<(Instant, String)> {
        let from = self.log.len();
        let until = Instant::now() + span;
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            self.recv(left);
        }
        self.log[from..].to_vec()
    }
}

/// Starts `stictiond run` the way systemd does for `Type=notify` with `WatchdogSec=`: with
/// `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` = the daemon's own pid (set by a shell that
/// then execs the daemon, so the pid is known before the daemon starts).
fn spawn_notified(
    rig: &Rig,
    cfg: &Path,
    notify: &Path,
    watchdog_usec: u64,
    stall_file: &Path,
) -> Proc {
    let stderr_path = rig.path("daemon.stderr");
    let child = Command::new("/bin/sh")
        .args([
            "-c",
            "WATCHDOG_PID=$$ exec \"$0\" run --config \"$1\"",
            bin("stictiond"),
            cfg.to_str().unwrap(),
        ])
        .env("NOTIFY_SOCKET", notify)
        .env("WATCHDOG_USEC", watchdog_usec.to_string())
        .env(stictiond::daemon::STALL_FILE_ENV, stall_file)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .spawn()
        .unwrap();
    Proc {
        child: Some(child),
        stderr_path,
    }
}

fn watchdog_pings(msgs: &[(Instant, String)]) -> Vec<Instant> {
    msgs.iter()
        .filter(|(_, l)| l == "WATCHDOG=1")
        .map(|(t, _)| *t)
        .collect()
}

#[test]
fn notify_ready_after_first_tick_watchdog_from_the_tick_thread_reload_and_stop() {
    let rig = Rig::new("sdn");
    let cfg = config(
        &rig,
        "d.toml",
        "tick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0",
        "[log]\nlevel = \"info\"",
    );
    let mut notify = NotifySocket::new(&rig);
    let stall = rig.path("stall");
    // WatchdogSec=1s: the daemon pings every 0.5 s.
    const WATCHDOG_USEC: u64 = 1_000_000;
    let watchdog = Duration::from_micros(WATCHDOG_USEC);
    let mut daemon = spawn_notified(&rig, &cfg, &notify.path, WATCHDOG_USEC, &stall);

    // READY=1, and only after the tick thread's first tick (whose ping comes first).
    assert!(
        notify.wait_for("READY=1", Duration::from_secs(20)),
        "no READY=1; stderr:\n{}",
        daemon.stderr()
    );
    let before_ready: Vec<&str> = notify.log.iter().map(|(_, l)| l.as_str()).collect();
    assert_eq!(
        before_ready.first(),
        Some(&"WATCHDOG=1"),
        "the first tick (with its watchdog ping) must come before READY=1: {before_ready:?}"
    );
    assert!(
        rig.status(&cfg).is_some(),
        "READY=1 means the control port answers"
    );

    // Periodic pings while the tick thread runs: never a gap systemd would act on.
    let running = watchdog_pings(&notify.collect(3 * watchdog));
    assert!(
        running.len() >= 4,
        "expected a WATCHDOG=1 every half interval over 3 intervals, got {}",
        running.len()
    );
    for w in running.windows(2) {
        assert!(
            w[1] - w[0] < watchdog,
            "gap of {:?} between pings exceeds WatchdogSec",
            w[1] - w[0]
        );
    }

    // Stall the tick thread: the pings stop (the main and control threads still run), so systemd
    // would restart the unit.
    std::fs::write(&stall, b"").unwrap();
    // The main thread sees the file within 20 ms; leave room for a loaded machine.
    // Pings sent before the stall took effect are still queued: drop them.
    std::thread::sleep(Duration::from_millis(600));
    notify.drain();
    let stalled = watchdog_pings(&notify.collect(3 * watchdog));
    assert!(
        stalled.is_empty(),
        "{} WATCHDOG=1 sent while the tick thread was stalled",
        stalled.len()
    );
    assert!(
        daemon.is_running(),
        "a stalled tick does not end the process"
    );
    std::fs::remove_file(&stall).unwrap();
    assert!(
        notify.wait_for("WATCHDOG=1", 3 * watchdog),
        "pings must resume when the tick thread runs again"
    );

    // Reload: RELOADING=1, then READY=1 once the tick thread applied the new config.
    daemon.signal(libc::SIGHUP);
    assert!(
        notify.wait_for("RELOADING=1", Duration::from_secs(5)),
        "no RELOADING=1 after SIGHUP"
    );
    assert!(
        notify.wait_for("READY=1", Duration::from_secs(5)),
        "no READY=1 after the reload"
    );
    // A rejected reload ends the reload too (READY=1), keeping the old config.
    std::fs::write(&cfg, "[daemon]\nstale_ticks = 0\n[[loop]]\nid = 1\n").unwrap();
    daemon.signal(libc::SIGHUP);
    assert!(notify.wait_for("RELOADING=1", Duration::from_secs(5)));
    assert!(
        notify.wait_for("READY=1", Duration::from_secs(5)),
        "a rejected reload must still end with READY=1"
    );

    daemon.signal(libc::SIGTERM);
    assert!(
        notify.wait_for("STOPPING=1", Duration::from_secs(5)),
        "no STOPPING=1 after SIGTERM"
    );
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)), Some(0));
}

#[test]
fn unprivileged_daemon_warns_once_per_refused_realtime_setting_and_runs_on() {
    let binary = Path::new(bin("stictiond"));
    if !world_reachable(binary) {
        eprintln!(
            "SKIPPED: {} is not readable by user nobody",
            binary.display()
        );
        return;
    }
    let rig = Rig::new("nort");
    // A world-readable config and an iceoryx2 root path that nobody owns: iceoryx2 files are
    // private to their user, and the default /tmp/iceoryx2 belongs to whoever created it first.
    let dir = PathBuf::from(format!("/tmp/stictiond-{}", rig.prefix));
    let root = dir.join("iox");
    std::fs::create_dir_all(&root).unwrap();
    let chown = Command::new("chown")
        .args(["-R", "nobody:nogroup"])
        .arg(&dir)
        .status();
    struct Cleanup(PathBuf, PathBuf, String);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            stictiond::ipc::remove_prefix_files_in(&self.2, Some(&self.1));
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    let _cleanup = Cleanup(dir.clone(), root.clone(), rig.prefix.clone());
    if !chown.is_ok_and(|s| s.success()) {
        eprintln!("SKIPPED: cannot chown {} to nobody", dir.display());
        return;
    }
    let cfg = dir.join("d.toml");
    std::fs::write(
        &cfg,
        format!(
            "[daemon]\ntick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0\n\n[realtime]\npriority = 50\nmlock = true\n\n[ipc]\nnamespace = \"{}\"\nprefix = \"{}\"\nroot_path = \"{}\"\n\n[log]\nlevel = \"info\"\n\n[[loop]]\nid = 1\n",
            rig.namespace,
            rig.prefix,
            root.display()
        ),
    )
    .unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let stderr_path = rig.path("nort.stderr");
    let mut daemon = match as_nobody(
        &[bin("stictiond"), "run", "--config", cfg_s],
        Some(&stderr_path),
    ) {
        Ok(mut c) => Proc {
            child: Some(c.stdout(Stdio::null()).spawn().unwrap()),
            stderr_path,
        },
        Err(why) => {
            eprintln!("SKIPPED: {why}");
            return;
        }
    };

    // status, as the same user (iceoryx2 resources are private to their owner).
    let status = || -> Option<serde_json::Value> {
        let out = as_nobody(
            &[
                bin("stictiond"),
                "status",
                "--json",
                "--timeout",
                "1",
                "--config",
                cfg_s,
            ],
            None,
        )
        .unwrap()
        .stdout(Stdio::piped())
        .output()
        .unwrap();
        if !out.status.success() {
            return None;
        }
        serde_json::from_slice(&out.stdout).ok()
    };
    let until = Instant::now() + Duration::from_secs(20);
    let first = loop {
        assert!(
            daemon.is_running(),
            "the daemon must run on without real-time rights:\n{}",
            daemon.stderr()
        );
        if let Some(s) = status() {
            break s;
        }
        assert!(
            Instant::now() < until,
            "no status answer:\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_millis(300));
    let later = status().expect("status answers again");
    assert!(
        later["tick"]["ticks"].as_u64() > first["tick"]["ticks"].as_u64(),
        "it keeps ticking: {} then {}",
        first["tick"]["ticks"],
        later["tick"]["ticks"]
    );
    let rt: Vec<String> = later["realtime"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    assert!(
        rt.iter()
            .any(|r| r.starts_with("SCHED_FIFO priority 50: refused")),
        "{rt:?}"
    );
    assert!(
        rt.iter().any(|r| r.starts_with("mlockall: refused")),
        "{rt:?}"
    );

    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)), Some(0));
    let err = daemon.stderr();
    let refused: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("real-time setting refused"))
        .collect();
    assert_eq!(refused.len(), 2, "one warning per refused setting:\n{err}");
    for (setting, hint) in [
        ("SCHED_FIFO priority 50", "LimitRTPRIO"),
        ("mlockall", "LimitMEMLOCK"),
    ] {
        let line = refused
            .iter()
            .find(|l| l.contains(setting))
            .unwrap_or_else(|| panic!("no warning about {setting}:\n{err}"));
        assert!(line.contains("WARN"), "{line}");
        assert!(line.contains("reason="), "{line}");
        assert!(line.contains(hint), "{line} should say how to grant it");
    }
    assert!(!err.contains("ERROR"), "{err}");
}

#[test]
fn logs_are_plain_text_at_the_configured_level_with_periodic_tick_statistics() {
    let rig = Rig::new("log");
    let cfg = config(
        &rig,
        "d.toml",
        "tick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0.2",
        "[log]\nlevel = \"info\"",
    );
    let mut daemon = rig.start_daemon(&cfg);
    std::thread::sleep(Duration::from_millis(1200));
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)), Some(0));
    let err = daemon.stderr();
    assert!(
        !err.contains('\u{1b}'),
        "no ANSI escapes when stderr is not a terminal:\n{err}"
    );
    let stats: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("tick statistics"))
        .collect();
    assert!(stats.len() >= 3, "a summary every 0.2 s over 1.2 s:\n{err}");
    for field in [
        "ticks=",
        "overruns=",
        "latency_p99_us=",
        "latency_max_us=",
        "exec_p99_us=",
        "loops=1",
        "stale=",
    ] {
        assert!(stats[0].contains(field), "{field} in {}", stats[0]);
    }
    // Structured fields of loop events (the plant never came: the loop is stale).
    assert!(
        err.lines().any(|l| l.contains("WARN")
            && l.contains("loop_id=1")
            && l.contains("quality=\"stale_input\"")),
        "{err}"
    );

    // log.level = "warn": no INFO lines; RUST_LOG overrides the config.
    let quiet = config(
        &rig,
        "q.toml",
        "tick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0.2",
        "[log]\nlevel = \"warn\"",
    );
    for (rust_log, expect_info) in [(None, false), (Some("info"), true)] {
        let stderr_path = rig.path("level.stderr");
        let mut c = Command::new(bin("stictiond"));
        c.args(["run", "--config", quiet.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr_path).unwrap())
            .env_remove("NOTIFY_SOCKET")
            .env_remove("RUST_LOG");
        if let Some(l) = rust_log {
            c.env("RUST_LOG", l);
        }
        let mut p = Proc {
            child: Some(c.spawn().unwrap()),
            stderr_path,
        };
        let until = Instant::now() + Duration::from_secs(20);
        while rig.status(&quiet).is_none() {
            assert!(Instant::now() < until && p.is_running(), "{}", p.stderr());
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_millis(500));
        p.signal(libc::SIGTERM);
        assert_eq!(p.wait_exit(Duration::from_secs(5)), Some(0));
        let err = p.stderr();
        assert!(err.contains(" WARN "), "warnings always show:\n{err}");
        assert_eq!(
            err.contains(" INFO "),
            expect_info,
            "RUST_LOG={rust_log:?}:\n{err}"
        );
    }
}

/// `(thread name, voluntary context switches, CPUs it may run on)` of every thread of `pid`.
fn threads_of(pid: i32) -> Vec<(String, u64, String)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let Ok(status) = std::fs::read_to_string(entry.unwrap().path().join("status")) else {
            continue;
        };
        let field = |k: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(k))
                .map(|v| v.trim().to_string())
                .unwrap_or_default()
        };
        out.push((
            field("Name:"),
            field("voluntary_ctxt_switches:").parse().unwrap_or(0),
            field("Cpus_allowed_list:"),
        ));
    }
    out
}

/// A kernel CPU list (`0-2,5`) expanded.
fn parse_cpu_list(list: &str) -> Vec<usize> {
    list.trim()
        .split(',')
        .flat_map(|r| match r.split_once('-') {
            Some((a, b)) => (a.parse().unwrap()..=b.parse().unwrap()).collect::<Vec<usize>>(),
            None => vec![r.parse().unwrap()],
        })
        .collect()
}

/// The CPUs this process may run on.
fn allowed_cpus() -> Vec<usize> {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    parse_cpu_list(
        status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap(),
    )
}

#[test]
fn main_thread_sleeps_until_a_signal_and_housekeeping_keeps_off_the_tick_cpu() {
    let rig = Rig::new("idle");
    let cpus = allowed_cpus();
    let tick_cpu = *cpus.last().unwrap();
    let cfg = config(
        &rig,
        "d.toml",
        "tick_period_ms = 10\nsummary_interval_s = 0",
        &format!("[realtime]\ncpu = {tick_cpu}"),
    );
    let mut daemon = rig.start_daemon(&cfg);
    let pid = daemon.pid();
    let main_switches = |t: &[(String, u64, String)]| {
        t.iter()
            .find(|(n, _, _)| n == "stictiond")
            .map(|(_, s, _)| *s)
            .expect("main thread")
    };
    let before = threads_of(pid);
    std::thread::sleep(Duration::from_secs(2));
    let after = threads_of(pid);
    // Polling every 20 ms would be about 100 wake-ups; nothing happened, so none are needed.
    let woke = main_switches(&after) - main_switches(&before);
    assert!(
        woke <= 1,
        "main thread woke {woke} times in 2 s with nothing to do"
    );
    // A signal still wakes it at once: SIGHUP reloads.
    daemon.signal(libc::SIGHUP);
    let until = Instant::now() + Duration::from_secs(5);
    while !daemon.stderr().contains("configuration reloaded") {
        assert!(Instant::now() < until, "no reload:\n{}", daemon.stderr());
        std::thread::sleep(Duration::from_millis(20));
    }
    let cpu_list = |name: &str| {
        after
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, _, c)| c.clone())
            .unwrap_or_else(|| panic!("no {name} thread in {after:?}"))
    };
    assert_eq!(parse_cpu_list(&cpu_list("tick")), [tick_cpu], "{after:?}");
    if cpus.len() > 1 {
        for name in ["stictiond", "control", "log"] {
            let list = cpu_list(name);
            assert!(
                !parse_cpu_list(&list).contains(&tick_cpu),
                "{name} may run on the tick's CPU {tick_cpu}: {list}"
            );
        }
        assert!(daemon
            .stderr()
            .contains("main and control threads run on the other CPUs"));
    } else {
        eprintln!("one CPU only: the housekeeping affinity is not checked");
    }
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)), Some(0));
}

#[test]
fn a_dead_tick_thread_ends_the_daemon_with_an_error_at_once() {
    let rig = Rig::new("died");
    // No statistics lines: nothing but the tick thread's end may wake the main thread.
    let cfg = config(
        &rig,
        "d.toml",
        "tick_period_ms = 10\nsummary_interval_s = 0",
        "",
    );
    let mut daemon = rig.spawn_env(
        "stictiond",
        &["run", "--config", cfg.to_str().unwrap()],
        &[(stictiond::daemon::PANIC_AFTER_TICKS_ENV, "50")],
    );
    // 50 ticks are 0.5 s; then the process must be gone, with the runtime-error exit code.
    assert_eq!(
        daemon.wait_exit(Duration::from_secs(10)),
        Some(1),
        "stderr:\n{}",
        daemon.stderr()
    );
    let log = daemon.stderr();
    assert!(log.contains("tick thread ended unexpectedly"), "{log}");
    assert!(log.contains("valve commands stopped"), "{log}");
}
