//! The core does not allocate per sample (DESIGN §2): a counting global allocator watches 10 000
//! closed-loop samples (PI, loop core with compensator, valve, process) of every valve model with
//! every compensator, and the loop core's fail-safe paths. The daemon's tick does not allocate after
//! start either: its engine (ingest, decide, events, bypass, timing histograms, status snapshot) over
//! 20 000 ticks, and the same tick through real iceoryx2 ports, where the only allocation is the one
//! iceoryx2 0.10 makes inside every loan.
//!
//! Only the allocations a thread makes inside its own measuring window are counted (each thread has
//! its own count: tests/it/common/alloc.rs), so other tests running in parallel threads, the test
//! harness itself, and the deliberate allocations of the sanity test cannot disturb the count.

use crate::common::alloc::{allocations_during, untracked};
use std::hint::black_box;
use std::path::Path;
use stictiond::compensator::Method;
use stictiond::config::{self, SimConfig};
use stictiond::loop_core::LoopCore;
use stictiond::sim::{applied_command, loop_core_for, Plant};
use stictiond::valve::ModelKind;

const MODELS: [ModelKind; 4] = [
    ModelKind::Choudhury,
    ModelKind::Kano,
    ModelKind::He,
    ModelKind::Linear,
];
const WARMUP: usize = 1000;
const SAMPLES: usize = 10_000;

fn paper() -> SimConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml");
    config::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Every compensator: the paper's cases plus constant reinforcement.
fn methods(cfg: &SimConfig) -> Vec<Method> {
    let mut m: Vec<Method> = cfg
        .paper
        .as_ref()
        .expect("paper.toml has [[paper.case]]")
        .cases
        .iter()
        .map(|c| c.compensator.clone())
        .collect();
    m.push(Method::ConstantReinforcement { amplitude: 2.5 });
    for name in ["none", "knocker", "sinusoid", "constant_reinforcement"] {
        assert!(m.iter().any(|x| x.name() == name), "no {name} case");
    }
    m
}

#[inline(always)]
fn loop_sample(plant: &mut Plant, core: &mut LoopCore) -> f64 {
    let out = plant.measure();
    let d = core.on_sample(out.k, out.op);
    plant.actuate(applied_command(&d))
}

/// The paper loop with `model` and `method`, plus every disturbance switched on (so their code runs
/// too), warmed up past the compensator's switch-on.
fn warm_loop(model: ModelKind, method: &Method) -> (Plant, LoopCore) {
    let mut cfg = paper();
    cfg.valve.model = model;
    cfg.compensator = method.clone();
    cfg.disturbance.noise_std = 0.05;
    cfg.disturbance.sine_amplitude = 0.5;
    cfg.setpoint.step = 1.0;
    cfg.setpoint.step_at = (WARMUP + SAMPLES / 2) as u64;
    cfg.disturbance.load_step_at = (WARMUP + SAMPLES / 3) as u64;
    let mut plant = Plant::new(&cfg).unwrap();
    let mut core = loop_core_for(&cfg);
    for _ in 0..WARMUP {
        loop_sample(&mut plant, &mut core);
    }
    assert!(core.enabled(), "compensation is on after warm-up");
    (plant, core)
}

#[test]
fn closed_loop_sample_does_not_allocate() {
    let cfg = paper();
    let mut failures = Vec::new();
    for model in MODELS {
        for method in methods(&cfg) {
            let (mut plant, mut core) = warm_loop(model, &method);
            let mut travel = 0.0;
            let mut last = f64::NAN;
            let n = allocations_during(|| {
                for _ in 0..SAMPLES {
                    let mv = loop_sample(&mut plant, &mut core);
                    if last.is_finite() {
                        travel += (mv - last).abs();
                    }
                    last = mv;
                }
            });
            black_box(travel);
            assert_eq!(plant.k(), (WARMUP + SAMPLES) as u64);
            if n != 0 {
                failures.push(format!("{} + {method:?}: {n} allocations", model.name()));
            }
            // The loop really ran: a sticky valve in this loop moves (limit cycle or dither).
            assert!(
                travel > 1.0,
                "{} + {}: valve travel {travel}",
                model.name(),
                method.name()
            );
        }
    }
    assert!(failures.is_empty(), "allocation per sample: {failures:?}");
}

#[test]
fn loop_core_fail_safe_paths_do_not_allocate() {
    let cfg = paper();
    for method in methods(&cfg) {
        let mut core = LoopCore::new(&method, 1.0, cfg.valve.span(), true, None);
        core.on_sample(0, 50.0);
        let mut seq = 0u64;
        let n = allocations_during(|| {
            for i in 0..SAMPLES as u64 {
                // Good samples, gaps (the sinusoid re-seeks), NaN/Inf, out of range, seq backwards.
                seq += match i % 7 {
                    3 => 5,
                    _ => 1,
                };
                let op = match i % 11 {
                    4 => f64::NAN,
                    6 => f64::INFINITY,
                    8 => 150.0,
                    _ => 50.0 + (i % 13) as f64,
                };
                let s = if i % 97 == 96 { seq / 2 } else { seq };
                black_box(core.on_sample(s, op));
                core.set_enabled(i % 500 != 0);
            }
        });
        let c = core.counters();
        assert!(c.non_finite > 0 && c.out_of_range > 0 && c.seq_missed > 0 && c.seq_backwards > 0);
        assert_eq!(
            n,
            0,
            "{}: {n} allocations on fail-safe paths",
            method.name()
        );
    }
}

/// The counter is not blind: the same loop with one `Vec::push` per sample is caught.
#[test]
fn counter_catches_an_allocation_in_the_loop() {
    let (mut plant, mut core) = warm_loop(ModelKind::Choudhury, &Method::None);
    let mut kept: Vec<f64> = Vec::new();
    let n = allocations_during(|| {
        for _ in 0..SAMPLES {
            let mv = loop_sample(&mut plant, &mut core);
            kept.push(mv); // grows, so it reallocates now and then
        }
    });
    assert_eq!(kept.len(), SAMPLES);
    assert!(n > 0, "a growing Vec in the loop was not counted");
    let n = allocations_during(|| {
        black_box(Box::new(black_box(1.0f64)));
    });
    assert_eq!(n, 1, "one Box::new is one allocation");
}

/// The daemon's tick without its I/O (DESIGN §2, issue 5): [`Engine::ingest`] of a batch,
/// [`Engine::decide`], the events, the timing histograms and the status snapshot the tick thread
/// refreshes, and now and then [`Engine::bypass`], for many ticks after start. Every compensator,
/// and every path the engine has: in-order and out-of-order batches (lookup by id), unknown loop
/// ids, repeated seqs, seq gaps and seq going backwards, NaN and out-of-range OP, missing
/// samples (stale, then recovered), a compensator that gives NaN (bad output), and a loop fed by
/// two sender PIDs now and then (multiple publishers, then one again).
#[test]
fn daemon_engine_tick_does_not_allocate() {
    use stictiond::daemon::engine::{Engine, EventKind};
    use stictiond::daemon::status::{Shared, TickTimings};
    use stictiond::ipc::OpSample;

    const LOOPS: usize = 40;
    const TICKS: u64 = 20_000;
    let methods = methods(&paper());
    let mut text = String::from("[daemon]\nstale_ticks = 3\nevent_log_interval_s = 0\n");
    for i in 0..LOOPS {
        let m = toml::Value::try_from(&methods[i % methods.len()]).unwrap();
        text.push_str(&format!(
            "[[loop]]\nid = {}\nname = \"L{i}\"\ncompensator = {m}\n",
            100 + i
        ));
    }
    let mut cfg: stictiond::config::DaemonConfig = config::parse(&text, "engine test").unwrap();
    // Past validation: omega = 1e308 * 2 pi overflows, every f_k is NaN (bad output).
    cfg.loops[LOOPS - 1].compensator = Method::Sinusoid {
        amplitude: 1.0,
        omega: None,
        multiplier: Some(1e308),
        period: Some(1.0),
    };
    let mut engine = Engine::new(&cfg);
    let mut seqs = [0u64; LOOPS];
    let mut batch = [OpSample::default(); LOOPS + 1];
    let mut timings = TickTimings::default();
    let mut shared = Shared::default();

    // One tick of the daemon, `t` choosing which paths the samples take.
    let mut tick =
        |t: u64, engine: &mut Engine, shared: &mut Shared, seen: &mut [u64; 16], good: &mut u64| {
            let mut n = 0;
            for (i, seq) in seqs.iter_mut().enumerate() {
                let phase = (t + 7 * i as u64) % 50;
                let mut op = 40.0 + (t % 17) as f64;
                let s = match phase {
                    43..=47 => continue, // no sample: stale after 3 ticks
                    48 => *seq,          // the same sample again
                    49 => seq.saturating_sub(10),
                    41 => {
                        *seq += 5;
                        *seq
                    }
                    _ => {
                        *seq += 1;
                        *seq
                    }
                };
                if phase == 40 {
                    op = f64::NAN;
                } else if phase == 42 {
                    op = 150.0;
                }
                batch[n] = OpSample {
                    loop_id: 100 + i as u32,
                    seq: s,
                    timestamp_ns: t + 1,
                    op,
                    ..Default::default()
                };
                n += 1;
            }
            batch[n] = OpSample {
                loop_id: 7, // not served by this daemon
                seq: t,
                op: 50.0,
                ..Default::default()
            };
            n += 1;
            if t.is_multiple_of(3) {
                batch[..n].reverse(); // positions no longer match: lookup by id
            }
            for (pos, s) in batch[..n].iter().enumerate() {
                // Loop 100 has a second publisher for 40 of every 1000 ticks.
                let pid = if s.loop_id == 100 && t % 1000 < 40 && t.is_multiple_of(2) {
                    2000
                } else {
                    1000
                };
                engine.ingest_from(pos, pid, s);
            }
            let now = 1_000 + t * 1_000_000;
            let commands = engine.decide(now);
            for c in commands {
                if c.quality == 0 && c.op_timestamp_ns != 0 {
                    *good += 1;
                }
            }
            if let Some(op_ns) = engine.oldest_good_op_ns() {
                timings.op_to_cmd.record(now - op_ns);
            }
            for ev in engine.events() {
                seen[ev.kind as usize] += 1;
            }
            timings.latency.record(1 + t % 700);
            timings.exec.record(1 + t % 5000);
            // What the tick thread's `publish_snapshot` does every 100 ms; none for 2000 ticks
            // out of every 10 000 (as when the status lock stays busy), so the recorders spill.
            let no_snapshot = (5_000..7_000).contains(&(t % 10_000));
            if t.is_multiple_of(100) && !no_snapshot {
                timings.replay_into(shared);
                shared.engine = engine.counters();
                engine.status_into(&mut shared.loops);
            }
            if t % 1000 == 999 {
                black_box(engine.bypass(now + 1));
            }
        };

    let (mut seen, mut good) = ([0u64; 16], 0u64);
    for t in 0..100 {
        tick(t, &mut engine, &mut shared, &mut seen, &mut good);
    }
    let (mut seen, mut good) = ([0u64; 16], 0u64);
    let n = allocations_during(|| {
        for t in 100..100 + TICKS {
            tick(t, &mut engine, &mut shared, &mut seen, &mut good);
        }
    });
    // Every path ran inside the window.
    for kind in [
        EventKind::Stale,
        EventKind::Recovered,
        EventKind::BadInput,
        EventKind::SeqBackwards,
        EventKind::SeqGap,
        EventKind::BadOutput,
        EventKind::MultiplePublishers,
        EventKind::SinglePublisher,
        EventKind::UnknownLoop,
    ] {
        assert!(seen[kind as usize] > 0, "no {kind:?} event in the window");
    }
    assert!(good > TICKS * LOOPS as u64 / 2, "{good} good commands");
    assert!(engine.counters().unknown_loop >= TICKS);
    assert_eq!(shared.loops.len(), LOOPS);
    assert!(shared
        .loops
        .iter()
        .all(|l| l.repeats > 0 && l.stale_events > 0));
    assert_eq!(
        n, 0,
        "{n} allocations in {TICKS} engine ticks of {LOOPS} loops"
    );
}

/// The tick's I/O through real iceoryx2 ports, in one process: wait for the OP notification,
/// drain the OP subscriber into the engine, decide, publish the command batch and notify, as the
/// event-mode tick does. Only the daemon side is counted; the plant side (publishing OP, draining
/// commands) runs untracked.
///
/// Everything but the publish allocates nothing. The publish allocates exactly once per tick, inside
/// iceoryx2 0.10: every `Publisher::loan_slice_uninit` creates its sample's shared state with
/// `Rc::new` (`ChunkMutSharedState::new`), freed when the sample is sent. No public iceoryx2 0.10
/// API publishes without a loan, so the daemon cannot avoid it (bench/RESULTS.md, "Allocation in the
/// tick"). If this count changes, iceoryx2 changed: update RESULTS.md and this test.
#[test]
fn daemon_tick_with_iceoryx2_ports_allocates_only_in_iceoryx2s_loan() {
    use stictiond::daemon::engine::Engine;
    use stictiond::ipc::{self, Channel, OpSample};

    struct Cleanup(String);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            ipc::remove_prefix_files(&self.0);
        }
    }
    const LOOPS: usize = 100;
    const TICKS: u64 = 5_000;
    let prefix = format!("na{}_", std::process::id());
    let _cleanup = Cleanup(prefix.clone());
    let ch = Channel::new("noalloc", Some(&prefix)).unwrap();
    let node = ch.node("noalloc").unwrap();
    let op = ch.op_service(&node).unwrap();
    let op_ev = ch.event_service(&node, "op/ready").unwrap();
    let cmd = ch.cmd_service(&node).unwrap();
    let cmd_ev = ch.event_service(&node, "cmd/ready").unwrap();
    // Plant side.
    let mut op_pub = ipc::batch_publisher(&op, &op_ev, LOOPS).unwrap();
    let cmd_sub = cmd.subscriber_builder().create().unwrap();
    // Daemon side, opened as the tick thread opens it.
    let op_sub = op.subscriber_builder().create().unwrap();
    let op_listener = op_ev.listener_builder().create().unwrap();
    let mut cmd_pub = ipc::batch_publisher(&cmd, &cmd_ev, LOOPS).unwrap();

    let mut text = String::from("[daemon]\nstale_ticks = 3\n");
    for i in 1..=LOOPS {
        text.push_str(&format!(
            "[[loop]]\nid = {i}\ncompensator = {{ method = \"knocker\", amplitude = 2.5, pulse_width = 2, pulse_interval = 5 }}\n"
        ));
    }
    let cfg: stictiond::config::DaemonConfig = config::parse(&text, "io test").unwrap();
    let mut engine = Engine::new(&cfg);
    let mut batch: Vec<OpSample> = (1..=LOOPS as u32)
        .map(|id| OpSample {
            loop_id: id,
            ..Default::default()
        })
        .collect();
    let (mut answered, mut in_send) = (0u64, 0u64);
    let mut tick = |t: u64, engine: &mut Engine, answered: &mut u64, in_send: &mut u64| {
        untracked(|| {
            for s in batch.iter_mut() {
                s.seq = t;
                s.timestamp_ns = t + 1;
                s.op = 50.0 + (t % 7) as f64;
            }
            op_pub.send(&batch).unwrap();
        });
        let n = op_listener
            .timed_wait(|_| {}, std::time::Duration::from_millis(100))
            .unwrap();
        assert!(n > 0, "no OP notification");
        ipc::drain(&op_sub, |_, i, s| engine.ingest(i, s)).unwrap();
        let commands = engine.decide(t);
        *in_send += allocations_during(|| cmd_pub.send(commands).unwrap());
        untracked(|| {
            ipc::drain(&cmd_sub, |_, _, c| {
                if c.seq == t && c.quality == 0 {
                    *answered += 1;
                }
            })
            .unwrap();
        });
    };
    for t in 0..100 {
        tick(t, &mut engine, &mut answered, &mut in_send);
    }
    (answered, in_send) = (0, 0);
    let n = allocations_during(|| {
        for t in 100..100 + TICKS {
            tick(t, &mut engine, &mut answered, &mut in_send);
        }
    });
    assert_eq!(answered, TICKS * LOOPS as u64, "every OP answered");
    assert_eq!(
        n - in_send,
        0,
        "{} allocations in {TICKS} ticks outside the publish",
        n - in_send
    );
    assert_eq!(
        in_send, TICKS,
        "iceoryx2 0.10 allocates once per loan; got {in_send} allocations in {TICKS} publishes"
    );
}
