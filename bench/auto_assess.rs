//! Cost of auto mode in the tick: `cargo bench --bench auto_assess` (results in bench/RESULTS.md,
//! section "issue 15", and docs/auto.md).
//!
//! * `assess::*`: one `Diagnoser::diagnose()` of a full window per iteration — what one auto-mode
//!   assessment costs in the tick that runs it — for windows of 1 000, 3 000 and 10 000 samples
//!   (issue 15's target: ≤ 2 ms), on the seed paper's sticky loop and on a linear-valve loop with
//!   a sinusoidal disturbance; beside it, in the same run, `reference_mean_variance`: one plain
//!   mean and variance pass over the same three windows (the floor any assessment pays to read
//!   its window), so that a loaded machine shows in both.
//! * `fft::*`: the transforms of the correlations at the lengths those windows use
//!   (next power of two ≥ 2·window: 2048, 8192, 32768): the hand-written radix-2 complex FFT the
//!   project had (kept here as `Radix2`, the reference), `rustfft`'s complex FFT (`Fft`, used for
//!   the coupling and bicoherence segments) and `realfft`'s real FFT (`RealFft`, used by the
//!   `Correlator`), each one forward and one inverse transform after planning.
//! * `per_sample::*`: `AutoLoop::on_sample` without an assessment (ring pushes and the state
//!   machine), the cost every other tick pays, beside `LoopCore::on_sample` for scale.
//!
//! The machine (`nproc`, CPU model, load average) is printed first. Inputs are recorded
//! closed-loop runs of `config/paper.toml`; the diagnoser's window is filled before timing.
//! Nothing allocates inside the timed closures (tests/it/alloc_free.rs and
//! tests/it/auto_no_alloc.rs check that for the diagnosis; `realfft`/`rustfft` process with the scratch planned with them).

use divan::{black_box, Bencher};
use std::path::Path;
use stictiond::analysis::fft::{Complex, Fft, RealFft};
use stictiond::compensator::Method;
use stictiond::config::{self, AutoConfig, SimConfig};
use stictiond::daemon::auto::{AssessScratch, AutoLoop};
use stictiond::daemon::rt::now_ns;
use stictiond::diagnosis::{Diagnoser, DiagnosisConfig, Reason};
use stictiond::loop_core::LoopCore;
use stictiond::sim::{simulate, Sample};
use stictiond::valve::ModelKind;

fn main() {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    eprintln!(
        "machine: nproc {}, CPU {cpu}, load average {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    divan::main();
}

/// Windows of issue 15's cost target (one assessment ≤ 2 ms for 1 000–10 000 samples).
const WINDOWS: [usize; 3] = [1000, 3000, 10_000];

/// FFT lengths the correlator of those windows uses.
const FFT_LENGTHS: [usize; 3] = [2048, 8192, 32_768];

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
    let run = record(sticky);
    let mut d = Diagnoser::new(window, 1.0, DiagnosisConfig::default());
    for s in &run[run.len() - window..] {
        d.push(s.sp, s.pv, s.op);
    }
    // The loop oscillates in every window measured, so every index runs.
    let diag = d.diagnose();
    assert_eq!(diag.reason, Reason::Votes, "window {window}");
    eprintln!(
        "window {window}, sticky {sticky}: {:?}, decimation {}",
        diag.verdict, diag.decimation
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

    /// Reference in the same run: mean and variance of PV over the same window.
    #[divan::bench(args = WINDOWS, sample_count = 40, sample_size = 1)]
    fn reference_mean_variance(bencher: Bencher, window: usize) {
        let run = record(true);
        let pv: Vec<f64> = run[run.len() - window..].iter().map(|s| s.pv).collect();
        bencher.bench_local(|| {
            let x = black_box(&pv);
            let m = x.iter().sum::<f64>() / x.len() as f64;
            x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64
        });
    }
}

/// The project's former hand-written in-place radix-2 FFT (until issue 15's cost round), kept as
/// the reference the crates are measured against.
struct Radix2 {
    n: usize,
    twiddle: Vec<Complex>,
}

impl Radix2 {
    fn new(n: usize) -> Radix2 {
        assert!(n.is_power_of_two());
        let twiddle = (0..n / 2)
            .map(|k| {
                let (s, c) = (-2.0 * std::f64::consts::PI * k as f64 / n as f64).sin_cos();
                Complex::new(c, s)
            })
            .collect();
        Radix2 { n, twiddle }
    }

    fn transform(&self, buf: &mut [Complex], inverse: bool) {
        let n = self.n;
        let buf = &mut buf[..n];
        let bits = n.trailing_zeros();
        for i in 0..n {
            let j = i.reverse_bits() >> (usize::BITS - bits);
            if j > i {
                buf.swap(i, j);
            }
        }
        let mut len = 2;
        while len <= n {
            let half = len / 2;
            let step = n / len;
            for start in (0..n).step_by(len) {
                for k in 0..half {
                    let mut w = self.twiddle[k * step];
                    if inverse {
                        w = w.conj();
                    }
                    let a = buf[start + k];
                    let b = buf[start + k + half] * w;
                    buf[start + k] = a + b;
                    buf[start + k + half] = a - b;
                }
            }
            len *= 2;
        }
        if inverse {
            let k = 1.0 / n as f64;
            buf.iter_mut().for_each(|z| *z = z.scale(k));
        }
    }
}

/// A zero-padded real test signal of FFT length `n` (the first half non-zero, as a correlation
/// loads it). Each timed iteration copies it in, then runs one forward and one inverse transform..
fn padded(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            if i < n / 2 {
                (i as f64 * 0.07).sin() + 0.3 * (i as f64 * 0.011).cos()
            } else {
                0.0
            }
        })
        .collect()
}

mod fft {
    use super::*;

    #[divan::bench(args = FFT_LENGTHS, sample_count = 100, sample_size = 10)]
    fn radix2_reference(bencher: Bencher, n: usize) {
        let f = Radix2::new(n);
        let x = padded(n);
        let input: Vec<Complex> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
        let mut buf = input.clone();
        bencher.bench_local(|| {
            buf.copy_from_slice(black_box(&input));
            f.transform(&mut buf, false);
            f.transform(&mut buf, true);
        });
    }

    #[divan::bench(args = FFT_LENGTHS, sample_count = 100, sample_size = 10)]
    fn rustfft_complex(bencher: Bencher, n: usize) {
        let mut f = Fft::new(n);
        let x = padded(n);
        let input: Vec<Complex> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
        let mut buf = input.clone();
        bencher.bench_local(|| {
            buf.copy_from_slice(black_box(&input));
            f.forward(&mut buf);
            f.inverse(&mut buf);
        });
    }

    #[divan::bench(args = FFT_LENGTHS, sample_count = 100, sample_size = 10)]
    fn realfft_real(bencher: Bencher, n: usize) {
        let mut f = RealFft::new(n);
        let input = padded(n);
        let mut x = input.clone();
        let mut spec = vec![Complex::default(); n / 2 + 1];
        bencher.bench_local(|| {
            x.copy_from_slice(black_box(&input));
            f.forward(&mut x, &mut spec);
            f.inverse_unscaled(&mut spec, &mut x);
        });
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
