//! A log pipe that breaks or fills up neither kills the daemon nor stops its tick: stderr is a pipe
//! whose read end is closed (every write fails with EPIPE), or a full pipe nobody reads (every write
//! blocks). The daemon keeps answering OP samples with commands, counts the log lines it had to
//! drop, says so once stderr takes lines again, and stops cleanly with exit 0.
//!
//! A plant written in the test publishes OP samples (NaN ones make the tick thread log a warning
//! each, with `event_log_interval_s = 0`) and reads the commands that answer them.

use crate::common::*;
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::path::Path;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use stictiond::ipc::Command;
use stictiond::loop_core::Quality;

/// Event trigger (every OP sample is answered at once) and every loop event logged.
const EVERY_EVENT_LOGGED: &str = "tick_period_ms = 1000\ntrigger = \"event\"\nstale_ticks = 100\n\
                                  summary_interval_s = 0\nevent_log_interval_s = 0";

/// More warnings than the daemon's log queue holds ([`stictiond::logging::QUEUE_LINES`]).
const MANY: u64 = stictiond::logging::QUEUE_LINES as u64 + 100;

/// Publishes OP samples for loop 1 and reads the daemon's answers.
/// Loop 1 of a test plant, numbering its samples.
struct Plant {
    raw: RawPlant,
    seq: u64,
}

impl Plant {
    fn new(rig: &Rig) -> Plant {
        Plant {
            raw: RawPlant::new(rig, 1),
            seq: 0,
        }
    }

    /// Publishes the next sample with `op`; the command answering it, or None if none came
    /// within 5 s.
    fn exchange(&mut self, op: f64) -> Option<Command> {
        self.seq += 1;
        self.raw.exchange(1, self.seq, op)
    }

    /// `n` NaN samples, each answered with bad input (and a warning in the daemon's log), then
    /// a good one answered with a good command.
    fn nan_then_good(&mut self, n: u64, daemon: &mut Proc) {
        // A loop that never had a usable OP gets no command at all (issue 12 item 3): a good OP first.
        if self.seq == 0 {
            let c = self.exchange(50.0);
            assert!(
                c.is_some_and(|c| c.quality == Quality::Good as u8),
                "first good OP: no good answer {c:?} (daemon running: {})",
                daemon.is_running()
            );
        }
        for _ in 0..n {
            let c = self.exchange(f64::NAN);
            assert!(
                c.is_some_and(|c| c.quality == Quality::BadInput as u8 && c.fk == 0.0),
                "NaN OP at seq {}: no bad-input answer {c:?} (daemon running: {})",
                self.seq,
                daemon.is_running()
            );
        }
        let c = self.exchange(50.0);
        assert!(
            c.is_some_and(|c| c.quality == Quality::Good as u8),
            "good OP at seq {}: no good answer {c:?} (daemon running: {})",
            self.seq,
            daemon.is_running()
        );
    }
}

/// Starts `stictiond run` with `stderr` as its stderr and waits (at most 20 s) until it answers
/// `status`.
fn start_daemon_with_stderr(rig: &Rig, config: &Path, stderr: std::io::PipeWriter) -> Proc {
    let child = std::process::Command::new(bin("stictiond"))
        .args(["run", "--config", config.to_str().unwrap()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("RUST_LOG")
        .spawn()
        .unwrap();
    let mut p = Proc {
        child: Some(child),
        // Its stderr is the test's pipe: nothing in a file.
        stderr_path: rig.path("no-stderr-file"),
    };
    let until = Instant::now() + Duration::from_secs(20);
    while rig.status(config).is_none() {
        assert!(p.is_running(), "daemon exited during start-up");
        assert!(
            Instant::now() < until,
            "daemon did not answer status within 20 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    p
}

/// A pipe whose buffer is already full: a blocking write to it waits until someone reads.
fn full_pipe() -> (std::io::PipeReader, std::io::PipeWriter) {
    let (reader, mut writer) = std::io::pipe().unwrap();
    let fd = writer.as_raw_fd();
    // SAFETY: fcntl(2) on a descriptor we own.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    assert!(flags >= 0);
    // SAFETY: as above. O_NONBLOCK only while filling: the daemon gets a blocking pipe.
    assert_eq!(
        unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) },
        0
    );
    let mut filled = 0usize;
    for chunk in [4096usize, 1] {
        let bytes = vec![b'#'; chunk];
        loop {
            match writer.write(&bytes) {
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => panic!("filling the pipe: {e}"),
            }
            assert!(filled <= 16 << 20, "the pipe never filled");
        }
    }
    // SAFETY: as above.
    assert_eq!(unsafe { libc::fcntl(fd, libc::F_SETFL, flags) }, 0);
    assert!(filled >= 4096, "{filled} bytes");
    (reader, writer)
}

fn dropped(rig: &Rig, config: &Path) -> u64 {
    let s = rig.status(config).expect("status answers");
    s["log_lines_dropped"]
        .as_u64()
        .unwrap_or_else(|| panic!("no log_lines_dropped in status: {s:#}"))
}

#[test]
fn a_closed_log_pipe_neither_kills_the_daemon_nor_stops_its_commands() {
    let rig = Rig::new("logcl");
    let cfg = rig.daemon_config("d.toml", EVERY_EVENT_LOGGED, &one_loop(SINUS));
    let (reader, writer) = std::io::pipe().unwrap();
    let mut daemon = start_daemon_with_stderr(&rig, &cfg, writer);
    let mut plant = Plant::new(&rig);
    plant.nan_then_good(0, &mut daemon);

    // Nobody can read stderr any more: every write fails (EPIPE; SIGPIPE is ignored).
    drop(reader);
    for _ in 0..10 {
        plant.nan_then_good(2, &mut daemon);
    }
    assert!(daemon.is_running());

    // The 20 warnings could not be written: counted, in JSON and the table.
    let n = dropped(&rig, &cfg);
    assert!(n >= 20, "{n} log lines dropped");
    let table = run(
        bin("stictiond"),
        &["status", "--config", cfg.to_str().unwrap()],
    );
    let table = String::from_utf8_lossy(&table.stdout);
    assert!(
        table
            .lines()
            .next()
            .unwrap_or("")
            .contains("log lines dropped"),
        "{table}"
    );

    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(10)), Some(0));
}

#[test]
fn a_full_log_pipe_blocks_neither_the_tick_nor_the_stop() {
    let rig = Rig::new("logfull");
    let cfg = rig.daemon_config("d.toml", EVERY_EVENT_LOGGED, &one_loop(SINUS));
    let (reader, writer) = full_pipe();
    let mut daemon = start_daemon_with_stderr(&rig, &cfg, writer);
    let mut plant = Plant::new(&rig);
    // More warnings than the queue holds: the tick answers every sample all the same.
    plant.nan_then_good(MANY, &mut daemon);
    let n = dropped(&rig, &cfg);
    assert!(n > 0, "{MANY} warnings into a blocked stderr, none dropped");
    // SIGTERM while stderr is still blocked: the final bypass and a clean exit, in bounded time.
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(10)), Some(0));
    drop(reader);
}

#[test]
fn dropped_log_lines_are_reported_once_the_pipe_drains_and_a_clean_stop_keeps_its_last_lines() {
    let rig = Rig::new("logdrain");
    let cfg = rig.daemon_config("d.toml", EVERY_EVENT_LOGGED, &one_loop(SINUS));
    let (mut reader, writer) = full_pipe();
    let mut daemon = start_daemon_with_stderr(&rig, &cfg, writer);
    let mut plant = Plant::new(&rig);
    plant.nan_then_good(MANY, &mut daemon);
    let n = dropped(&rig, &cfg);
    assert!(n > 0, "{MANY} warnings into a blocked stderr, none dropped");

    // Someone reads stderr again.
    let text = Arc::new(Mutex::new(Vec::new()));
    let drain = {
        let text = Arc::clone(&text);
        std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            while let Ok(k) = reader.read(&mut buf) {
                if k == 0 {
                    break;
                }
                text.lock().unwrap().extend_from_slice(&buf[..k]);
            }
        })
    };
    let log = || String::from_utf8_lossy(&text.lock().unwrap()).into_owned();
    // Every lost line is reported (`N log lines dropped`, one line a second at most).
    let reported = || -> u64 {
        log()
            .lines()
            .filter(|l| l.contains(" WARN ") && l.contains(" log lines dropped"))
            .filter_map(|l| {
                l.split(" log lines dropped")
                    .next()
                    .and_then(|s| s.split_whitespace().last())
                    .and_then(|s| s.parse::<u64>().ok())
            })
            .sum()
    };
    let until = Instant::now() + Duration::from_secs(10);
    while reported() < n {
        assert!(
            Instant::now() < until,
            "{} of {n} dropped lines reported within 10 s of the pipe draining:\n{}",
            reported(),
            log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // The daemon kept its first lines (they were queued before the queue filled).
    assert!(log().contains("stictiond starting"), "{}", log());

    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(10)), Some(0));
    drain.join().unwrap();
    let log = log();
    let last = log.lines().last().unwrap_or("");
    assert!(
        last.contains("stopped"),
        "the last line of a clean stop is written: {last}"
    );
}
