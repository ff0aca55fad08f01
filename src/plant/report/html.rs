//! The HTML pages: one self-contained file (inline CSS), figures beside it as PNG with SVG links.

use super::{num, AnalysedRun, Figure};
use crate::config::SimConfig;
use crate::paper::PaperReport;
use std::fmt::Write as _;

/// One run's part of a page.
pub(super) struct RunSection<'a> {
    /// The run.
    pub run: &'a AnalysedRun,
    /// Its HTML id (without the `run-` prefix) and file-name stem.
    pub anchor: String,
    /// Its figures, in order.
    pub figures: Vec<Figure>,
    /// The run's CSV, relative to the page, when the report wrote it.
    pub csv: Option<String>,
}

/// Escapes text for HTML element content and attribute values.
pub(super) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

const STYLE: &str = "body{font-family:'DejaVu Sans',Verdana,sans-serif;max-width:1450px;margin:1.5em auto;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0}th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}table.kv th{text-align:left}table.kv td{text-align:left}
td.paper{color:#666;background:#fafafa}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}figcaption{color:#555;font-size:.92em}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.88em}
.warn{color:#a40}ul.choices li{margin:.3em 0}";

fn head(title: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>\n{STYLE}\n</style>\n</head>\n<body>\n",
        esc(title)
    )
}

const FOOT: &str = "</body>\n</html>\n";

fn figure(f: &Figure) -> String {
    format!(
        "<figure><a href=\"{svg}\"><img src=\"{png}\" width=\"{w}\" height=\"{h}\" alt=\"{cap}\"></a>\
         <figcaption>{cap} (<a href=\"{png}\">PNG</a>, <a href=\"{svg}\">SVG</a>)</figcaption></figure>\n",
        svg = esc(&f.svg),
        png = esc(&f.png),
        w = f.width,
        h = f.height,
        cap = esc(&f.caption)
    )
}

const METRICS_HEAD: &str =
    "<tr><th class=\"l\">run</th><th>OP amplitude [%]</th><th>MV amplitude [%]</th>\
<th>PV amplitude</th><th>PV period [s]</th><th>IAE</th><th>ISE</th><th>valve travel [%]</th>\
<th>valve reversals</th><th class=\"l\">window (samples)</th></tr>\n";

fn metrics_row(r: &AnalysedRun, anchor: &str) -> String {
    let m = &r.metrics;
    let mv = |s: String| if r.has_mv() { s } else { "–".into() };
    format!(
        "<tr><td class=\"l\"><a href=\"#run-{a}\">{name}</a></td><td>{:.4}</td><td>{}</td><td>{:.4}</td><td>{}</td>\
         <td>{:.4}</td><td>{:.4}</td><td>{}</td><td>{}</td><td class=\"l\">[{}, {})</td></tr>\n",
        m.op_amplitude,
        mv(format!("{:.4}", m.mv_amplitude)),
        m.pv_amplitude,
        m.pv_period_s.map_or("–".into(), |p| format!("{p:.1}")),
        m.iae,
        m.ise,
        mv(format!("{:.2}", m.valve_travel)),
        mv(m.valve_reversals.to_string()),
        m.window.start,
        m.window.end,
        a = esc(anchor),
        name = esc(&r.run.name)
    )
}

fn metrics_table(sections: &[RunSection]) -> String {
    let mut s = String::from("<table>\n");
    s.push_str(METRICS_HEAD);
    for sec in sections {
        s.push_str(&metrics_row(sec.run, &sec.anchor));
    }
    s.push_str("</table>\n");
    s
}

const METRICS_NOTE: &str = "<p>Amplitude: half the peak-to-peak range over the window; period: mean \
spacing of upward mean crossings of PV; IAE = Σ|SP − PV|·h and ISE = Σ(SP − PV)²·h over the window; valve \
travel Σ|ΔMV| and reversals of MV over the window. “–”: not available (no MV column, or no oscillation).</p>\n";

fn time_at(r: &AnalysedRun, i: usize) -> f64 {
    r.run
        .t
        .get(i)
        .copied()
        .unwrap_or_else(|| r.run.t.last().copied().unwrap_or(0.0) + r.sample_time)
}

fn run_section(sec: &RunSection) -> String {
    let r = sec.run;
    let run = &r.run;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "<section id=\"run-{}\">\n<h2>{}</h2>",
        esc(&sec.anchor),
        esc(&run.name)
    );
    s.push_str("<table class=\"kv\">\n");
    let mut kv = |k: &str, v: String| {
        let _ = writeln!(s, "<tr><th>{}</th><td>{v}</td></tr>", esc(k));
    };
    let source = match &sec.csv {
        Some(c) => format!("<a href=\"{0}\">{0}</a>", esc(c)),
        None => esc(&run.source),
    };
    kv("data", source);
    kv(
        "samples",
        format!(
            "{} (t = {} … {} s)",
            run.len(),
            num(run.t[0]),
            num(run.t[run.len() - 1])
        ),
    );
    kv(
        "sample time h",
        format!(
            "{} s (from {})",
            num(r.sample_time),
            r.sample_time_from.describe()
        ),
    );
    kv("columns", esc(&run.columns().join(", ")));
    kv(
        "compensation switch-on",
        match r.switch_on {
            Some(o) => format!(
                "t = {} s, sample {} (from {})",
                num(o.t),
                o.index,
                o.from.describe()
            ),
            None => "none (no f_k ≠ 0 in the data, and none configured)".into(),
        },
    );
    let w = r.metrics.window;
    kv(
        "metrics window",
        format!(
            "samples [{}, {}) = t in [{}, {}) s (from {})",
            w.start,
            w.end,
            num(time_at(r, w.start)),
            num(time_at(r, w.end)),
            r.window_from.describe()
        ),
    );
    kv("parameters", esc(&r.parameter_line()));
    s.push_str("</table>\n<table>\n");
    s.push_str(METRICS_HEAD);
    s.push_str(&metrics_row(r, &sec.anchor));
    s.push_str("</table>\n");
    match &r.params {
        Some(p) => {
            if let Err(e) = &p.config {
                let _ = writeln!(
                    s,
                    "<p class=\"warn\">The parameters are shown as given; they are not a stictiond loop configuration: {}</p>",
                    esc(e)
                );
            }
            let _ = writeln!(
                s,
                "<details><summary>parameters: {}</summary>\n<pre>{}</pre>\n</details>",
                esc(&p.origin),
                esc(&p.text)
            );
        }
        None => {
            let _ = writeln!(
                s,
                "<p>No parameters known: no sidecar <code>{}</code> beside the CSV and no <code>--config</code>.</p>",
                esc(
                    &super::RunParams::sidecar_path(std::path::Path::new(&run.source))
                        .display()
                        .to_string()
                )
            );
        }
    }
    for f in &sec.figures {
        s.push_str(&figure(f));
    }
    s.push_str("</section>\n");
    s
}

/// The page of `plantsim report`.
pub(super) fn run_report(sections: &[RunSection], comparison: Option<&Figure>) -> String {
    let mut s = head("stictiond run report");
    s.push_str("<h1>stictiond run report</h1>\n");
    let _ = writeln!(
        s,
        "<p>{} run(s), drawn by <code>plantsim report</code> {}.</p>",
        sections.len(),
        esc(env!("CARGO_PKG_VERSION"))
    );
    s.push_str("<h2>Metrics</h2>\n");
    s.push_str(&metrics_table(sections));
    s.push_str(METRICS_NOTE);
    if let Some(f) = comparison {
        s.push_str("<h2>Comparison</h2>\n");
        s.push_str(&figure(f));
    }
    for sec in sections {
        s.push_str(&run_section(sec));
    }
    s.push_str(FOOT);
    s
}

/// Table 1 of the paper, ours beside the paper's, each case linked to its section.
fn table1(s: &mut String, report: &PaperReport, sections: &[RunSection]) {
    s.push_str("<h2>Table 1: ours beside the paper’s</h2>\n<table>\n");
    s.push_str(
        "<tr><th class=\"l\" rowspan=\"2\">case</th><th class=\"l\" rowspan=\"2\">compensator</th>\
         <th colspan=\"2\">OP amplitude [%]</th><th colspan=\"2\">MV amplitude [%]</th><th colspan=\"2\">PV amplitude</th>\
         <th colspan=\"2\">ISE</th><th colspan=\"2\">IAE</th><th rowspan=\"2\">PV period [s]</th>\
         <th rowspan=\"2\">valve travel [%]</th><th rowspan=\"2\">valve reversals</th></tr>\n<tr>",
    );
    for _ in 0..5 {
        s.push_str("<th>ours</th><th>paper</th>");
    }
    s.push_str("</tr>\n");
    for (c, sec) in report
        .cases
        .iter()
        .zip(sections.iter().map(Some).chain(std::iter::repeat(None)))
    {
        let m = &c.measured;
        let p = &c.paper;
        let name = match sec {
            Some(sec) => format!(
                "<a href=\"#run-{}\">{}</a>",
                esc(&sec.anchor),
                esc(&c.label)
            ),
            None => esc(&c.label),
        };
        let method = match sec {
            Some(sec) => sec
                .run
                .config()
                .map_or(c.method.clone(), |k| super::describe_method(&k.compensator)),
            None => c.method.clone(),
        };
        let _ = writeln!(
            s,
            "<tr><td class=\"l\">{name}</td><td class=\"l\">{}</td>\
             <td>{:.3}</td><td class=\"paper\">{}</td><td>{:.3}</td><td class=\"paper\">{}</td>\
             <td>{:.3}</td><td class=\"paper\">{}</td><td>{:.1}</td><td class=\"paper\">{}</td>\
             <td>{:.2}</td><td class=\"paper\">{}</td><td>{}</td><td>{:.1}</td><td>{}</td></tr>",
            esc(&method),
            m.op_amplitude,
            num(p.op),
            m.mv_amplitude,
            num(p.mv),
            m.pv_amplitude,
            num(p.pv),
            m.ise,
            num(p.ise),
            m.iae,
            num(p.iae),
            m.pv_period_s.map_or("–".into(), |v| format!("{v:.1}")),
            m.valve_travel,
            m.valve_reversals
        );
    }
    s.push_str("</table>\n");
}

/// The page of `plantsim paper --report`.
pub(super) fn paper_report(
    cfg: &SimConfig,
    config_origin: &str,
    config_text: &str,
    report: &PaperReport,
    sections: &[RunSection],
    comparisons: &[Figure],
) -> String {
    let mut s = head("stictiond: replication of the seed paper");
    s.push_str("<h1>Replication: “A simple method for compensating stiction nonlinearity in oscillating control loops”</h1>\n");
    let h = cfg.run.sample_time;
    let _ = writeln!(
        s,
        "<p>Closed loop of the paper: {}; {}; sample time h = {} s; {} samples; compensation switched on at \
         sample {} (t = {} s). Configuration: <code>{}</code> (below). Drawn by <code>plantsim paper --report</code> {}.</p>",
        esc(&super::describe_valve(cfg)),
        esc(&super::describe_loop(cfg)),
        num(h),
        cfg.run.samples,
        cfg.run.switch_on_sample,
        num(cfg.run.switch_on_sample as f64 * h),
        esc(config_origin),
        esc(env!("CARGO_PKG_VERSION"))
    );
    table1(&mut s, report, sections);
    s.push_str(METRICS_NOTE);
    s.push_str("<p>The paper reports only OP, MV and PV amplitudes, ISE and IAE; period, valve travel and reversals are ours, \
                because a compensator that lowers the error by wearing the valve out is not a win.</p>\n");
    s.push_str("<h2>Choices and loose ends</h2>\n<p>Where the paper is silent or contradicts itself, this replication chose as follows (all settable in the configuration):</p>\n<ul class=\"choices\">\n");
    for c in &report.choices {
        let _ = writeln!(s, "<li>{}</li>", esc(c));
    }
    s.push_str("</ul>\n");
    if !comparisons.is_empty() {
        s.push_str("<h2>Comparisons (the paper’s Fig. 7 and 9 (e)–(g))</h2>\n");
        for f in comparisons {
            s.push_str(&figure(f));
        }
    }
    s.push_str("<h2>Metrics of every case</h2>\n");
    s.push_str(&metrics_table(sections));
    for sec in sections {
        s.push_str(&run_section(sec));
    }
    let _ = writeln!(
        s,
        "<h2>Experiment configuration</h2>\n<details><summary>{}</summary>\n<pre>{}</pre>\n</details>",
        esc(config_origin),
        esc(config_text)
    );
    s.push_str(FOOT);
    s
}

#[cfg(test)]
mod tests {
    use super::esc;

    #[test]
    fn escapes_markup() {
        assert_eq!(
            esc("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
    }
}
