//! Integration tests of the daemon and the HIL plant as real processes over iceoryx2.

use crate::common::*;
use std::time::{Duration, Instant};
use stictiond::ipc::Command;
use stictiond::loop_core::Quality;

/// Tests whose outcome depends on two free-running 10 ms clocks keeping time take this lock, so they
/// do not run beside each other on a 2-core machine (the other tests in this file are short).
static TIMING: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn timing_lock() -> std::sync::MutexGuard<'static, ()> {
    TIMING.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn lockstep_hil_equals_offline_simulation_bit_for_bit() {
    let rig = Rig::new("lock");
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 1000\ntrigger = \"event\"\nstale_ticks = 3",
        &paper_loops(186),
    );
    let _daemon = rig.start_daemon(&dcfg);
    let pcfg = rig.plant_config(
        "p.toml",
        "paper.toml",
        "mode = \"lockstep\"\nloops = 4\nlockstep_timeout_ms = 10000",
        &[],
    );
    let csv = rig.path("hil.csv");
    let out = run(
        bin("plantsim"),
        &[
            "run",
            "--config",
            pcfg.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "plantsim run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let paper: toml::Table =
        toml::from_str(&std::fs::read_to_string(root().join("config/paper.toml")).unwrap())
            .unwrap();
    let cases = paper["paper"]["case"].as_array().unwrap();
    for (i, case) in cases.iter().enumerate() {
        let mut doc = paper.clone();
        doc.remove("paper");
        doc.insert("compensator".into(), case["compensator"].clone());
        let sim_cfg = rig.path(&format!("sim{i}.toml"));
        std::fs::write(&sim_cfg, toml::to_string(&doc).unwrap()).unwrap();
        let sim_csv = rig.path(&format!("sim{i}.csv"));
        let out = run(
            bin("plantsim"),
            &[
                "simulate",
                "--config",
                sim_cfg.to_str().unwrap(),
                "--csv",
                sim_csv.to_str().unwrap(),
            ],
        );
        assert!(out.status.success());
        let hil = std::fs::read(rig.path(&format!("hil-{}.csv", i + 1))).unwrap();
        let sim = std::fs::read(&sim_csv).unwrap();
        assert_eq!(
            hil.len(),
            sim.len(),
            "case {}: CSV sizes differ",
            case["label"]
        );
        assert!(
            hil == sim,
            "case {}: lock-step HIL CSV differs from plantsim simulate",
            case["label"]
        );
        assert!(
            read_csv(&sim_csv)
                .iter()
                .filter(|r| r[col::FK] != 0.0)
                .count()
                > 100
                || i == 0,
            "case {i} never compensated"
        );
    }
}

#[test]
fn free_running_compensation_reduces_pv_amplitude() {
    let _serial = timing_lock();
    let rig = Rig::new("free");
    // Daemon and plant at the same period, each on its own clock: which OP a tick answers, and
    // whether the command reaches the plant's next sample, depends on the phase between the two
    // clocks (set by the start times) and the wake-up jitter unless the tick locks its phase to the
    // OP batches (daemon.phase_lock). Without the lock the fast dither lost half its effect in some
    // runs (PV 4.8-5.5 against 2.58).
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0",
        &paper_loops(186),
    );
    let _daemon = rig.start_daemon(&dcfg);
    let pcfg = rig.plant_config(
        "p.toml",
        "paper.toml",
        "mode = \"free_running\"\ntick_ms = 10\nloops = 4",
        &[],
    );
    let csv = rig.path("free.csv");
    let out = run(
        bin("plantsim"),
        &[
            "run",
            "--config",
            pcfg.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
            "--samples",
            "900",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let amp = |id: u32| {
        amplitude(
            &read_csv(&rig.path(&format!("free-{id}.csv"))),
            col::PV,
            400,
        )
    };
    let (none, knocker, sin_slow, sin_fast) = (amp(1), amp(2), amp(3), amp(4));
    eprintln!("free-running PV amplitudes: none {none:.3}, knocker {knocker:.3}, sinusoid 2pi/T {sin_slow:.3}, 8*2pi/T {sin_fast:.3}");
    assert!(
        none > 6.0,
        "uncompensated loop must keep its limit cycle, PV amplitude {none}"
    );
    assert!(
        knocker < 0.9 * none,
        "knocker must reduce PV amplitude: {knocker} vs {none}"
    );
    assert!(
        sin_fast < 0.6 * none,
        "sinusoid at 8*2pi/T must reduce PV amplitude: {sin_fast} vs {none}"
    );
    // Every command in time for the plant's next sample gives the lock-step (offline) amplitude;
    // commands a sample late now and then (the phase-dependent failure) gave 4.8-5.5.
    let lockstep = offline_pv_amplitude(&rig, 3, 900, 400);
    eprintln!("offline (lock-step) PV amplitude of 8*2pi/T: {lockstep:.3}");
    assert!(
        sin_fast < 1.15 * lockstep,
        "free-running at equal periods must give the lock-step amplitude of the fast dither: {sin_fast} vs {lockstep}"
    );
    assert!(
        sin_slow > none,
        "sinusoid at 2pi/T (phase crossover) amplifies: {sin_slow} vs {none}"
    );
}

/// PV amplitude (rows `from..samples`) of `plantsim simulate` of config/paper.toml with the
/// compensator of paper case `case`: what lock-step HIL gives bit for bit.
fn offline_pv_amplitude(rig: &Rig, case: usize, samples: u64, from: usize) -> f64 {
    let mut doc: toml::Table =
        toml::from_str(&std::fs::read_to_string(root().join("config/paper.toml")).unwrap())
            .unwrap();
    let method = doc["paper"]["case"][case]["compensator"].clone();
    doc.remove("paper");
    doc.insert("compensator".into(), method);
    doc["run"]
        .as_table_mut()
        .unwrap()
        .insert("samples".into(), (samples as i64).into());
    doc["metrics"]
        .as_table_mut()
        .unwrap()
        .insert("window_end".into(), (samples as i64).into());
    let cfg = rig.path(&format!("offline{case}.toml"));
    std::fs::write(&cfg, toml::to_string(&doc).unwrap()).unwrap();
    let csv = rig.path(&format!("offline{case}.csv"));
    let out = run(
        bin("plantsim"),
        &[
            "simulate",
            "--config",
            cfg.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    amplitude(&read_csv(&csv), col::PV, from)
}

#[test]
fn plant_kill9_goes_stale_and_a_restarted_plant_resumes() {
    let _serial = timing_lock();
    let rig = Rig::new("pk");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let daemon = rig.start_daemon(&dcfg);
    let pcfg = rig.plant_config(
        "p.toml",
        "plantsim.toml",
        "mode = \"free_running\"\ntick_ms = 10",
        &[],
    );
    let mut plant = rig.spawn(
        "plantsim",
        &["run", "--config", pcfg.to_str().unwrap(), "--samples", "0"],
    );
    rig.wait_status(&dcfg, Duration::from_secs(10), "compensating", |s| {
        loop0(s)["quality"] == "good" && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > 20
    });
    let stale_before = loop0(&rig.status(&dcfg).unwrap())["stale_events"]
        .as_u64()
        .unwrap();
    plant.kill9();
    let s = rig.expect_stale(
        &dcfg,
        "stale after plant kill",
        Instant::now(),
        stale_before,
    );
    let samples_before = loop0(&s)["counters"]["samples"].as_u64().unwrap();

    // A new plant process, no manual cleanup: its seq restarts at 0.
    let _plant2 = rig.spawn(
        "plantsim",
        &["run", "--config", pcfg.to_str().unwrap(), "--samples", "0"],
    );
    let s = rig.wait_status(&dcfg, Duration::from_secs(10), "compensating again", |s| {
        loop0(s)["quality"] == "good"
            && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > samples_before + 20
    });
    assert_eq!(
        loop0(&s)["counters"]["seq_backwards"],
        1,
        "the restart is seen as seq going backwards once"
    );
    drop(daemon);
}

#[test]
fn daemon_kill9_falls_back_to_op_and_restarts_20_times_without_cleanup() {
    let _serial = timing_lock();
    let rig = Rig::new("dk");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    let pcfg = rig.plant_config(
        "p.toml",
        "plantsim.toml",
        "mode = \"free_running\"\ntick_ms = 10\ncommand_max_age = 3",
        &[],
    );
    let csv = rig.path("dk.csv");
    let mut plant = rig.spawn(
        "plantsim",
        &[
            "run",
            "--config",
            pcfg.to_str().unwrap(),
            "--samples",
            "0",
            "--csv",
            csv.to_str().unwrap(),
        ],
    );
    let mut kill_seqs = Vec::new();
    for round in 0..20 {
        let mut daemon = rig.start_daemon(&dcfg);
        let s = rig.wait_status(&dcfg, Duration::from_secs(10), "daemon compensating", |s| {
            loop0(s)["quality"] == "good"
                && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > 15
        });
        kill_seqs.push(loop0(&s)["last_seq"].as_u64().unwrap());
        daemon.kill9();
        assert!(
            !daemon.stderr().contains("ERROR"),
            "round {round}: {}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(150));
    }
    let _last = rig.start_daemon(&dcfg);
    std::thread::sleep(Duration::from_millis(500));
    plant.signal(libc::SIGINT);
    assert_eq!(
        plant.wait_exit(Duration::from_secs(10)),
        Some(0),
        "plantsim must stop cleanly on Ctrl-C"
    );

    let rows = read_csv(&csv);
    let compensated: Vec<bool> = rows.iter().map(|r| r[col::FK] != 0.0).collect();
    // Every uncompensated sample passes OP straight through.
    for r in rows.iter().filter(|r| r[col::FK] == 0.0) {
        assert_eq!(
            r[col::U],
            r[col::OP],
            "k={}: without compensation the valve must get OP",
            r[col::K]
        );
    }
    for (i, &seq) in kill_seqs.iter().enumerate() {
        let seq = seq as usize;
        // The daemon answered up to about `seq` when it was killed; within command_max_age (3) samples
        // plus the time between the status call and the kill, the valve is on OP.
        let window = &compensated[seq..(seq + 40).min(compensated.len())];
        let fallback = window.iter().position(|&c| !c);
        assert!(
            fallback.is_some(),
            "kill {i} at seq {seq}: valve never fell back to OP"
        );
        // After the fallback, the restarted daemon compensates again.
        let resumed = compensated[seq + fallback.unwrap()..].iter().any(|&c| c);
        assert!(resumed, "kill {i}: compensation never resumed");
    }
    // A stretch without commands is at least command_max_age long only when a daemon was dead:
    // count stretches of 4+ uncompensated samples after the first compensation.
    let first = compensated.iter().position(|&c| c).unwrap();
    let mut stretches = 0;
    let mut run_len = 0;
    for &c in &compensated[first..] {
        if c {
            if run_len >= 4 {
                stretches += 1;
            }
            run_len = 0;
        } else {
            run_len += 1;
        }
    }
    assert!(
        stretches >= 20,
        "expected a fallback stretch per daemon kill, found {stretches}"
    );
}

/// A plant written in the test: publishes hand-made OP samples and reads the daemon's answers.
/// Publishes one sample of loop 1 and returns the command answering it.
fn exchange(plant: &mut RawPlant, seq: u64, op: f64) -> Command {
    plant
        .exchange(1, seq, op)
        .unwrap_or_else(|| panic!("no answer to seq {seq} op {op}"))
}

#[test]
fn bad_op_samples_are_counted_and_the_command_stays_safe() {
    let rig = Rig::new("bad");
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 1000\ntrigger = \"event\"\nstale_ticks = 100",
        &one_loop(SINUS),
    );
    let mut daemon = rig.start_daemon(&dcfg);
    let mut plant = RawPlant::new(&rig, 1);
    let good = Quality::Good as u8;
    let bad = Quality::BadInput as u8;
    let c = exchange(&mut plant, 0, 50.0);
    assert_eq!(c.quality, good);
    for (seq, op) in [
        (1, f64::NAN),
        (2, f64::INFINITY),
        (3, f64::NEG_INFINITY),
        (4, 150.0),
        (5, -10.0),
    ] {
        let c = exchange(&mut plant, seq, op);
        assert_eq!(c.quality, bad, "seq {seq} op {op}");
        assert_eq!(c.fk, 0.0);
        assert!(
            c.u.is_finite() && (0.0..=100.0).contains(&c.u),
            "seq {seq}: unsafe command {}",
            c.u
        );
    }
    let c = exchange(&mut plant, 6, 51.0);
    assert_eq!(c.quality, good);
    assert!(c.fk != 0.0, "compensation resumes on a good sample");
    // The same seq again is not a new sample.
    let ts = plant.publish(1, 6, 51.0);
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        plant.drain_all().iter().all(|c| c.op_timestamp_ns != ts),
        "a repeated seq must not be answered as new"
    );
    // Backwards.
    let c = exchange(&mut plant, 3, 52.0);
    assert_eq!((c.quality, c.fk), (bad, 0.0));
    assert_eq!(exchange(&mut plant, 4, 52.5).quality, good);

    let s = rig.status(&dcfg).unwrap();
    let counters = &loop0(&s)["counters"];
    assert_eq!(counters["non_finite"], 3);
    assert_eq!(counters["out_of_range"], 2);
    assert_eq!(counters["seq_backwards"], 1);
    assert_eq!(loop0(&s)["repeats"], 1);
    assert!(daemon.is_running());
    assert!(
        daemon.stderr().contains("NaN/Inf or out of range"),
        "bad input is logged:\n{}",
        daemon.stderr()
    );
}

#[test]
fn sighup_applies_a_valid_config_and_keeps_the_old_one_on_an_invalid_one() {
    let rig = Rig::new("hup");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let mut daemon = rig.start_daemon(&dcfg);
    assert_eq!(loop0(&rig.status(&dcfg).unwrap())["method"], "knocker");
    rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    daemon.signal(libc::SIGHUP);
    rig.wait_status(
        &dcfg,
        Duration::from_secs(5),
        "method sinusoid after reload",
        |s| loop0(s)["method"] == "sinusoid",
    );

    // Keep a valid copy for status queries (status reads namespace and prefix from --config).
    let query = rig.daemon_config("q.toml", TICK_10MS, &one_loop(SINUS));
    rig.daemon_config(
        "d.toml",
        "tick_period_ms = 10\nstale_ticks = 0",
        &one_loop(KNOCKER),
    );
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        daemon.is_running(),
        "an invalid reload must not stop the daemon"
    );
    assert_eq!(
        loop0(&rig.status(&query).unwrap())["method"],
        "sinusoid",
        "the old config stays"
    );
    let err = daemon.stderr();
    assert!(
        err.contains("rejected") && err.contains("daemon.stale_ticks"),
        "reload error must name the key:\n{err}"
    );
}

#[test]
fn sighup_with_a_setting_over_its_limit_is_refused_and_the_old_config_kept() {
    let rig = Rig::new("huplim");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let query = rig.daemon_config("q.toml", TICK_10MS, &one_loop(KNOCKER));
    let mut daemon = rig.start_daemon(&dcfg);
    // A fail-safe configured away (about 1.4 years at 10 ms), with another compensator.
    rig.daemon_config(
        "d.toml",
        "tick_period_ms = 10\nstale_ticks = 4294967295",
        &one_loop(SINUS),
    );
    daemon.signal(libc::SIGHUP);
    let until = Instant::now() + Duration::from_secs(5);
    while !daemon.stderr().contains("daemon.stale_ticks") && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        daemon.is_running(),
        "a refused reload must not stop the daemon"
    );
    let err = daemon.stderr();
    assert!(
        err.contains("rejected")
            && err.contains("daemon.stale_ticks")
            && err.contains("between 1 and 1000000 ticks"),
        "the reload is refused naming the key and the limit:\n{err}"
    );
    let s = rig.status(&query).unwrap();
    assert_eq!(loop0(&s)["method"], "knocker", "the old config stays");
    assert_eq!(s["engine"]["reloads"], 0);
}

#[test]
fn sigterm_publishes_a_final_bypass_command_and_exits_zero() {
    let rig = Rig::new("term");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    let mut daemon = rig.start_daemon(&dcfg);
    let mut plant = RawPlant::new(&rig, 1);
    for seq in 0..5 {
        assert_eq!(
            exchange(&mut plant, seq, 50.0 + seq as f64).quality,
            Quality::Good as u8
        );
    }
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)), Some(0));
    let cmds = plant.drain_all();
    let last = cmds.last().expect("commands after SIGTERM");
    assert_eq!(last.quality, Quality::Bypass as u8);
    assert_eq!(
        (last.fk, last.u, last.seq),
        (0.0, 54.0, 4),
        "bypass passes the last OP through"
    );
}

#[test]
fn ctl_switches_compensation_and_method_at_run_time() {
    let rig = Rig::new("ctl");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let _daemon = rig.start_daemon(&dcfg);
    let c = dcfg.to_str().unwrap();
    let out = run(
        bin("stictiond"),
        &["ctl", "--config", c, "--loop", "1", "--disable"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(loop0(&rig.status(&dcfg).unwrap())["enabled"], false);
    let out = run(
        bin("stictiond"),
        &[
            "ctl",
            "--config",
            c,
            "--loop",
            "1",
            "--enable",
            "--compensator",
            "method = \"sinusoid\", amplitude = 1.5, omega = 0.5",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = rig.status(&dcfg).unwrap();
    assert_eq!(
        (loop0(&s)["enabled"].clone(), loop0(&s)["method"].clone()),
        (true.into(), "sinusoid".into())
    );
    let out = run(
        bin("stictiond"),
        &["ctl", "--config", c, "--loop", "9", "--disable"],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no loop with id 9"));
    let out = run(
        bin("stictiond"),
        &[
            "ctl",
            "--config",
            c,
            "--loop",
            "1",
            "--compensator",
            "method = \"knocker\", amplitude = 1.0, pulse_width = 9, pulse_interval = 5",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("pulse_width"));
}

#[test]
fn status_without_a_daemon_says_so() {
    let rig = Rig::new("none");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let out = run(
        bin("stictiond"),
        &[
            "status",
            "--config",
            dcfg.to_str().unwrap(),
            "--timeout",
            "0.5",
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no answer from a daemon"));
}

#[test]
fn run_with_a_broken_config_exits_78_naming_the_key() {
    let rig = Rig::new("cfg");
    for (daemon_section, key) in [
        ("tick_period_ms = 10\nstale_ticks = 0", "daemon.stale_ticks"),
        ("tick_period_ms = -5", "daemon.tick_period_ms"),
        ("tick_perod_ms = 10", "tick_perod_ms"),
    ] {
        let dcfg = rig.daemon_config("bad.toml", daemon_section, &one_loop(KNOCKER));
        let out = run(
            bin("stictiond"),
            &["run", "--config", dcfg.to_str().unwrap()],
        );
        assert_eq!(out.status.code(), Some(78), "{daemon_section}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains(key), "{err} must name {key}");
    }
}

/// The effective PM QoS CPU latency (µs), if this process may read it (root).
fn effective_cpu_dma_latency() -> Option<i32> {
    let b = std::fs::read("/dev/cpu_dma_latency").ok()?;
    Some(i32::from_ne_bytes(b.get(..4)?.try_into().ok()?))
}

#[test]
fn cpu_dma_latency_request_is_held_while_running_and_released_at_stop() {
    let rig = Rig::new("qos");
    let loops = format!(
        "[realtime]\ncpu_dma_latency_us = 0\n\n{}",
        one_loop(KNOCKER)
    );
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &loops);
    let writable = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .is_ok();
    let before = effective_cpu_dma_latency();
    let mut daemon = rig.start_daemon(&dcfg);
    let s = rig.wait_status(&dcfg, Duration::from_secs(5), "ticking", |s| {
        s["tick"]["ticks"].as_u64().unwrap_or(0) > 5
    });
    let line = s["realtime"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|l| l.as_str())
        .find(|l| l.starts_with("/dev/cpu_dma_latency = 0 µs"))
        .unwrap_or_else(|| panic!("no PM QoS line in {}", s["realtime"]))
        .to_string();
    if writable {
        assert!(line.ends_with(": applied"), "{line}");
        if let Some(v) = effective_cpu_dma_latency() {
            assert_eq!(v, 0, "the request is in force while the daemon runs");
        }
    } else {
        assert!(line.contains(": refused ("), "{line}");
    }
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)), Some(0));
    if let (true, Some(b), Some(after)) = (writable, before, effective_cpu_dma_latency()) {
        if b != 0 {
            assert_eq!(after, b, "the request ends with the daemon");
        }
    }
}

/// The README's main job: `plantsim demo` finds the daemon beside itself, runs both processes over
/// iceoryx2 and prints the comparison; the knocker and the fast dither reduce the PV limit cycle.
#[test]
fn plantsim_demo_runs_the_daemon_beside_it_and_prints_the_comparison() {
    let _serial = timing_lock();
    let rig = Rig::new("demo");
    let out_dir = rig.path("demo");
    let out = run(
        bin("plantsim"),
        &["demo", "--out", out_dir.to_str().unwrap()],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "plantsim demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The first number after a case's label is its HIL PV amplitude.
    let pv_amp = |label: &str| -> f64 {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(label) && l[label.len()..].starts_with(' '))
            .unwrap_or_else(|| panic!("no row for {label}:\n{stdout}"));
        line[label.len()..]
            .split_whitespace()
            .next()
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("no PV amplitude in {line:?}"))
    };
    let none = pv_amp("none");
    assert!(none > 6.0, "uncompensated limit cycle kept: {none}");
    assert!(pv_amp("knocker") < 0.9 * none, "{stdout}");
    assert!(pv_amp("sinusoid 8*2pi/T") < 0.6 * none, "{stdout}");
    assert!(pv_amp("sinusoid 2pi/T") > none, "{stdout}");
    for id in 1..=4 {
        assert!(
            out_dir.join(format!("run-{id}.csv")).is_file(),
            "recording of loop {id} in {}",
            out_dir.display()
        );
    }
    assert!(out_dir.join("report/report.html").is_file(), "{stdout}");
}

/// A plant that stops makes every loop stale in the same tick: at the largest configuration
/// (10 000 loops) that is one summary line, not one line per loop, and the daemon still answers
/// `status` with every loop in it.
#[test]
fn many_loops_going_stale_at_once_log_a_bounded_number_of_lines() {
    let _serial = timing_lock();
    const LOOPS: usize = stictiond::config::MAX_LOOPS;
    let rig = Rig::new("many");
    let loops: String = (1..=LOOPS)
        .map(|id| format!("[[loop]]\nid = {id}\ncompensator = {KNOCKER}\n"))
        .collect();
    // No rate limit, so the loops' staleness at the end is logged as it was at the start.
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 10\nstale_ticks = 5\nsummary_interval_s = 0\nevent_log_interval_s = 0",
        &loops,
    );
    let daemon = rig.start_daemon(&dcfg);
    let pcfg = rig.plant_config(
        "p.toml",
        "paper.toml",
        &format!("mode = \"free_running\"\ntick_ms = 10\nloops = {LOOPS}"),
        &[],
    );
    let out = run(
        bin("plantsim"),
        &["run", "--config", pcfg.to_str().unwrap(), "--samples", "50"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = rig.wait_status(
        &dcfg,
        Duration::from_secs(10),
        "every loop stale after the plant stopped",
        |s| {
            let l = s["loops"].as_array().unwrap();
            l.len() == LOOPS
                && l.iter()
                    .all(|l| l["quality"] == "stale_input" && l["stale_events"].as_u64() >= Some(1))
                && l.iter().all(|l| l["last_seq"].as_u64() >= Some(40))
        },
    );
    assert_eq!(s["loops"].as_array().unwrap().len(), LOOPS);
    std::thread::sleep(Duration::from_millis(300));
    let err = daemon.stderr();
    let stale_lines: Vec<&str> = err.lines().filter(|l| l.contains("no new OP")).collect();
    assert!(
        !stale_lines.is_empty() && stale_lines.len() <= 2,
        "{} lines about stale loops (one summary at start and one at the end expected); first: {:?}",
        stale_lines.len(),
        stale_lines.first()
    );
    let last = stale_lines.last().unwrap();
    assert!(
        last.contains(&format!(
            "stale input on {LOOPS} loops: 1, 2, 3, 4, 5, 6, 7, 8, … (first 8)"
        )),
        "{last}"
    );
    let lines = err.lines().count();
    assert!(
        lines < 50,
        "{lines} log lines in all:\n{}",
        &err[..err.len().min(4000)]
    );
}
