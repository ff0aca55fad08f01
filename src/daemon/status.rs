//! Status shared between the tick thread (writer, never blocking) and readers (control thread,
//! periodic log summary).

use super::engine::{EngineCounters, LoopStatus};
use hdrhistogram::Histogram;
use serde::{Deserialize, Deserializer, Serialize};

/// Highest value the histograms track, ns (100 s); larger values are recorded as this.
pub(crate) const HISTOGRAM_HIGHEST_NS: u64 = 100_000_000_000;

/// Significant decimal digits the histograms keep: 2, i.e. every value to within 1 % (exactly
/// below 256 ns). That is 3968 counters (31 KiB) per histogram; 3 digits (0.1 %) took 28 672
/// (224 KiB), which was most of the daemon's histogram memory and of its snapshot's cost.
pub(crate) const HISTOGRAM_DIGITS: u8 = 2;

/// A latency histogram: 1 ns .. [`HISTOGRAM_HIGHEST_NS`] at [`HISTOGRAM_DIGITS`] significant
/// digits; values outside saturate. The daemon and the benchmarks use the same kind.
pub fn new_histogram() -> Histogram<u64> {
    let mut h = Histogram::<u64>::new_with_bounds(1, HISTOGRAM_HIGHEST_NS, HISTOGRAM_DIGITS)
        .expect("static histogram bounds are valid");
    h.auto(false);
    h
}

/// Values a real-time thread records between two snapshots, kept until they are replayed into
/// the shared histogram: recording is a store into a preallocated buffer, and a snapshot costs
/// one histogram update per value recorded since the last one (not a copy of the whole
/// histogram). If the buffer is full (no snapshot for [`Recorder::CAPACITY`] values, e.g. the
/// status lock stayed busy), further values go into a spill histogram, added at the next
/// snapshot: nothing is lost and nothing allocates after construction.
pub struct Recorder {
    values: Vec<u64>,
    spill: Histogram<u64>,
}

impl Recorder {
    /// Values held before spilling (1 s of ticks at 1 ms).
    pub(crate) const CAPACITY: usize = 1024;

    /// An empty recorder (allocates its buffer and spill histogram now, once).
    pub fn new() -> Recorder {
        Recorder {
            values: Vec::with_capacity(Self::CAPACITY),
            spill: new_histogram(),
        }
    }

    /// Records `v` (ns, at least 1).
    #[inline]
    pub fn record(&mut self, v: u64) {
        if self.values.len() < self.values.capacity() {
            self.values.push(v);
        } else {
            self.spill.saturating_record(v);
        }
    }

    /// Values recorded since the last replay.
    pub fn len(&self) -> u64 {
        self.values.len() as u64 + self.spill.len()
    }

    /// Whether nothing was recorded since the last replay.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the buffer is full (the next value would spill).
    pub(crate) fn is_full(&self) -> bool {
        self.values.len() == self.values.capacity()
    }

    /// Moves everything recorded since the last replay into `into`.
    pub fn replay_into(&mut self, into: &mut Histogram<u64>) {
        for v in self.values.drain(..) {
            into.saturating_record(v);
        }
        if !self.spill.is_empty() {
            let _ = into.add(&self.spill);
            self.spill.reset();
        }
    }
}

impl Default for Recorder {
    fn default() -> Self {
        Recorder::new()
    }
}

/// The tick thread's timing values since the last snapshot (see [`Recorder`]).
#[derive(Default)]
pub struct TickTimings {
    /// Wake-up latency (actual wake − deadline), ns.
    pub latency: Recorder,
    /// Tick execution time (wake → commands published), ns.
    pub exec: Recorder,
    /// OP sample timestamp → command published, ns, once per tick (see [`Shared::op_to_cmd`]).
    pub op_to_cmd: Recorder,
}

impl TickTimings {
    /// Whether any buffer is full, so a snapshot should be taken now.
    pub(crate) fn needs_replay(&self) -> bool {
        self.latency.is_full() || self.exec.is_full() || self.op_to_cmd.is_full()
    }

    /// Moves the values recorded since the last snapshot into the shared histograms.
    pub fn replay_into(&mut self, s: &mut Shared) {
        self.latency.replay_into(&mut s.latency);
        self.exec.replay_into(&mut s.exec);
        self.op_to_cmd.replay_into(&mut s.op_to_cmd);
    }
}

/// Percentile summary of a histogram, ns.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// Number of values.
    pub count: u64,
    /// Smallest, ns.
    pub min_ns: u64,
    /// Mean, ns.
    #[serde(deserialize_with = "f64_or_nan")]
    pub avg_ns: f64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest, ns.
    pub max_ns: u64,
}

impl Summary {
    /// Summarises `h`.
    pub fn of(h: &Histogram<u64>) -> Summary {
        if h.is_empty() {
            return Summary::default();
        }
        Summary {
            count: h.len(),
            min_ns: h.min(),
            avg_ns: h.mean(),
            p50_ns: h.value_at_quantile(0.5),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            max_ns: h.max(),
        }
    }
}

/// Tick counters.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct TickCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that ended after the next deadline.
    pub overruns: u64,
    /// Periods skipped because of overruns.
    pub missed_periods: u64,
    /// OP batches received.
    pub batches: u64,
    /// OP batches dropped for a wrong layout version.
    pub bad_version_batches: u64,
    /// iceoryx2 errors (receive/publish) in the tick.
    pub ipc_errors: u64,
    /// Ticks whose next deadline the phase lock moved (`daemon.phase_lock`).
    pub phase_corrections: u64,
}

/// Everything the tick thread shares. The histograms hold every value since start; the tick
/// thread adds the values of each period to them at its snapshot ([`TickTimings::replay_into`]).
pub struct Shared {
    /// Wake-up latency (actual wake − deadline).
    pub latency: Histogram<u64>,
    /// Tick execution time (wake → commands published).
    pub exec: Histogram<u64>,
    /// OP sample timestamp → command published (plant-to-daemon-to-publish latency), one value
    /// per tick that published a good command: the oldest OP timestamp among that tick's good
    /// commands (for one loop, that loop's latency; for many, the worst loop's). A good command
    /// that repeats the last answer (no new sample yet, not stale) counts with its old timestamp.
    pub op_to_cmd: Histogram<u64>,
    /// Tick counters.
    pub tick: TickCounters,
    /// Tick period in effect, ms (0 before the first snapshot).
    pub tick_period_ms: f64,
    /// Engine counters.
    pub engine: EngineCounters,
    /// Per-loop status.
    pub loops: Vec<LoopStatus>,
    /// When this snapshot was taken, monotonic ns.
    pub updated_ns: u64,
}

impl Default for Shared {
    fn default() -> Self {
        Shared {
            latency: new_histogram(),
            exec: new_histogram(),
            op_to_cmd: new_histogram(),
            tick: TickCounters::default(),
            tick_period_ms: 0.0,
            engine: EngineCounters::default(),
            loops: Vec::new(),
            updated_ns: 0,
        }
    }
}

/// The daemon's status as served to `stictiond status` (JSON), and as the client reads it back to
/// render its table ([`crate::control::format_status`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StatusReport {
    /// Process id.
    pub pid: u32,
    /// Daemon version.
    pub version: String,
    /// Tick period, ms.
    pub tick_period_ms: f64,
    /// Trigger mode.
    pub trigger: crate::config::Trigger,
    /// Seconds since the daemon started.
    pub uptime_s: f64,
    /// Age of the snapshot, s (NaN, JSON null, before the first snapshot).
    #[serde(deserialize_with = "f64_or_nan")]
    pub snapshot_age_s: f64,
    /// Tick counters.
    pub tick: TickCounters,
    /// Wake-up latency.
    pub latency: Summary,
    /// Execution time.
    pub exec: Summary,
    /// OP → command latency.
    pub op_to_cmd: Summary,
    /// Engine counters.
    pub engine: EngineCounters,
    /// Real-time settings that were requested and what the OS said.
    pub realtime: Vec<String>,
    /// Resident memory, bytes.
    pub resident_bytes: Option<u64>,
    /// Log lines lost since start because stderr could not take them (see [`crate::logging`]).
    pub log_lines_dropped: u64,
    /// Loops.
    pub loops: Vec<LoopStatus>,
}

/// Reads a number that serde_json wrote as null because it was NaN (or infinite) back as NaN.
pub(crate) fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorder_replays_every_value_once_and_spills_without_loss() {
        let mut r = Recorder::new();
        let mut h = new_histogram();
        for v in 1..=10 {
            r.record(v * 1000);
        }
        assert_eq!(r.len(), 10);
        r.replay_into(&mut h);
        assert!(r.is_empty());
        assert_eq!((h.len(), h.max()), (10, h.highest_equivalent(10_000)));
        r.replay_into(&mut h);
        assert_eq!(h.len(), 10, "a second replay adds nothing");
        // Past the buffer, values spill into the histogram and still all arrive.
        let n = Recorder::CAPACITY as u64 + 500;
        for v in 0..n {
            r.record(1 + v);
        }
        assert!(r.is_full());
        assert_eq!(r.len(), n);
        r.replay_into(&mut h);
        assert_eq!(h.len(), 10 + n);
        assert!(r.is_empty() && !r.is_full());
    }

    #[test]
    fn histograms_keep_two_significant_digits() {
        let mut h = new_histogram();
        for v in [200, 12_345, 987_654_321] {
            h.record(v).unwrap();
            let q = h.highest_equivalent(v);
            assert!(q >= v && (q - v) as f64 <= 0.01 * v as f64, "{v} -> {q}");
        }
        assert_eq!(h.highest_equivalent(200), 200, "exact below 256 ns");
        assert!(h.distinct_values() <= 4096);
    }
}
