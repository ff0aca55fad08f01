//! The daemon's per-tick logic without I/O: ingest OP samples, step each loop once, build commands.
//!
//! The shell (`tick.rs`) drains iceoryx2 into [`Engine::ingest`], calls [`Engine::decide`] once per
//! tick and publishes the returned commands. After construction nothing here allocates: buffers are
//! sized for the configured loops (a reload may allocate, off the steady state).

use super::auto::{AssessScratch, AutoLoop, Clock};
use crate::compensator::Method;
use crate::config::{DaemonConfig, LoopConfig};
use crate::ipc::{method_code_of, Command, OpSample};
use crate::loop_core::{Counters, Decision, LoopCore, Quality, QualityCounts};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use stictiond_core::auto_machine::{Action, AutoEvent, AutoEventKind, AutoState, AutoStatus, Step};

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
    /// The compensator produced a non-finite or out-of-span f_k or u: passed OP through.
    BadOutput,
    /// A second publisher (another sender PID) feeds the loop: passing OP through.
    MultiplePublishers,
    /// One publisher alone again: compensating.
    SinglePublisher,
    /// Samples for loop ids this daemon does not serve (daemon-wide, one summary line).
    UnknownLoop,
}

impl EventKind {
    /// Number of kinds.
    pub(crate) const COUNT: usize = 9;
    fn index(self) -> usize {
        self as usize
    }
}

/// One event for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopEvent {
    /// Loop id (`UnknownLoop`: the newest unknown id).
    pub loop_id: u32,
    /// Kind.
    pub kind: EventKind,
    /// Seq of the sample involved (`Stale`: of the last sample received).
    pub seq: u64,
    /// The OP value involved (NaN if none).
    pub op: f64,
    /// `UnknownLoop`: samples for unknown loop ids since the last such line; `SeqGap`: samples
    /// missed; otherwise 0.
    pub count: u64,
    /// `MultiplePublishers`: the two sender PIDs seen (previous, newest); otherwise 0.
    pub pids: [u32; 2],
}

/// At most this many auto-mode assessments (diagnoses, ≈ 1 ms each for a 1000-sample window) run
/// in one tick; a loop whose assessment is due when the budget is used up assesses in a later tick.
pub(crate) const AUTO_ASSESSMENTS_PER_TICK: u32 = 1;

/// Status of one loop, as shown by `stictiond status`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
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
    /// Last OP received, % (NaN, JSON null, before the first).
    #[serde(deserialize_with = "super::status::f64_or_nan")]
    pub last_op: f64,
    /// Last command, %.
    #[serde(deserialize_with = "super::status::f64_or_nan")]
    pub last_u: f64,
    /// Last compensation term, %.
    #[serde(deserialize_with = "super::status::f64_or_nan")]
    pub last_fk: f64,
    /// Quality of the last command (`None`: no command published yet, the loop never had a
    /// usable OP).
    pub quality: Option<Quality>,
    /// Ticks since the last new sample.
    pub ticks_since_sample: u32,
    /// Core counters (samples, bad input, seq anomalies).
    pub counters: Counters,
    /// Repeated seqs (same sample seen again).
    pub repeats: u64,
    /// Times the loop went stale.
    pub stale_events: u64,
    /// Times a second publisher (sender PID) of this loop's OP was detected.
    pub multiple_publishers: u64,
    /// Sender PID of the newest OP sample (0: none yet).
    pub sender_pid: u32,
    /// Commands published per quality.
    pub quality_counts: QualityCounts,
    /// Auto mode (loops with `[loop.auto]` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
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
    senders: Senders,
    quality_counts: QualityCounts,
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
    multiple_publishers: u64,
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

/// Sender PIDs recently seen per loop, to tell a second publisher from a restarted one.
const RECENT_SENDERS: usize = 4;

/// Which processes publish a loop's OP. A publisher restart shows as one switch to a new sender
/// PID; a second publisher as samples that return to a PID seen shortly before (A, B, A). The
/// loop then passes OP through until no such return happened for a window of ticks.
#[derive(Debug, Clone, Copy, Default)]
struct Senders {
    /// Sender PID of the newest sample (0: none yet, or not known).
    current: u32,
    /// Recently seen sender PIDs with the tick each was last seen at (PID 0: free entry).
    recent: [(u32, u64); RECENT_SENDERS],
    /// More than one publisher until this tick (exclusive); 0: never.
    conflict_until: u64,
    /// The loop is passing through for more than one publisher.
    in_conflict: bool,
    /// A new episode began since the last tick: the two PIDs involved.
    started: Option<[u32; 2]>,
}

impl Senders {
    /// Takes in a sample from `pid` at `tick`; `window` is the conflict window in ticks.
    #[inline]
    fn on_sample(&mut self, pid: u32, tick: u64, window: u64) {
        if pid == 0 {
            return;
        }
        let slot = match self.recent.iter().position(|&(p, _)| p == pid) {
            Some(i) => {
                let (_, seen) = self.recent[i];
                if pid != self.current && tick.saturating_sub(seen) <= window {
                    // Back to a PID seen shortly before: two publishers interleave.
                    if !self.in_conflict && self.started.is_none() {
                        self.started = Some([self.current, pid]);
                    }
                    self.conflict_until = tick.saturating_add(window);
                }
                i
            }
            None => {
                // New (or long gone) PID: a first sample or a restart. Replace the oldest entry.
                let mut oldest = 0;
                for (i, &(p, seen)) in self.recent.iter().enumerate() {
                    if p == 0 {
                        oldest = i;
                        break;
                    }
                    if seen < self.recent[oldest].1 {
                        oldest = i;
                    }
                }
                oldest
            }
        };
        self.recent[slot] = (pid, tick);
        self.current = pid;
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
            senders: Senders::default(),
            quality_counts: QualityCounts::default(),
            auto,
            ticks_since_sample: 0,
            stale: false,
        },
        LoopCold {
            cfg: cfg.clone(),
            repeats: 0,
            stale_events: 0,
            multiple_publishers: 0,
            last_logged_ns: [0; EventKind::COUNT],
            auto_logged_ns: 0,
        },
    )
}

/// Counters for the whole daemon.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct EngineCounters {
    /// Samples for loop ids this daemon does not serve.
    pub unknown_loop: u64,
    /// Commands computed but not published because the loop never had a usable OP (no command
    /// is derived from nothing).
    pub withheld: u64,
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
    /// Ticks decided so far (the clock of the second-publisher window).
    tick: u64,
    /// Unknown-loop samples already reported in a log line, when the last line was raised, and
    /// the newest unknown id.
    unknown_logged: u64,
    unknown_logged_ns: u64,
    unknown_id: u32,
    commands: Vec<Command>,
    oldest_good_op_ns: Option<u64>,
    events: Vec<LoopEvent>,
    auto_events: Vec<AutoEvent>,
    counters: EngineCounters,
    /// Times auto-mode assessments (status `assess_us_*`); the tick's time comes in `decide`.
    clock: Clock,
    /// Buffers the auto-mode assessments run in (one set for all loops).
    auto_scratch: AssessScratch,
}

impl Engine {
    /// An engine for a validated configuration, timing auto-mode assessments with the daemon's
    /// monotonic clock ([`super::rt::now_ns`]).
    pub fn new(cfg: &DaemonConfig) -> Engine {
        Engine::with_clock(cfg, super::rt::now_ns)
    }

    /// An engine that times auto-mode assessments with `clock` (monotonic, ns).
    pub fn with_clock(cfg: &DaemonConfig, clock: Clock) -> Engine {
        let mut e = Engine {
            ids: Vec::new(),
            pending: Vec::new(),
            hot: Vec::new(),
            cold: Vec::new(),
            index: HashMap::new(),
            stale_ticks: cfg.daemon.stale_ticks,
            log_interval_ns: (cfg.daemon.event_log_interval_s * 1e9) as u64,
            tick: 0,
            unknown_logged: 0,
            unknown_logged_ns: 0,
            unknown_id: 0,
            commands: Vec::new(),
            oldest_good_op_ns: None,
            events: Vec::new(),
            auto_events: Vec::new(),
            counters: EngineCounters::default(),
            clock,
            auto_scratch: AssessScratch::default(),
        };
        e.reload(cfg);
        e.counters.reloads = 0;
        e
    }

    /// Applies a new validated configuration: loops with the same id keep their state (and, if
    /// their method is unchanged, their phase); changed methods restart at phase 0; new loops are
    /// added, missing ones removed.
    pub(crate) fn reload(&mut self, cfg: &DaemonConfig) {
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
        self.events = Vec::with_capacity(self.ids.len() * 3 + 16);
        self.auto_events = Vec::with_capacity(self.ids.len() + 16);
        self.auto_scratch = AssessScratch::for_config(cfg);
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
    /// is a direct index. The sender is not known: see [`Engine::ingest_from`].
    #[inline]
    pub fn ingest(&mut self, position: usize, s: &OpSample) {
        self.ingest_from(position, 0, s);
    }

    /// [`Engine::ingest`] of a sample from the process `sender_pid` (the batch header's; 0 if not
    /// known). Samples of one loop from two processes make it pass OP through (quality
    /// `multiple_publishers`) until only one has published for [`Engine::publisher_window`] ticks.
    #[inline]
    pub fn ingest_from(&mut self, position: usize, sender_pid: u32, s: &OpSample) {
        let idx = match self.ids.get(position) {
            Some(&id) if id == s.loop_id => position,
            _ => match self.index.get(&s.loop_id) {
                Some(&i) => i,
                None => {
                    self.counters.unknown_loop += 1;
                    self.unknown_id = s.loop_id;
                    return;
                }
            },
        };
        let window = self.publisher_window();
        self.hot[idx]
            .senders
            .on_sample(sender_pid, self.tick, window);
        self.pending[idx] = Some(*s);
    }

    /// Ticks within which samples of one loop from two sender PIDs count as two publishers, and
    /// that one publisher must then feed the loop alone before it compensates again:
    /// 2 × `stale_ticks`, at least 10.
    pub(crate) fn publisher_window(&self) -> u64 {
        (2 * self.stale_ticks as u64).max(10)
    }

    /// Steps every loop once and returns the commands to publish. `now_ns` stamps the commands.
    /// A loop that never had a usable OP has no command in the batch (nothing to derive it from).
    pub fn decide(&mut self, now_ns: u64) -> &[Command] {
        let Engine {
            ids,
            pending,
            hot,
            cold,
            stale_ticks,
            log_interval_ns,
            tick,
            commands,
            oldest_good_op_ns,
            events,
            auto_events,
            counters,
            clock,
            auto_scratch,
            ..
        } = self;
        commands.clear();
        events.clear();
        auto_events.clear();
        let mut t = TickCtx {
            now_ns,
            interval: *log_interval_ns,
            stale_ticks: *stale_ticks,
            this_tick: *tick,
            assess_budget: AUTO_ASSESSMENTS_PER_TICK,
            events,
            auto_events,
            clock: *clock,
            auto_scratch,
        };
        *tick += 1;
        let mut oldest = u64::MAX;
        for (i, (slot, pending)) in hot.iter_mut().zip(pending.iter_mut()).enumerate() {
            let (id, c) = (ids[i], &mut cold[i]);
            let fresh = match pending.take() {
                Some(s) if slot.last_sample.is_some_and(|p| p.seq == s.seq) => {
                    c.repeats += 1;
                    None
                }
                other => other,
            };
            let (decision, answered) = match t.conflict_step(id, slot, c, fresh) {
                Some(passed_through) => passed_through,
                None => match fresh {
                    Some(s) => t.sample_step(id, slot, c, &s),
                    None => t.no_sample_step(id, slot, c),
                },
            };
            slot.last = decision;
            if !slot.core.has_op() {
                // Never a usable OP: no command derived from nothing (not even a pass-through).
                counters.withheld += 1;
                continue;
            }
            slot.quality_counts.add(decision.quality);
            if decision.quality == Quality::Good && answered.timestamp_ns != 0 {
                oldest = oldest.min(answered.timestamp_ns);
            }
            commands.push(command(id, slot, &decision, &answered, now_ns));
        }
        *oldest_good_op_ns = (oldest != u64::MAX).then_some(oldest);
        self.summarise_unknown(now_ns);
        &self.commands
    }

    /// Unknown loop ids: one summary event per log interval, however many samples.
    fn summarise_unknown(&mut self, now_ns: u64) {
        let unknown = self.counters.unknown_loop - self.unknown_logged;
        let since = now_ns.saturating_sub(self.unknown_logged_ns);
        if unknown > 0
            && (self.unknown_logged_ns == 0 || since >= self.log_interval_ns)
            && self.events.len() < self.events.capacity()
        {
            self.unknown_logged = self.counters.unknown_loop;
            self.unknown_logged_ns = now_ns.max(1);
            self.events.push(LoopEvent {
                loop_id: self.unknown_id,
                kind: EventKind::UnknownLoop,
                seq: 0,
                op: f64::NAN,
                count: unknown,
                pids: [0; 2],
            });
        }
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
            if !slot.core.has_op() {
                continue;
            }
            let d = slot.core.pass_through(Quality::Bypass);
            slot.last = d;
            slot.quality_counts.add(Quality::Bypass);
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
    pub(crate) fn apply(&mut self, msg: &ControlMsg) -> Result<(), String> {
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
                let span = cold.cfg.span_max - cold.cfg.span_min;
                if let Err((k, r)) = method.validate_for(cold.cfg.sample_time, span) {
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
    pub(crate) fn status_range_into(
        &self,
        out: &mut Vec<LoopStatus>,
        range: std::ops::Range<usize>,
    ) {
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
                    quality: None,
                    ticks_since_sample: 0,
                    counters: Counters::default(),
                    repeats: 0,
                    stale_events: 0,
                    multiple_publishers: 0,
                    sender_pid: 0,
                    quality_counts: QualityCounts::default(),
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
            // Nothing published while the loop never had a usable OP.
            o.quality = slot.core.has_op().then_some(slot.last.quality);
            o.ticks_since_sample = slot.ticks_since_sample;
            o.counters = slot.core.counters();
            o.repeats = cold.repeats;
            o.stale_events = cold.stale_events;
            o.multiple_publishers = cold.multiple_publishers;
            o.sender_pid = slot.senders.current;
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

/// What the per-loop steps of one [`Engine::decide`] share: the time, the limits, the budget of
/// auto-mode assessments and the tick's event queues.
struct TickCtx<'a> {
    now_ns: u64,
    /// Least time between two events of one kind on one loop, ns.
    interval: u64,
    stale_ticks: u32,
    /// This tick's number (the clock of the second-publisher window).
    this_tick: u64,
    /// Auto-mode assessments still allowed in this tick.
    assess_budget: u32,
    events: &'a mut Vec<LoopEvent>,
    auto_events: &'a mut Vec<AutoEvent>,
    /// Times auto-mode assessments.
    clock: Clock,
    /// The buffers auto-mode assessments run in.
    auto_scratch: &'a mut AssessScratch,
}

impl TickCtx<'_> {
    /// Queues an event unless one of this kind on this loop was queued less than the log interval
    /// ago; returns it, to fill in `count`/`pids`.
    fn event(
        &mut self,
        cold: &mut LoopCold,
        loop_id: u32,
        seq: Option<u64>,
        kind: EventKind,
        op: f64,
    ) -> Option<&mut LoopEvent> {
        let last = &mut cold.last_logged_ns[kind.index()];
        if *last == 0 || self.now_ns.saturating_sub(*last) >= self.interval {
            *last = self.now_ns.max(1);
            if self.events.len() < self.events.capacity() {
                self.events.push(LoopEvent {
                    loop_id,
                    kind,
                    seq: seq.unwrap_or(0),
                    op,
                    count: 0,
                    pids: [0; 2],
                });
                return self.events.last_mut();
            }
        }
        None
    }

    /// Applies an auto-mode step to the loop and queues its event (assessments rate-limited).
    fn auto_step(
        &mut self,
        hot: &mut LoopHot,
        cold: &mut LoopCold,
        loop_id: u32,
        step: &Step,
        seq: u64,
    ) {
        hot.auto_action(&cold.cfg, &step.action);
        let (Some(kind), Some(auto)) = (step.event, hot.auto.as_deref()) else {
            return;
        };
        if kind == AutoEventKind::Assessed {
            let since = self.now_ns.saturating_sub(cold.auto_logged_ns);
            if cold.auto_logged_ns != 0 && since < self.interval {
                return;
            }
            cold.auto_logged_ns = self.now_ns.max(1);
        }
        if self.auto_events.len() < self.auto_events.capacity() {
            self.auto_events.push(AutoEvent {
                loop_id,
                seq,
                kind,
                status: auto.status(),
            });
        }
    }

    /// More than one publisher: a loop whose second publisher was just seen, or that is still in
    /// the conflict window, passes OP through (`Some`); `None` once one publisher is alone again
    /// (its seqs start afresh) or there never was a conflict.
    fn conflict_step(
        &mut self,
        id: u32,
        slot: &mut LoopHot,
        c: &mut LoopCold,
        fresh: Option<OpSample>,
    ) -> Option<(Decision, Answered)> {
        if let Some(pids) = slot.senders.started.take() {
            slot.senders.in_conflict = true;
            c.multiple_publishers += 1;
            let (seq, op) = fresh.map_or((slot.core.last_seq(), f64::NAN), |s| (Some(s.seq), s.op));
            let k = EventKind::MultiplePublishers;
            if let Some(ev) = self.event(c, id, seq, k, op) {
                ev.pids = pids;
            }
            if let Some(auto) = slot.auto.as_deref_mut() {
                let step = auto.on_interruption();
                self.auto_step(slot, c, id, &step, seq.unwrap_or(0));
            }
        }
        if !slot.senders.in_conflict {
            return None;
        }
        if self.this_tick < slot.senders.conflict_until {
            let d = match fresh {
                Some(s) => {
                    slot.ticks_since_sample = 0;
                    slot.last_sample = Some(Answered::of(&s));
                    slot.core.pass_through_op(s.op, Quality::MultiplePublishers)
                }
                None => {
                    slot.ticks_since_sample = slot.ticks_since_sample.saturating_add(1);
                    slot.core.pass_through(Quality::MultiplePublishers)
                }
            };
            return Some((d, slot.last_sample.unwrap_or_default()));
        }
        // One publisher alone for the whole window: its seqs start afresh.
        slot.senders.in_conflict = false;
        slot.core.restart_seq();
        let (seq, op) = fresh.map_or((None, f64::NAN), |s| (Some(s.seq), s.op));
        if let Some(ev) = self.event(c, id, seq, EventKind::SinglePublisher, op) {
            ev.pids = [slot.senders.current, 0];
        }
        None
    }

    /// A new sample: the loop core's decision, its events (bad input, seq anomalies, bad output,
    /// recovery) and the auto-mode step.
    fn sample_step(
        &mut self,
        id: u32,
        slot: &mut LoopHot,
        c: &mut LoopCold,
        s: &OpSample,
    ) -> (Decision, Answered) {
        let before = slot.core.counters();
        let d = slot.core.on_sample(s.seq, s.op);
        let after = slot.core.counters();
        let seq = Some(s.seq);
        let backwards = after.seq_backwards > before.seq_backwards;
        let bad = after.non_finite > before.non_finite || after.out_of_range > before.out_of_range;
        let missed = after.seq_missed - before.seq_missed;
        if bad {
            self.event(c, id, seq, EventKind::BadInput, s.op);
        }
        if backwards {
            self.event(c, id, seq, EventKind::SeqBackwards, s.op);
        }
        if missed > 0 {
            if let Some(ev) = self.event(c, id, seq, EventKind::SeqGap, s.op) {
                ev.count = missed;
            }
        }
        if after.bad_output > before.bad_output {
            self.event(c, id, seq, EventKind::BadOutput, s.op);
        }
        if slot.stale {
            slot.stale = false;
            self.event(c, id, seq, EventKind::Recovered, s.op);
        }
        if let Some(auto) = slot.auto.as_deref_mut() {
            let step = if backwards {
                auto.on_interruption()
            } else if d.quality == Quality::Good {
                let may = self.assess_budget > 0;
                let (clock, scratch) = (self.clock, &mut *self.auto_scratch);
                let r = auto.on_sample(s.sp, s.pv, s.op, d.u, may, clock, scratch);
                if r.assessed {
                    self.assess_budget -= 1;
                }
                r.step
            } else {
                Step::NONE
            };
            self.auto_step(slot, c, id, &step, s.seq);
        }
        slot.ticks_since_sample = 0;
        let a = Answered::of(s);
        slot.last_sample = Some(a);
        (d, a)
    }

    /// No new sample: the last answer again, until `stale_ticks` ticks without one make the loop
    /// stale (pass-through, a `Stale` event and an interruption of auto mode).
    fn no_sample_step(
        &mut self,
        id: u32,
        slot: &mut LoopHot,
        c: &mut LoopCold,
    ) -> (Decision, Answered) {
        slot.ticks_since_sample = slot.ticks_since_sample.saturating_add(1);
        let prev = slot.last_sample.unwrap_or_default();
        if slot.ticks_since_sample < self.stale_ticks {
            // Not stale yet: repeat the last answer.
            return (slot.last, prev);
        }
        if !slot.stale {
            slot.stale = true;
            c.stale_events += 1;
            let seq = slot.core.last_seq();
            self.event(c, id, seq, EventKind::Stale, prev.op);
            if let Some(auto) = slot.auto.as_deref_mut() {
                let step = auto.on_interruption();
                self.auto_step(slot, c, id, &step, prev.seq);
            }
        }
        (slot.core.pass_through(Quality::StaleInput), prev)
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
        assert_eq!(st[0].quality, Some(Quality::StaleInput));
    }

    #[test]
    fn unknown_loops_are_counted_and_lookup_by_id_works_out_of_order() {
        let mut e = Engine::new(&cfg(3));
        e.ingest(0, &sample(3, 0, 10.0));
        e.ingest(1, &sample(99, 0, 10.0));
        let cmds = e.decide(1).to_vec();
        assert_eq!(cmds.len(), 1, "loops 1 and 2 never had a sample: {cmds:?}");
        assert_eq!((cmds[0].loop_id, cmds[0].quality), (3, Quality::Good as u8));
        assert_eq!(e.counters().unknown_loop, 1);
    }

    #[test]
    fn no_command_before_the_first_usable_op() {
        let mut e = Engine::new(&cfg(2));
        for t in 1..10 {
            let cmds = e.decide(t);
            assert!(
                cmds.is_empty(),
                "tick {t}: commands without any OP: {cmds:?}"
            );
        }
        // A NaN OP is no OP to pass through either.
        e.ingest(0, &sample(1, 0, f64::NAN));
        assert!(e.decide(10).is_empty());
        e.ingest(0, &sample(1, 1, 40.0));
        let cmds = e.decide(11).to_vec();
        assert_eq!(cmds.len(), 1);
        assert_eq!((cmds[0].loop_id, cmds[0].u), (1, 40.0));
        // Loop 2 stays out, through staleness and the final bypass too.
        for t in 12..20 {
            assert!(e.decide(t).iter().all(|c| c.loop_id == 1));
        }
        let bypass = e.bypass(20).to_vec();
        assert_eq!(bypass.len(), 1);
        assert_eq!((bypass[0].loop_id, bypass[0].u), (1, 40.0));
        let mut st = Vec::new();
        e.status_into(&mut st);
        assert_eq!(st[1].quality, None);
        assert_eq!(st[1].quality_counts, QualityCounts::default());
        assert_eq!(st[0].quality, Some(Quality::Bypass));
    }

    #[test]
    fn an_unsafe_compensator_is_refused_at_run_time_and_passed_through_in_the_tick() {
        let mut e = Engine::new(&cfg(1));
        let nan = Method::Sinusoid {
            amplitude: 1.0,
            omega: None,
            multiplier: Some(1e308),
            period: Some(1.0),
        };
        let huge = Method::Sinusoid {
            amplitude: 1e300,
            omega: Some(1.0),
            multiplier: None,
            period: None,
        };
        for (m, key) in [
            (&nan, "compensator.multiplier"),
            (&huge, "compensator.amplitude"),
        ] {
            let msg = ControlMsg::SetMethod {
                loop_id: 1,
                method: m.clone(),
            };
            let err = e.apply(&msg).unwrap_err();
            assert!(err.starts_with(key), "{err}");
        }
        assert_eq!(e.counters().control_applied, 0);
        // A configuration that got past validation anyway: the tick still publishes nothing bad.
        let mut c = cfg(1);
        c.loops[0].compensator = nan;
        let mut e = Engine::new(&c);
        let mut logged = 0;
        for k in 0..5 {
            e.ingest(0, &sample(1, k, 50.0));
            let cmd = e.decide(k + 1)[0];
            assert_eq!(cmd.quality, Quality::BadOutput as u8, "{cmd:?}");
            assert_eq!((cmd.fk, cmd.u), (0.0, 50.0));
            logged += e
                .events()
                .iter()
                .filter(|ev| ev.kind == EventKind::BadOutput)
                .count();
        }
        assert_eq!(logged, 1, "logged, rate-limited");
        let mut st = Vec::new();
        e.status_into(&mut st);
        assert_eq!(st[0].counters.bad_output, 5);
        assert_eq!(st[0].quality_counts.bad_output, 5);
    }

    #[test]
    fn a_rejected_sample_is_logged_with_its_own_seq_and_is_no_gap() {
        let mut e = Engine::new(&cfg(1));
        e.ingest(0, &sample(1, 19, 50.0));
        e.decide(1);
        e.ingest(0, &sample(1, 20, f64::NAN));
        e.decide(2);
        let ev = e.events()[0];
        assert_eq!((ev.kind, ev.seq), (EventKind::BadInput, 20));
        e.ingest(0, &sample(1, 21, 50.0));
        assert_eq!(e.decide(3)[0].quality, Quality::Good as u8);
        assert!(e.events().is_empty(), "{:?}", e.events());
        e.ingest(0, &sample(1, 25, 50.0));
        e.decide(4);
        let ev = e.events()[0];
        assert_eq!((ev.kind, ev.seq, ev.count), (EventKind::SeqGap, 25, 3));
    }

    #[test]
    fn a_flood_of_unknown_loop_ids_gives_one_summary_event() {
        let mut e = Engine::new(&cfg(1));
        for id in 100..1100 {
            e.ingest(0, &sample(id, 0, 50.0));
        }
        e.decide(1);
        let unknown: Vec<_> = e
            .events()
            .iter()
            .filter(|ev| ev.kind == EventKind::UnknownLoop)
            .collect();
        assert_eq!(unknown.len(), 1);
        assert_eq!((unknown[0].count, unknown[0].loop_id), (1000, 1099));
        // Within the interval: counted, not logged again; after it, the rest in one line.
        let unknown = |e: &Engine| -> Vec<LoopEvent> {
            e.events()
                .iter()
                .filter(|ev| ev.kind == EventKind::UnknownLoop)
                .copied()
                .collect()
        };
        e.ingest(0, &sample(7, 0, 50.0));
        e.decide(2);
        assert!(unknown(&e).is_empty());
        e.decide(3);
        assert!(unknown(&e).is_empty());
        e.decide(11_000_000_000);
        assert_eq!(unknown(&e).len(), 1);
        assert_eq!((unknown(&e)[0].count, unknown(&e)[0].loop_id), (1, 7));
        e.decide(22_000_000_000);
        assert!(unknown(&e).is_empty(), "nothing new, nothing logged");
        assert_eq!(e.counters().unknown_loop, 1001);
    }

    #[test]
    fn two_publishers_of_a_loop_pass_through_until_one_remains() {
        let mut e = Engine::new(&cfg(1));
        let window = e.publisher_window();
        let mut t = 0;
        let mut tick = |e: &mut Engine, pid: u32, seq: u64, op: f64| {
            t += 1;
            e.ingest_from(0, pid, &sample(1, seq, op));
            e.decide(t)[0]
        };
        assert_eq!(tick(&mut e, 100, 0, 50.0).quality, Quality::Good as u8);
        assert_eq!(tick(&mut e, 100, 1, 50.0).quality, Quality::Good as u8);
        // A second plant with its own seqs; the first one goes on.
        tick(&mut e, 200, 500, 60.0);
        let c = tick(&mut e, 100, 2, 50.0);
        assert_eq!(
            (c.quality, c.fk, c.u),
            (Quality::MultiplePublishers as u8, 0.0, 50.0)
        );
        let ev = e.events()[0];
        assert_eq!(
            (ev.kind, ev.pids),
            (EventKind::MultiplePublishers, [200, 100])
        );
        for k in 0..30 {
            let c = tick(&mut e, 200, 501 + k, 60.0);
            assert_eq!(
                (c.quality, c.fk, c.u),
                (Quality::MultiplePublishers as u8, 0.0, 60.0)
            );
            let c = tick(&mut e, 100, 3 + k, 50.0);
            assert_eq!(
                (c.quality, c.fk, c.u),
                (Quality::MultiplePublishers as u8, 0.0, 50.0)
            );
        }
        // Only plant 200 from now on: pass-through for the window, then compensation.
        let mut good_after = None;
        for k in 0..3 * window {
            let c = tick(&mut e, 200, 600 + k, 60.0);
            if c.quality == Quality::Good as u8 {
                good_after.get_or_insert(k);
            } else {
                assert!(good_after.is_none(), "flapping at {k}");
                assert_eq!((c.quality, c.fk), (Quality::MultiplePublishers as u8, 0.0));
            }
        }
        assert_eq!(good_after, Some(window));
        let mut st = Vec::new();
        e.status_into(&mut st);
        assert_eq!(st[0].multiple_publishers, 1, "one episode");
        assert_eq!(st[0].sender_pid, 200);
        // Plant 200's first sample looked like a restart (a gap of 498); after the episode its
        // seqs start afresh: no gap from 500 to 600 + window, nothing backwards.
        assert_eq!(st[0].counters.seq_missed, 498);
        assert_eq!(st[0].counters.seq_backwards, 0);
    }

    #[test]
    fn a_restarted_publisher_is_not_a_second_one() {
        let mut e = Engine::new(&cfg(1));
        for k in 0..5 {
            e.ingest_from(0, 100, &sample(1, 10 + k, 50.0));
            e.decide(k + 1);
        }
        // Restart: new PID, seq from 0 (backwards once), never the old PID again.
        e.ingest_from(0, 300, &sample(1, 0, 50.0));
        assert_eq!(e.decide(10)[0].quality, Quality::BadInput as u8);
        for k in 1..40 {
            e.ingest_from(0, 300, &sample(1, k, 50.0));
            assert_eq!(e.decide(10 + k)[0].quality, Quality::Good as u8, "{k}");
        }
        let mut st = Vec::new();
        e.status_into(&mut st);
        assert_eq!(st[0].multiple_publishers, 0);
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
