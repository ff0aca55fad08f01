//! The daemon's per-tick logic without I/O: ingest OP samples, step each loop once, build commands.
//!
//! The shell (`tick.rs`) drains iceoryx2 into [`Engine::ingest`], calls [`Engine::decide`] once per
//! tick and publishes the returned commands. After construction nothing here allocates: buffers are
//! sized for the configured loops (a reload may allocate, off the steady state).

use super::auto::{Action, AutoEventKind, AutoLoop, AutoState, AutoStatus, Step};
use crate::compensator::Method;
use crate::config::{DaemonConfig, LoopConfig};
use crate::ipc::{method_code_of, Command, OpSample};
use crate::loop_core::{Counters, Decision, LoopCore, Quality};
use serde::Serialize;
use std::collections::HashMap;

/// Something worth a log line (rate-limited per loop and kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// No new OP for `stale_ticks` ticks.
    Stale,
    /// Fresh OP again after staleness.
    Recovered,
    /// NaN/Inf or out-of-range OP.
    BadInput,
    /// Seq went backwards (publisher restart).
    SeqBackwards,
    /// Samples lost between two seqs.
    SeqGap,
}

impl EventKind {
    /// Number of kinds.
    pub const COUNT: usize = 5;
    fn index(self) -> usize {
        self as usize
    }
}

/// One event for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopEvent {
    /// Loop id.
    pub loop_id: u32,
    /// Kind.
    pub kind: EventKind,
    /// Seq of the last accepted sample.
    pub seq: u64,
    /// The OP value involved (NaN if none).
    pub op: f64,
}

/// An auto-mode transition (or, at debug level, an assessment) worth a log line, with its evidence.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoEvent {
    /// Loop id.
    pub loop_id: u32,
    /// Seq of the sample that triggered it.
    pub seq: u64,
    /// What happened.
    pub kind: AutoEventKind,
    /// The loop's auto status right after it (verdict, evidence, parameters, before/after).
    pub status: AutoStatus,
}

/// At most this many auto-mode assessments (diagnoses, ≈ 1 ms each for a 1000-sample window) run
/// in one tick; a loop whose assessment is due when the budget is used up assesses in a later tick.
pub const AUTO_ASSESSMENTS_PER_TICK: u32 = 1;

/// Status of one loop, as shown by `stictiond status`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LoopStatus {
    /// Loop id.
    pub id: u32,
    /// Tag.
    pub name: String,
    /// Method name.
    pub method: String,
    /// Compensation on.
    pub enabled: bool,
    /// Seq of the last sample received.
    pub last_seq: Option<u64>,
    /// Last OP received, %.
    pub last_op: f64,
    /// Last command, %.
    pub last_u: f64,
    /// Last compensation term, %.
    pub last_fk: f64,
    /// Quality of the last command.
    pub quality: Quality,
    /// Ticks since the last new sample.
    pub ticks_since_sample: u32,
    /// Core counters (samples, bad input, seq anomalies).
    pub counters: Counters,
    /// Repeated seqs (same sample seen again).
    pub repeats: u64,
    /// Times the loop went stale.
    pub stale_events: u64,
    /// Commands per quality: good, stale_input, bad_input, bypass.
    pub quality_counts: [u64; 4],
    /// Auto mode (loops with `[loop.auto]` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub auto: Option<AutoStatus>,
}

/// The last sample a loop accepted, as far as the tick needs it (the command answering it, the
/// repeat check, the OP passed through when the loop goes stale).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Answered {
    seq: u64,
    timestamp_ns: u64,
    op: f64,
}

impl Answered {
    fn of(s: &OpSample) -> Answered {
        Answered {
            seq: s.seq,
            timestamp_ns: s.timestamp_ns,
            op: s.op,
        }
    }
}

/// The part of a loop that [`Engine::decide`] reads and writes every tick, kept small and stored
/// contiguously (one `Vec` for all loops), so a tick of many loops streams through memory instead
/// of striding over configuration and status-only data. The loop id and the pending sample live
/// in their own dense `Vec`s for [`Engine::ingest`]; the rest is in [`LoopCold`].
struct LoopHot {
    core: LoopCore,
    last: Decision,
    last_sample: Option<Answered>,
    quality_counts: [u64; 4],
    auto: Option<Box<AutoLoop>>,
    ticks_since_sample: u32,
    method_code: u8,
    stale: bool,
}

/// The part of a loop the tick touches only on rare paths (events, auto-mode actions, run-time
/// changes) or never (status, reload).
struct LoopCold {
    cfg: LoopConfig,
    repeats: u64,
    stale_events: u64,
    last_logged_ns: [u64; EventKind::COUNT],
    auto_logged_ns: u64,
}

impl LoopHot {
    /// Applies an auto-mode action to the core (bumpless: the compensator starts at phase 0, or
    /// f_k drops to 0, with the next sample).
    fn auto_action(&mut self, cfg: &LoopConfig, action: &Action) {
        match action {
            Action::None => {}
            Action::SwitchOn(m) => {
                self.core.set_method(m, cfg.sample_time);
                self.core.set_enabled(true);
                self.method_code = method_code_of(m);
            }
            Action::SwitchOff => {
                self.core.set_method(&cfg.compensator, cfg.sample_time);
                self.core.set_enabled(false);
                self.method_code = method_code_of(&cfg.compensator);
            }
        }
    }
}

/// A new loop's hot and cold parts.
fn new_loop(cfg: &LoopConfig, position: usize) -> (LoopHot, LoopCold) {
    let auto = AutoLoop::for_loop(cfg, position);
    // Auto mode owns the switch: compensation starts off and auto mode turns it on.
    let core = LoopCore::new(
        &cfg.compensator,
        cfg.sample_time,
        cfg.span(),
        cfg.enabled && auto.is_none(),
        cfg.enable_at_seq,
    );
    let last = core.pass_through(Quality::StaleInput);
    (
        LoopHot {
            method_code: method_code_of(&cfg.compensator),
            core,
            last,
            last_sample: None,
            quality_counts: [0; 4],
            auto,
            ticks_since_sample: 0,
            stale: false,
        },
        LoopCold {
            cfg: cfg.clone(),
            repeats: 0,
            stale_events: 0,
            last_logged_ns: [0; EventKind::COUNT],
            auto_logged_ns: 0,
        },
    )
}

/// Counters for the whole daemon.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct EngineCounters {
    /// Samples for loop ids this daemon does not serve.
    pub unknown_loop: u64,
    /// Control messages applied.
    pub control_applied: u64,
    /// Control messages rejected.
    pub control_rejected: u64,
    /// Configuration reloads applied.
    pub reloads: u64,
}

/// A change requested at run time (applied at a tick boundary).
#[derive(Debug, Clone, PartialEq)]
pub enum ControlMsg {
    /// Switch a loop's compensation on or off.
    SetEnabled {
        /// Loop id.
        loop_id: u32,
        /// On or off.
        on: bool,
    },
    /// Replace a loop's method/parameters (validated by the sender).
    SetMethod {
        /// Loop id.
        loop_id: u32,
        /// New method.
        method: Method,
    },
}

/// All loops of one daemon.
///
/// Loop `i` (in configuration order) is `ids[i]`, `pending[i]`, `hot[i]` and `cold[i]`: a
/// struct of arrays, split by how often the tick touches each part.
pub struct Engine {
    /// Loop ids, for the position check of [`Engine::ingest`] and the commands.
    ids: Vec<u32>,
    /// The newest sample received since the last tick, per loop.
    pending: Vec<Option<OpSample>>,
    hot: Vec<LoopHot>,
    cold: Vec<LoopCold>,
    index: HashMap<u32, usize>,
    stale_ticks: u32,
    log_interval_ns: u64,
    commands: Vec<Command>,
    oldest_good_op_ns: Option<u64>,
    events: Vec<LoopEvent>,
    auto_events: Vec<AutoEvent>,
    counters: EngineCounters,
}

impl Engine {
    /// An engine for a validated configuration.
    pub fn new(cfg: &DaemonConfig) -> Engine {
        let mut e = Engine {
            ids: Vec::new(),
            pending: Vec::new(),
            hot: Vec::new(),
            cold: Vec::new(),
            index: HashMap::new(),
            stale_ticks: cfg.daemon.stale_ticks,
            log_interval_ns: (cfg.daemon.event_log_interval_s * 1e9) as u64,
            commands: Vec::new(),
            oldest_good_op_ns: None,
            events: Vec::new(),
            auto_events: Vec::new(),
            counters: EngineCounters::default(),
        };
        e.reload(cfg);
        e.counters.reloads = 0;
        e
    }

    /// Applies a new validated configuration: loops with the same id keep their state (and, if
    /// their method is unchanged, their phase); changed methods restart at phase 0; new loops are
    /// added, missing ones removed.
    pub fn reload(&mut self, cfg: &DaemonConfig) {
        self.stale_ticks = cfg.daemon.stale_ticks;
        self.log_interval_ns = (cfg.daemon.event_log_interval_s * 1e9) as u64;
        let mut old: HashMap<u32, (LoopHot, LoopCold)> = self
            .hot
            .drain(..)
            .zip(self.cold.drain(..))
            .map(|(h, c)| (c.cfg.id, (h, c)))
            .collect();
        self.ids.clear();
        self.pending.clear();
        for (position, lc) in cfg.loops.iter().enumerate() {
            let (hot, cold) = match old.remove(&lc.id) {
                Some((mut h, mut c)) => {
                    // Auto mode restarts if its settings changed or an operator had taken over;
                    // the core goes back to the configured method until auto mode acts again.
                    let auto_restart = c.cfg.auto != lc.auto
                        || c.cfg.sample_time != lc.sample_time
                        || h.auto
                            .as_ref()
                            .is_some_and(|a| a.machine().state() == AutoState::Manual);
                    let was_auto = h.auto.is_some();
                    if c.cfg.compensator != lc.compensator || c.cfg.sample_time != lc.sample_time {
                        h.core.set_method(&lc.compensator, lc.sample_time);
                        h.method_code = method_code_of(&lc.compensator);
                    }
                    if c.cfg.enabled != lc.enabled {
                        h.core.set_enabled(lc.enabled);
                    }
                    if auto_restart {
                        h.auto = AutoLoop::for_loop(lc, position);
                        if was_auto || h.auto.is_some() {
                            h.core.set_method(&lc.compensator, lc.sample_time);
                            h.core.set_enabled(lc.enabled && h.auto.is_none());
                            h.method_code = method_code_of(&lc.compensator);
                        }
                    }
                    c.cfg = lc.clone();
                    (h, c)
                }
                None => new_loop(lc, position),
            };
            self.ids.push(lc.id);
            self.pending.push(None);
            self.hot.push(hot);
            self.cold.push(cold);
        }
        self.index = self
            .ids
            .iter()
            .enumerate()
            .map(|(i, &id)| (id, i))
            .collect();
        self.commands = Vec::with_capacity(self.ids.len());
        self.events = Vec::with_capacity(self.ids.len() * 2 + 16);
        self.auto_events = Vec::with_capacity(self.ids.len() + 16);
        self.counters.reloads += 1;
    }

    /// Number of loops.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether there are no loops.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Takes in one received OP sample (the newest per loop wins within a tick). `position` is the
    /// sample's index within its batch: when batches list loops in configuration order, the lookup
    /// is a direct index.
    #[inline]
    pub fn ingest(&mut self, position: usize, s: &OpSample) {
        let idx = match self.ids.get(position) {
            Some(&id) if id == s.loop_id => position,
            _ => match self.index.get(&s.loop_id) {
                Some(&i) => i,
                None => {
                    self.counters.unknown_loop += 1;
                    return;
                }
            },
        };
        self.pending[idx] = Some(*s);
    }

    #[allow(clippy::too_many_arguments)]
    fn event(
        events: &mut Vec<LoopEvent>,
        cold: &mut LoopCold,
        loop_id: u32,
        seq: Option<u64>,
        kind: EventKind,
        now_ns: u64,
        interval: u64,
        op: f64,
    ) {
        let last = &mut cold.last_logged_ns[kind.index()];
        if *last == 0 || now_ns.saturating_sub(*last) >= interval {
            *last = now_ns.max(1);
            if events.len() < events.capacity() {
                events.push(LoopEvent {
                    loop_id,
                    kind,
                    seq: seq.unwrap_or(0),
                    op,
                });
            }
        }
    }

    /// Applies an auto-mode step to the loop and queues its event (assessments rate-limited).
    #[allow(clippy::too_many_arguments)]
    fn auto_step(
        auto_events: &mut Vec<AutoEvent>,
        hot: &mut LoopHot,
        cold: &mut LoopCold,
        loop_id: u32,
        step: &Step,
        seq: u64,
        now_ns: u64,
        interval: u64,
    ) {
        hot.auto_action(&cold.cfg, &step.action);
        let (Some(kind), Some(auto)) = (step.event, hot.auto.as_deref()) else {
            return;
        };
        if kind == AutoEventKind::Assessed {
            if cold.auto_logged_ns != 0 && now_ns.saturating_sub(cold.auto_logged_ns) < interval {
                return;
            }
            cold.auto_logged_ns = now_ns.max(1);
        }
        if auto_events.len() < auto_events.capacity() {
            auto_events.push(AutoEvent {
                loop_id,
                seq,
                kind,
                status: auto.status(),
            });
        }
    }

    /// Steps every loop once and returns the commands to publish. `now_ns` stamps the commands.
    pub fn decide(&mut self, now_ns: u64) -> &[Command] {
        let Engine {
            ids,
            pending,
            hot,
            cold,
            stale_ticks,
            log_interval_ns,
            commands,
            oldest_good_op_ns,
            events,
            auto_events,
            ..
        } = self;
        commands.clear();
        events.clear();
        auto_events.clear();
        let (stale_ticks, interval) = (*stale_ticks, *log_interval_ns);
        let mut oldest = u64::MAX;
        let mut assess_budget = AUTO_ASSESSMENTS_PER_TICK;
        for (i, (slot, pending)) in hot.iter_mut().zip(pending.iter_mut()).enumerate() {
            let id = ids[i];
            let fresh = match pending.take() {
                Some(s) if slot.last_sample.is_some_and(|p| p.seq == s.seq) => {
                    cold[i].repeats += 1;
                    None
                }
                other => other,
            };
            let (decision, answered) = match fresh {
                Some(s) => {
                    let before = slot.core.counters();
                    let d = slot.core.on_sample(s.seq, s.op);
                    let after = slot.core.counters();
                    let seq = slot.core.last_seq();
                    let backwards = after.seq_backwards > before.seq_backwards;
                    let bad = after.non_finite > before.non_finite
                        || after.out_of_range > before.out_of_range;
                    let gap = after.seq_missed > before.seq_missed;
                    if bad || backwards || gap || slot.stale {
                        let c = &mut cold[i];
                        if bad {
                            let k = EventKind::BadInput;
                            Self::event(events, c, id, seq, k, now_ns, interval, s.op);
                        }
                        if backwards {
                            let k = EventKind::SeqBackwards;
                            Self::event(events, c, id, seq, k, now_ns, interval, s.op);
                        }
                        if gap {
                            let k = EventKind::SeqGap;
                            Self::event(events, c, id, seq, k, now_ns, interval, s.op);
                        }
                        if slot.stale {
                            slot.stale = false;
                            let k = EventKind::Recovered;
                            Self::event(events, c, id, seq, k, now_ns, interval, s.op);
                        }
                    }
                    if let Some(auto) = slot.auto.as_deref_mut() {
                        let step = if backwards {
                            auto.on_interruption()
                        } else if d.quality == Quality::Good {
                            let r = auto.on_sample(s.sp, s.pv, s.op, d.u, assess_budget > 0);
                            if r.assessed {
                                assess_budget -= 1;
                            }
                            r.step
                        } else {
                            Step::NONE
                        };
                        let c = &mut cold[i];
                        Self::auto_step(auto_events, slot, c, id, &step, s.seq, now_ns, interval);
                    }
                    slot.ticks_since_sample = 0;
                    let a = Answered::of(&s);
                    slot.last_sample = Some(a);
                    (d, a)
                }
                None => {
                    slot.ticks_since_sample = slot.ticks_since_sample.saturating_add(1);
                    let prev = slot.last_sample.unwrap_or_default();
                    if slot.ticks_since_sample >= stale_ticks {
                        if !slot.stale {
                            slot.stale = true;
                            let c = &mut cold[i];
                            c.stale_events += 1;
                            let (k, seq) = (EventKind::Stale, slot.core.last_seq());
                            Self::event(events, c, id, seq, k, now_ns, interval, prev.op);
                            if let Some(auto) = slot.auto.as_deref_mut() {
                                let step = auto.on_interruption();
                                Self::auto_step(
                                    auto_events,
                                    slot,
                                    c,
                                    id,
                                    &step,
                                    prev.seq,
                                    now_ns,
                                    interval,
                                );
                            }
                        }
                        (slot.core.pass_through(Quality::StaleInput), prev)
                    } else {
                        // Not stale yet: repeat the last answer.
                        (slot.last, prev)
                    }
                }
            };
            slot.last = decision;
            slot.quality_counts[decision.quality as usize] += 1;
            if decision.quality == Quality::Good && answered.timestamp_ns != 0 {
                oldest = oldest.min(answered.timestamp_ns);
            }
            commands.push(command(id, slot, &decision, &answered, now_ns));
        }
        *oldest_good_op_ns = (oldest != u64::MAX).then_some(oldest);
        commands
    }

    /// The oldest OP timestamp among the good commands of the last [`Engine::decide`] (`None` if
    /// it made none, or none answered a timestamped sample). The tick thread records "command
    /// published − this" once per tick as its OP → command latency: for one loop that loop's
    /// latency, for many the worst loop's.
    pub fn oldest_good_op_ns(&self) -> Option<u64> {
        self.oldest_good_op_ns
    }

    /// Final commands for shutdown: compensation bypassed, u = the last OP of each loop.
    pub fn bypass(&mut self, now_ns: u64) -> &[Command] {
        self.commands.clear();
        for (&id, slot) in self.ids.iter().zip(self.hot.iter_mut()) {
            let d = slot.core.pass_through(Quality::Bypass);
            slot.last = d;
            slot.quality_counts[Quality::Bypass as usize] += 1;
            let answered = slot.last_sample.unwrap_or_default();
            self.commands.push(command(id, slot, &d, &answered, now_ns));
        }
        &self.commands
    }

    /// Events raised by the last `decide` (already rate-limited).
    pub fn events(&self) -> &[LoopEvent] {
        &self.events
    }

    /// Auto-mode events raised by the last `decide` (transitions; assessments rate-limited).
    pub fn auto_events(&self) -> &[AutoEvent] {
        &self.auto_events
    }

    /// Applies a run-time change; `Err` names the problem (the change is not applied).
    pub fn apply(&mut self, msg: &ControlMsg) -> Result<(), String> {
        let (ControlMsg::SetEnabled { loop_id, .. } | ControlMsg::SetMethod { loop_id, .. }) = msg;
        let Some(&i) = self.index.get(loop_id) else {
            self.counters.control_rejected += 1;
            return Err(format!("no loop with id {loop_id}"));
        };
        let (slot, cold) = (&mut self.hot[i], &mut self.cold[i]);
        match msg {
            ControlMsg::SetEnabled { on, .. } => {
                slot.core.set_enabled(*on);
                cold.cfg.enabled = *on;
            }
            ControlMsg::SetMethod { method, .. } => {
                if let Err((k, r)) = method.validate() {
                    self.counters.control_rejected += 1;
                    return Err(format!("compensator.{k}: {r}"));
                }
                slot.core.set_method(method, cold.cfg.sample_time);
                slot.method_code = method_code_of(method);
                cold.cfg.compensator = method.clone();
            }
        }
        // The operator takes the loop over: auto mode stops acting on it until a reload.
        if let Some(auto) = slot.auto.as_deref_mut() {
            auto.set_manual();
        }
        self.counters.control_applied += 1;
        Ok(())
    }

    /// Daemon-wide counters.
    pub fn counters(&self) -> EngineCounters {
        self.counters
    }

    /// Writes the status of every loop into `out`, field by field in place (its strings are
    /// rewritten only when the name or method changed, so a snapshot allocates nothing after the
    /// first).
    pub fn status_into(&self, out: &mut Vec<LoopStatus>) {
        self.status_range_into(out, 0..self.len());
    }

    /// Like [`Engine::status_into`] for the loops at positions `range` only (clamped to the loop
    /// count), so a large configuration's status can be refreshed a part per tick. `out` must
    /// already hold one entry per loop (from a [`Engine::status_into`] since the last reload);
    /// if it does not, every loop is written.
    pub fn status_range_into(&self, out: &mut Vec<LoopStatus>, range: std::ops::Range<usize>) {
        let n = self.ids.len();
        let range = if out.len() == n {
            range.start.min(n)..range.end.min(n)
        } else {
            out.truncate(n);
            0..n
        };
        for i in range {
            let (slot, cold) = (&self.hot[i], &self.cold[i]);
            if i == out.len() {
                out.push(LoopStatus {
                    id: 0,
                    name: String::new(),
                    method: String::new(),
                    enabled: false,
                    last_seq: None,
                    last_op: f64::NAN,
                    last_u: f64::NAN,
                    last_fk: f64::NAN,
                    quality: Quality::StaleInput,
                    ticks_since_sample: 0,
                    counters: Counters::default(),
                    repeats: 0,
                    stale_events: 0,
                    quality_counts: [0; 4],
                    auto: None,
                });
            }
            let o = &mut out[i];
            o.id = self.ids[i];
            o.enabled = slot.core.enabled();
            o.last_seq = slot.last_sample.map(|s| s.seq);
            o.last_op = slot.last_sample.map(|s| s.op).unwrap_or(f64::NAN);
            o.last_u = slot.last.u;
            o.last_fk = slot.last.fk;
            o.quality = slot.last.quality;
            o.ticks_since_sample = slot.ticks_since_sample;
            o.counters = slot.core.counters();
            o.repeats = cold.repeats;
            o.stale_events = cold.stale_events;
            o.quality_counts = slot.quality_counts;
            // Most loops have no auto mode: leave their `None` alone rather than rewrite the whole
            // (large) option.
            if slot.auto.is_some() || o.auto.is_some() {
                o.auto = slot.auto.as_ref().map(|a| a.status());
            }
            if o.name != cold.cfg.name {
                o.name.clear();
                o.name.push_str(&cold.cfg.name);
            }
            if o.method != slot.core.method_name() {
                o.method.clear();
                o.method.push_str(slot.core.method_name());
            }
        }
    }
}

fn command(
    loop_id: u32,
    slot: &LoopHot,
    d: &Decision,
    answered: &Answered,
    now_ns: u64,
) -> Command {
    Command {
        loop_id,
        quality: d.quality as u8,
        method: slot.method_code,
        enabled: slot.core.enabled() as u8,
        reserved: 0,
        seq: answered.seq,
        timestamp_ns: now_ns,
        op_timestamp_ns: answered.timestamp_ns,
        fk: d.fk,
        u: d.u,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(n: u32) -> DaemonConfig {
        let mut text = String::from("[daemon]\nstale_ticks = 3\n");
        for i in 1..=n {
            text.push_str(&format!(
                "[[loop]]\nid = {i}\ncompensator = {{ method = \"constant_reinforcement\", amplitude = 1.0 }}\n"
            ));
        }
        crate::config::parse(&text, "test").unwrap()
    }

    fn sample(id: u32, seq: u64, op: f64) -> OpSample {
        OpSample {
            loop_id: id,
            seq,
            op,
            ..Default::default()
        }
    }

    #[test]
    fn stale_after_configured_ticks_then_recovers() {
        let mut e = Engine::new(&cfg(1));
        e.ingest(0, &sample(1, 0, 50.0));
        assert_eq!(e.decide(1)[0].quality, Quality::Good as u8);
        assert_eq!(e.decide(2)[0].quality, Quality::Good as u8);
        assert_eq!(e.decide(3)[0].quality, Quality::Good as u8);
        let c = e.decide(4)[0];
        assert_eq!(c.quality, Quality::StaleInput as u8);
        assert_eq!((c.fk, c.u), (0.0, 50.0));
        assert_eq!(e.events()[0].kind, EventKind::Stale);
        e.ingest(0, &sample(1, 1, 51.0));
        assert_eq!(e.decide(5)[0].quality, Quality::Good as u8);
        assert_eq!(e.events()[0].kind, EventKind::Recovered);
    }

    #[test]
    fn repeated_seq_is_not_a_new_sample() {
        let mut e = Engine::new(&cfg(1));
        e.ingest(0, &sample(1, 5, 50.0));
        e.decide(1);
        for t in 2..6 {
            e.ingest(0, &sample(1, 5, 50.0));
            e.decide(t);
        }
        let mut st = Vec::new();
        e.status_into(&mut st);
        assert_eq!(st[0].repeats, 4);
        assert_eq!(st[0].counters.samples, 1);
        assert_eq!(st[0].quality, Quality::StaleInput);
    }

    #[test]
    fn unknown_loops_are_counted_and_lookup_by_id_works_out_of_order() {
        let mut e = Engine::new(&cfg(3));
        e.ingest(0, &sample(3, 0, 10.0));
        e.ingest(1, &sample(99, 0, 10.0));
        let cmds = e.decide(1).to_vec();
        assert_eq!(cmds[2].quality, Quality::Good as u8);
        assert_eq!(
            cmds[0].quality,
            Quality::StaleInput as u8,
            "loop 1 never had a sample"
        );
        assert_eq!(e.counters().unknown_loop, 1);
    }

    #[test]
    fn bypass_passes_op_through() {
        let mut e = Engine::new(&cfg(1));
        e.ingest(0, &sample(1, 0, 40.0));
        e.decide(1);
        e.ingest(0, &sample(1, 1, 41.0));
        assert_eq!(e.decide(2)[0].fk, 1.0);
        let c = e.bypass(3)[0];
        assert_eq!(
            (c.quality, c.fk, c.u, c.seq),
            (Quality::Bypass as u8, 0.0, 41.0, 1)
        );
    }

    #[test]
    fn control_messages_apply_or_name_the_problem() {
        let mut e = Engine::new(&cfg(1));
        assert!(e
            .apply(&ControlMsg::SetEnabled {
                loop_id: 1,
                on: false
            })
            .is_ok());
        assert!(e
            .apply(&ControlMsg::SetEnabled {
                loop_id: 7,
                on: false
            })
            .unwrap_err()
            .contains("no loop with id 7"));
        let bad = Method::Knocker {
            amplitude: 1.0,
            pulse_width: 0,
            pulse_interval: 5,
        };
        assert!(e
            .apply(&ControlMsg::SetMethod {
                loop_id: 1,
                method: bad
            })
            .unwrap_err()
            .starts_with("compensator.pulse_width"));
        assert_eq!(e.counters().control_applied, 1);
        assert_eq!(e.counters().control_rejected, 2);
    }

    #[test]
    fn reload_keeps_state_of_surviving_loops() {
        let mut e = Engine::new(&cfg(2));
        e.ingest(0, &sample(1, 0, 50.0));
        e.decide(1);
        e.reload(&cfg(3));
        assert_eq!(e.len(), 3);
        let mut st = Vec::new();
        e.status_into(&mut st);
        assert_eq!(st[0].last_seq, Some(0));
        assert_eq!(e.counters().reloads, 1);
    }
}
