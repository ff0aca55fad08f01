//! Auto mode does not allocate per tick: a counting global allocator watches `Engine::decide` over
//! 10 500 samples of loops that go through every auto-mode path (assessments, switch-on, settling,
//! measuring, kept; rejected and back-off; aborted by a stale input; never compensated), including
//! the long windows of slow loops: a window that grows to `max_window` (10 000 samples) on a loop
//! with no oscillation, and a slow sticky loop whose window follows its period.

use crate::common::alloc::{allocations_during, untracked};
use std::path::Path;
use stictiond::config::{self, DaemonConfig, SimConfig};
use stictiond::daemon::auto::{AutoEventKind, AutoReason, AutoState};
use stictiond::daemon::engine::Engine;
use stictiond::ipc::{Command, OpSample};
use stictiond::loop_core::Quality;
use stictiond::sim::Plant;
use stictiond::valve::ModelKind;

const LOOPS: &str = "
[daemon]
stale_ticks = 3

[[loop]]
id = 1
[loop.auto]

[[loop]]
id = 2
[loop.auto]
apply = \"sinusoid\"

[[loop]]
id = 3
[loop.auto]

[[loop]]
id = 4
[loop.auto]

[[loop]]
id = 5
[loop.auto]

[[loop]]
id = 6
[loop.auto]
";

/// Ticks run; the first four loops are checked at [`EARLY`], as they were when the test ran 4000.
const TICKS: u64 = 10_500;
const EARLY: u64 = 4000;

#[test]
fn decide_with_auto_loops_does_not_allocate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let paper: SimConfig = config::load(&root.join("config/paper.toml")).unwrap();
    let mut linear = paper.clone();
    linear.valve.model = ModelKind::Linear;
    linear.disturbance.sine_amplitude = 3.0;
    linear.disturbance.sine_period = 60.0;
    let cfg: DaemonConfig = config::parse(LOOPS, "t").unwrap();
    // Loop 5: a linear valve and noise only (no oscillation: its window grows to max_window).
    let mut quiet = paper.clone();
    quiet.valve.model = ModelKind::Linear;
    quiet.disturbance.noise_std = 0.3;
    // Loop 6: a slow sticky loop (He valve, T ≈ 190 s: the window follows its period).
    let mut slow = paper.clone();
    slow.valve.model = ModelKind::He;
    slow.valve.s = 4.0;
    slow.valve.j = 2.0;
    (
        slow.process.gain,
        slow.process.time_constant,
        slow.process.dead_time,
    ) = (1.5, 20.0, 4.0);
    (slow.controller.kc, slow.controller.ti) = (0.6, 20.0);
    slow.disturbance.noise_std = 0.1;
    let plant_cfgs = [paper.clone(), paper.clone(), linear, paper, quiet, slow];
    let mut plants: Vec<Plant> = plant_cfgs.iter().map(|c| Plant::new(c).unwrap()).collect();
    let mut engine = Engine::new(&cfg);
    let mut cmds: Vec<Command> = Vec::with_capacity(plants.len());
    let mut kinds: Vec<(u32, AutoEventKind)> = Vec::with_capacity(4000);
    // Loop 4 loses its input for 5 ticks in the middle of its trial (switch-on is near 1240).
    let gap = 1500..1505u64;

    let mut early = Vec::with_capacity(plants.len());
    let mut max_window = 0u64;
    let n = allocations_during(|| {
        for k in 0..TICKS {
            if k == EARLY {
                // A status snapshot allocates (it is the status thread's, not the tick's).
                untracked(|| engine.status_into(&mut early));
            }
            for (i, plant) in plants.iter_mut().enumerate() {
                if i == 3 && gap.contains(&k) {
                    continue;
                }
                let o = plant.measure();
                engine.ingest(
                    i,
                    &OpSample {
                        loop_id: cfg.loops[i].id,
                        seq: o.k,
                        op: o.op,
                        sp: o.sp,
                        pv: o.pv,
                        ..Default::default()
                    },
                );
            }
            cmds.clear();
            cmds.extend_from_slice(engine.decide((k + 1) * 1_000_000_000));
            for (i, plant) in plants.iter_mut().enumerate() {
                if i == 3 && gap.contains(&k) {
                    continue;
                }
                let c = cmds[i];
                plant.actuate((c.quality == Quality::Good as u8).then_some(c.u));
            }
            for ev in engine.auto_events() {
                if kinds.len() < kinds.capacity() {
                    kinds.push((ev.loop_id, ev.kind));
                }
                max_window = max_window.max(ev.status.window.unwrap_or(0));
            }
        }
    });
    assert_eq!(n, 0, "allocations in decide with auto loops");
    // The counter is not blind.
    let one = allocations_during(|| {
        std::hint::black_box(Box::new(std::hint::black_box(1.0f64)));
    });
    assert_eq!(one, 1);

    // Every path really ran.
    let st = early;
    let auto = |i: usize| st[i].auto.clone().unwrap();
    assert_eq!(auto(0).state, AutoState::Kept);
    assert_eq!(
        (auto(1).state, auto(1).reason),
        (AutoState::Backoff, AutoReason::TravelBudgetExceeded)
    );
    assert_eq!(auto(2).state, AutoState::Observing);
    assert_eq!(auto(2).trials, 0);
    assert!(kinds.contains(&(4, AutoEventKind::Aborted)), "{kinds:?}");
    assert!(kinds.contains(&(1, AutoEventKind::Kept)));
    assert!(kinds.contains(&(2, AutoEventKind::Rejected)));
    // The long windows ran inside the counted ticks.
    let mut end = Vec::new();
    engine.status_into(&mut end);
    let quiet = end[4].auto.clone().unwrap();
    assert_eq!(quiet.trials, 0, "{quiet:?}");
    assert_eq!(quiet.window, Some(10_000), "{quiet:?}");
    assert_eq!(max_window, 10_000);
    let slow = end[5].auto.clone().unwrap();
    assert!(slow.window.unwrap() > 1000, "{slow:?}");
    assert!(kinds.contains(&(6, AutoEventKind::SwitchedOn)), "{slow:?}");
}
