//! Figures and HTML reports: files are written, decode as PNGs of the stated size, are not blank,
//! show the data series and rendered text, and the HTML references every figure. Plus the CLI's
//! `plantsim report` and `plantsim paper --report`, and its errors for bad CSVs.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use stictiond::config::{self, SimConfig};
use stictiond::report::{self, AnalysedRun, Figure, RunOptions, RunParams, EXIT_DATA};

fn paper_config() -> SimConfig {
    config::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/paper.toml"
    )))
    .unwrap()
}

/// A decoded RGB(A) image.
struct Image {
    width: u32,
    height: u32,
    /// RGB triples, row-major.
    rgb: Vec<[u8; 3]>,
}

fn decode_png(path: &Path) -> Image {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => panic!("{}: unexpected colour type {other:?}", path.display()),
    };
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    let rgb = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    Image {
        width: info.width,
        height: info.height,
        rgb,
    }
}

impl Image {
    /// Fraction of pixels with real ink: not white, and darker or more saturated than the light
    /// grey of the grid and the legend background.
    fn ink_fraction(&self) -> f64 {
        let ink = |p: &&[u8; 3]| p.iter().any(|&v| v < 200);
        self.rgb.iter().filter(ink).count() as f64 / self.rgb.len() as f64
    }

    fn distinct_colours(&self) -> usize {
        self.rgb.iter().collect::<HashSet<_>>().len()
    }

    /// Pixels within a small distance of `c`.
    fn count_near(&self, c: [u8; 3]) -> usize {
        self.rgb
            .iter()
            .filter(|p| {
                p.iter()
                    .zip(c)
                    .all(|(a, b)| (*a as i32 - b as i32).abs() <= 12)
            })
            .count()
    }

    /// Dark pixels (text) in rows `rows`.
    fn dark_in_rows(&self, rows: std::ops::Range<u32>) -> usize {
        let w = self.width as usize;
        rows.flat_map(|y| self.rgb[y as usize * w..(y as usize + 1) * w].iter())
            .filter(|p| p.iter().all(|&v| v < 110))
            .count()
    }

    /// Not blank: a fair share of ink and more than a few colours (anti-aliased lines and text).
    fn looks_drawn(&self) -> bool {
        self.ink_fraction() > 0.02 && self.distinct_colours() > 20
    }
}

const BLUE: [u8; 3] = [31, 119, 180];
const RED: [u8; 3] = [214, 39, 40];
const GREEN: [u8; 3] = [44, 160, 44];

fn check_figure(dir: &Path, f: &Figure) -> Image {
    let img = decode_png(&dir.join(&f.png));
    assert_eq!((img.width, img.height), (f.width, f.height), "{}", f.png);
    assert!(
        img.looks_drawn(),
        "{}: looks blank (ink {:.4}, {} colours)",
        f.png,
        img.ink_fraction(),
        img.distinct_colours()
    );
    // Every figure draws its first series (OP, or the first run) in blue.
    assert!(img.count_near(BLUE) > 1000, "{}: no data drawn", f.png);
    // The title is text in the top rows: it must have been rendered with the embedded font.
    assert!(img.dark_in_rows(0..45) > 300, "{}: no title text", f.png);
    let svg = std::fs::read_to_string(dir.join(&f.svg)).unwrap();
    assert!(svg.starts_with("<svg"), "{}", f.svg);
    assert!(svg.contains(&format!("width=\"{}\"", f.width)), "{}", f.svg);
    assert!(
        svg.contains("<text") && svg.contains("<polyline"),
        "{}",
        f.svg
    );
    img
}

#[test]
fn blank_image_is_recognised() {
    // The blankness check must be able to fail.
    let white = Image {
        width: 10,
        height: 10,
        rgb: vec![[255, 255, 255]; 100],
    };
    assert!(!white.looks_drawn());
    // Only a light-grey grid is blank too.
    let grid = Image {
        width: 10,
        height: 10,
        rgb: (0..100u8)
            .map(|i| {
                if i % 3 == 0 {
                    [240, 240, 240]
                } else {
                    [255; 3]
                }
            })
            .collect(),
    };
    assert!(!grid.looks_drawn());
}

#[test]
fn paper_report_has_every_figure_table1_and_choices() {
    let cfg = paper_config();
    let (rep, samples) = stictiond::paper::run_with_samples(&cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = report::write_paper_report(
        &cfg,
        "config/paper.toml",
        "# text",
        &rep,
        &samples,
        dir.path(),
    )
    .unwrap();
    let n = rep.cases.len();
    // Three figures per case and one comparison per compensated case.
    assert_eq!(out.figures.len(), 3 * n + (n - 1));
    let html = std::fs::read_to_string(&out.html).unwrap();
    for f in &out.figures {
        let img = check_figure(dir.path(), f);
        if f.png.ends_with("-timeseries.png") || f.png.starts_with("compare-") {
            for (name, c) in [("OP", BLUE), ("MV", RED), ("PV", GREEN)] {
                if f.png.starts_with("compare-") && name != "OP" {
                    continue;
                }
                assert!(
                    img.count_near(c) > 1500,
                    "{}: {name} series not drawn",
                    f.png
                );
            }
        }
        assert!(html.contains(&format!("src=\"{}\"", f.png)), "{}", f.png);
        assert!(html.contains(&format!("href=\"{}\"", f.svg)), "{}", f.svg);
    }
    // Our Table 1 beside the paper's, and the choices in words.
    for v in [
        "8.477", "3.88", "8.546", "130.2", "11.41", "946.5", "2.2755", "56.98",
    ] {
        assert!(
            html.contains(&format!("<td class=\"paper\">{v}</td>")),
            "paper value {v}"
        );
    }
    for c in &rep.cases {
        assert!(
            html.contains(&format!("{:.3}", c.measured.pv_amplitude)),
            "{}",
            c.label
        );
    }
    for c in &rep.choices {
        let escaped = c.replace('&', "&amp;").replace('\'', "&#39;");
        assert!(html.contains(&escaped), "choice missing: {c}");
    }
    // Each case's CSV reads back, and its sidecar reproduces the paper's metrics.
    for (c, s) in rep.cases.iter().zip(&samples) {
        let stem = report::slug(&c.label);
        let csv = dir.path().join(format!("{stem}.csv"));
        let run = report::read_run_csv(&csv).unwrap();
        assert_eq!(run.len(), s.len());
        let params = RunParams::find(&csv, None).unwrap().expect("sidecar");
        assert!(
            params.config.is_ok(),
            "{stem}.toml: {:?}",
            params.config.err()
        );
        let a = AnalysedRun::new(run, Some(params), &RunOptions::default());
        assert_eq!(a.metrics, c.measured, "{stem}");
        assert!(html.contains(&format!("href=\"{stem}.csv\"")));
    }
    assert!(dir.path().join("table1.txt").is_file());
}

fn write_knocker_run(dir: &Path) -> PathBuf {
    let mut cfg = paper_config();
    cfg.compensator = cfg.paper.as_ref().unwrap().cases[1].compensator.clone();
    cfg.paper = None;
    let samples = stictiond::sim::simulate(&cfg).unwrap();
    let csv = dir.join("knocker run.csv");
    report::write_samples_csv(&csv, &samples).unwrap();
    csv
}

#[test]
fn run_report_of_a_csv_without_config_finds_switch_on_from_fk() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_knocker_run(dir.path());
    let run = report::read_run_csv(&csv).unwrap();
    let a = AnalysedRun::new(run, None, &RunOptions::default());
    let on = a.switch_on.expect("switch-on found from fk");
    assert!((186..=191).contains(&on.index), "{}", on.index);
    assert_eq!(a.sample_time, 1.0);
    assert_eq!(a.metrics.window.end, 1200);
    let out_dir = dir.path().join("out");
    let out = report::write_run_report(&[a], &out_dir).unwrap();
    assert_eq!(out.figures.len(), 3, "one run: no comparison");
    let html = std::fs::read_to_string(&out.html).unwrap();
    for f in &out.figures {
        check_figure(&out_dir, f);
        assert!(html.contains(&format!("src=\"{}\"", f.png)));
    }
    assert!(out.figures[0].png.starts_with("knocker-run-"));
    assert!(html.contains("No parameters known"));
}

#[test]
fn historian_export_without_valve_columns_skips_the_valve_plot() {
    let dir = tempfile::tempdir().unwrap();
    // Two limit cycles (OP leads PV by about a quarter period), the second one smaller.
    let export = |gain: f64| {
        let mut text = String::from("t_s,sp,pv,op,quality\n");
        for k in 0..600 {
            let t = k as f64 * 2.0;
            let pv = gain * 3.0 * (t / 40.0).sin();
            let op = 50.0 + gain * 2.0 * (t / 40.0 + 1.4).sin();
            let _ = std::fmt::Write::write_fmt(&mut text, format_args!("{t},0,{pv},{op},ok\n"));
        }
        text
    };
    let a_path = dir.path().join("plant a.csv");
    let b_path = dir.path().join("plant-b.csv");
    std::fs::write(&a_path, export(1.0)).unwrap();
    std::fs::write(&b_path, export(0.4)).unwrap();
    let runs: Vec<AnalysedRun> = [&a_path, &b_path]
        .iter()
        .map(|p| {
            AnalysedRun::new(
                report::read_run_csv(p).unwrap(),
                None,
                &RunOptions::default(),
            )
        })
        .collect();
    assert_eq!(runs[0].sample_time, 2.0);
    assert!(runs[0].switch_on.is_none());
    let out_dir = dir.path().join("out");
    let out = report::write_run_report(&runs, &out_dir).unwrap();
    let names: Vec<&str> = out.figures.iter().map(|f| f.png.as_str()).collect();
    assert_eq!(
        names,
        vec![
            "plant-a-timeseries.png",
            "plant-a-pv-op.png",
            "plant-b-timeseries.png",
            "plant-b-pv-op.png",
            "compare.png"
        ]
    );
    let html = std::fs::read_to_string(&out.html).unwrap();
    for f in &out.figures {
        check_figure(&out_dir, f);
        assert!(html.contains(&format!("src=\"{}\"", f.png)));
    }
    assert!(!html.contains("op-mv"));
}

#[test]
fn parameters_that_are_not_a_loop_config_are_shown_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_knocker_run(dir.path());
    let side = RunParams::sidecar_path(&csv);
    assert_eq!(side.file_name().unwrap(), "knocker run.toml");
    std::fs::write(&side, "plant = \"unit 7 <east>\"\n").unwrap();
    let params = RunParams::find(&csv, None).unwrap().expect("sidecar found");
    assert!(params.config.is_err());
    let a = AnalysedRun::new(
        report::read_run_csv(&csv).unwrap(),
        Some(params),
        &RunOptions::default(),
    );
    assert_eq!(a.sample_time_from, report::Provenance::Data);
    let out = report::write_run_report(&[a], &dir.path().join("out")).unwrap();
    let html = std::fs::read_to_string(out.html).unwrap();
    assert!(html.contains("not a stictiond loop configuration"));
    assert!(html.contains("plant = &quot;unit 7 &lt;east&gt;&quot;"));
}

fn plantsim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_plantsim"))
}

#[test]
fn cli_report_uses_config_and_switch_on() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_knocker_run(dir.path());
    let out_dir = dir.path().join("rep");
    let o = plantsim()
        .arg("report")
        .arg(&csv)
        .arg(&csv)
        .args([
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"),
        ])
        .args(["--switch-on", "186"])
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    // Two runs of the same file: distinct stems, a comparison, the config shown.
    for f in [
        "knocker-run-timeseries.png",
        "knocker-run-2-timeseries.png",
        "compare.png",
    ] {
        assert!(html.contains(f), "{f}");
        assert!(out_dir.join(f).is_file(), "{f}");
    }
    assert!(html.contains("t = 186 s, sample 186 (from command-line option)"));
    assert!(html.contains("samples [400, 1200)"));
    assert!(html.contains("[[paper.case]]"), "config text shown");
}

#[test]
fn cli_report_errors_name_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "k,t,sp,pv,op\n0,0,0,0,50\n1,1,0,x1,50\n").unwrap();
    let o = plantsim()
        .arg("report")
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("o"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(EXIT_DATA));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.csv:3: column \"pv\": \"x1\" is not a number"),
        "{err}"
    );

    std::fs::write(&bad, "k,t,sp,op\n0,0,0,50\n1,1,0,50\n").unwrap();
    let o = plantsim()
        .arg("report")
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("o"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(EXIT_DATA));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.csv:1: missing required column \"pv\""),
        "{err}"
    );
}

#[test]
fn cli_paper_report_writes_the_replication() {
    let dir = tempfile::tempdir().unwrap();
    let o = plantsim()
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["paper", "--report"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("knocker"));
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    assert!(html.contains("Table 1: ours beside the paper"));
    for f in [
        "none.csv",
        "knocker.csv",
        "compare-knocker.png",
        "table1.txt",
    ] {
        assert!(dir.path().join(f).is_file(), "{f}");
    }
}
