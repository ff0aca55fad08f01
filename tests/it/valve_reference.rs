//! The Choudhury model against two runs of an independent implementation (DESIGN.md §6).
//!
//! `../shared/data/valve_reference/` (beside the clone; `$STICTIOND_DATA/valve_reference` if that is
//! set) holds the reference's sample-by-sample output as `k,x,y`, row 0 being the initial state. Its
//! README says every number is the shortest decimal that reads back to the same IEEE-754 double, and
//! Rust's `f64::from_str` is correctly rounded, so the doubles are the reference's own: the outputs are
//! compared for exact equality (bit for bit), not to a tolerance. The files are shared data and are
//! not copied into this repository; without them these tests fail, they do not skip.

use std::path::PathBuf;
use stictiond::valve::{Choudhury, Span, StictionModel};

/// The reference runs' directory; panics (fails the test) if it is not there.
fn reference_dir() -> PathBuf {
    let dir = std::env::var_os("STICTIOND_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"))
        .join("valve_reference");
    assert!(
        dir.is_dir(),
        "no Choudhury reference runs at {}: these tests need the project's shared/ directory beside \
         the clone (or $STICTIOND_DATA pointing at shared/data)",
        dir.display()
    );
    dir
}

/// Reads a `k,x,y` file: (x, y) per row, checking that k counts 0, 1, 2, ...
fn read_run(name: &str) -> Vec<(f64, f64)> {
    let path = reference_dir().join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("k,x,y"), "{}: header", path.display());
    lines
        .enumerate()
        .map(|(i, line)| {
            let f: Vec<&str> = line.split(',').collect();
            assert_eq!(f.len(), 3, "{}: row {i}: {line}", path.display());
            assert_eq!(
                f[0].parse::<usize>(),
                Ok(i),
                "{}: row {i}: k",
                path.display()
            );
            let num = |s: &str| {
                s.parse::<f64>()
                    .unwrap_or_else(|e| panic!("{}: row {i}: {s}: {e}", path.display()))
            };
            (num(f[1]), num(f[2]))
        })
        .collect()
}

/// Replays the run through our model (S, J as given; span 0–100 %, which the runs stay inside) and
/// asserts every output sample equals the reference's exactly, naming the first k that does not.
fn replay(name: &str, s: f64, j: f64, rows: usize) {
    let run = read_run(name);
    assert_eq!(run.len(), rows, "{name}: rows");
    assert!(
        run.iter().all(|&(x, _)| (0.0..=100.0).contains(&x)),
        "{name}: input leaves the span, the span clip would make the comparison meaningless"
    );
    let mut valve = Choudhury::new(s, j, Span::default());
    let got: Vec<f64> = run.iter().map(|&(x, _)| valve.step(x)).collect();
    let bad: Vec<usize> = (0..run.len())
        .filter(|&k| got[k].to_bits() != run[k].1.to_bits())
        .collect();
    if let Some(&k) = bad.first() {
        let from = k.saturating_sub(2);
        let context: Vec<String> = (from..(k + 2).min(run.len()))
            .map(|i| format!("k={i} x={} ref y={} ours y={}", run[i].0, run[i].1, got[i]))
            .collect();
        panic!(
            "{name}: {} of {} samples differ from the reference; first at k = {k}:\n  {}",
            bad.len(),
            run.len(),
            context.join("\n  ")
        );
    }
    // The runs exercise sticking and slipping, not only tracking: some samples are stuck.
    let stuck = (1..run.len()).filter(|&k| got[k] == got[k - 1]).count();
    assert!(stuck > 10, "{name}: only {stuck} stuck samples");
}

#[test]
fn choudhury_matches_the_reference_on_a_sine() {
    replay("choudhury_sine_S5_J4.csv", 5.0, 4.0, 600);
}

#[test]
fn choudhury_matches_the_reference_on_a_random_walk() {
    replay("choudhury_randwalk_S5_J4.csv", 5.0, 4.0, 1000);
}
