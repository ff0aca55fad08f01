//! The seed experiment, checked against values derived independently of the simulation.
//!
//! Derivation. With G_c = 0.2(10s+1)/(10s) and G_p = 3e^{-10s}/(10s+1), the PI zero cancels the
//! process pole, so the loop is L(s) = 0.06·e^{-10s}/s: |L(jω)| = 0.06/ω, arg L = −π/2 − 10ω.
//! Without stiction the phase crossover is ω = π/20 (T = 40 s, the paper's "T"). A sticky valve adds
//! phase lag −φ(A) that depends on the amplitude A of the valve input, so the limit cycle sits where
//! the harmonic balance L(jω)·N(A) = −1 holds, N being the valve's describing function:
//! 0.06·|N(A)| = ω and 10ω = π/2 + arg N(A). We compute N(A) from the Choudhury model itself (first
//! harmonic of its response to a sinusoid) and solve for A and ω. The describing function assumes a
//! sinusoidal valve input; the real OP is a stick-slip triangle, so the prediction is only good to
//! about 20 %: it gives T ≈ 101 s and PV ≈ 7.4 where the time-domain simulation gives ≈ 83 s and
//! ≈ 8.6 (DESIGN.md §5 also records 80–85 s). Both checks are made: the DF prediction within 25 %,
//! and the simulated values within a tight band around the documented ones.

use std::f64::consts::PI;
use stictiond::config::{parse, SimConfig};
use stictiond::sim::{simulate, Columns};
use stictiond::valve::{ModelKind, Span, StictionModel, Valve};

fn paper() -> SimConfig {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap();
    parse(&text, "config/paper.toml").unwrap()
}

fn with_case(label: &str) -> SimConfig {
    let mut cfg = paper();
    let case = cfg
        .paper
        .as_ref()
        .unwrap()
        .cases
        .iter()
        .find(|c| c.label == label)
        .unwrap()
        .clone();
    cfg.compensator = case.compensator;
    cfg
}

fn metrics(cfg: &SimConfig) -> stictiond::analysis::Metrics {
    Columns::from_samples(&simulate(cfg).unwrap()).metrics(cfg)
}

/// Describing function of the Choudhury valve at input amplitude `a`: (|N|, arg N).
fn describing_function(s: f64, j: f64, a: f64) -> (f64, f64) {
    let mut v = Valve::new(ModelKind::Choudhury, s, j, Span::default());
    let n = 4000;
    let (mut b1, mut a1) = (0.0, 0.0);
    for cycle in 0..3 {
        for i in 0..n {
            let th = 2.0 * PI * i as f64 / n as f64 - PI / 2.0; // start at the bottom of the swing
            let y = v.step(50.0 + a * th.sin()) - 50.0;
            if cycle == 2 {
                b1 += y * th.sin();
                a1 += y * th.cos();
            }
        }
    }
    let (b1, a1) = (2.0 * b1 / n as f64, 2.0 * a1 / n as f64);
    ((b1 * b1 + a1 * a1).sqrt() / a, a1.atan2(b1))
}

/// Solves the harmonic balance of the paper loop; returns (OP amplitude, period s, PV amplitude).
fn harmonic_balance(cfg: &SimConfig) -> (f64, f64, f64) {
    let (kc, ti, k, tau, theta) = (
        cfg.controller.kc,
        cfg.controller.ti,
        cfg.process.gain,
        cfg.process.time_constant,
        cfg.process.dead_time,
    );
    assert_eq!(
        ti, tau,
        "the closed form below relies on the PI zero cancelling the process pole"
    );
    let gain = kc * k / ti; // |L(jω)| = gain / ω
    let f = |a: f64| {
        let (mag, phase) = describing_function(cfg.valve.s, cfg.valve.j, a);
        let w = gain * mag;
        (theta * w - (PI / 2.0 + phase), w, mag)
    };
    // f > 0 just above the stiction band, f < 0 for larger amplitudes: bisect.
    let (mut lo, mut hi) = (cfg.valve.s / 2.0 + 0.1, 2.0 * cfg.valve.s);
    assert!(
        f(lo).0 > 0.0 && f(hi).0 < 0.0,
        "harmonic balance not bracketed"
    );
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if f(mid).0 > 0.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    let a = 0.5 * (lo + hi);
    let (_, w, mag) = f(a);
    let pv = k / (1.0 + (w * tau).powi(2)).sqrt() * mag * a;
    (a, 2.0 * PI / w, pv)
}

#[test]
fn uncompensated_loop_has_the_predicted_sustained_limit_cycle() {
    let cfg = with_case("none");
    let m = metrics(&cfg);
    let period = m.pv_period_s.expect("the uncompensated loop oscillates");
    let (_, t_df, pv_df) = harmonic_balance(&cfg);
    assert!(
        (t_df - period).abs() / t_df < 0.25,
        "period {period:.1} s vs describing function {t_df:.1} s"
    );
    assert!(
        (pv_df - m.pv_amplitude).abs() / pv_df < 0.25,
        "PV amplitude {:.3} vs describing function {pv_df:.3}",
        m.pv_amplitude
    );
    // The simulated limit cycle: period 80-86 s (DESIGN.md §5), PV amplitude near the paper's 8.546.
    assert!((80.0..86.0).contains(&period), "period {period}");
    assert!(
        (8.3..9.0).contains(&m.pv_amplitude),
        "PV amplitude {}",
        m.pv_amplitude
    );
    // Not 40 s: the paper's T is the phase-crossover period, not the limit cycle's.
    assert!(period > 1.8 * 40.0);

    // Sustained: the second half of a long run oscillates as much as the first.
    let mut long = cfg.clone();
    long.run.samples = 3000;
    let cols = Columns::from_samples(&simulate(&long).unwrap());
    let amp = |from: usize, to: usize| stictiond::analysis::amplitude(&cols.pv[from..to]);
    let (early, late) = (amp(400, 1400), amp(2000, 3000));
    assert!(
        (early - late).abs() / early < 0.02,
        "limit cycle decays or grows: {early} then {late}"
    );
}

#[test]
fn limit_cycle_does_not_depend_on_the_kick() {
    // A small kick needs longer to build the cycle up, so compare late windows of long runs.
    let long = |kick: f64| {
        let mut cfg = with_case("none");
        cfg.disturbance.load_step = kick;
        cfg.run.samples = 4000;
        cfg.metrics.window_start = 3000;
        cfg.metrics.window_end = Some(4000);
        metrics(&cfg)
    };
    let base = long(1.0);
    for kick in [0.2, 3.0, -2.0] {
        let m = long(kick);
        assert!(
            (m.pv_amplitude - base.pv_amplitude).abs() / base.pv_amplitude < 0.02,
            "kick {kick}: amplitude {} vs {}",
            m.pv_amplitude,
            base.pv_amplitude
        );
        let (p, b) = (m.pv_period_s.unwrap(), base.pv_period_s.unwrap());
        assert!((p - b).abs() < 0.5, "kick {kick}: period {p} vs {b}");
    }
}

#[test]
fn knocker_and_fast_sinusoid_reduce_pv_amplitude_the_slow_one_amplifies() {
    let none = metrics(&with_case("none"));
    let knocker = metrics(&with_case("knocker"));
    let fast = metrics(&with_case("sinusoid 8*2pi/T"));
    let slow = metrics(&with_case("sinusoid 2pi/T"));
    assert!(
        knocker.pv_amplitude < 0.8 * none.pv_amplitude,
        "knocker {} vs none {}",
        knocker.pv_amplitude,
        none.pv_amplitude
    );
    assert!(
        fast.pv_amplitude < 0.4 * none.pv_amplitude,
        "sinusoid 8*2pi/T {} vs none {}",
        fast.pv_amplitude,
        none.pv_amplitude
    );
    // At the phase-crossover frequency the dither drives the loop at resonance.
    assert!(
        slow.pv_amplitude > 2.0 * none.pv_amplitude,
        "sinusoid 2pi/T {} vs none {}",
        slow.pv_amplitude,
        none.pv_amplitude
    );
    // The cost: every compensator moves the valve more than the limit cycle does.
    for m in [&knocker, &fast, &slow] {
        assert!(m.valve_travel > none.valve_travel);
    }
    // And the dither's cost is large: the fast sinusoid travels > 20x as far.
    assert!(fast.valve_travel > 20.0 * none.valve_travel);
}

#[test]
fn paper_report_states_every_open_choice() {
    let report = stictiond::paper::run(&paper()).unwrap();
    assert_eq!(report.cases.len(), 4);
    let text = stictiond::paper::format_table(&report);
    for needle in [
        "setpoint",
        "window",
        "amplitude",
        "IAE",
        "T = 40 s",
        "omega",
        "knocker",
    ] {
        assert!(
            text.contains(needle),
            "table must state the choice about {needle}"
        );
    }
    assert!((report.cases[0].paper.pv - 8.546).abs() < 1e-12);
}
