//! Per-sample compute of the pure core, measured with divan: `cargo bench --bench core`.
//!
//! Everything is built from `config/paper.toml` (the seed experiment: Choudhury S = 5 %, J = 4 %,
//! G_p = 3e^{-10s}/(10s+1), PI 0.2(10s+1)/(10s), h = 1 s).
//!
//! * `closed_loop::*`: ONE closed-loop sample per iteration — `Plant::measure` (PV, PI) +
//!   `LoopCore::on_sample` (checks, compensator, clamp) + `Plant::actuate` (valve, process). Divan's
//!   time per iteration is the time per loop sample.
//! * `piece::*`: each part alone, one call per iteration, fed from a recorded trace of the paper loop
//!   so the valve really sticks and slips (a constant input would measure a valve that never moves).
//! * `reference::*`: what one iteration costs when it does (almost) nothing: one dependent f64
//!   multiply-add (plain, and as `f64::mul_add`), and one read of the trace. Read the other numbers relative to these.
//! * `replay::*`: `stictiond::replay::replay` of 10^6 CSV rows from memory into `std::io::sink()`.
//!
//! State lives outside the timed closure and is mutated every iteration; every result is returned
//! from the closure (divan passes it through `black_box`), and inputs that would otherwise be
//! constants go through `black_box`, so nothing can be folded away.

use divan::counter::ItemsCount;
use divan::{black_box, Bencher};
use std::path::Path;
use stictiond::compensator::{Compensator, Method};
use stictiond::config::{self, SimConfig};
use stictiond::controller::Pi;
use stictiond::loop_core::LoopCore;
use stictiond::process::Process;
use stictiond::sim::{applied_command, loop_core_for, Plant};
use stictiond::valve::{ModelKind, StictionModel, Valve};

fn main() {
    divan::main();
}

/// Samples run before timing starts: past the switch-on at 186 and the start-up transient.
const WARMUP: usize = 1000;
/// Length of the recorded input trace (a power of two, so indexing is a mask, not a bounds check).
const TRACE_LEN: usize = 4096;
/// Iterations per timed sample of the nanosecond-scale benchmarks. Fixed, not calibrated: divan's
/// calibration sometimes settled on 1 iteration per sample for the first benchmark of a run, and then
/// reported the timer's own cost (~58 ns) instead of the loop's (~19 ns).
const SAMPLE_SIZE: u32 = 10_000;
/// Rows in the replay benchmark.
const REPLAY_ROWS: usize = 1_000_000;

const MODELS: [&str; 4] = ["choudhury", "kano", "he", "linear"];
const METHODS: [&str; 4] = ["none", "knocker", "sinusoid", "constant_reinforcement"];

fn paper() -> SimConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml");
    config::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn model(name: &str) -> ModelKind {
    match name {
        "choudhury" => ModelKind::Choudhury,
        "kano" => ModelKind::Kano,
        "he" => ModelKind::He,
        "linear" => ModelKind::Linear,
        _ => unreachable!("unknown model {name}"),
    }
}

/// The compensator of each method: the paper's cases where paper.toml has one (knocker a = 2.5,
/// τ = 2, h_k = 5; sinusoid A = 10 at ω = 8·2π/40), constant reinforcement with a = d/2 = 2.5.
fn method(cfg: &SimConfig, name: &str) -> Method {
    let case = |label: &str| {
        cfg.paper
            .as_ref()
            .and_then(|p| p.cases.iter().find(|c| c.label == label))
            .map(|c| c.compensator.clone())
            .unwrap_or_else(|| panic!("paper.toml has no case {label:?}"))
    };
    match name {
        "none" => Method::None,
        "knocker" => case("knocker"),
        "sinusoid" => case("sinusoid 8*2pi/T"),
        "constant_reinforcement" => Method::ConstantReinforcement { amplitude: 2.5 },
        _ => unreachable!("unknown method {name}"),
    }
}

/// One closed-loop sample: measure (PV, PI) → loop core (compensator) → actuate (valve, process).
#[inline(always)]
fn loop_sample(plant: &mut Plant, core: &mut LoopCore) -> f64 {
    let out = plant.measure();
    let d = core.on_sample(out.k, out.op);
    plant.actuate(applied_command(&d))
}

/// A closed loop of `cfg`, warmed up past switch-on.
fn warm_loop(cfg: &SimConfig) -> (Plant, LoopCore) {
    let mut plant = Plant::new(cfg).expect("paper.toml builds a plant");
    let mut core = loop_core_for(cfg);
    for _ in 0..WARMUP {
        loop_sample(&mut plant, &mut core);
    }
    (plant, core)
}

/// Signals recorded from the uncompensated paper loop (Choudhury valve) after warm-up.
struct Trace {
    /// Controller output OP, %.
    op: Vec<f64>,
    /// Valve command u, %.
    u: Vec<f64>,
    /// Process input MV − bias, %.
    mv_dev: Vec<f64>,
    /// Control error SP − PV.
    e: Vec<f64>,
}

fn trace(cfg: &SimConfig) -> Trace {
    let (mut plant, mut core) = warm_loop(cfg);
    let mut t = Trace {
        op: Vec::with_capacity(TRACE_LEN),
        u: Vec::with_capacity(TRACE_LEN),
        mv_dev: Vec::with_capacity(TRACE_LEN),
        e: Vec::with_capacity(TRACE_LEN),
    };
    for _ in 0..TRACE_LEN {
        let out = plant.measure();
        let d = core.on_sample(out.k, out.op);
        let applied = applied_command(&d);
        let mv = plant.actuate(applied);
        t.op.push(out.op);
        t.u.push(applied.unwrap_or(out.op));
        t.mv_dev.push(mv - cfg.controller.bias);
        t.e.push(out.sp - out.pv);
    }
    t
}

/// Cyclic reader of a trace; `next` costs one masked load.
struct Cycle<'a> {
    data: &'a [f64],
    i: usize,
}

impl<'a> Cycle<'a> {
    fn new(data: &'a [f64]) -> Self {
        assert!(data.len().is_power_of_two());
        Cycle { data, i: 0 }
    }

    #[inline(always)]
    fn next(&mut self) -> f64 {
        let x = self.data[self.i & (self.data.len() - 1)];
        self.i = self.i.wrapping_add(1);
        x
    }
}

mod closed_loop {
    use super::*;

    /// One closed-loop sample per iteration, each valve model, no compensation.
    #[divan::bench(args = MODELS, sample_size = SAMPLE_SIZE)]
    fn model_none(bencher: Bencher, name: &str) {
        let mut cfg = paper();
        cfg.valve.model = model(name);
        cfg.compensator = Method::None;
        let (mut plant, mut core) = warm_loop(&cfg);
        bencher.bench_local(|| loop_sample(&mut plant, &mut core));
    }

    /// One closed-loop sample per iteration, Choudhury valve, each compensator (switched on).
    #[divan::bench(args = METHODS, sample_size = SAMPLE_SIZE)]
    fn choudhury_method(bencher: Bencher, name: &str) {
        let mut cfg = paper();
        cfg.valve.model = ModelKind::Choudhury;
        cfg.compensator = method(&cfg, name);
        let (mut plant, mut core) = warm_loop(&cfg);
        assert!(core.enabled(), "compensation must be on after warm-up");
        bencher.bench_local(|| loop_sample(&mut plant, &mut core));
    }
}

mod piece {
    use super::*;

    /// `Valve::step` alone, fed the recorded valve command of the paper loop.
    #[divan::bench(args = MODELS, sample_size = SAMPLE_SIZE)]
    fn valve_step(bencher: Bencher, name: &str) {
        let cfg = paper();
        let t = trace(&cfg);
        let v = &cfg.valve;
        let mut valve = Valve::new(model(name), v.s, v.j, v.span());
        let mut input = Cycle::new(&t.u);
        bencher.bench_local(|| valve.step(input.next()));
    }

    /// `Compensator::step` alone (switched on), fed the recorded OP of the paper loop.
    #[divan::bench(args = METHODS, sample_size = SAMPLE_SIZE)]
    fn compensator_step(bencher: Bencher, name: &str) {
        let cfg = paper();
        let t = trace(&cfg);
        let mut comp = Compensator::new(&method(&cfg, name), cfg.run.sample_time);
        comp.set_active(true);
        let mut input = Cycle::new(&t.op);
        bencher.bench_local(|| comp.step(input.next()));
    }

    /// `LoopCore::on_sample` alone (input checks + compensator + clamp), fed the recorded OP.
    #[divan::bench(args = METHODS, sample_size = SAMPLE_SIZE)]
    fn loop_core_on_sample(bencher: Bencher, name: &str) {
        let cfg = paper();
        let t = trace(&cfg);
        let m = method(&cfg, name);
        let mut core = LoopCore::new(&m, cfg.run.sample_time, cfg.valve.span(), true, None);
        let mut input = Cycle::new(&t.op);
        let mut seq = 0u64;
        bencher.bench_local(|| {
            seq += 1;
            core.on_sample(seq, input.next()).u
        });
    }

    /// `Process::step` alone (FOPDT 3e^{-10s}/(10s+1), 10-sample delay line), fed the recorded MV.
    #[divan::bench(sample_size = SAMPLE_SIZE)]
    fn process_step(bencher: Bencher) {
        let cfg = paper();
        let t = trace(&cfg);
        let p = &cfg.process;
        let mut process =
            Process::fopdt(p.gain, p.time_constant, p.dead_time, cfg.run.sample_time).unwrap();
        let mut input = Cycle::new(&t.mv_dev);
        bencher.bench_local(|| process.step(input.next()));
    }

    /// `Process::step` alone for the integrating process 3e^{-10s}/s (same delay line), fed the
    /// recorded MV.
    #[divan::bench(sample_size = SAMPLE_SIZE)]
    fn process_step_integrating(bencher: Bencher) {
        let cfg = paper();
        let t = trace(&cfg);
        let p = &cfg.process;
        let mut process = Process::integrating(p.gain, p.dead_time, cfg.run.sample_time).unwrap();
        let mut input = Cycle::new(&t.mv_dev);
        bencher.bench_local(|| process.step(input.next()));
    }

    /// `Pi::step` alone (Kc = 0.2, Ti = 10 s, limits 0..100), fed the recorded control error.
    #[divan::bench(sample_size = SAMPLE_SIZE)]
    fn pi_step(bencher: Bencher) {
        let cfg = paper();
        let t = trace(&cfg);
        let c = &cfg.controller;
        let mut pi = Pi::new(
            c.kc,
            c.ti,
            cfg.run.sample_time,
            c.out_min,
            c.out_max,
            c.bias,
        );
        let mut input = Cycle::new(&t.e);
        bencher.bench_local(|| pi.step(input.next()));
    }
}

mod reference {
    use super::*;

    /// One dependent f64 multiply and add (`x = a·x + b`) per iteration: the floor of an iteration.
    #[divan::bench(sample_size = SAMPLE_SIZE)]
    fn mul_add_step(bencher: Bencher) {
        let (a, b) = (black_box(0.9), black_box(0.1));
        let mut x = black_box(0.5f64);
        bencher.bench_local(|| {
            x = x * a + b;
            x
        });
    }

    /// One dependent `f64::mul_add` per iteration. Without `-C target-feature=+fma` (the default
    /// x86-64 target) this is a call to `fma`, which compiler-builtins dispatches at run time to the
    /// hardware instruction: a function call, not one inlined instruction.
    #[divan::bench(sample_size = SAMPLE_SIZE)]
    fn fma_step(bencher: Bencher) {
        let (a, b) = (black_box(0.9), black_box(0.1));
        let mut x = black_box(0.5f64);
        bencher.bench_local(|| {
            x = x.mul_add(a, b);
            x
        });
    }

    /// One masked read of the recorded trace: the input cost included in every `piece::*`.
    #[divan::bench(sample_size = SAMPLE_SIZE)]
    fn trace_read(bencher: Bencher) {
        let cfg = paper();
        let t = trace(&cfg);
        let mut input = Cycle::new(&t.op);
        bencher.bench_local(|| input.next());
    }
}

mod replay {
    use super::*;

    /// `t,op` CSV of `REPLAY_ROWS` rows, OP cycling through the recorded paper loop.
    fn csv(cfg: &SimConfig) -> String {
        use std::fmt::Write as _;
        let t = trace(cfg);
        let mut s = String::with_capacity(REPLAY_ROWS * 28);
        s.push_str("t,op\n");
        let mut op = Cycle::new(&t.op);
        for k in 0..REPLAY_ROWS {
            let _ = writeln!(s, "{k},{}", op.next());
        }
        s
    }

    /// `replay` of 10^6 rows from memory into `std::io::sink()`; one iteration = the whole file.
    #[divan::bench(args = ["choudhury", "linear"], sample_count = 10, sample_size = 1)]
    fn rows_1e6(bencher: Bencher, name: &str) {
        let cfg = paper();
        let text = csv(&cfg);
        let v = &cfg.valve;
        bencher
            .counter(ItemsCount::new(REPLAY_ROWS))
            .bench_local(|| {
                let mut valve = Valve::new(model(name), v.s, v.j, v.span());
                let rows = stictiond::replay::replay(
                    black_box(text.as_bytes()),
                    "bench",
                    std::io::sink(),
                    &mut valve,
                    Some("op"),
                )
                .unwrap();
                assert_eq!(rows, REPLAY_ROWS as u64);
                rows
            });
    }
}
