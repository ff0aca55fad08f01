//! The daemon's shell when things go wrong around it (issue 12, items 4, 5, 7): a second daemon on
//! one namespace, iceoryx2's global segment corrupted or made by another user, a config path that
//! is a FIFO or a file where a directory belongs, absurd `--timeout` values, a stop signal during
//! start-up, many `status` calls at once, another user's `status`, and a reload's tick period.
//!
//! Every process is bounded: `Proc::wait_exit` and [`run_bounded`] kill what hangs and fail the
//! test (a hang is the defect these tests look for, not a slow answer).

use crate::common::*;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs `cmd` to its end, killed (and the test failed) if it is not done within `limit`; returns
/// the exit code and stderr.
fn run_bounded(mut cmd: Command, limit: Duration, what: &str) -> (Option<i32>, String, String) {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let until = Instant::now() + limit;
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            return (
                st.code(),
                String::from_utf8_lossy(&out.stdout).into_owned(),
                String::from_utf8_lossy(&out.stderr).into_owned(),
            );
        }
        if Instant::now() > until {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{what}: still running after {limit:?} (killed); stderr:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn stictiond(args: &[&str]) -> Command {
    let mut c = Command::new(bin("stictiond"));
    c.args(args);
    c
}

/// A one-loop daemon config with a 10 ms tick in `rig`.
fn daemon_cfg(rig: &Rig) -> PathBuf {
    rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS))
}

/// iceoryx2's global segment of the rig's prefix (a unit test in `guard` checks the name against
/// iceoryx2).
fn segment(rig: &Rig) -> PathBuf {
    stictiond::guard::global_segment_path(&rig.prefix)
}

/// Why a test that needs root and user nobody cannot run here, if it cannot.
fn nobody_unavailable() -> Option<String> {
    if !world_reachable(Path::new(bin("stictiond"))) {
        return Some("the stictiond binary is not reachable by user nobody".into());
    }
    as_nobody(&["/bin/true"], None).err()
}

/// Runs the shell command `script` as user nobody; its exit code.
fn sh_as_nobody(script: &str) -> Option<i32> {
    let c = as_nobody(&["/bin/sh", "-c", script], None).unwrap();
    run_bounded(c, Duration::from_secs(10), script).0
}

#[test]
fn a_second_daemon_on_one_namespace_refuses_to_start_and_names_the_first() {
    let rig = Rig::new("twice");
    let cfg = daemon_cfg(&rig);
    let mut first = rig.start_daemon(&cfg);
    let mut second = rig.spawn("stictiond", &["run", "--config", cfg.to_str().unwrap()]);
    assert_eq!(
        second.wait_exit(Duration::from_secs(10)),
        Some(1),
        "the second daemon must refuse to start; stderr:\n{}",
        second.stderr()
    );
    let err = second.stderr();
    assert!(err.contains("already running"), "{err}");
    assert!(
        err.contains(&format!("pid {}", first.pid())),
        "names the first daemon's pid {}: {err}",
        first.pid()
    );
    assert!(first.is_running(), "the first daemon runs on");
    let s = rig.status(&cfg).expect("the first daemon still answers");
    assert_eq!(s["pid"].as_i64(), Some(first.pid() as i64));

    // A daemon killed with SIGKILL leaves its lock file, but not the lock: a restart works.
    first.kill9();
    let mut third = rig.start_daemon(&cfg);
    let s = rig.status(&cfg).unwrap();
    assert_eq!(s["pid"].as_i64(), Some(third.pid() as i64));
    third.signal(libc::SIGTERM);
    assert_eq!(third.wait_exit(Duration::from_secs(5)), Some(0));
}

#[test]
fn another_user_cannot_keep_the_daemon_from_coming_back() {
    if let Some(why) = nobody_unavailable() {
        eprintln!("SKIPPED: {why}");
        return;
    }
    let rig = Rig::new("shm");
    let cfg = daemon_cfg(&rig);
    let cfg_s = cfg.to_str().unwrap();
    let seg = segment(&rig);
    let seg_s = seg.to_str().unwrap();
    let ff16 = format!("printf '\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377\\377' > {seg_s}");

    // 1. The daemon's own prefix: its global segment is private once the daemon ran.
    let mut d = rig.start_daemon(&cfg);
    let mode = std::fs::metadata(&seg).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "{seg_s} must be private to its owner");
    assert_ne!(
        sh_as_nobody(&ff16),
        Some(0),
        "nobody must not write {seg_s}"
    );
    assert_ne!(sh_as_nobody(&format!(": > {seg_s}")), Some(0));
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(5)), Some(0));
    let mut d = rig.start_daemon(&cfg);
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(5)), Some(0));

    // 2. Our own segment corrupt (truncated) and no node alive: removed, the daemon starts.
    std::fs::OpenOptions::new()
        .write(true)
        .open(&seg)
        .unwrap()
        .set_len(0)
        .unwrap();
    let mut d = rig.start_daemon(&cfg);
    assert!(d.stderr().contains("was corrupt"), "{}", d.stderr());
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(5)), Some(0));

    // 3. Made by nobody before the daemon (predictable name), 16 bytes of 0xFF or empty: the
    //    daemon fails at once naming the file and its owner; status returns within its timeout.
    for (what, script) in [
        ("16 bytes of 0xFF", format!("umask 0; {ff16}")),
        ("empty", format!("umask 0; : > {seg_s}")),
    ] {
        std::fs::remove_file(&seg).unwrap();
        assert_eq!(sh_as_nobody(&script), Some(0), "{script}");
        assert_eq!(std::fs::metadata(&seg).unwrap().uid(), 65534);
        let mut d = rig.spawn("stictiond", &["run", "--config", cfg_s]);
        assert_eq!(
            d.wait_exit(Duration::from_secs(10)),
            Some(1),
            "{what}: {}",
            d.stderr()
        );
        let err = d.stderr();
        assert!(err.contains(seg_s), "{what}: names the file: {err}");
        assert!(err.contains("nobody"), "{what}: names the owner: {err}");
        let (code, _, err) = run_bounded(
            stictiond(&["status", "--timeout", "2", "--config", cfg_s]),
            Duration::from_secs(6),
            "status --timeout 2",
        );
        assert_eq!(code, Some(1), "{what}: {err}");
        assert!(err.contains(seg_s), "{what}: status names the file: {err}");
    }
}

#[test]
fn a_root_path_that_is_a_file_is_a_config_error_naming_the_key() {
    let rig = Rig::new("rootfile");
    let file = rig.path("not-a-dir");
    std::fs::write(&file, "x").unwrap();
    for root in [file.clone(), file.join("below")] {
        let text = format!(
            "[ipc]\nnamespace = \"{}\"\nprefix = \"{}\"\nroot_path = {:?}\n\n{}",
            rig.namespace,
            rig.prefix,
            root.to_str().unwrap(),
            one_loop(SINUS)
        );
        let cfg = rig.path("r.toml");
        std::fs::write(&cfg, text).unwrap();
        let cfg_s = cfg.to_str().unwrap();
        for args in [vec!["check-config", cfg_s], vec!["run", "--config", cfg_s]] {
            let (code, _, err) =
                run_bounded(stictiond(&args), Duration::from_secs(10), "bad root_path");
            assert_eq!(code, Some(78), "{args:?} {root:?}: {err}");
            assert!(err.contains("ipc.root_path"), "{args:?}: {err}");
            assert!(err.contains("not a directory"), "{args:?}: {err}");
        }
    }
}

fn mkfifo(p: &Path) {
    let c = std::ffi::CString::new(p.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
}

#[test]
fn a_fifo_or_an_oversized_file_as_config_is_refused_at_once() {
    let rig = Rig::new("fifo");
    let fifo = rig.path("fifo.toml");
    mkfifo(&fifo);
    let (code, _, err) = run_bounded(
        stictiond(&["check-config", fifo.to_str().unwrap()]),
        Duration::from_secs(10),
        "check-config FIFO",
    );
    assert_eq!(code, Some(78), "{err}");
    assert!(err.contains("FIFO"), "{err}");
    let big = rig.path("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(stictiond::config::MAX_CONFIG_BYTES + 1)
        .unwrap();
    let (code, _, err) = run_bounded(
        stictiond(&["check-config", big.to_str().unwrap()]),
        Duration::from_secs(10),
        "check-config oversized",
    );
    assert_eq!(code, Some(78), "{err}");
    assert!(err.contains("more than"), "{err}");

    // SIGHUP with the config replaced by a FIFO: rejected, and SIGTERM still stops the daemon.
    let cfg = daemon_cfg(&rig);
    let mut d = rig.start_daemon(&cfg);
    std::fs::remove_file(&cfg).unwrap();
    mkfifo(&cfg);
    d.signal(libc::SIGHUP);
    let until = Instant::now() + Duration::from_secs(5);
    while !d.stderr().contains("rejected") && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    d.signal(libc::SIGTERM);
    assert_eq!(
        d.wait_exit(Duration::from_secs(5)),
        Some(0),
        "{}",
        d.stderr()
    );
    let err = d.stderr();
    assert!(
        err.lines()
            .any(|l| l.contains("configuration rejected") && l.contains("FIFO")),
        "{err}"
    );
}

#[test]
fn status_timeout_must_be_a_finite_positive_number() {
    for bad in ["nan", "NaN", "inf", "-1", "0", "1e9", "abc", ""] {
        let arg = format!("--timeout={bad}");
        let (code, _, err) = run_bounded(
            stictiond(&["status", "--namespace", "nope", &arg]),
            Duration::from_secs(10),
            "status --timeout",
        );
        assert_eq!(code, Some(2), "--timeout {bad:?}: {err}");
        assert!(err.contains("--timeout"), "{bad:?}: {err}");
    }
}

/// Whether process `pid` has installed a handler for SIGTERM (its SigCgt mask in /proc).
fn catches_sigterm(pid: i32) -> bool {
    let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return false;
    };
    text.lines()
        .find_map(|l| l.strip_prefix("SigCgt:"))
        .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
        .is_some_and(|mask| mask & (1 << (libc::SIGTERM - 1)) != 0)
}

#[test]
fn sigterm_during_start_up_is_a_clean_stop() {
    let rig = Rig::new("early");
    let cfg = daemon_cfg(&rig);
    for delay_ms in [0u64, 5, 10, 15, 20] {
        let mut d = rig.spawn("stictiond", &["run", "--config", cfg.to_str().unwrap()]);
        let until = Instant::now() + Duration::from_secs(10);
        while !catches_sigterm(d.pid()) {
            assert!(d.is_running() && Instant::now() < until, "{}", d.stderr());
            std::thread::sleep(Duration::from_micros(200));
        }
        std::thread::sleep(Duration::from_millis(delay_ms));
        d.signal(libc::SIGTERM);
        let code = d.wait_exit(Duration::from_secs(10));
        let err = d.stderr();
        assert_eq!(code, Some(0), "SIGTERM {delay_ms} ms into start-up: {err}");
        assert!(!err.contains("within 30 s"), "{err}");
        assert!(!err.contains("ERROR"), "{err}");
    }
}

#[test]
fn sixteen_parallel_status_calls_all_get_an_answer() {
    let rig = Rig::new("par");
    let cfg = daemon_cfg(&rig);
    let mut d = rig.start_daemon(&cfg);
    let cfg_s = cfg.to_str().unwrap();
    let children: Vec<_> = (0..16)
        .map(|_| {
            stictiond(&["status", "--json", "--timeout", "20", "--config", cfg_s])
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut failures = Vec::new();
    for c in children {
        let out = c.wait_with_output().unwrap();
        let ok = out.status.success()
            && serde_json::from_slice::<serde_json::Value>(&out.stdout)
                .is_ok_and(|v| v["pid"].as_i64() == Some(d.pid() as i64));
        if !ok {
            failures.push(String::from_utf8_lossy(&out.stderr).into_owned());
        }
    }
    assert!(
        failures.is_empty(),
        "{} of 16 failed: {failures:#?}",
        failures.len()
    );
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(5)), Some(0));
}

#[test]
fn status_and_ctl_by_another_user_say_whose_daemon_it_is() {
    if let Some(why) = nobody_unavailable() {
        eprintln!("SKIPPED: {why}");
        return;
    }
    let rig = Rig::new("other");
    let cfg = daemon_cfg(&rig);
    let mut d = rig.start_daemon(&cfg);
    let target = [
        "--namespace",
        rig.namespace.as_str(),
        "--prefix",
        rig.prefix.as_str(),
        "--timeout",
        "2",
    ];
    let s = bin("stictiond");
    let status: Vec<&str> = [s, "status"].into_iter().chain(target).collect();
    let ctl: Vec<&str> = [s, "ctl", "--loop", "1", "--disable"]
        .into_iter()
        .chain(target)
        .collect();
    for args in [status, ctl] {
        let c = as_nobody(&args, None).unwrap();
        let (code, _, err) = run_bounded(c, Duration::from_secs(10), "as nobody");
        assert_eq!(code, Some(1), "{args:?}: {err}");
        assert!(
            err.contains("user root (uid 0)"),
            "names the daemon's user: {err}"
        );
        assert!(
            err.contains("must run as the user the daemon runs as"),
            "{err}"
        );
    }
    // The daemon was not touched.
    assert_eq!(loop0(&rig.status(&cfg).unwrap())["enabled"], true);
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(5)), Some(0));
}

#[test]
fn status_shows_the_tick_period_of_a_reloaded_config() {
    let rig = Rig::new("period");
    let cfg = daemon_cfg(&rig);
    let mut d = rig.start_daemon(&cfg);
    assert_eq!(rig.status(&cfg).unwrap()["tick_period_ms"], 10.0);
    rig.daemon_config(
        "d.toml",
        "tick_period_ms = 20\nstale_ticks = 5\nsummary_interval_s = 0",
        &one_loop(SINUS),
    );
    d.signal(libc::SIGHUP);
    rig.wait_status(&cfg, Duration::from_secs(5), "tick_period_ms 20", |s| {
        s["tick_period_ms"] == 20.0
    });
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(5)), Some(0));
}
