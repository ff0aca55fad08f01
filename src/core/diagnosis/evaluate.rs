//! Evaluation of the verdict on the labelled industrial data set (`manifest.csv` plus one CSV per
//! loop, see the data set's README).
//!
//! * Files labelled `unknown` and files with a `data_quality_flag` are left out.
//! * Truth is binary: `stiction` versus not (`nostiction` and `other-cause`).
//! * A verdict of *inconclusive* counts as "not stiction" in the primary score (the daemon would not
//!   switch a compensator on); the share of inconclusive verdicts is reported beside it.
//! * Several files can be runs or windows of one physical loop, so every `loop_group` has weight 1,
//!   shared equally by its files ("loop-weighted"); file-level counts are reported too.
//! * Balanced accuracy = (true-positive rate + true-negative rate) / 2.
//!
//! The loop type comes from the manifest's `loop_type`; where that is "not stated", a level loop is
//! taken as integrating and every other loop as self-regulating (the usual assumption for flow,
//! pressure, temperature and quality loops), unless an override is given.

use super::{diagnose, Design, Diagnosis, DiagnosisConfig, LoopData, LoopType, Verdict};
use serde::Serialize;
use std::collections::BTreeMap;

/// The manifest columns the evaluation uses.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ManifestRow {
    /// File name in the data directory.
    pub file: String,
    /// `isdb`, `sacac` or `stictiongpt`.
    pub source: String,
    /// `stiction`, `nostiction`, `other-cause` or `unknown`.
    pub label: String,
    /// `stated`, `likely`, …
    pub label_confidence: String,
    /// Physical loop the file belongs to.
    pub loop_group: String,
    /// `self-regulating`, `integrating` or `not stated…`.
    pub loop_type: String,
    /// flow, level, pressure, …
    pub measurement: String,
    /// Non-empty if the file has a known data problem.
    pub data_quality_flag: String,
}

/// The loop type of a manifest row: its `loop_type` if stated, else integrating for level loops
/// and self-regulating otherwise.
pub fn loop_type_of(row: &ManifestRow) -> LoopType {
    let lt = row.loop_type.to_ascii_lowercase();
    if lt.starts_with("self-regulating") {
        LoopType::SelfRegulating
    } else if lt.starts_with("integrating")
        || lt.contains("level")
        || row.measurement.to_ascii_lowercase().starts_with("level")
    {
        LoopType::Integrating
    } else {
        LoopType::SelfRegulating
    }
}

/// Truth classes of the confusion matrix (rows).
pub const TRUTH: [&str; 3] = ["stiction", "nostiction", "other-cause"];
/// Predicted classes of the confusion matrix (columns).
pub const PREDICTED: [&str; 3] = ["stiction", "no stiction", "inconclusive"];

/// One evaluated file.
#[derive(Debug, Clone, Serialize)]
pub struct FileResult {
    /// The manifest row.
    pub row: ManifestRow,
    /// Loop type used.
    pub loop_type: LoopType,
    /// Weight of the file in loop-weighted counts (1 / files of its loop group).
    pub weight: f64,
    /// The diagnosis.
    pub diagnosis: Diagnosis,
}

/// Confusion matrix and scores of one source (or of all).
#[derive(Debug, Clone, Serialize)]
pub struct Score {
    /// `isdb`, `sacac`, `stictiongpt` or `all`.
    pub source: String,
    /// Files evaluated.
    pub files: usize,
    /// Loop groups evaluated.
    pub loops: usize,
    /// Loop-weighted counts `[truth][predicted]` (rows [`TRUTH`], columns [`PREDICTED`]).
    pub loop_confusion: [[f64; 3]; 3],
    /// File counts `[truth][predicted]`.
    pub file_confusion: [[usize; 3]; 3],
    /// Balanced accuracy, loop-weighted, inconclusive = not stiction (None if a class is empty).
    pub balanced_accuracy: Option<f64>,
    /// Balanced accuracy over files, inconclusive = not stiction.
    pub balanced_accuracy_files: Option<f64>,
    /// Balanced accuracy, loop-weighted, over decided verdicts only.
    pub balanced_accuracy_decided: Option<f64>,
    /// Loop-weighted share of inconclusive verdicts.
    pub inconclusive_share: f64,
    /// Loop-weighted balanced accuracy of each single index used alone (its stiction vote =
    /// stiction, anything else = not), and of the oscillation gate alone (oscillating = stiction),
    /// in the order of [`SINGLE`].
    pub single: [Option<f64>; 6],
}

/// Names of the single-index scores in [`Score::single`].
pub const SINGLE: [&str; 6] = [
    "oscillating",
    "curve fit",
    "Horch CCF",
    "2nd difference",
    "coupling",
    "NGI/NLI",
];

fn single_votes(d: &Diagnosis) -> [bool; 6] {
    let ix = &d.indices;
    let s = |v: Option<super::Vote>| v == Some(super::Vote::Stiction);
    [
        d.oscillation.oscillating,
        s(ix.curve_fit.map(|i| i.vote)),
        s(ix.cross_correlation.map(|i| i.vote)),
        s(ix.second_difference.map(|i| i.vote)),
        s(ix.coupling.map(|i| i.vote)),
        s(ix.nonlinearity.map(|i| i.vote)),
    ]
}

/// A left-out file and why.
#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    /// File name.
    pub file: String,
    /// Reason.
    pub reason: String,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Data directory.
    pub data_dir: String,
    /// Loop-type override, if any.
    pub loop_type_override: Option<LoopType>,
    /// How the verdicts were formed.
    pub design: Design,
    /// Evaluated files.
    pub files: Vec<FileResult>,
    /// Left-out files.
    pub skipped: Vec<Skipped>,
    /// Scores per source, then `all`.
    pub scores: Vec<Score>,
}

fn truth_index(label: &str) -> Option<usize> {
    TRUTH.iter().position(|t| *t == label)
}

fn predicted_index(v: Verdict) -> usize {
    match v {
        Verdict::Stiction => 0,
        Verdict::NoStiction => 1,
        Verdict::Inconclusive => 2,
    }
}

fn balanced(m: &[[f64; 3]; 3], decided_only: bool) -> Option<f64> {
    let pos_total = if decided_only {
        m[0][0] + m[0][1]
    } else {
        m[0].iter().sum()
    };
    let neg_rows = [m[1], m[2]];
    let neg_total: f64 = neg_rows
        .iter()
        .map(|r| {
            if decided_only {
                r[0] + r[1]
            } else {
                r.iter().sum()
            }
        })
        .sum();
    if pos_total <= 0.0 || neg_total <= 0.0 {
        return None;
    }
    let tpr = m[0][0] / pos_total;
    let tnr = neg_rows
        .iter()
        .map(|r| if decided_only { r[1] } else { r[1] + r[2] })
        .sum::<f64>()
        / neg_total;
    Some((tpr + tnr) / 2.0)
}

fn score(source: &str, files: &[&FileResult]) -> Score {
    let mut lc = [[0.0; 3]; 3];
    let mut fc = [[0usize; 3]; 3];
    let mut groups = std::collections::BTreeSet::new();
    for f in files {
        let Some(t) = truth_index(&f.row.label) else {
            continue;
        };
        let p = predicted_index(f.diagnosis.verdict);
        lc[t][p] += f.weight;
        fc[t][p] += 1;
        groups.insert(f.row.loop_group.clone());
    }
    let fm = fc.map(|r| r.map(|v| v as f64));
    let mut single = [None; 6];
    for (k, out) in single.iter_mut().enumerate() {
        let mut m = [[0.0; 3]; 3];
        for f in files {
            let Some(t) = truth_index(&f.row.label) else {
                continue;
            };
            let p = if single_votes(&f.diagnosis)[k] { 0 } else { 1 };
            m[t][p] += f.weight;
        }
        *out = balanced(&m, false);
    }
    let total: f64 = lc.iter().flatten().sum();
    let inconc: f64 = lc.iter().map(|r| r[2]).sum();
    Score {
        source: source.to_string(),
        files: files.len(),
        loops: groups.len(),
        loop_confusion: lc,
        file_confusion: fc,
        balanced_accuracy: balanced(&lc, false),
        balanced_accuracy_files: balanced(&fm, false),
        balanced_accuracy_decided: balanced(&lc, true),
        inconclusive_share: if total > 0.0 { inconc / total } else { 0.0 },
        single,
    }
}

/// Runs the diagnosis on every labelled, unflagged file of the data set in `data_dir` (its
/// `manifest` rows; `load` reads one file by its manifest name) and scores it per source.
/// `sources`: the sources to evaluate (empty: all); files of other sources are neither loaded nor
/// diagnosed, so a held-out source stays unseen. `progress` is called with each file name before
/// it is diagnosed. `design`: how the verdict is formed (the shipped one by default).
pub fn evaluate(
    data_dir: &str,
    manifest: Vec<ManifestRow>,
    mut load: impl FnMut(&str) -> Result<LoopData, String>,
    loop_type_override: Option<LoopType>,
    design: Design,
    sources: &[String],
    mut progress: impl FnMut(&str),
) -> Evaluation {
    let mut skipped = Vec::new();
    let mut chosen = Vec::new();
    for row in manifest {
        if !sources.is_empty() && !sources.iter().any(|s| s == &row.source) {
            continue;
        }
        if row.label == "unknown" {
            skipped.push(Skipped {
                file: row.file,
                reason: "label unknown".into(),
            });
        } else if !row.data_quality_flag.is_empty() {
            skipped.push(Skipped {
                reason: format!("data_quality_flag: {}", row.data_quality_flag),
                file: row.file,
            });
        } else if truth_index(&row.label).is_none() {
            skipped.push(Skipped {
                reason: format!("label {:?} not in {TRUTH:?}", row.label),
                file: row.file,
            });
        } else {
            chosen.push(row);
        }
    }
    let mut group_size: BTreeMap<String, usize> = BTreeMap::new();
    for r in &chosen {
        *group_size.entry(r.loop_group.clone()).or_default() += 1;
    }
    let mut files = Vec::new();
    for row in chosen {
        progress(&row.file);
        let data = match load(&row.file) {
            Ok(d) => d,
            Err(e) => {
                skipped.push(Skipped {
                    reason: format!("cannot read: {e}"),
                    file: row.file,
                });
                continue;
            }
        };
        let loop_type = loop_type_override.unwrap_or_else(|| loop_type_of(&row));
        let cfg = DiagnosisConfig {
            loop_type,
            ..DiagnosisConfig::with_design(design)
        };
        let diagnosis = diagnose(&data.sp, &data.pv, &data.op, data.sample_time, &cfg);
        files.push(FileResult {
            weight: 1.0 / group_size[&row.loop_group] as f64,
            row,
            loop_type,
            diagnosis,
        });
    }
    let mut scores = Vec::new();
    let mut sources: Vec<String> = files.iter().map(|f| f.row.source.clone()).collect();
    sources.sort();
    sources.dedup();
    for s in &sources {
        let sel: Vec<&FileResult> = files.iter().filter(|f| &f.row.source == s).collect();
        scores.push(score(s, &sel));
    }
    let all: Vec<&FileResult> = files.iter().collect();
    scores.push(score("all", &all));
    Evaluation {
        data_dir: data_dir.to_string(),
        loop_type_override,
        design,
        files,
        skipped,
        scores,
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.3}"))
}

/// Plain-text report: per-file verdicts, then per-source confusion matrices and scores.
pub fn format_report(ev: &Evaluation, per_file: bool) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "design: {}", ev.design.name());
    if per_file {
        let _ = writeln!(
            s,
            "{:<58} {:<11} {:<4} {:<13} {:>6} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7} {:>6}",
            "file",
            "label",
            "type",
            "verdict",
            "score",
            "T[s]",
            "SI",
            "|dphi|",
            "2nd",
            "coupl",
            "NGI",
            "NLI"
        );
        for f in &ev.files {
            let d = &f.diagnosis;
            let ix = &d.indices;
            let _ = writeln!(
                s,
                "{:<58} {:<11} {:<4} {:<13} {:>6} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7} {:>6}",
                f.row.file,
                f.row.label,
                match f.loop_type {
                    LoopType::SelfRegulating => "SR",
                    LoopType::Integrating => "INT",
                    LoopType::Unknown => "?",
                },
                d.verdict.name(),
                d.score.map_or("-".into(), |v| format!("{v:+.2}")),
                d.oscillation
                    .period_s
                    .map_or("-".into(), |p| format!("{:.0}", p.value)),
                ix.curve_fit
                    .map_or("-".into(), |i| format!("{:.2}", i.result.fit.si)),
                ix.cross_correlation
                    .map_or("-".into(), |i| format!("{:.2}", i.result.phase.abs())),
                ix.second_difference
                    .map_or("-".into(), |i| format!("{:.3}", i.result.camel_gain)),
                ix.coupling
                    .map_or("-".into(), |i| i.vote.name().to_string()),
                ix.nonlinearity
                    .map_or("-".into(), |i| format!("{:.4}", i.result.ngi)),
                ix.nonlinearity
                    .map_or("-".into(), |i| format!("{:.3}", i.result.nli)),
            );
        }
        let _ = writeln!(s);
    }
    for sc in &ev.scores {
        let _ = writeln!(
            s,
            "== {} ({} files, {} loops) ==",
            sc.source, sc.files, sc.loops
        );
        let _ = writeln!(
            s,
            "  {:<12} {:>18} {:>18} {:>18}",
            "truth \\ said", PREDICTED[0], PREDICTED[1], PREDICTED[2]
        );
        for (t, name) in TRUTH.iter().enumerate() {
            let _ = writeln!(
                s,
                "  {:<12} {:>10.2} ({:>4}) {:>10.2} ({:>4}) {:>10.2} ({:>4})",
                name,
                sc.loop_confusion[t][0],
                sc.file_confusion[t][0],
                sc.loop_confusion[t][1],
                sc.file_confusion[t][1],
                sc.loop_confusion[t][2],
                sc.file_confusion[t][2],
            );
        }
        let _ = writeln!(
            s,
            "  balanced accuracy: {} loop-weighted, {} per file, {} decided only; inconclusive {:.0} %",
            opt(sc.balanced_accuracy),
            opt(sc.balanced_accuracy_files),
            opt(sc.balanced_accuracy_decided),
            100.0 * sc.inconclusive_share
        );
        let singles: Vec<String> = SINGLE
            .iter()
            .zip(&sc.single)
            .map(|(n, v)| format!("{n} {}", opt(*v)))
            .collect();
        let _ = writeln!(
            s,
            "  single index alone (loop-weighted): {}",
            singles.join(", ")
        );
    }
    let _ = writeln!(
        s,
        "(counts: loop-weighted, each loop group weighs 1; in parentheses: files. Left out: {} files)",
        ev.skipped.len()
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_accuracy_counts_inconclusive_as_negative() {
        // 2 stiction loops: 1 found, 1 inconclusive; 2 others: both said no stiction.
        let m = [[1.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        // TPR = 0.5; TNR = (0 + 1)/2 — the nostiction loop called stiction is a false positive.
        assert_eq!(balanced(&m, false), Some(0.5 * (0.5 + 0.5)));
        assert_eq!(balanced(&m, true), Some(0.5 * (1.0 + 0.0)));
    }

    #[test]
    fn loop_type_rules() {
        let mut r = ManifestRow {
            file: String::new(),
            source: String::new(),
            label: String::new(),
            label_confidence: String::new(),
            loop_group: String::new(),
            loop_type: "not stated".into(),
            measurement: "level".into(),
            data_quality_flag: String::new(),
        };
        assert_eq!(loop_type_of(&r), LoopType::Integrating);
        r.measurement = "flow".into();
        assert_eq!(loop_type_of(&r), LoopType::SelfRegulating);
        r.loop_type = "integrating".into();
        assert_eq!(loop_type_of(&r), LoopType::Integrating);
    }
}
