//! Simulated calibration set for the stiction diagnosis: runs the closed-loop simulator over a grid
//! of sticky-valve loops and of loops that oscillate for other reasons, and prints every index and
//! the verdict. This is the data the thresholds that the literature does not fix (Horch's CCF
//! band, the second-difference gains) were chosen on, before any real data was diagnosed, and,
//! with the SACAC and StictionGPT data, the weights of the verdict score
//! (docs/diagnosis-history.md, issue 7).
//!
//! Run: `cargo bench --bench diagnosis_sim` (add `-- --csv` for one CSV line per case; set
//! `DIAGNOSIS_DESIGN=coupling-score|ngi-score|choudhury` for a design other than the shipped one).

use stictiond::config::{parse, SimConfig};
use stictiond::diagnosis::{diagnose, Design, DiagnosisConfig, LoopType, Verdict, SHIPPED_DESIGN};

struct Case {
    name: String,
    stiction: bool,
    loop_type: LoopType,
    toml: String,
}

#[allow(clippy::too_many_arguments)]
fn toml(
    model: &str,
    s: f64,
    j: f64,
    kind: &str,
    gain: f64,
    tau: f64,
    dead: f64,
    kc: f64,
    ti: f64,
    sine_amp: f64,
    sine_period: f64,
    noise: f64,
    seed: u64,
) -> String {
    format!(
        r#"
[run]
samples = 3000
sample_time = 1.0
[controller]
kc = {kc}
ti = {ti}
[valve]
model = "{model}"
s = {s}
j = {j}
[process]
type = "{kind}"
gain = {gain}
time_constant = {tau}
dead_time = {dead}
[disturbance]
load_step = 1.0
sine_amplitude = {sine_amp}
sine_period = {sine_period}
noise_std = {noise}
noise_seed = {seed}
"#
    )
}

fn cases() -> Vec<Case> {
    let mut v = Vec::new();
    let mut seed = 1;
    // Self-regulating processes: (name, K, tau, theta, kc, ti) with a moderate PI tuning each.
    let sr = [
        ("paper", 3.0, 10.0, 10.0, 0.2, 10.0),
        ("paper-slowI", 3.0, 10.0, 10.0, 0.1, 20.0),
        ("flow", 1.0, 3.0, 1.0, 0.5, 3.0),
        ("flow-tight", 1.0, 3.0, 1.0, 1.0, 2.0),
        ("temp", 2.0, 60.0, 5.0, 1.0, 60.0),
        ("press", 1.5, 20.0, 3.0, 0.6, 15.0),
    ];
    for &(pname, k, tau, th, kc, ti) in &sr {
        for &(model, s, j) in &[
            ("choudhury", 5.0, 4.0),
            ("choudhury", 3.0, 1.0),
            ("choudhury", 2.0, 2.0),
            ("kano", 4.0, 2.0),
            ("he", 6.0, 0.5),
        ] {
            for &noise in &[0.0, 0.3] {
                seed += 1;
                v.push(Case {
                    name: format!("SR {pname} {model} S={s} J={j} n={noise}"),
                    stiction: true,
                    loop_type: LoopType::SelfRegulating,
                    toml: toml(
                        model, s, j, "fopdt", k, tau, th, kc, ti, 0.0, 100.0, noise, seed,
                    ),
                });
            }
        }
        // Linear valve, sinusoidal disturbance on PV at three periods.
        for &per in &[25.0, 80.0, 300.0] {
            for &noise in &[0.05, 0.3] {
                seed += 1;
                v.push(Case {
                    name: format!("SR {pname} linear sine T={per} n={noise}"),
                    stiction: false,
                    loop_type: LoopType::SelfRegulating,
                    toml: toml(
                        "linear", 0.0, 0.0, "fopdt", k, tau, th, kc, ti, 2.0, per, noise, seed,
                    ),
                });
            }
        }
        // Linear valve, aggressive tuning (close to the stability limit) excited by noise.
        for &gain_factor in &[2.5, 3.5] {
            seed += 1;
            v.push(Case {
                name: format!("SR {pname} linear kc x{gain_factor}"),
                stiction: false,
                loop_type: LoopType::SelfRegulating,
                toml: toml(
                    "linear",
                    0.0,
                    0.0,
                    "fopdt",
                    k,
                    tau,
                    th,
                    kc * gain_factor,
                    ti,
                    0.0,
                    100.0,
                    0.3,
                    seed,
                ),
            });
        }
    }
    // Integrating processes (level): (name, K, theta, kc, ti).
    let int = [
        ("level", 0.05, 2.0, 2.0, 60.0),
        ("level-slow", 0.02, 5.0, 3.0, 150.0),
        ("level-tight", 0.05, 2.0, 4.0, 30.0),
    ];
    for &(pname, k, th, kc, ti) in &int {
        for &(model, s, j) in &[
            ("choudhury", 5.0, 4.0),
            ("choudhury", 3.0, 1.0),
            ("kano", 4.0, 2.0),
            ("he", 6.0, 0.5),
        ] {
            for &noise in &[0.0, 0.1] {
                seed += 1;
                v.push(Case {
                    name: format!("INT {pname} {model} S={s} J={j} n={noise}"),
                    stiction: true,
                    loop_type: LoopType::Integrating,
                    toml: toml(
                        model,
                        s,
                        j,
                        "integrating",
                        k,
                        0.0,
                        th,
                        kc,
                        ti,
                        0.0,
                        100.0,
                        noise,
                        seed,
                    ),
                });
            }
        }
        for &per in &[80.0, 300.0] {
            seed += 1;
            v.push(Case {
                name: format!("INT {pname} linear sine T={per}"),
                stiction: false,
                loop_type: LoopType::Integrating,
                toml: toml(
                    "linear",
                    0.0,
                    0.0,
                    "integrating",
                    k,
                    0.0,
                    th,
                    kc,
                    ti,
                    2.0,
                    per,
                    0.1,
                    seed,
                ),
            });
        }
        seed += 1;
        v.push(Case {
            name: format!("INT {pname} linear kc x3"),
            stiction: false,
            loop_type: LoopType::Integrating,
            toml: toml(
                "linear",
                0.0,
                0.0,
                "integrating",
                k,
                0.0,
                th,
                kc * 3.0,
                ti / 3.0,
                0.0,
                100.0,
                0.1,
                seed,
            ),
        });
    }
    v
}

fn main() {
    let csv = std::env::args().any(|a| a == "--csv");
    let design = std::env::var("DIAGNOSIS_DESIGN")
        .ok()
        .and_then(|d| Design::parse(&d))
        .unwrap_or(SHIPPED_DESIGN);
    println!("design: {}", design.name());
    let (mut tp, mut fnn, mut tn, mut fp, mut inc_s, mut inc_n) = (0, 0, 0, 0, 0, 0);
    println!(
        "{:<44} {:>5} {:>6} {:>6} {:>6} {:>7} {:>9} {:>5} {:>5} {:>7} {:>6} {:>6} {:>6} {:<12}",
        "case",
        "truth",
        "T",
        "r",
        "SI",
        "dphi",
        "g2",
        "bic",
        "tric",
        "NGI",
        "NLI",
        "S^",
        "score",
        "verdict"
    );
    for c in cases() {
        let cfg: SimConfig = parse(&c.toml, &c.name).expect("valid case config");
        let run = stictiond::sim::simulate(&cfg).expect("simulation runs");
        // Skip the start-up transient: the last 2000 samples.
        let tail = &run[1000..];
        let sp: Vec<f64> = tail.iter().map(|s| s.sp).collect();
        let pv: Vec<f64> = tail.iter().map(|s| s.pv).collect();
        let op: Vec<f64> = tail.iter().map(|s| s.op).collect();
        let d = diagnose(
            &sp,
            &pv,
            &op,
            1.0,
            &DiagnosisConfig {
                loop_type: c.loop_type,
                ..DiagnosisConfig::with_design(design)
            },
        );
        let ix = &d.indices;
        let f = |v: Option<f64>, p: usize| v.map_or("-".into(), |v| format!("{v:.p$}"));
        let line = [
            f(d.oscillation.period_s.map(|p| p.value), 1),
            f(d.oscillation.regularity.map(|r| r.r), 1),
            f(ix.curve_fit.map(|i| i.result.fit.si), 2),
            f(ix.cross_correlation.map(|i| i.result.phase.abs()), 2),
            ix.second_difference.map_or("-".into(), |i| {
                format!(
                    "{:.3}/{:.0}",
                    i.result.camel_gain,
                    i.result.signal_to_noise.min(99.0)
                )
            }),
            f(ix.coupling.map(|i| i.result.bicoherence), 2),
            f(ix.coupling.map(|i| i.result.tricoherence), 2),
            f(ix.nonlinearity.map(|i| i.result.ngi), 4),
            f(ix.nonlinearity.map(|i| i.result.nli), 3),
            f(d.apparent_stiction.map(|a| a.width), 2),
            f(d.score, 2),
        ];
        if csv {
            println!(
                "{},{},{},{}",
                c.name,
                c.stiction,
                line.join(","),
                d.verdict.name()
            );
        } else {
            println!(
                "{:<44} {:>5} {:>6} {:>6} {:>6} {:>7} {:>9} {:>5} {:>5} {:>7} {:>6} {:>6} {:>6} {:<12}",
                c.name,
                if c.stiction { "S" } else { "-" },
                line[0],
                line[1],
                line[2],
                line[3],
                line[4],
                line[5],
                line[6],
                line[7],
                line[8],
                line[9],
                line[10],
                d.verdict.name()
            );
        }
        match (c.stiction, d.verdict) {
            (true, Verdict::Stiction) => tp += 1,
            (true, Verdict::NoStiction) => fnn += 1,
            (true, Verdict::Inconclusive) => inc_s += 1,
            (false, Verdict::NoStiction) => tn += 1,
            (false, Verdict::Stiction) => fp += 1,
            (false, Verdict::Inconclusive) => inc_n += 1,
        }
    }
    println!(
        "\nstiction cases: {tp} stiction, {fnn} no stiction, {inc_s} inconclusive; \
         other cases: {tn} no stiction, {fp} stiction, {inc_n} inconclusive"
    );
}
