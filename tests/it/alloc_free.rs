//! The streaming detector and diagnoser do not allocate once constructed: a counting global
//! allocator watches `push`, `assess` and `diagnose` on this thread.

use crate::common::alloc::allocations_during;
use stictiond::analysis::{HagglundConfig, OscillationMonitor};
use stictiond::diagnosis::{Diagnoser, DiagnosisConfig, LoopType, Verdict};

#[test]
fn streaming_push_assess_and_diagnose_do_not_allocate() {
    let cfg: stictiond::config::SimConfig = stictiond::config::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml"),
    )
    .unwrap();
    let run = stictiond::sim::simulate(&cfg).unwrap();
    let hc = HagglundConfig::from_tuning(1.0, 10.0, None);
    let mut diag = Diagnoser::new(
        800,
        1.0,
        DiagnosisConfig {
            loop_type: LoopType::SelfRegulating,
            hagglund: Some(hc),
            ..DiagnosisConfig::default()
        },
    );
    let mut mon = OscillationMonitor::new(800, 1.0, Some(hc));
    let (mut status, mut d) = (None, None);
    let n = allocations_during(|| {
        for s in &run {
            diag.push(s.sp, s.pv, s.op);
            mon.push(s.sp - s.pv);
        }
        status = Some(mon.assess());
        d = Some(diag.diagnose());
    });
    assert_eq!(n, 0, "allocations on the hot path");
    let (status, d) = (status.unwrap(), d.unwrap());
    assert!(status.oscillating);
    assert!(status.hagglund.unwrap().alarm);
    assert_eq!(d.verdict, Verdict::Stiction);
}
