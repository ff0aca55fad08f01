//! Cost of auto mode in the tick: `cargo bench --bench auto_assess` (results in docs/auto.md).
//!
//! * `assess::*`: one `Diagnoser::diagnose()` of a full window per iteration — what one auto-mode
//!   assessment costs in the tick that runs it — for windows of 500, 1000 (the default) and 4000
//!   samples, on the seed paper's sticky loop and on a
//!   linear-valve loop with a sinusoidal disturbance (verdict no stiction). Both oscillate in every
//!   window, so every index runs (the 500-sample window of the sticky loop is inconclusive).
//! * `per_sample::*`: `AutoLoop::on_sample` without an assessment (ring pushes and the state
//!   machine), the cost every other tick pays, beside `LoopCore::on_sample` for scale.
//!
//! Inputs are recorded closed-loop runs of `config/paper.toml`; the diagnoser's window is filled
//! before timing. Nothing allocates inside the timed closures (tests/it/alloc_free.rs and
//! tests/it/auto_no_alloc.rs check that).

use divan::{black_box, Bencher};
use std::path::Path;
use stictiond::compensator::Method;
use stictiond::config::{self, AutoConfig, SimConfig};
use stictiond::daemon::auto::{AssessScratch, AutoLoop};
use stictiond::daemon::rt::now_ns;
use stictiond::diagnosis::{Design, Diagnoser, DiagnosisConfig, Reason, Verdict};
use stictiond::loop_core::LoopCore;
use stictiond::sim::{simulate, Sample};
use stictiond::valve::ModelKind;

fn main() {
    divan::main();
}

const WINDOWS: [usize; 3] = [500, 1000, 4000];

/// Windows of issue 15's cost target (one assessment ≤ 2 ms for 1 000–10 000 samples).
const WINDOWS_15: [usize; 4] = [1000, 2000, 5000, 10_000];

fn paper() -> SimConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml");
    let mut c: SimConfig = config::load(&path).unwrap_or_else(|e| panic!("{e}"));
    c.compensator = Method::None;
    c.run.samples = 12_000;
    c
}

fn record(sticky: bool) -> Vec<Sample> {
    let mut c = paper();
    if !sticky {
        c.valve.model = ModelKind::Linear;
        c.disturbance.sine_amplitude = 3.0;
        c.disturbance.sine_period = 60.0;
    }
    simulate(&c).unwrap()
}

fn filled(window: usize, sticky: bool) -> Diagnoser {
    filled_with(window, sticky, DiagnosisConfig::default())
}

fn filled_with(window: usize, sticky: bool, cfg: DiagnosisConfig) -> Diagnoser {
    let run = record(sticky);
    let mut d = Diagnoser::new(window, 1.0, cfg);
    for s in &run[run.len() - window..] {
        d.push(s.sp, s.pv, s.op);
    }
    // The loop oscillates in every window measured, so every index runs.
    let diag = d.diagnose();
    assert_eq!(diag.reason, Reason::Votes, "window {window}");
    if !sticky && cfg.design != Design::Learned {
        assert_eq!(diag.verdict, Verdict::NoStiction, "window {window}");
    }
    eprintln!(
        "{} window {window}, sticky {sticky}: {:?}, decimation {}",
        cfg.design.name(),
        diag.verdict,
        diag.decimation
    );
    d
}

mod assess {
    use super::*;

    #[divan::bench(args = WINDOWS, sample_count = 40, sample_size = 1)]
    fn sticky_loop(bencher: Bencher, window: usize) {
        let mut d = filled(window, true);
        bencher.bench_local(|| black_box(&mut d).diagnose().verdict);
    }

    #[divan::bench(args = WINDOWS, sample_count = 40, sample_size = 1)]
    fn disturbed_linear_loop(bencher: Bencher, window: usize) {
        let mut d = filled(window, false);
        bencher.bench_local(|| black_box(&mut d).diagnose().verdict);
    }
}

/// The learned verdict (shipped) beside the old evidence-score design, same windows, same run.
mod assess_15 {
    use super::*;

    #[divan::bench(args = WINDOWS_15, sample_count = 30, sample_size = 1)]
    fn learned_sticky(bencher: Bencher, window: usize) {
        let mut d = filled_with(window, true, DiagnosisConfig::with_design(Design::Learned));
        bencher.bench_local(|| black_box(&mut d).diagnose().verdict);
    }

    #[divan::bench(args = WINDOWS_15, sample_count = 30, sample_size = 1)]
    fn learned_linear(bencher: Bencher, window: usize) {
        let mut d = filled_with(window, false, DiagnosisConfig::with_design(Design::Learned));
        bencher.bench_local(|| black_box(&mut d).diagnose().verdict);
    }

    #[divan::bench(args = WINDOWS_15, sample_count = 30, sample_size = 1)]
    fn old_coupling_score_sticky(bencher: Bencher, window: usize) {
        let mut d = filled_with(
            window,
            true,
            DiagnosisConfig::with_design(Design::CouplingScore),
        );
        bencher.bench_local(|| black_box(&mut d).diagnose().verdict);
    }

    #[divan::bench(args = WINDOWS_15, sample_count = 30, sample_size = 1)]
    fn old_coupling_score_linear(bencher: Bencher, window: usize) {
        let mut d = filled_with(
            window,
            false,
            DiagnosisConfig::with_design(Design::CouplingScore),
        );
        bencher.bench_local(|| black_box(&mut d).diagnose().verdict);
    }
}

mod per_sample {
    use super::*;

    #[divan::bench(sample_count = 100, sample_size = 10_000)]
    fn auto_loop_on_sample(bencher: Bencher) {
        let run = record(true);
        let cfg = AutoConfig::default();
        let mut a = AutoLoop::new(&cfg, 1.0, 0);
        let mut scratch = AssessScratch::new(cfg.window as usize, cfg.max_window() as usize);
        let mut i = 0usize;
        bencher.bench_local(|| {
            let s = &run[i % run.len()];
            i += 1;
            black_box(&mut a)
                .on_sample(
                    black_box(s.sp),
                    s.pv,
                    s.op,
                    s.op,
                    false,
                    now_ns,
                    &mut scratch,
                )
                .assessed
        });
    }

    #[divan::bench(sample_count = 100, sample_size = 10_000)]
    fn loop_core_on_sample(bencher: Bencher) {
        let run = record(true);
        let mut c = LoopCore::new(&Method::None, 1.0, Default::default(), true, None);
        let mut i = 0u64;
        bencher.bench_local(|| {
            let s = &run[i as usize % run.len()];
            i += 1;
            black_box(&mut c).on_sample(i, black_box(s.op)).u
        });
    }
}
