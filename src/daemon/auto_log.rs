//! Auto mode's log lines: one per [`AutoEvent`] the engine queued, written by the tick thread
//! after publishing (transitions are rare by construction; assessments are rate-limited by the
//! engine and logged at debug level).

use crate::compensator::Method;
use stictiond_core::auto_machine::{AutoEvent, AutoEventKind};
/// Method name and parameters as flat log fields (NaN / 0 where a method has none).
fn param_fields(m: Option<&Method>) -> (&'static str, f64, u32, u32, f64) {
    match m {
        Some(
            m @ Method::Knocker {
                amplitude,
                pulse_width,
                pulse_interval,
            },
        ) => (
            m.name(),
            *amplitude,
            *pulse_width,
            *pulse_interval,
            f64::NAN,
        ),
        Some(m) => (m.name(), m.amplitude(), 0, 0, m.omega().unwrap_or(f64::NAN)),
        None => ("none", f64::NAN, 0, 0, f64::NAN),
    }
}

/// The assessment's evidence as flat log fields (NaN where an index was not computed).
#[derive(Clone, Copy)]
struct EvidenceFields {
    loop_id: u32,
    seq: u64,
    verdict: &'static str,
    votes_stiction: usize,
    votes_no: usize,
    score: f64,
    regularity: f64,
    period_s: f64,
    pv_amp: f64,
    op_amp: f64,
    apparent_stiction: f64,
    si: f64,
    ccf_phase: f64,
    camel_gain: f64,
    coupling: &'static str,
}

impl EvidenceFields {
    fn of(ev: &AutoEvent) -> EvidenceFields {
        let st = &ev.status;
        let f = |x: Option<f64>| x.unwrap_or(f64::NAN);
        let e = st.evidence;
        let (votes_stiction, votes_no) = e.map_or((0, 0), |e| (e.votes[0], e.votes[1]));
        EvidenceFields {
            loop_id: ev.loop_id,
            seq: ev.seq,
            verdict: st.verdict.map_or("none", |v| v.name()),
            votes_stiction,
            votes_no,
            score: f(e.and_then(|e| e.score)),
            regularity: f(e.and_then(|e| e.regularity)),
            period_s: f(e.and_then(|e| e.period_s)),
            pv_amp: f(e.and_then(|e| e.pv_amplitude)),
            op_amp: f(e.and_then(|e| e.op_amplitude)),
            apparent_stiction: f(e.and_then(|e| e.apparent_stiction)),
            si: f(e.and_then(|e| e.si)),
            ccf_phase: f(e.and_then(|e| e.ccf_phase)),
            camel_gain: f(e.and_then(|e| e.camel_gain)),
            coupling: e.and_then(|e| e.coupling).map_or("-", |v| v.name()),
        }
    }
}

/// Writes the log line of one auto-mode event (called by the tick thread for
/// [`super::engine::Engine::auto_events`]; transitions are rare by construction, assessments are
/// rate-limited by the engine and logged at debug level).
pub fn log_event(ev: &AutoEvent) {
    use tracing::{info, warn};
    let st = &ev.status;
    let f = |x: Option<f64>| x.unwrap_or(f64::NAN);
    let (method, amplitude, pulse_width, pulse_interval, omega) = param_fields(st.params.as_ref());
    let (loop_id, seq) = (ev.loop_id, ev.seq);
    match ev.kind {
        AutoEventKind::Assessed => log_assessed(ev, EvidenceFields::of(ev)),
        AutoEventKind::SwitchedOn => log_switched_on(ev, EvidenceFields::of(ev)),
        AutoEventKind::Measuring => info!(
            loop_id,
            seq,
            method,
            samples = st.samples_left.unwrap_or(0),
            "auto: settling time over; measuring the compensated loop"
        ),
        AutoEventKind::Kept => info!(
            loop_id,
            seq,
            method,
            amplitude,
            pulse_width,
            pulse_interval,
            omega,
            pv_amp_before = f(st.pv_amp_before),
            pv_amp_after = f(st.pv_amp_after),
            reduction = f(st.reduction()),
            pv_amp_raw_before = f(st.pv_amp_raw_before),
            pv_amp_raw_after = f(st.pv_amp_raw_after),
            raw_reduction = f(st.raw_reduction()),
            travel_before = f(st.travel_before),
            travel_after = f(st.travel_after),
            travel_ratio = f(st.travel_ratio()),
            judged_against_trial = st.judged_against_trial.unwrap_or(0),
            "auto: compensation kept: cycle amplitude reduced within the travel budget"
        ),
        AutoEventKind::Rejected => warn!(
            loop_id,
            seq,
            reason = st.reason.name(),
            method,
            amplitude,
            pv_amp_before = f(st.pv_amp_before),
            pv_amp_after = f(st.pv_amp_after),
            reduction = f(st.reduction()),
            pv_amp_raw_before = f(st.pv_amp_raw_before),
            pv_amp_raw_after = f(st.pv_amp_raw_after),
            raw_reduction = f(st.raw_reduction()),
            travel_before = f(st.travel_before),
            travel_after = f(st.travel_after),
            travel_ratio = f(st.travel_ratio()),
            judged_against_trial = st.judged_against_trial.unwrap_or(0),
            rejections = st.rejections,
            state = st.state.name(),
            backoff_samples = st.samples_left.unwrap_or(0),
            "auto: compensation switched off: trial rejected"
        ),
        AutoEventKind::Aborted => warn!(
            loop_id,
            seq,
            reason = st.reason.name(),
            method,
            "auto: trial aborted (input interrupted); compensation switched off"
        ),
        AutoEventKind::Retrying => info!(
            loop_id,
            seq,
            rejections = st.rejections,
            "auto: back-off over; observing again"
        ),
    }
}

/// `auto: assessment` (debug).
fn log_assessed(ev: &AutoEvent, x: EvidenceFields) {
    let st = &ev.status;
    let f = |x: Option<f64>| x.unwrap_or(f64::NAN);
    let EvidenceFields {
        loop_id,
        seq,
        verdict,
        votes_stiction,
        votes_no,
        score,
        regularity,
        period_s,
        pv_amp,
        op_amp,
        apparent_stiction,
        si,
        ccf_phase,
        camel_gain,
        coupling,
    } = x;
    tracing::debug!(
        loop_id,
        seq,
        verdict,
        votes_stiction,
        votes_no,
        score,
        regularity,
        period_s,
        pv_amp,
        op_amp,
        apparent_stiction,
        si,
        ccf_phase,
        camel_gain,
        coupling,
        confirmations = st.confirmations,
        reason = st.reason.name(),
        assess_us = f(st.assess_us_last),
        "auto: assessment"
    );
}

/// `auto: stiction confirmed; compensation switched on`.
fn log_switched_on(ev: &AutoEvent, x: EvidenceFields) {
    let st = &ev.status;
    let f = |x: Option<f64>| x.unwrap_or(f64::NAN);
    let (method, amplitude, pulse_width, pulse_interval, omega) = param_fields(st.params.as_ref());
    let EvidenceFields {
        loop_id,
        seq,
        verdict,
        votes_stiction,
        votes_no,
        score,
        regularity,
        period_s,
        pv_amp,
        op_amp,
        apparent_stiction,
        si,
        ccf_phase,
        camel_gain,
        coupling,
    } = x;
    tracing::info!(
        loop_id,
        seq,
        verdict,
        votes_stiction,
        votes_no,
        score,
        regularity,
        period_s,
        pv_amp,
        op_amp,
        apparent_stiction,
        si,
        ccf_phase,
        camel_gain,
        coupling,
        method,
        amplitude,
        pulse_width,
        pulse_interval,
        omega,
        pv_amp_before = f(st.pv_amp_before),
        pv_amp_raw_before = f(st.pv_amp_raw_before),
        travel_before = f(st.travel_before),
        pv_amp_at_switch_on = f(st.pv_amp_at_switch_on),
        judged_against_trial = st.judged_against_trial.unwrap_or(0),
        trial = st.trials,
        "auto: stiction confirmed; compensation switched on"
    );
}
