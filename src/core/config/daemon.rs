//! Configuration of the daemon (`stictiond run`): tick, fail-safe, real-time, IPC, logging, loops.

use super::{
    check, positive, validate_auto, validate_namespace, validate_prefix, validate_root_path,
    AutoConfig, Invalid, Validate,
};
use crate::compensator::Method;
use crate::valve::Span;
use serde::{Deserialize, Serialize};

/// Top-level daemon configuration.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// Tick scheduling and fail-safe limits.
    #[serde(default)]
    pub daemon: DaemonSection,
    /// Real-time settings of the tick thread.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// iceoryx2 channel.
    #[serde(default)]
    pub ipc: IpcConfig,
    /// Logging.
    #[serde(default)]
    pub log: LogConfig,
    /// The loops served by this daemon.
    #[serde(rename = "loop", default)]
    pub loops: Vec<LoopConfig>,
}

/// How the tick thread is triggered.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// Wake at absolute deadlines every `tick_period_ms` (production).
    #[default]
    Tick,
    /// Wake on every new OP batch, with the tick period as the deadline (lock-step tests, latency).
    Event,
}

/// `[daemon]`: scheduling and fail-safe.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DaemonSection {
    /// Tick period, ms (wall clock; one plant sample per tick in production).
    #[serde(default = "default_tick_period_ms")]
    pub tick_period_ms: f64,
    /// Tick or event trigger.
    #[serde(default)]
    pub trigger: Trigger,
    /// A loop whose OP seq has not advanced for this many ticks is stale: pass-through.
    #[serde(default = "default_stale_ticks")]
    pub stale_ticks: u32,
    /// Interval of the one-line tick statistics summary in the log, s (0 = never).
    #[serde(default = "default_summary_interval_s")]
    pub summary_interval_s: f64,
    /// Minimum interval between two log lines about the same kind of event on one loop, s.
    #[serde(default = "default_log_interval_s")]
    pub event_log_interval_s: f64,
    /// `trigger = "tick"`: keep each tick `phase_offset` of a period after the OP batch's arrival
    /// (small, bounded corrections of the next deadline) while OP batches come once per period.
    #[serde(default = "yes")]
    pub phase_lock: bool,
    /// Where the phase lock puts the tick after the OP batch's arrival, fraction of the period.
    #[serde(default = "default_phase_offset")]
    pub phase_offset: f64,
}

/// Most loops one daemon serves: the benchmarked scale (bench/RESULTS.md §3), and one status
/// answer of all of them fits the control service's response segment.
pub const MAX_LOOPS: usize = 10_000;
/// Longest `loop.name`, characters (the gateway's OPC UA object names have the same limit).
pub const MAX_LOOP_NAME_CHARS: usize = 64;
/// Largest `daemon.stale_ticks`.
pub(crate) const MAX_STALE_TICKS: u32 = 1_000_000;
/// Longest time without a new OP before a loop is called stale (`stale_ticks × tick_period_ms`), ms.
pub(crate) const MAX_STALE_MS: f64 = 86_400_000.0;
/// Longest `daemon.summary_interval_s` and `daemon.event_log_interval_s`, s (one day).
pub(crate) const MAX_LOG_INTERVAL_S: f64 = 86_400.0;
/// Largest CPU number (`realtime.cpu`): the size of the kernel's CPU set (`CPU_SETSIZE`) − 1.
pub(crate) const MAX_CPU: usize = 1023;
/// Longest `loop.sample_time` (and the simulator's `run.sample_time`), s (one day).
pub(crate) const MAX_SAMPLE_TIME_S: f64 = 86_400.0;
/// Largest magnitude of a span end (`loop.span_min`, `loop.span_max`, the simulator's valve span
/// and controller limits), %.
pub(crate) const MAX_SPAN_ABS: f64 = 1e6;

fn default_tick_period_ms() -> f64 {
    1000.0
}
fn default_stale_ticks() -> u32 {
    3
}
fn default_summary_interval_s() -> f64 {
    60.0
}
fn default_log_interval_s() -> f64 {
    10.0
}
fn default_phase_offset() -> f64 {
    0.5
}

impl Default for DaemonSection {
    fn default() -> Self {
        DaemonSection {
            tick_period_ms: default_tick_period_ms(),
            trigger: Trigger::default(),
            stale_ticks: default_stale_ticks(),
            summary_interval_s: default_summary_interval_s(),
            event_log_interval_s: default_log_interval_s(),
            phase_lock: true,
            phase_offset: default_phase_offset(),
        }
    }
}

/// `[realtime]`: optional real-time settings; refused ones give one warning and the daemon runs on.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the tick thread (1–99); 0 keeps SCHED_OTHER.
    #[serde(default)]
    pub priority: u8,
    /// CPU to pin the tick thread to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
    /// Lock all memory (mlockall) so the tick never page-faults.
    #[serde(default)]
    pub mlock: bool,
    /// Hold a PM QoS request on /dev/cpu_dma_latency with this many µs while the daemon runs, so
    /// the CPUs do not enter idle states slower to leave than that (0: no idle state beyond
    /// polling). Unset: no request.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_dma_latency_us: Option<u32>,
}

/// `[ipc]`: where the iceoryx2 services live.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// Service namespace (must match the plant's `hil.namespace` or gateway).
    #[serde(default = "super::default_namespace")]
    pub namespace: String,
    /// iceoryx2 resource prefix (default: iceoryx2's own, `iox2_`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prefix: Option<String>,
    /// Directory of iceoryx2's node, service and event files (default: iceoryx2's own,
    /// `/tmp/iceoryx2/`); must match the plant's `hil.root_path`. The shared-memory segments stay
    /// in /dev/shm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root_path: Option<std::path::PathBuf>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        IpcConfig {
            namespace: super::default_namespace(),
            prefix: None,
            root_path: None,
        }
    }
}

/// `[log]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// Level: error, warn, info, debug, trace (`RUST_LOG` overrides).
    #[serde(default = "default_level")]
    pub level: String,
}

fn default_level() -> String {
    "info".into()
}

impl Default for LogConfig {
    fn default() -> Self {
        LogConfig {
            level: default_level(),
        }
    }
}

/// `[[loop]]`: one compensated loop.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    /// Loop id on the wire (unique within the daemon).
    pub id: u32,
    /// Tag shown in status and logs (e.g. the DCS tag FIC101).
    #[serde(default)]
    pub name: String,
    /// Process time per OP sample, s (sets the sinusoid's phase step).
    #[serde(default = "one")]
    pub sample_time: f64,
    /// Lower end of the valve span, %.
    #[serde(default)]
    pub span_min: f64,
    /// Upper end of the valve span, %.
    #[serde(default = "hundred")]
    pub span_max: f64,
    /// Whether compensation is on at start.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// Switch compensation on when the OP seq reaches this value (for scripted experiments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub enable_at_seq: Option<u64>,
    /// The compensator.
    #[serde(default)]
    pub compensator: Method,
    /// Auto mode (`[loop.auto]`): the daemon picks, tries and keeps or drops a compensator itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub auto: Option<AutoConfig>,
}

fn one() -> f64 {
    1.0
}
fn hundred() -> f64 {
    100.0
}
fn yes() -> bool {
    true
}

impl LoopConfig {
    /// The loop's valve span.
    pub fn span(&self) -> Span {
        Span {
            min: self.span_min,
            max: self.span_max,
        }
    }
}

impl Validate for DaemonConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.validate_daemon()?;
        self.validate_realtime_ipc_log()?;
        self.validate_loops()?;
        Ok(())
    }
}

impl DaemonConfig {
    /// `[daemon]`: tick period, stale limit, log intervals, phase.
    fn validate_daemon(&self) -> Result<(), Invalid> {
        let d = &self.daemon;
        check(
            d.tick_period_ms.is_finite()
                && d.tick_period_ms >= 0.01
                && d.tick_period_ms <= 3_600_000.0,
            "daemon.tick_period_ms",
            || {
                format!(
                    "must be between 0.01 and 3600000 ms, got {}",
                    d.tick_period_ms
                )
            },
        )?;
        check(
            (1..=MAX_STALE_TICKS).contains(&d.stale_ticks),
            "daemon.stale_ticks",
            || {
                format!(
                    "must be between 1 and {MAX_STALE_TICKS} ticks, got {}",
                    d.stale_ticks
                )
            },
        )?;
        let stale_ms = d.stale_ticks as f64 * d.tick_period_ms;
        check(stale_ms <= MAX_STALE_MS, "daemon.stale_ticks", || {
            format!(
                "stale_ticks × tick_period_ms must be at most {MAX_STALE_MS} ms (24 h: the fail-safe must act), got {} × {} = {stale_ms} ms",
                d.stale_ticks, d.tick_period_ms
            )
        })?;
        for (v, key) in [
            (d.summary_interval_s, "daemon.summary_interval_s"),
            (d.event_log_interval_s, "daemon.event_log_interval_s"),
        ] {
            check(
                v.is_finite() && (0.0..=MAX_LOG_INTERVAL_S).contains(&v),
                key,
                || format!("must be between 0 and {MAX_LOG_INTERVAL_S} s, got {v}"),
            )?;
        }
        check(
            d.phase_offset.is_finite() && (0.05..=0.95).contains(&d.phase_offset),
            "daemon.phase_offset",
            || {
                format!(
                    "must be between 0.05 and 0.95 of the tick period, got {}",
                    d.phase_offset
                )
            },
        )?;
        Ok(())
    }

    /// `[realtime]`, `[ipc]` and `[log]`.
    fn validate_realtime_ipc_log(&self) -> Result<(), Invalid> {
        if let Some(cpu) = self.realtime.cpu {
            check(cpu <= MAX_CPU, "realtime.cpu", || {
                format!("must be between 0 and {MAX_CPU}, got {cpu}")
            })?;
        }
        check(self.realtime.priority <= 99, "realtime.priority", || {
            format!(
                "must be 0 (SCHED_OTHER) or 1-99 (SCHED_FIFO), got {}",
                self.realtime.priority
            )
        })?;
        if let Some(us) = self.realtime.cpu_dma_latency_us {
            check(us <= i32::MAX as u32, "realtime.cpu_dma_latency_us", || {
                format!("must be at most {} µs, got {us}", i32::MAX)
            })?;
        }
        validate_namespace(&self.ipc.namespace, "ipc.namespace")?;
        if let Some(r) = &self.ipc.root_path {
            validate_root_path(r, self.ipc.prefix.as_deref(), "ipc.root_path")?;
        }
        if let Some(p) = &self.ipc.prefix {
            validate_prefix(p, "ipc.prefix")?;
        }
        check(
            matches!(
                self.log.level.as_str(),
                "error" | "warn" | "info" | "debug" | "trace"
            ),
            "log.level",
            || {
                format!(
                    "must be one of error, warn, info, debug, trace, got {:?}",
                    self.log.level
                )
            },
        )?;
        Ok(())
    }

    /// `[[loop]]`: unique ids, sample time, span, compensator and auto mode of each.
    fn validate_loops(&self) -> Result<(), Invalid> {
        check(!self.loops.is_empty(), "loop", || {
            "at least one [[loop]] is needed".into()
        })?;
        check(self.loops.len() <= MAX_LOOPS, "loop", || {
            format!(
                "at most {MAX_LOOPS} [[loop]] tables per daemon, got {}",
                self.loops.len()
            )
        })?;
        let mut ids = std::collections::HashSet::new();
        for (i, l) in self.loops.iter().enumerate() {
            let key = |k: &str| format!("loop[{i}].{k}");
            check(ids.insert(l.id), &key("id"), || {
                format!("duplicate loop id {}", l.id)
            })?;
            loop_name(&l.name, &key("name"))?;
            positive(l.sample_time, &key("sample_time"))?;
            check(
                l.sample_time <= MAX_SAMPLE_TIME_S,
                &key("sample_time"),
                || {
                    format!(
                        "must be at most {MAX_SAMPLE_TIME_S} s, got {}",
                        l.sample_time
                    )
                },
            )?;
            span_end(l.span_min, &key("span_min"))?;
            span_end(l.span_max, &key("span_max"))?;
            check(l.span_min < l.span_max, &key("span_max"), || {
                format!(
                    "must be greater than span_min ({}), got {}",
                    l.span_min, l.span_max
                )
            })?;
            l.compensator
                .validate_for(l.sample_time, l.span_max - l.span_min)
                .map_err(|(k, r)| (key(&format!("compensator.{k}")), r))?;
            if let Some(a) = l.auto.as_ref() {
                validate_auto(a, &key("auto"))?;
                if a.enabled {
                    validate_auto_loop(l, a, &key)?;
                }
            }
        }
        Ok(())
    }
}

/// A loop's name is shown in `stictiond status` and logs: at most [`MAX_LOOP_NAME_CHARS`]
/// characters, none of them a control character, a line separator or a bidirectional-text
/// control ([`crate::text::is_unsafe`]), which would reach the operator's terminal raw.
fn loop_name(name: &str, key: &str) -> Result<(), Invalid> {
    super::printable(name, key)?;
    check(name.chars().count() <= MAX_LOOP_NAME_CHARS, key, || {
        format!(
            "must be at most {MAX_LOOP_NAME_CHARS} characters, got {}: \"{}\"",
            name.chars().count(),
            crate::text::shown(name, MAX_LOOP_NAME_CHARS)
        )
    })
}

/// `v` must be a finite span end within ±[`MAX_SPAN_ABS`].
pub(crate) fn span_end(v: f64, key: &str) -> Result<(), Invalid> {
    check(v.is_finite() && v.abs() <= MAX_SPAN_ABS, key, || {
        format!("must be a finite number within ±{MAX_SPAN_ABS}, got {v}")
    })
}

/// Auto mode owns the loop's compensator: the loop's own switches must stay at their defaults.
fn validate_auto_loop(
    l: &LoopConfig,
    a: &AutoConfig,
    key: &dyn Fn(&str) -> String,
) -> Result<(), Invalid> {
    check(l.compensator == Method::None, &key("compensator"), || {
        format!(
            "must be none (or left out) while {} is on: auto mode picks the compensator, got {}",
            key("auto.enabled"),
            l.compensator.name()
        )
    })?;
    check(l.enabled, &key("enabled"), || {
        format!(
            "must not be false while {} is on: auto mode switches compensation itself",
            key("auto.enabled")
        )
    })?;
    check(l.enable_at_seq.is_none(), &key("enable_at_seq"), || {
        format!(
            "cannot be combined with {}: auto mode switches compensation itself",
            key("auto.enabled")
        )
    })?;
    check(
        a.max_amplitude <= l.span_max - l.span_min,
        &key("auto.max_amplitude"),
        || {
            format!(
                "must not exceed the valve span ({} %), got {}",
                l.span_max - l.span_min,
                a.max_amplitude
            )
        },
    )
}
