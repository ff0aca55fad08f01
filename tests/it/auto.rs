//! Auto mode as real processes: one daemon in event mode, two lock-step plant processes (the seed
//! paper's sticky loop ×3, and a linear-valve loop oscillating from an external sinusoid).

use crate::common::*;
use std::time::{Duration, Instant};

const SAMPLES: u64 = 4000;
/// Rows of the CSVs the amplitudes are compared over (the last 1000 samples, well after the trials).
const TAIL: usize = 3000;

fn loop_by_id(s: &serde_json::Value, id: u64) -> &serde_json::Value {
    s["loops"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["id"] == id)
        .unwrap_or_else(|| panic!("no loop {id} in status"))
}

fn fks(rows: &[Vec<f64>]) -> Vec<f64> {
    rows.iter().map(|r| r[col::FK]).collect()
}

#[test]
fn auto_mode_compensates_the_sticky_loop_and_leaves_the_disturbed_one_alone() {
    let started = Instant::now();
    let rig = Rig::new("auto");
    // Loops 1-3: the paper plant (one plantsim, hil.loops = 3); loop 10: the disturbed plant.
    // Staleness is irrelevant here: each plant waits for its own answers, while the other plant's
    // batches tick the daemon too, so a loop can see many ticks between two of its samples.
    let loops = "\
[[loop]]
id = 1
name = \"none\"

[[loop]]
id = 2
name = \"auto-knocker\"
[loop.auto]

[[loop]]
id = 3
name = \"auto-sinusoid\"
[loop.auto]
apply = \"sinusoid\"

[[loop]]
id = 10
name = \"disturbed\"
[loop.auto]
";
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 1000\ntrigger = \"event\"\nstale_ticks = 86400\nsummary_interval_s = 0",
        loops,
    );
    let daemon = rig.start_daemon(&dcfg);
    let hil = |n: u32| format!("mode = \"lockstep\"\nloops = {n}\nlockstep_timeout_ms = 10000");
    let samples = toml::Value::Integer(SAMPLES as i64);
    let sticky = rig.plant_config(
        "sticky.toml",
        "paper.toml",
        &hil(3),
        &[("run", "samples", samples.clone())],
    );
    let disturbed = rig.plant_config(
        "disturbed.toml",
        "paper.toml",
        &hil(1),
        &[
            ("run", "samples", samples),
            ("run", "loop_id", toml::Value::Integer(10)),
            ("valve", "model", "linear".into()),
            ("disturbance", "sine_amplitude", toml::Value::Float(3.0)),
            ("disturbance", "sine_period", toml::Value::Float(60.0)),
        ],
    );
    let (sticky_csv, disturbed_csv) = (rig.path("sticky.csv"), rig.path("disturbed.csv"));
    let mut plants = [(&sticky, &sticky_csv), (&disturbed, &disturbed_csv)].map(|(cfg, csv)| {
        rig.spawn(
            "plantsim",
            &[
                "run",
                "--config",
                cfg.to_str().unwrap(),
                "--csv",
                csv.to_str().unwrap(),
            ],
        )
    });
    for p in &mut plants {
        let code = p.wait_exit(Duration::from_secs(60));
        assert_eq!(code, Some(0), "plantsim run failed:\n{}", p.stderr());
    }
    let plant_s = started.elapsed().as_secs_f64();
    let s = rig.wait_status(
        &dcfg,
        Duration::from_secs(5),
        "every loop answered its last sample",
        |s| {
            [1, 2, 3, 10]
                .iter()
                .all(|&id| loop_by_id(s, id)["last_seq"] == SAMPLES - 1)
        },
    );

    let rows = |id: u32| read_csv(&rig.path(&format!("sticky-{id}.csv")));
    let (none, knocker, sinusoid) = (rows(1), rows(2), rows(3));
    let dist = read_csv(&disturbed_csv);
    for r in [&none, &knocker, &sinusoid, &dist] {
        assert_eq!(r.len() as u64, SAMPLES);
    }
    let amp = |r: &[Vec<f64>]| amplitude(r, col::PV, TAIL);
    let a_knock = &loop_by_id(&s, 2)["auto"];
    let a_sin = &loop_by_id(&s, 3)["auto"];
    let a_dist = &loop_by_id(&s, 10)["auto"];
    eprintln!(
        "plants ran {SAMPLES} samples in {plant_s:.1} s; PV amplitude (half peak-to-peak, samples {TAIL}..): \
         none {:.3}, auto knocker {:.3}, auto sinusoid {:.3}, disturbed {:.3}",
        amp(&none),
        amp(&knocker),
        amp(&sinusoid),
        amp(&dist)
    );
    for (id, a) in [(2, a_knock), (3, a_sin), (10, a_dist)] {
        eprintln!("loop {id} auto: {a}");
    }

    // The uncompensated loop keeps its limit cycle; no auto status for it.
    assert!(amp(&none) > 6.0, "limit cycle: {}", amp(&none));
    assert!(loop_by_id(&s, 1)["auto"].is_null());
    assert!(fks(&none).iter().all(|&f| f == 0.0));

    // Auto knocker: confirmed stiction, parameters from the measurement, kept, PV amplitude down.
    assert_eq!(a_knock["state"], "kept", "{a_knock:#}");
    assert_eq!(a_knock["reason"], "reduced");
    assert_eq!(a_knock["verdict"], "stiction");
    // The status carries the evidence score the verdict came from.
    let score = |a: &serde_json::Value| a["evidence"]["score"].as_f64().expect("evidence score");
    assert!(
        score(a_knock) >= stictiond::diagnosis::SCORE_STICTION,
        "{a_knock:#}"
    );
    assert!(
        score(a_dist) <= -stictiond::diagnosis::SCORE_STICTION,
        "{a_dist:#}"
    );
    assert_eq!(a_knock["params"]["method"], "knocker");
    let a = a_knock["params"]["amplitude"].as_f64().unwrap();
    assert!((1.5..=3.0).contains(&a), "a = S_est/2 with S = 5 %: {a}");
    assert_eq!(a_knock["params"]["pulse_width"], 2);
    assert_eq!(a_knock["params"]["pulse_interval"], 5);
    let (before, after) = (
        a_knock["pv_amp_before"].as_f64().unwrap(),
        a_knock["pv_amp_after"].as_f64().unwrap(),
    );
    assert!(after <= 0.8 * before, "{before} -> {after}");
    assert!(
        amp(&knocker) < 0.8 * amp(&none),
        "auto knocker {} vs none {} in the same run",
        amp(&knocker),
        amp(&none)
    );
    assert_eq!(loop_by_id(&s, 2)["method"], "knocker");
    assert_eq!(loop_by_id(&s, 2)["enabled"], true);
    let fk_knock = fks(&knocker);
    let first_on = fk_knock.iter().position(|&f| f != 0.0).unwrap();
    assert!(
        first_on > 1000,
        "compensation only after a full window: {first_on}"
    );
    assert!(
        fk_knock.windows(2).all(|w| (w[1] - w[0]).abs() <= a + 1e-9),
        "switching on is bumpless"
    );

    // Auto sinusoid: it lowers PV too, but at ~16x the command travel: switched off, backing off.
    assert_eq!(a_sin["state"], "backoff", "{a_sin:#}");
    assert_eq!(a_sin["reason"], "travel_budget_exceeded");
    let ratio = a_sin["travel_after"].as_f64().unwrap() / a_sin["travel_before"].as_f64().unwrap();
    assert!(ratio > 10.0, "travel ratio {ratio}");
    assert_eq!(loop_by_id(&s, 3)["enabled"], false);
    assert_eq!(loop_by_id(&s, 3)["method"], "none");
    let fk_sin = fks(&sinusoid);
    let last_on = fk_sin.iter().rposition(|&f| f != 0.0).unwrap();
    assert!(
        last_on < 2500,
        "the sinusoid is off after its trial: {last_on}"
    );
    let amp_sin = a_sin["params"]["amplitude"].as_f64().unwrap();
    assert!(fk_sin
        .windows(2)
        .all(|w| (w[1] - w[0]).abs() <= 2.0 * amp_sin + 1e-9));

    // The externally disturbed linear loop oscillates but is never compensated.
    assert!(amp(&dist) > 2.0, "it does oscillate: {}", amp(&dist));
    assert_eq!(a_dist["state"], "observing", "{a_dist:#}");
    assert_eq!(a_dist["verdict"], "no_stiction");
    assert_eq!(a_dist["trials"], 0);
    assert!(a_dist["assessments"].as_u64().unwrap() >= 25);
    assert!(fks(&dist).iter().all(|&f| f == 0.0), "fk == 0 throughout");
    assert_eq!(loop_by_id(&s, 10)["enabled"], false);

    // The cost of one assessment is visible in status.
    for a in [a_knock, a_sin, a_dist] {
        let us = a["assess_us_max"].as_f64().unwrap();
        assert!(us > 0.0, "{a}");
    }

    // The table shows one auto line per auto loop.
    let out = run(
        bin("stictiond"),
        &["status", "--config", dcfg.to_str().unwrap()],
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{table}");
    let auto_lines: Vec<&str> = table.lines().filter(|l| l.starts_with("auto ")).collect();
    assert_eq!(auto_lines.len(), 3, "{table}");
    assert!(auto_lines[0].contains("kept (reduced)") && auto_lines[0].contains("a=2."));
    assert!(auto_lines[1].contains("backoff (travel_budget_exceeded)"));
    assert!(auto_lines[2].contains("observing (not_stiction)"));
    eprintln!("{table}");

    // The log carries the evidence of every transition, and nothing about loop 10.
    let log = daemon.stderr();
    let line = |needle: &str, id: u32| {
        log.lines()
            .find(|l| l.contains(needle) && l.contains(&format!("loop_id={id} ")))
            .unwrap_or_else(|| panic!("no {needle:?} line for loop {id}:\n{log}"))
            .to_string()
    };
    let on = line("compensation switched on", 2);
    for field in [
        "verdict=\"stiction\"",
        "period_s=",
        "pv_amp=",
        "apparent_stiction=",
        "si=",
        "ccf_phase=",
        "method=\"knocker\"",
        "amplitude=",
        "pulse_width=2",
    ] {
        assert!(on.contains(field), "{field} missing in: {on}");
    }
    line("compensation kept", 2);
    let off = line("trial rejected", 3);
    assert!(off.contains("reason=\"travel_budget_exceeded\""), "{off}");
    assert!(
        !log.lines()
            .any(|l| l.contains("auto:") && l.contains("loop_id=10 ")),
        "{log}"
    );
    assert!(!log.contains("ERROR"), "{log}");
    eprintln!("total test time {:.1} s", started.elapsed().as_secs_f64());
}
