//! The command is sacred, end to end (issue 12): real daemon processes over iceoryx2, with real
//! plants (`plantsim`) or raw ports written here. No command that is non-finite, out of span, or
//! not derived from an OP the plant sent is ever offered as a valve command.

use crate::common::*;
use std::time::{Duration, Instant};
use stictiond::ipc::{self, OpSample};
use stictiond::loop_core::Quality;

/// Raw ports on the daemon's channel: an OP publisher and a command subscriber.
fn two_loops() -> String {
    format!(
        "{}[[loop]]\nid = 2\nname = \"FIC2\"\ncompensator = {SINUS}\n",
        one_loop(SINUS)
    )
}

#[test]
fn no_command_is_offered_for_a_loop_that_never_had_an_op() {
    let rig = Rig::new("noop");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &two_loops());
    let daemon = rig.start_daemon(&dcfg);
    let mut plant = RawPlant::new(&rig, 1);
    // No plant publishes: nothing to derive a command from, for either loop.
    let (_, cmds) = plant.collect(50, |_, _| {});
    assert!(
        cmds.is_empty(),
        "commands without any OP: {:?}",
        &cmds[..cmds.len().min(3)]
    );
    // Loop 1 gets OP (its first one NaN), loop 2 never: commands for loop 1 only.
    let (batches, cmds) = plant.collect(60, |p, k| {
        p.publish(1, k, if k == 0 { f64::NAN } else { 40.0 });
    });
    assert!(batches >= 20, "the daemon publishes: {batches} batches");
    assert!(cmds
        .iter()
        .any(|c| c.loop_id == 1 && c.quality == Quality::Good as u8));
    assert!(
        cmds.iter().all(|c| c.loop_id == 1),
        "a command for loop 2, which never had an OP: {:?}",
        cmds.iter().find(|c| c.loop_id != 1)
    );
    assert!(
        cmds.iter().all(|c| c.u.is_finite() && c.u >= 30.0),
        "no command for loop 1 from before its first finite OP: {:?}",
        cmds.iter().find(|c| !c.u.is_finite() || c.u < 30.0)
    );
    let s = rig.status(&dcfg).unwrap();
    assert_eq!(s["loops"][1]["quality"], serde_json::Value::Null);
    assert!(daemon_is_fine(daemon));
}

#[test]
fn ctl_refuses_a_compensator_that_would_give_nan_or_drive_u_to_the_span_limit() {
    let rig = Rig::new("ctlnan");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    let daemon = rig.start_daemon(&dcfg);
    let pcfg = rig.plant_config(
        "p.toml",
        "plantsim.toml",
        "mode = \"free_running\"\ntick_ms = 10",
        &[],
    );
    let _plant = rig.spawn(
        "plantsim",
        &["run", "--config", pcfg.to_str().unwrap(), "--samples", "0"],
    );
    rig.wait_status(&dcfg, Duration::from_secs(10), "compensating", |s| {
        loop0(s)["quality"] == "good" && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > 10
    });
    let c = dcfg.to_str().unwrap();
    for (method, key) in [
        (
            "method = \"sinusoid\", amplitude = 1, multiplier = 1e308, period = 1.0",
            "multiplier",
        ),
        (
            "method = \"sinusoid\", amplitude = 1e300, omega = 1.0",
            "amplitude",
        ),
        ("method = \"sinusoid\", amplitude = 1, omega = 4.0", "omega"),
    ] {
        let out = run(
            bin("stictiond"),
            &["ctl", "--config", c, "--loop", "1", "--compensator", method],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{method}: applied:\n{err}");
        assert!(err.contains(key), "{method}: the error names {key}: {err}");
    }
    // Nothing changed: the loop compensates with its amplitude-2 sinusoid.
    std::thread::sleep(Duration::from_millis(200));
    let s = rig.status(&dcfg).unwrap();
    let l = loop0(&s);
    assert_eq!(l["quality"], "good", "{l:#}");
    let fk = l["last_fk"].as_f64().unwrap();
    assert!(fk.abs() <= 2.0, "f_k {fk}");
    assert_eq!(l["counters"]["bad_output"], 0);
    assert_eq!(s["engine"]["control_applied"], 0);
    assert!(daemon_is_fine(daemon));
}

fn daemon_is_fine(mut daemon: Proc) -> bool {
    daemon.is_running()
}

#[test]
fn a_config_whose_compensator_would_give_nan_or_exceed_the_span_is_refused() {
    let rig = Rig::new("cfgnan");
    for (method, key) in [
        (
            "{ method = \"sinusoid\", amplitude = 1, multiplier = 1e308, period = 1.0 }",
            "loop[0].compensator.multiplier",
        ),
        (
            "{ method = \"sinusoid\", amplitude = 1e300, omega = 1.0 }",
            "loop[0].compensator.amplitude",
        ),
        (
            "{ method = \"knocker\", amplitude = 101, pulse_width = 1, pulse_interval = 5 }",
            "loop[0].compensator.amplitude",
        ),
    ] {
        let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(method));
        for cmd in ["check-config", "run"] {
            let args: Vec<&str> = if cmd == "run" {
                vec!["run", "--config", dcfg.to_str().unwrap()]
            } else {
                vec!["check-config", dcfg.to_str().unwrap()]
            };
            let out = run(bin("stictiond"), &args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(78), "{cmd} {method}: {err}");
            assert!(err.contains(key), "{cmd} {method}: names {key}: {err}");
        }
    }
}

#[test]
fn a_flood_of_unknown_loop_ids_is_logged_in_one_line() {
    let rig = Rig::new("unk");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    let daemon = rig.start_daemon(&dcfg);
    let mut plant = RawPlant::new(&rig, 500);
    let batch: Vec<OpSample> = (1000..1500)
        .map(|id| OpSample {
            loop_id: id,
            seq: 1,
            op: 50.0,
            ..Default::default()
        })
        .collect();
    for _ in 0..4 {
        plant.publisher.send(&batch).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    rig.wait_status(&dcfg, Duration::from_secs(5), "2000 unknown samples", |s| {
        s["engine"]["unknown_loop"] == 2000
    });
    let lines: Vec<String> = daemon
        .stderr()
        .lines()
        .filter(|l| l.contains("does not serve"))
        .map(String::from)
        .collect();
    assert_eq!(
        lines.len(),
        1,
        "one summary line within the interval: {lines:#?}"
    );
    assert!(
        lines[0].contains("1499"),
        "names the newest id: {}",
        lines[0]
    );
}

#[test]
fn two_plants_publishing_one_loop_pass_it_through_until_one_remains() {
    let rig = Rig::new("two");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    let daemon = rig.start_daemon(&dcfg);
    let pcfg = rig.plant_config(
        "p.toml",
        "plantsim.toml",
        "mode = \"free_running\"\ntick_ms = 10",
        &[],
    );
    let plant_args = ["run", "--config", pcfg.to_str().unwrap(), "--samples", "0"];
    let _first = rig.spawn("plantsim", &plant_args);
    rig.wait_status(&dcfg, Duration::from_secs(10), "compensating", |s| {
        loop0(s)["quality"] == "good" && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > 10
    });
    let mut second = rig.spawn("plantsim", &plant_args);
    let s = rig.wait_status(&dcfg, Duration::from_secs(10), "two publishers seen", |s| {
        loop0(s)["quality"] == "multiple_publishers"
    });
    let l = loop0(&s);
    assert_eq!(l["last_fk"], 0.0, "pass-through: {l:#}");
    assert_eq!(l["last_u"], l["last_op"], "u = OP: {l:#}");
    assert!(l["multiple_publishers"].as_u64().unwrap() >= 1);
    // It stays that way while both publish (sampled a few times, bounded).
    for _ in 0..5 {
        std::thread::sleep(Duration::from_millis(100));
        let s = rig.status(&dcfg).unwrap();
        assert_eq!(
            loop0(&s)["quality"],
            "multiple_publishers",
            "{:#}",
            loop0(&s)
        );
    }
    second.kill9();
    let s = rig.wait_status(&dcfg, Duration::from_secs(10), "one publisher again", |s| {
        loop0(s)["quality"] == "good"
    });
    let episodes = loop0(&s)["multiple_publishers"].as_u64().unwrap();
    let log = daemon.stderr();
    let lines = log
        .lines()
        .filter(|l| l.contains("more than one process"))
        .count();
    assert!(
        lines >= 1 && lines as u64 <= episodes,
        "logged once per episode at most ({episodes} episodes, {lines} lines):\n{log}"
    );
    assert!(log.contains("one OP publisher again"), "{log}");
}

#[test]
fn a_rejected_sample_is_logged_with_its_own_seq_and_not_as_missed() {
    let rig = Rig::new("rej");
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 1000\ntrigger = \"event\"\nstale_ticks = 100",
        &one_loop(SINUS),
    );
    let daemon = rig.start_daemon(&dcfg);
    let mut plant = RawPlant::new(&rig, 1);
    for (seq, op) in [(19, 50.0), (20, f64::NAN), (21, 50.0), (22, 50.0)] {
        plant.publish(1, seq, op);
        let until = Instant::now() + Duration::from_secs(5);
        let mut answered = false;
        while !answered {
            assert!(Instant::now() < until, "no answer to seq {seq}");
            std::thread::sleep(Duration::from_millis(2));
            ipc::drain(&plant.subscriber, |_, _, c| answered |= c.seq == seq).unwrap();
        }
    }
    let s = rig.wait_status(&dcfg, Duration::from_secs(5), "seq 22 in the status", |s| {
        loop0(s)["last_seq"] == 22
    });
    assert_eq!(loop0(&s)["counters"]["non_finite"], 1);
    assert_eq!(loop0(&s)["counters"]["seq_missed"], 0, "nothing was missed");
    let log = daemon.stderr();
    let bad: Vec<&str> = log.lines().filter(|l| l.contains("NaN/Inf")).collect();
    assert_eq!(bad.len(), 1, "{log}");
    assert!(
        bad[0].contains("seq=20"),
        "the rejected sample's own seq: {}",
        bad[0]
    );
    assert!(
        !log.contains("seq gap"),
        "no gap after a rejected sample:\n{log}"
    );
}
