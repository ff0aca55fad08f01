//! The control thread: serves `stictiond status` and `stictiond ctl` over iceoryx2 request-response,
//! off the tick thread. Status is read from the shared snapshot; changes go to the tick thread's inbox.

use super::engine::{ControlMsg, LoopStatus};
use super::status::{Shared, StatusReport, Summary};
use super::tick::TickMsg;
use crate::compensator::Method;
use crate::config::{Trigger, MAX_LOOP_NAME_CHARS};
use crate::ipc::{request_kind, Channel, ControlRequest, CTL_READY};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use stictiond_core::auto_machine::{AutoReason, AutoStatus, NoOscillation};
use stictiond_core::text;
use tracing::{debug, warn};

/// A control command as sent by `stictiond ctl` (JSON body of a CONTROL request).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControlCommand {
    /// Loop id.
    #[serde(rename = "loop")]
    pub loop_id: u32,
    /// Switch compensation on/off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// New method and parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compensator: Option<Method>,
}

/// Reply to a control command.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ControlReply {
    /// Whether every part was applied.
    pub ok: bool,
    /// What went wrong, if anything.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Static facts for the status report.
#[derive(Debug, Clone)]
pub(crate) struct StaticInfo {
    /// Tick period at start, ms (the report shows the one in effect, [`Shared::tick_period_ms`]).
    pub tick_period_ms: f64,
    /// Trigger.
    pub trigger: Trigger,
    /// Real-time outcomes.
    pub realtime: Vec<String>,
    /// Start time.
    pub started: Instant,
}

/// Builds the status report from the shared snapshot.
pub(crate) fn status_report(shared: &Mutex<Shared>, info: &StaticInfo) -> StatusReport {
    let s = shared.lock().unwrap_or_else(|p| p.into_inner());
    let now = crate::ipc::monotonic_ns();
    StatusReport {
        pid: std::process::id(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        tick_period_ms: if s.tick_period_ms > 0.0 {
            s.tick_period_ms
        } else {
            info.tick_period_ms
        },
        trigger: info.trigger,
        uptime_s: info.started.elapsed().as_secs_f64(),
        snapshot_age_s: if s.updated_ns == 0 {
            f64::NAN
        } else {
            now.saturating_sub(s.updated_ns) as f64 / 1e9
        },
        tick: s.tick,
        latency: Summary::of(&s.latency),
        exec: Summary::of(&s.exec),
        op_to_cmd: Summary::of(&s.op_to_cmd),
        engine: s.engine,
        realtime: info.realtime.clone(),
        resident_bytes: super::rt::resident_bytes(),
        log_lines_dropped: crate::logging::dropped_lines(),
        loops: s.loops.clone(),
    }
}

fn handle_control(body: &str, inbox: &SyncSender<TickMsg>) -> ControlReply {
    let cmd: ControlCommand = match serde_json::from_str(body) {
        Ok(c) => c,
        Err(e) => {
            return ControlReply {
                ok: false,
                error: Some(format!(
                    "bad control request: {}",
                    crate::config::shown_reason(&e.to_string())
                )),
            }
        }
    };
    let mut msgs = Vec::new();
    if let Some(m) = cmd.compensator {
        if let Err((k, r)) = m.validate() {
            return ControlReply {
                ok: false,
                error: Some(format!("compensator.{k}: {r}")),
            };
        }
        msgs.push(ControlMsg::SetMethod {
            loop_id: cmd.loop_id,
            method: m,
        });
    }
    if let Some(on) = cmd.enabled {
        msgs.push(ControlMsg::SetEnabled {
            loop_id: cmd.loop_id,
            on,
        });
    }
    if msgs.is_empty() {
        return ControlReply {
            ok: false,
            error: Some("nothing to change: give enabled and/or compensator".into()),
        };
    }
    for m in msgs {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        if inbox.try_send(TickMsg::Control(m, tx)).is_err() {
            return ControlReply {
                ok: false,
                error: Some("the tick thread is busy; try again".into()),
            };
        }
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                return ControlReply {
                    ok: false,
                    error: Some(e),
                }
            }
            Err(_) => {
                return ControlReply {
                    ok: false,
                    error: Some("the tick thread did not answer within 5 s".into()),
                }
            }
        }
    }
    ControlReply {
        ok: true,
        error: None,
    }
}

/// Longest the control thread sleeps without a client's notification, so a client that does not
/// notify `ctl/ready` (an older `stictiond status`) is still answered, and a shutdown is seen even
/// if the tick thread could not notify (it does, after its final bypass command). Clients of this version notify, so requests are answered
/// at once, and an idle daemon's control thread wakes once a second instead of every 10 ms.
pub(crate) const SERVE_WAIT_MAX: Duration = Duration::from_secs(1);

/// Serves requests until `term` is set. Errors opening the service are returned at once.
///
/// Event-driven: iceoryx2 0.10's request-response server cannot be waited on (it is no listener
/// and cannot be attached to a `WaitSet`), so every client notifies the `ctl/ready` event service
/// after sending a request, and this thread blocks on a listener of it between requests (at most
/// [`SERVE_WAIT_MAX`]).
pub(crate) fn serve(
    channel: &Channel,
    shared: Arc<Mutex<Shared>>,
    info: StaticInfo,
    inbox: SyncSender<TickMsg>,
    term: Arc<AtomicBool>,
    cfg_loops: usize,
) -> Result<(), crate::ipc::IpcError> {
    let node = channel.node(&format!("stictiond_ctl_{}", std::process::id()))?;
    let svc = channel.ctl_service(&node)?;
    let server = svc
        .server_builder()
        .initial_max_slice_len(4096 + cfg_loops * 512)
        .allocation_strategy(iceoryx2::prelude::AllocationStrategy::PowerOfTwo)
        .max_loaned_responses_per_request(1)
        .create()
        .map_err(|e| crate::ipc::IpcError(format!("create server: {e:?}")))?;
    let ready = channel.event_service(&node, CTL_READY)?;
    let listener = ready
        .listener_builder()
        .create()
        .map_err(|e| crate::ipc::IpcError(format!("create listener: {e:?}")))?;
    super::rt::release_free_heap();
    while !term.load(Ordering::Relaxed) {
        // Answer everything that is there, then sleep until a client notifies.
        loop {
            match server.receive() {
                Ok(Some(active)) => answer(&active, &shared, &info, &inbox),
                Ok(None) => break,
                Err(e) => {
                    debug!(error = ?e, "control receive failed");
                    std::thread::sleep(Duration::from_millis(50));
                    break;
                }
            }
        }
        if term.load(Ordering::Relaxed) {
            break;
        }
        if let Err(e) = listener.timed_wait(|_| {}, SERVE_WAIT_MAX) {
            debug!(error = ?e, "waiting for control requests failed");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    Ok(())
}

/// Answers one control request.
fn answer(
    active: &iceoryx2::active_request::ActiveRequest<
        iceoryx2::prelude::ipc::Service,
        ControlRequest,
        (),
        [u8],
        (),
    >,
    shared: &Mutex<Shared>,
    info: &StaticInfo,
    inbox: &SyncSender<TickMsg>,
) {
    let req: &ControlRequest = active.payload();
    let body = match req.kind {
        request_kind::STATUS => {
            serde_json::to_string(&status_report(shared, info)).unwrap_or_default()
        }
        request_kind::CONTROL => {
            serde_json::to_string(&handle_control(req.body(), inbox)).unwrap_or_default()
        }
        k => serde_json::to_string(&ControlReply {
            ok: false,
            error: Some(format!("unknown request kind {k}")),
        })
        .unwrap_or_default(),
    };
    let bytes = body.as_bytes();
    match active.loan_slice_uninit(bytes.len()) {
        Ok(resp) => {
            if let Err(e) = resp.write_from_slice(bytes).send() {
                warn!(error = ?e, "sending control response failed");
            }
        }
        Err(e) => warn!(error = ?e, "loaning control response failed"),
    }
}

/// Client side: [`request`] on a helper thread, so the answer or an error comes within `timeout`
/// (plus 0.5 s) whatever iceoryx2 does: opening a shared-memory segment that another user
/// truncated can spin in iceoryx2 without a time limit. Before touching iceoryx2 it checks that
/// this user may use the daemon's resources ([`crate::ipc::Channel::check_access`]).
pub fn request_bounded(
    channel: &Channel,
    kind: u8,
    body: &str,
    timeout: Duration,
) -> Result<String, String> {
    channel.check_access().map_err(|e| e.to_string())?;
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    let (ch, body) = (channel.clone(), body.to_string());
    std::thread::Builder::new()
        .name("request".into())
        .spawn(move || {
            let _ = tx.send(request(&ch, kind, &body, timeout));
        })
        .map_err(|e| format!("spawn request thread: {e}"))?;
    match rx.recv_timeout(timeout + Duration::from_millis(500)) {
        Ok(r) => r,
        // The thread is still inside iceoryx2; it ends with the process.
        Err(_) => Err(format!(
            "no answer within {:.1} s: iceoryx2 did not finish opening its resources (prefix {:?}); {}",
            timeout.as_secs_f64(),
            channel.prefix(),
            channel.diagnose()
        )),
    }
}

/// How long a client waits before trying again for a free control slot (every one of
/// [`crate::ipc::MAX_CONTROL_CLIENTS`] is taken by other `status`/`ctl` processes).
const SLOT_RETRY: Duration = Duration::from_millis(20);

/// Whether an iceoryx2 error means "all slots taken right now" (clients, nodes, notifiers).
fn is_busy(e: &str) -> bool {
    e.contains("ExceedsMax")
}

/// Client side: sends one request and waits up to `timeout` for the JSON answer. While every
/// control slot is taken (other `status`/`ctl` processes), it waits for one until the deadline,
/// then says the daemon is busy.
pub fn request(
    channel: &Channel,
    kind: u8,
    body: &str,
    timeout: Duration,
) -> Result<String, String> {
    let req = ControlRequest::new(kind, body).ok_or("request body too long")?;
    let deadline = Instant::now() + timeout;
    let mut tries = 0u32;
    loop {
        match request_once(channel, req, deadline, timeout) {
            Err(e) if is_busy(&e) => {
                tries += 1;
                if Instant::now() + SLOT_RETRY >= deadline {
                    return Err(format!(
                        "the daemon in namespace {:?} is busy: all {} control slots were taken by other status/ctl calls for {:.1} s ({tries} tries); try again",
                        channel.namespace,
                        crate::ipc::MAX_CONTROL_CLIENTS,
                        timeout.as_secs_f64()
                    ));
                }
                // Spread the retries of many waiting clients (pid-dependent 0-19 ms on top).
                let jitter = Duration::from_millis(u64::from(
                    (std::process::id().wrapping_mul(7919) ^ tries.wrapping_mul(104_729)) % 20,
                ));
                std::thread::sleep(SLOT_RETRY + jitter);
            }
            other => return other,
        }
    }
}

/// One attempt of [`request`]: its own node, client and notifier, all dropped on return.
fn request_once(
    channel: &Channel,
    req: ControlRequest,
    deadline: Instant,
    timeout: Duration,
) -> Result<String, String> {
    let node = channel
        .node(&format!("stictiond_cli_{}", std::process::id()))
        .map_err(|e| e.to_string())?;
    let svc = channel.ctl_service(&node).map_err(|e| e.to_string())?;
    let client = svc
        .client_builder()
        .create()
        .map_err(|e| format!("create client: {e:?}"))?;
    // Wakes the server (see `serve`). Without it the server still answers, within SERVE_WAIT_MAX.
    let notifier = channel
        .event_service(&node, CTL_READY)
        .ok()
        .and_then(|ev| ev.notifier_builder().create().ok());
    // The server may not be connected yet right after the client is created: retry until the deadline.
    loop {
        let pending = client
            .send_copy(req)
            .map_err(|e| format!("send request: {e:?}"))?;
        if let Some(n) = &notifier {
            let _ = n.notify();
        }
        let resend_at = Instant::now() + Duration::from_millis(500);
        while Instant::now() < resend_at.min(deadline) {
            match pending.receive() {
                Ok(Some(resp)) => return Ok(String::from_utf8_lossy(resp.payload()).into_owned()),
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) => return Err(format!("receive response: {e:?}")),
            }
        }
        if Instant::now() >= deadline {
            return Err(format!(
                "no answer from a daemon in namespace {:?} within {:.1} s (is `stictiond run` running, as the same user?)",
                channel.namespace,
                timeout.as_secs_f64()
            ));
        }
    }
}

fn us(ns: f64) -> String {
    num(ns / 1e3, 1)
}

/// A number with `digits` decimals, "-" if it is not finite (the JSON of the report has null).
fn num(x: f64, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "-".into()
    }
}

/// [`num`] of an optional number ("-" if absent).
fn opt(x: Option<f64>, digits: usize) -> String {
    num(x.unwrap_or(f64::NAN), digits)
}

/// A finite number, `None` otherwise (what the JSON of the report reads as a number).
fn finite(x: Option<f64>) -> Option<f64> {
    x.filter(|v| v.is_finite())
}

/// The name serde gives a unit variant (as in the JSON of the report: `no_stiction`, `event`).
fn serde_name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => "?".into(),
    }
}

/// The daemon's JSON answer as `stictiond status --json` prints it: the same JSON value, with
/// every character that must not reach a terminal raw ([`text::is_unsafe`]: serde_json escapes
/// C0 controls but writes DEL, C1 controls and bidi overrides as they are) written as a `\uXXXX`
/// escape. Outside a string such a character is not JSON anyway; a clean answer is unchanged.
pub fn json_for_terminal(answer: &str) -> String {
    if !answer.chars().any(text::is_unsafe) {
        return answer.to_string();
    }
    let mut out = String::with_capacity(answer.len() + 16);
    for c in answer.chars() {
        if text::is_unsafe(c) {
            // Every unsafe character is in the Basic Multilingual Plane: one escape.
            out.push_str(&format!("\\u{:04x}", u32::from(c)));
        } else {
            out.push(c);
        }
    }
    out
}

/// Longest string the status table shows of the real-time lines and the version (characters;
/// names have the configuration's limit, [`crate::config::MAX_LOOP_NAME_CHARS`]).
const SHOWN_CHARS: usize = 200;

/// Renders a status report as the human table of `stictiond status`.
pub fn format_status(r: &StatusReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let t = &r.tick;
    let _ = writeln!(
        s,
        "stictiond {} pid {}  tick {} ms ({})  uptime {:.0} s  ticks {}  overruns {} (missed periods {})  rss {}  log lines dropped {}",
        text::shown(&r.version, SHOWN_CHARS),
        r.pid,
        num(r.tick_period_ms, 3),
        serde_name(&r.trigger),
        r.uptime_s,
        t.ticks,
        t.overruns,
        t.missed_periods,
        r.resident_bytes.map(|b| format!("{:.1} MiB", b as f64 / 1048576.0)).unwrap_or_else(|| "-".into()),
        r.log_lines_dropped,
    );
    let _ = writeln!(
        s,
        "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "[µs]", "count", "min", "avg", "p50", "p99", "p99.9", "max"
    );
    for (name, h) in [
        ("wake-up latency", &r.latency),
        ("tick execution", &r.exec),
        ("OP → command", &r.op_to_cmd),
    ] {
        let _ = writeln!(
            s,
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            name,
            h.count,
            us(h.min_ns as f64),
            us(h.avg_ns),
            us(h.p50_ns as f64),
            us(h.p99_ns as f64),
            us(h.p999_ns as f64),
            us(h.max_ns as f64)
        );
    }
    for line in &r.realtime {
        let _ = writeln!(s, "realtime: {}", text::shown(line, SHOWN_CHARS));
    }
    let _ = writeln!(
        s,
        "\n{:>6} {:<12} {:<22} {:>3} {:>10} {:>8} {:>8} {:>7} {:<11} {:>5} {:>8} {:>6} {:>6} {:>6}",
        "loop",
        "name",
        "method",
        "on",
        "seq",
        "OP",
        "u",
        "fk",
        "quality",
        "age",
        "samples",
        "bad",
        "seq!",
        "stale"
    );
    for l in &r.loops {
        let c = &l.counters;
        let _ = writeln!(
            s,
            "{:>6} {:<12} {:<22} {:>3} {:>10} {:>8} {:>8} {:>7} {:<11} {:>5} {:>8} {:>6} {:>6} {:>6}",
            l.id,
            text::shown(&l.name, MAX_LOOP_NAME_CHARS),
            text::shown(&l.method, SHOWN_CHARS),
            if l.enabled { "on" } else { "off" },
            l.last_seq.map(|x| x.to_string()).unwrap_or_else(|| "-".into()),
            num(l.last_op, 3),
            num(l.last_u, 3),
            num(l.last_fk, 3),
            l.quality.map_or("-", |q| q.name()),
            l.ticks_since_sample,
            c.samples,
            c.non_finite + c.out_of_range,
            c.seq_backwards + l.repeats,
            l.stale_events,
        );
    }
    for l in &r.loops {
        if let Some(a) = &l.auto {
            let _ = writeln!(s, "{}", format_auto(l, a));
        }
    }
    s
}

/// One line about a loop's auto mode: state (reason), parameters, verdict, before → after.
fn format_auto(l: &LoopStatus, a: &AutoStatus) -> String {
    let mut line = format!(
        "auto {:>4} {:<12} {} ({})  apply {}",
        l.id,
        text::shown(&l.name, MAX_LOOP_NAME_CHARS),
        a.state.name(),
        a.reason.name(),
        a.apply.name(),
    );
    match &a.params {
        Some(Method::Knocker {
            amplitude,
            pulse_width,
            pulse_interval,
        }) => line.push_str(&format!(
            "  a={} tau={pulse_width} hk={pulse_interval}",
            num(*amplitude, 3),
        )),
        Some(Method::Sinusoid {
            amplitude,
            omega,
            multiplier,
            period,
        }) => {
            let omega = match (finite(*omega), finite(*multiplier), finite(*period)) {
                (Some(w), _, _) => format!("{w:.4}"),
                (None, Some(m), Some(t)) => format!("{:.4}", m * std::f64::consts::TAU / t),
                _ => "-".into(),
            };
            line.push_str(&format!("  A={} omega={omega}", num(*amplitude, 3)));
        }
        _ => {}
    }
    let verdict = a.verdict.map_or("-".into(), |v| serde_name(&v));
    let score = match finite(a.evidence.and_then(|e| e.score)) {
        Some(x) => format!("score {}, ", num(x, 2)),
        None => String::new(),
    };
    line.push_str(&format!(
        "  verdict {verdict} ({score}assessments {}, confirmed {})",
        a.assessments, a.confirmations
    ));
    if let Some(t) = finite(a.period_s) {
        line.push_str(&format!("  T {} s", num(t, 1)));
    }
    if finite(a.pv_amp_before).is_some() {
        line.push_str(&format!(
            "  PV amp {} -> {} (raw {} -> {})  travel {} -> {} %/sample",
            opt(a.pv_amp_before, 3),
            opt(a.pv_amp_after, 3),
            opt(a.pv_amp_raw_before, 3),
            opt(a.pv_amp_raw_after, 3),
            opt(a.travel_before, 3),
            opt(a.travel_after, 3)
        ));
        if let Some(k) = a.judged_against_trial.filter(|k| *k != a.trials) {
            line.push_str(&format!(
                "  (judged against trial {k}'s before; {} at switch-on)",
                opt(a.pv_amp_at_switch_on, 3)
            ));
        }
    }
    line.push_str(&format!("  trials {} rejected {}", a.trials, a.rejections));
    if let Some(left) = a.samples_left {
        line.push_str(&format!("  ({left} samples left)"));
    }
    if let Some(why) = why_not_confirmed(a) {
        line.push_str("  why: ");
        line.push_str(&why);
    }
    line
}

/// Why an observing auto loop has not switched on yet, in words (from the status fields the
/// window rule and the diagnosis left: `window`, `window_needed`, `max_window`, `samples`,
/// `period_seen_s`, `no_oscillation`). `None` when the reason says it all.
fn why_not_confirmed(a: &AutoStatus) -> Option<String> {
    let period = finite(a.period_seen_s);
    let (needed, window, max, samples) = (a.window_needed, a.window, a.max_window, a.samples);
    let must_hold = |t: f64, n: u64| format!("period ≈ {t:.0} s: window must hold ≥ {n} samples");
    match a.reason {
        AutoReason::FillingWindow => Some(format!("filling the window: {samples} samples so far")),
        AutoReason::WindowTooShort => {
            Some(format!("{} (has {})", must_hold(period?, needed?), window?))
        }
        AutoReason::PeriodTooLong => Some(format!(
            "{}, more than max_window = {max}",
            must_hold(period?, needed?)
        )),
        AutoReason::NoOscillation => {
            let why = match a.no_oscillation? {
                NoOscillation::TooFewPeriods => "too few periods".to_string(),
                NoOscillation::Irregular => format!(
                    "irregular (regularity r = {} ≤ 1)",
                    opt(a.evidence.and_then(|e| e.regularity), 2)
                ),
                NoOscillation::BuriedInNoise => {
                    "buried in noise (ACF at one period not significant)".into()
                }
            };
            let grows = if window? < max {
                format!("; the window grows to {max}")
            } else {
                String::new()
            };
            Some(format!(
                "no oscillation in {} samples: {why}{grows}",
                window?
            ))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::Engine;

    /// A report as the daemon serves it (a fresh engine: NaN OPs, no quality yet, one auto loop
    /// filling its window), read back by the client and rendered.
    #[test]
    fn status_table_renders_from_the_report_the_client_reads_back() {
        let text = "[daemon]\ntrigger = \"event\"\n\
                    [[loop]]\nid = 7\nname = \"FIC-7\"\n\
                    compensator = { method = \"knocker\", amplitude = 1.5, pulse_width = 2, pulse_interval = 5 }\n\
                    [[loop]]\nid = 8\nname = \"LIC-8\"\n[loop.auto]\n";
        let cfg = crate::config::parse(text, "test").unwrap();
        let mut loops = Vec::new();
        Engine::new(&cfg).status_into(&mut loops);
        let report = StatusReport {
            pid: 42,
            version: "9.9.9".into(),
            tick_period_ms: 10.0,
            trigger: Trigger::Event,
            uptime_s: 12.4,
            snapshot_age_s: f64::NAN,
            tick: Default::default(),
            latency: Summary::default(),
            exec: Summary::default(),
            op_to_cmd: Summary::default(),
            engine: Default::default(),
            realtime: vec!["SCHED_FIFO 80: ok".into()],
            resident_bytes: Some(3 << 20),
            log_lines_dropped: 2,
            loops,
        };
        let json = serde_json::to_string(&report).unwrap();
        let back: StatusReport = serde_json::from_str(&json).unwrap();
        assert_eq!(serde_json::to_string(&back).unwrap(), json, "round trip");
        assert!(back.snapshot_age_s.is_nan() && back.loops[0].last_op.is_nan());
        let table = format_status(&back);
        let lines: Vec<&str> = table.lines().collect();
        assert!(
            lines[0].starts_with("stictiond 9.9.9 pid 42  tick 10.000 ms (event)  uptime 12 s")
                && lines[0].ends_with("rss 3.0 MiB  log lines dropped 2"),
            "{table}"
        );
        assert!(lines.contains(&"realtime: SCHED_FIFO 80: ok"), "{table}");
        let row = lines.iter().find(|l| l.contains("FIC-7")).unwrap();
        let cells: Vec<&str> = row.split_whitespace().collect();
        // loop name method on seq OP u fk quality age samples bad seq! stale (no OP yet: NaN, "-")
        assert_eq!(
            cells,
            [
                "7", "FIC-7", "knocker", "on", "-", "-", "0.000", "0.000", "-", "0", "0", "0", "0",
                "0"
            ],
            "{table}"
        );
        let auto: Vec<&str> = lines
            .iter()
            .copied()
            .filter(|l| l.starts_with("auto "))
            .collect();
        assert_eq!(auto.len(), 1, "{table}");
        assert!(
            auto[0].starts_with("auto    8 LIC-8        observing (filling_window)  apply knocker")
                && auto[0].contains("verdict - (assessments 0, confirmed 0)")
                && auto[0].ends_with("why: filling the window: 0 samples so far"),
            "{table}"
        );
    }
    /// Strings that reach the table (a loop's name, the real-time lines, the version) are shown
    /// escaped and cut, whatever the daemon (of this or another version) sent: the config refuses
    /// such names, and the printer escapes anyway. Before, ESC went to the operator's terminal.
    #[test]
    fn status_table_escapes_and_bounds_every_string_it_prints() {
        let text = "[[loop]]\nid = 7\n[[loop]]\nid = 8\n[loop.auto]\n";
        let cfg = crate::config::parse(text, "test").unwrap();
        let mut loops = Vec::new();
        Engine::new(&cfg).status_into(&mut loops);
        let hostile = format!(
            "A\u{1b}[31mRED\u{1b}]0;t\u{7}\nB\u{9b}2J\u{202e}{}",
            "x".repeat(500)
        );
        for l in &mut loops {
            l.name = hostile.clone();
            l.method = hostile.clone();
        }
        let report = StatusReport {
            pid: 1,
            version: hostile.clone(),
            tick_period_ms: 1000.0,
            trigger: Trigger::Tick,
            uptime_s: 1.0,
            snapshot_age_s: 0.0,
            tick: Default::default(),
            latency: Summary::default(),
            exec: Summary::default(),
            op_to_cmd: Summary::default(),
            engine: Default::default(),
            realtime: vec![hostile.clone()],
            resident_bytes: None,
            log_lines_dropped: 0,
            loops,
        };
        let table = format_status(&report);
        assert!(
            !table
                .chars()
                .any(|c| c != '\n' && stictiond_core::text::is_unsafe(c)),
            "{:?}",
            table.chars().take(400).collect::<String>()
        );
        // Header, histogram header and 3 rows, realtime, blank + loop header, 2 loops, 1 auto line.
        assert_eq!(table.lines().count(), 11, "{table}");
        assert!(table.lines().all(|l| l.chars().count() <= 1000), "{table}");
        assert!(table.contains("A\\u{1b}[31mRED"), "{table}");
    }
    /// `stictiond status --json` prints the daemon's answer: serde_json leaves C1 controls, DEL
    /// and bidi overrides raw inside strings; they are written as `\uXXXX` escapes, so the text
    /// is the same JSON value and nothing in it reaches the terminal raw.
    #[test]
    fn status_json_for_a_terminal_escapes_what_serde_json_leaves_raw() {
        let v = serde_json::json!({
            "name": "A\u{1b}[31m\u{9b}2J\u{7f}\u{202e}é€\u{1F600}",
            "n": [1.5, null],
        });
        let raw = serde_json::to_string(&v).unwrap();
        assert!(raw.contains('\u{9b}') && raw.contains('\u{202e}'), "{raw}");
        let shown = json_for_terminal(&raw);
        assert!(
            !shown.chars().any(stictiond_core::text::is_unsafe),
            "{shown:?}"
        );
        assert!(
            shown.contains("\\u009b") && shown.contains("é€\u{1F600}"),
            "{shown}"
        );
        assert_eq!(
            serde_json::from_str::<serde_json::Value>(&shown).unwrap(),
            v
        );
        assert_eq!(json_for_terminal("{\"a\":1}"), "{\"a\":1}");
    }
}
