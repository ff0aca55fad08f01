//! Text rendering of diagnoses (`plantsim diagnose`).

use super::{Diagnosis, LoopType, Vote};
use crate::compensator::Method;
use std::fmt::Write;

fn vote_mark(v: Vote) -> &'static str {
    match v {
        Vote::Stiction => "S",
        Vote::NoStiction => "N",
        Vote::Undetermined => "?",
    }
}

fn method_text(m: &Method) -> String {
    match m {
        Method::Knocker {
            amplitude,
            pulse_width,
            pulse_interval,
        } => format!(
            "knocker  a = {amplitude:.3} %, tau = {pulse_width} samples, h_k = {pulse_interval} samples"
        ),
        Method::Sinusoid {
            amplitude,
            multiplier,
            period,
            ..
        } => format!(
            "sinusoid A = {amplitude:.3} %, omega = {}*2pi/{:.1} s = {:.4} rad/s",
            multiplier.unwrap_or(1.0),
            period.unwrap_or(f64::NAN),
            m.omega().unwrap_or(f64::NAN)
        ),
        other => other.name().to_string(),
    }
}

/// One table row per loop, then the recommendations of the loops diagnosed with stiction.
pub fn format_table(entries: &[(String, Diagnosis)]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<40} {:<4} {:<13} {:>5} {:>9} {:>6} {:>15} {:>13} {:>10} {:>10} {:>10} {:>10} {:>6} {:>7}",
        "loop",
        "type",
        "verdict",
        "score",
        "T [s]",
        "r",
        "PV amp",
        "OP amp [%]",
        "SI",
        "|dphi|",
        "coupling",
        "NGI",
        "NLI",
        "S [%]"
    );
    for (name, d) in entries {
        table_row(&mut s, name, d);
    }
    let _ = writeln!(
        s,
        "score: weighted evidence of the indices (-1 no stiction .. +1 stiction; decided at ±0.25); \
         index marks: S stiction, N no stiction, ? undetermined; \
         |dphi|: Horch CCF phase (rad, SR loops), g: camel gain of PV's 2nd difference (INT loops); \
         NGI, NLI: Choudhury et al. 2004 bicoherence indices of the control error (nonlinear if NGI > 0.001 and NLI > 0.01)"
    );
    recommendations(&mut s, entries);
    explanations(&mut s, entries);
    for (name, d) in entries {
        if d.reason != super::Reason::Votes && d.reason != super::Reason::NoOscillation {
            let _ = writeln!(s, "{name}: not diagnosed: {:?}", d.reason);
        }
    }
    s
}

/// One loop's row of the table.
fn table_row(s: &mut String, name: &str, d: &Diagnosis) {
    let o = &d.oscillation;
    let ix = &d.indices;
    let pm = |e: Option<crate::analysis::Estimate>, prec: usize| {
        e.map_or("-".to_string(), |e| {
            format!("{:.p$} ± {:.p$}", e.value, e.std, p = prec)
        })
    };
    let si = ix.curve_fit.map_or("-".into(), |i| {
        format!(
            "{:.2}{} {}",
            i.result.fit.si,
            if i.result.signal == "pv" { "pv" } else { "op" },
            vote_mark(i.vote)
        )
    });
    let phase = match (ix.cross_correlation, ix.second_difference) {
        (Some(c), _) => format!("{:.2} {}", c.result.phase.abs(), vote_mark(c.vote)),
        (None, Some(h)) => format!("g{:.3} {}", h.result.camel_gain, vote_mark(h.vote)),
        _ => "-".into(),
    };
    let coupling = ix.coupling.map_or("-".into(), |c| {
        format!(
            "{:.2} {}",
            c.result.bicoherence.max(c.result.tricoherence),
            vote_mark(c.vote)
        )
    });
    let (ngi, nli) = ix.nonlinearity.map_or(("-".into(), "-".into()), |b| {
        (
            format!("{:.4} {}", b.result.ngi, vote_mark(b.vote)),
            format!("{:.3}", b.result.nli),
        )
    });
    let short = if name.chars().count() > 40 {
        let tail: String = name
            .chars()
            .rev()
            .take(39)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        format!("…{tail}")
    } else {
        name.to_string()
    };
    let _ = writeln!(
        s,
        "{:<40} {:<4} {:<13} {:>5} {:>9} {:>6} {:>15} {:>13} {:>10} {:>10} {:>10} {:>10} {:>6} {:>7}",
        short,
        match d.loop_type {
            LoopType::SelfRegulating => "SR",
            LoopType::Integrating => "INT",
            LoopType::Unknown => "?",
        },
        d.verdict.name(),
        d.score.map_or("-".into(), |v| format!("{v:+.2}")),
        pm(o.period_s, 1),
        o.regularity.map_or("-".into(), |r| format!("{:.2}", r.r)),
        pm(o.pv.map(|c| c.amplitude), 3),
        pm(o.op.map(|c| c.amplitude), 2),
        si,
        phase,
        coupling,
        ngi,
        nli,
        d.apparent_stiction
            .map_or("-".into(), |a| format!("{:.2}", a.width)),
    );
}

/// The recommended compensators of the loops diagnosed with stiction.
fn recommendations(s: &mut String, entries: &[(String, Diagnosis)]) {
    let mut first = true;
    for (name, d) in entries {
        if d.verdict != super::Verdict::Stiction {
            continue;
        }
        if first {
            let _ = writeln!(
                s,
                "\nrecommended compensators (loops diagnosed with stiction):"
            );
            first = false;
        }
        match &d.recommendation {
            Some(r) => {
                let _ = writeln!(
                    s,
                    "{name}:\n  {}\n  {}",
                    method_text(&r.knocker),
                    method_text(&r.sinusoid)
                );
            }
            None => {
                let _ = writeln!(s, "{name}: - (no apparent-stiction estimate)");
            }
        }
    }
}

/// Per loop, the features that carried the learned verdict, or why it does not oscillate.
fn explanations(s: &mut String, entries: &[(String, Diagnosis)]) {
    if entries
        .iter()
        .any(|(_, d)| d.model.is_some() || d.oscillation.detection.is_some())
    {
        let _ = writeln!(
            s,
            "\nlearned verdict (score = 2 P(stiction) - 1; stiction at P >= p_stiction, no stiction at \
             P <= p_no_stiction): the features that carried it, as contributions to the log-odds"
        );
    }
    for (name, d) in entries {
        if let Some(e) = &d.model {
            let _ = write!(
                s,
                "{name}: P(stiction) = {:.3}, log-odds {:+.2} = bias {:+.2}",
                e.probability, e.logit, e.bias
            );
            let mut shown = 0.0;
            for (f, v, c) in e.top(5) {
                let _ = write!(s, " {c:+.2} {f}={v:.3}");
                shown += c;
            }
            let rest = e.logit - e.bias - shown;
            let _ = writeln!(s, " {rest:+.2} the other features");
        } else if let Some(det) = d.oscillation.detection.filter(|x| !x.oscillating) {
            let why = det.why_not.map_or("-", |w| w.name());
            let peak = det.peak.map_or("no spectral peak".to_string(), |p| {
                format!(
                    "peak period ≈ {:.0} s, band holds {:.0} % of the power (white noise: {:.0} %)",
                    p.period * d.sample_time * d.decimation as f64,
                    100.0 * p.band_fraction,
                    100.0 * p.white_fraction
                )
            });
            let reg = det.regularity.map_or(String::new(), |r| {
                format!(
                    ", r = {:.2}, band ACF at one period {:.2}",
                    r.r, r.acf_at_period
                )
            });
            let need = det.samples_needed.map_or(String::new(), |n| {
                format!(", a record needs ≥ {} samples", n * d.decimation)
            });
            let _ = writeln!(s, "{name}: not oscillating ({why}): {peak}{reg}{need}");
        }
    }
}
